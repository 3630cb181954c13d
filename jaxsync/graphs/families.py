"""Graph families: the registry (:func:`register_family`, :data:`FAMILIES`), the built-in
random and structured families and :func:`generate`, which draws a graph of a family and
guarantees a directed spanning tree (repaired or refused before it is returned).

A family is one generator ``(N, rng, **params) -> (senders, receivers)`` and its
registration; the study's validation, its sampler and the command line find it by name.
Generated edge arrays are sorted by receiver, then sender; the same ``Generator`` state
gives the same array.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, Callable

import numpy as np

from ..errors import ScenarioError
from .edges import _validate
from .reach import _n_sources, _Reach, check_spanning_tree

_DENSE_PAIRS = 1 << 22     # below this many ordered pairs, sample pair by pair



def _decode(codes: np.ndarray, N: int) -> tuple[np.ndarray, np.ndarray]:
    """Ordered pair index c in [0, N(N-1)) -> (j, i) with i != j."""
    j = codes // (N - 1)
    r = codes % (N - 1)
    return j, r + (r >= j)


def _encode(j: np.ndarray, i: np.ndarray, N: int) -> np.ndarray:
    return j * (N - 1) + i - (i > j)


def _sample_codes(total: int, M: int, rng: np.random.Generator) -> np.ndarray:
    """M distinct uniform codes from range(total), in random order."""
    return rng.choice(total, size=M, replace=False)


def _distinct_rows(n_rows: int, n: int, k: int, rng: np.random.Generator) -> np.ndarray:
    """(n_rows, k) array; each row a uniform random k-subset of range(n), sorted."""
    if k == 0:
        return np.zeros((n_rows, 0), np.int64)
    if 2 * k > n:          # draw the complement instead (keeps the redraws few)
        out = _distinct_rows(n_rows, n, n - k, rng)
        keep = np.ones((n_rows, n), bool)
        keep[np.repeat(np.arange(n_rows), n - k), out.ravel()] = False
        return np.nonzero(keep)[1].reshape(n_rows, k)
    S = rng.integers(0, n, size=(n_rows, k))
    while True:            # redraw repeated values; each redraw succeeds w.p. >= 1/2
        S.sort(axis=1)
        dup = np.zeros(S.shape, bool)
        dup[:, 1:] = S[:, 1:] == S[:, :-1]
        nd = int(dup.sum())
        if nd == 0:
            return S
        S[dup] = rng.integers(0, n, size=nd)


def _ring(N, rng):
    j = np.arange(N)
    return j, (j + 1) % N


def _path(N, rng):
    j = np.arange(N - 1)
    return j, j + 1


def _star(N, rng):
    return np.zeros(N - 1, np.int64), np.arange(1, N)


def _erdos_renyi(N, rng, p=None, tries=10):
    """Directed Erdős–Rényi G(N, p): each ordered pair present independently w.p. p,
    conditioned on a spanning tree by rejection (up to ``tries`` draws); if all fail,
    the last draw is repaired (see :func:`_repair`)."""
    if p is None:
        p = min(1.0, 2.0 * math.log(N) / N)
    p = _prob("erdos_renyi", "p", p)
    tries = _int("erdos_renyi", "tries", tries, 1)
    total = N * (N - 1)
    for _ in range(tries):
        if total <= _DENSE_PAIRS:
            codes = np.flatnonzero(rng.random(total) < p)
        else:
            codes = _sample_codes(total, int(rng.binomial(total, p)), rng)
        j, i = _decode(codes, N)
        if _n_sources(j, i, N) == 1:
            break
    return j, i


def _barabasi_albert(N, rng, m=2, reverse=0.0):
    """Barabási–Albert (1999) preferential attachment: node t = 1, 2, ... attaches to
    min(m, t) distinct earlier nodes chosen with probability proportional to their
    (total) degree, and *hears* them (edges target -> t): node 0 reaches everyone.
    Each edge is then reversed with probability ``reverse`` (default 0); reversals may
    break the spanning tree, which is then repaired."""
    m = _int("barabasi_albert", "m", m, 1)
    reverse = _prob("barabasi_albert", "reverse", reverse)
    senders: list[int] = []
    receivers: list[int] = []
    rep: list[int] = []          # each node once per unit of degree
    u = rng.random((N, m)).tolist()
    for t in range(1, N):
        if t <= m:
            targets = list(range(t))
        else:
            c = len(rep)
            targets = []
            for x in u[t]:
                v = rep[min(int(x * c), c - 1)]
                while v in targets:          # rare: redraw a repeated target
                    v = rep[min(int(rng.random() * c), c - 1)]
                targets.append(v)
        senders.extend(targets)
        receivers.extend([t] * len(targets))
        rep.extend(targets)
        rep.extend([t] * len(targets))
    j = np.array(senders, np.int64)
    i = np.array(receivers, np.int64)
    if reverse > 0:
        flip = rng.random(len(j)) < reverse
        j, i = np.where(flip, i, j), np.where(flip, j, i)
    return j, i


def _watts_strogatz(N, rng, k=4, beta=0.1):
    """Watts–Strogatz (1998) small world, directed: node i hears its k nearest ring
    neighbours (offsets -1, +1, -2, +2, ... mod N; k = min(k, N-1)); each edge's sender
    is rewired with probability beta to a uniform other agent, redrawn on a clash
    (after 100 rounds, still clashing edges are dropped).  Receivers keep in-degree k.
    A spanning tree lost to rewiring is repaired."""
    k = min(_int("watts_strogatz", "k", k, 1), N - 1)
    beta = _prob("watts_strogatz", "beta", beta)
    offs: list[int] = []
    d = 1
    while len(offs) < k:
        for o in (-d, d):
            if len(offs) < k and o % N not in offs:
                offs.append(o % N)
        d += 1
    i = np.repeat(np.arange(N), k)
    j = (i + np.tile(offs, N)) % N
    if beta > 0 and k < N - 1:
        rew = rng.random(len(j)) < beta
        idx = np.flatnonzero(rew)
        r = rng.integers(0, N - 1, size=len(idx))
        j[idx] = r + (r >= i[idx])
        prio = rew.astype(np.int8)       # kept edges win a clash
        for _ in range(100):
            codes = i * N + j
            order = np.lexsort((prio, codes))
            sc = codes[order]
            clash = order[1:][sc[1:] == sc[:-1]]
            if len(clash) == 0:
                break
            r = rng.integers(0, N - 1, size=len(clash))
            j[clash] = r + (r >= i[clash])
        else:
            codes = i * N + j
            _, first = np.unique(codes, return_index=True)
            keep = np.sort(first)
            i, j = i[keep], j[keep]
    return j, i


def _random_tree_plus(N, rng, extra=None):
    """A uniformly random spanning arborescence plus ``extra`` (default N) uniform extra
    edges.  The tree: Aldous–Broder (Aldous 1990) on the complete graph, in closed form:
    visit the agents in a uniform random order; the t-th visited agent hears the
    (t-1)-th with probability (N - t)/N, else a uniform earlier one.  Tree and root are
    uniform over all N^(N-1) rooted labelled trees (Cayley)."""
    extra = N if extra is None else _int("random_tree_plus", "extra", extra, 0)
    perm = rng.permutation(N)
    t = np.arange(1, N)
    stay = rng.random(N - 1) < (N - t) / N
    pos = np.where(stay, t - 1, rng.integers(0, t))
    j, i = perm[pos], perm[t]
    total = N * (N - 1)
    extra = min(extra, total - (N - 1))
    if extra > 0:
        codes = _sample_codes(total, min(total, extra + N - 1), rng)
        codes = codes[~np.isin(codes, _encode(j, i, N))][:extra]
        je, ie = _decode(codes, N)
        j, i = np.concatenate([j, je]), np.concatenate([i, ie])
    return j, i


def _k_out(N, rng, k=3):
    """Random k-in digraph (the 'k-out' random graph with edges pointing at the chooser):
    each agent hears k = min(k, N-1) distinct uniform others.  Needs repair when the
    draw has several source components (likely for k = 1, rare for k >= 3)."""
    k = min(_int("k_out", "k", k, 1), N - 1)
    i = np.repeat(np.arange(N), k)
    r = _distinct_rows(N, N - 1, k, rng).ravel()
    return r + (r >= i), i


# ----------------------------------------------------------------------------------------
# the registry of families
# ----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Family:
    """A graph family: ``generator(N, rng, **params) -> (senders, receivers)``, two integer
    arrays (edges ``senders[k] -> receivers[k]`` on agents 0..N-1, no self loop, none
    twice) drawn from ``rng`` alone, taking the keyword ``params``. With ``repair``, a draw
    without a directed spanning tree gets the fewest edges that give one (:func:`_repair`);
    without, such a draw is refused."""

    name: str
    generator: Callable[..., Any]
    params: tuple[str, ...] = ()
    repair: bool = False


_FAMILIES: dict[str, Family] = {}

#: the registered graph families by name, in registration order (a read-only, live view)
FAMILIES: Mapping[str, Family] = MappingProxyType(_FAMILIES)


def register_family(name: str, generator: Callable[..., Any], params: Sequence[str] = (),
                    *, repair: bool = False) -> Callable[..., Any]:
    """Make the graph family ``name`` (a :class:`Family`) known to :func:`generate`, so to
    a study's ``families``, its sampler and the command line; returns ``generator``. A
    draw without a directed spanning tree is refused unless ``repair``."""
    if not isinstance(name, str) or not name.isidentifier() or not callable(generator):
        raise TypeError(f"register_family: {name!r} is not a name or its generator is not "
                        f"callable")
    fam = Family(name, generator, tuple(params), bool(repair))
    if _FAMILIES.get(name, fam) != fam:
        raise ValueError(f"a graph family named {name!r} is registered already")
    _FAMILIES[name] = fam
    return generator


def unregister_family(name: str) -> None:
    """Forget the family ``name`` (the built-in families stay)."""
    if name in _BUILTIN:
        raise ValueError(f"the built-in graph family {name!r} cannot be unregistered")
    _FAMILIES.pop(name, None)


def family_hint(name: Any) -> str:
    """'did you mean ...? use one of ...' for a name that is not a registered family."""
    close = difflib.get_close_matches(str(name), list(_FAMILIES), n=1)
    return (f"did you mean '{close[0]}'? " if close else "") + \
        f"use one of {', '.join(_FAMILIES)}"


for _args in (("ring", _ring), ("path", _path), ("star", _star),
              ("erdos_renyi", _erdos_renyi, ("p", "tries")),
              ("barabasi_albert", _barabasi_albert, ("m", "reverse")),
              ("watts_strogatz", _watts_strogatz, ("k", "beta")),
              ("random_tree_plus", _random_tree_plus, ("extra",)), ("k_out", _k_out, ("k",))):
    register_family(*_args, repair=True)
_BUILTIN = frozenset(_FAMILIES)


def _repair(j, i, N, rng):
    """Add the fewest edges (one per extra source component) that give a spanning tree.

    The best root (largest reach) stays the root.  The other source components are
    attached in a random order, each by one edge into a uniform agent of it, from a
    uniform agent among those the root already reaches and the agents that received the
    earlier repair edges.  Such an edge can never exist already (nothing enters a source
    component), so no duplicates arise.
    """
    r = _Reach(j, i, N)
    if r.ok:
        return j, i
    others = r.sources[r.rep[r.sources] != r.root]
    others = others[rng.permutation(len(others))]
    size = np.bincount(r.labels, minlength=r.ncomp)
    by_comp = np.argsort(r.labels, kind="stable")
    start = np.concatenate([[0], np.cumsum(size)])
    recv = by_comp[start[others] + (rng.random(len(others)) * size[others]).astype(np.int64)]
    pool = np.flatnonzero(r.reached)
    t = np.arange(len(others))
    pick = np.minimum((rng.random(len(others)) * (len(pool) + t)).astype(np.int64),
                      len(pool) + t - 1)
    send = np.where(pick < len(pool), pool[np.minimum(pick, len(pool) - 1)],
                    recv[np.maximum(pick - len(pool), 0)])
    return np.concatenate([j, send]), np.concatenate([i, recv])


def _int(fam, name, v, lo):
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
        raise ScenarioError(f"graph family '{fam}': {name} = {v!r} is not an integer >= {lo}; "
                            f"give {name} >= {lo}")
    return int(v)


def _prob(fam, name, v):
    try:
        x = float(v)
    except (TypeError, ValueError):
        x = float("nan")
    if isinstance(v, bool) or not 0.0 <= x <= 1.0:
        raise ScenarioError(f"graph family '{fam}': {name} = {v!r} is not a probability; "
                            f"give 0 <= {name} <= 1")
    return x


def generate(family: str, N: int, rng: Any, weights: Any = (1.0, 1.0),
             **params: Any) -> np.ndarray:
    """A random (or structured) graph of ``family`` on agents 0..N-1, shape (E, 3).

    Families (parameters and defaults):

    * ``ring``: directed cycle, agent i+1 hears i (mod N).
    * ``path``: 0 -> 1 -> ... -> N-1.
    * ``star``: every agent hears the hub 0.
    * ``erdos_renyi`` (Erdős–Rényi), ``p = min(1, 2 ln N / N)`` (twice the connectivity
      threshold: E ~ 2 N ln N, sparse), ``tries = 10``: every ordered pair independently
      w.p. p, conditioned on a spanning tree by rejection; repaired after ``tries`` fails.
    * ``barabasi_albert`` (Barabási–Albert 1999), ``m = 2``, ``reverse = 0``: preferential
      attachment; a new node hears the m nodes it attaches to; optional random reversals.
    * ``watts_strogatz`` (Watts–Strogatz 1998), ``k = 4``, ``beta = 0.1``: ring lattice
      where each agent hears its k nearest neighbours, senders rewired w.p. beta.
    * ``random_tree_plus``, ``extra = N``: uniform random spanning arborescence
      (Aldous–Broder) plus ``extra`` uniform extra edges.
    * ``k_out``, ``k = 3``: each agent hears k distinct uniform random others.

    ``weights = (lo, hi)``: each a_ij ~ U[lo, hi] (default (1, 1): unit weights; lo == hi
    gives constant weights; a single number w means (w, w)).  ``rng``: a
    ``numpy.random.Generator`` (or a seed).  Whenever a random draw of a built-in family
    lacks a directed spanning tree it is repaired by adding the fewest edges
    (:func:`_repair`; a registered family with ``repair=True`` too); a draw of any other
    family without one is refused. The result is checked before it is returned.  Edges
    are sorted by receiver, then sender. Registered families: :func:`register_family`.
    """
    fam = _FAMILIES.get(family) if isinstance(family, str) else None
    if fam is None:
        raise ScenarioError(f"unknown graph family {family!r}; {family_hint(family)}")
    if isinstance(N, bool) or not isinstance(N, (int, np.integer)) or N < 2:
        raise ScenarioError(f"graph family '{family}' needs N >= 2 agents, got N = {N!r}; "
                            "synchronisation needs at least 2 agents")
    N = int(N)
    unknown = sorted(set(params) - set(fam.params))
    if unknown:
        takes = ", ".join(fam.params) or "none"
        raise ScenarioError(f"graph family '{family}' takes no parameter "
                            f"{', '.join(unknown)}; its parameters are: {takes}")
    lo, hi = _weights(weights)
    try:
        rng = np.random.default_rng(rng)
    except (TypeError, ValueError):
        raise ScenarioError(f"rng = {rng!r} is neither a numpy Generator nor a seed; give "
                            f"np.random.default_rng(seed) or an integer seed >= 0") from None
    out = fam.generator(N, rng, **params)
    if family not in _BUILTIN:
        out = _checked(family, out, N)
    j, i = (np.asarray(a, np.int64) for a in out)
    if _n_sources(j, i, N) != 1:
        if not fam.repair:
            # refused in one line that names the family (its generator must give a tree)
            check_spanning_tree(np.column_stack([j, i]), N,
                                name=f"graph family '{family}' drew a graph on N = {N} that")
        j, i = _repair(j, i, N, rng)
        if _n_sources(j, i, N) != 1:
            raise RuntimeError(f"internal error: graph family '{family}': repair failed")
    codes = np.sort(i * N + j)           # receiver-major order
    j, i = codes % N, codes // N
    if np.any(j == i) or np.any(codes[1:] == codes[:-1]):
        raise RuntimeError(f"internal error: graph family '{family}' built a self loop or "
                           "a repeated edge")
    w = np.full(len(j), lo) if lo == hi else rng.uniform(lo, hi, size=len(j))
    return np.column_stack([j.astype(np.float64), i.astype(np.float64), w])


def _checked(name: str, out: Any, N: int) -> tuple[np.ndarray, np.ndarray]:
    """A registered generator's (senders, receivers) as :func:`as_edges` checks an edge
    list, or one ScenarioError line naming the family."""
    try:
        j, i = (np.asarray(a) for a in out)
        if j.ndim != 1 or j.shape != i.shape:
            raise ValueError("not two equally long 1-D arrays")
        _validate(np.column_stack([j, i, np.ones(len(j))]), N)
    except (TypeError, ValueError, ScenarioError) as exc:
        raise ScenarioError(f"graph family '{name}' gave no graph on N = {N} agents ({exc}); "
                            f"its generator must return (senders, receivers)") from None
    return j, i


def _weights(weights):
    try:
        lo, hi = (weights, weights) if np.ndim(weights) == 0 else weights
        lo, hi = float(lo), float(hi)
    except (TypeError, ValueError):
        raise ScenarioError(f"weights = {weights!r} is not (lo, hi); give two positive "
                            "numbers lo <= hi") from None
    if not (np.isfinite(lo) and np.isfinite(hi) and 0 < lo <= hi):
        raise ScenarioError(f"weights = ({lo:g}, {hi:g}) is not a range 0 < lo <= hi; give "
                            "positive finite bounds with lo <= hi")
    return lo, hi
