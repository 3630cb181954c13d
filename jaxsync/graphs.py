"""Communication graphs: random and structured digraph families, normalisation of user
graphs, and the one structural check the theory needs (MATH.md section 1).

A graph on agents ``0..N-1`` is an edge array of shape ``(E, 3)``, float, with rows
``[j, i, a_ij]``: agent ``i`` receives from agent ``j`` (information flows ``j -> i``),
``a_ij > 0``, no self loops, no repeated ``(j, i)`` pair.  The design is scale-free: the
only promise about the graph is that it contains a *directed spanning tree* (some root
reaches every agent along edges ``j -> i``).

* :func:`generate` builds a graph of one of :data:`FAMILIES`; every generated graph is
  guaranteed to contain a directed spanning tree (checked before it is returned).
* :func:`as_edges` normalises a user graph (edge list/array or a networkx-like digraph).
* :func:`has_spanning_tree`, :func:`unreached`, :func:`check_spanning_tree` test the
  spanning-tree condition in O(N + E) with ``scipy.sparse.csgraph`` (imported where
  needed: a process that checks one graph and has not loaded it, such as ``jaxsync
  simulate``, runs a depth-first search in Python instead, 3 ms at N = 2,000 against
  0.18 s for the import).

Generated edge arrays are sorted by receiver, then sender; the same ``Generator`` state
gives the same array.
"""

from __future__ import annotations

import difflib
import math
import sys
from typing import Any

import numpy as np

from .errors import ScenarioError

__all__ = ["FAMILIES", "generate", "has_spanning_tree", "unreached", "check_spanning_tree",
           "as_edges"]

FAMILIES = ("ring", "path", "star", "erdos_renyi", "barabasi_albert", "watts_strogatz",
            "random_tree_plus", "k_out")

# accepted keyword parameters per family (the defaults are documented in each builder)
_PARAMS = {
    "ring": (), "path": (), "star": (),
    "erdos_renyi": ("p", "tries"),
    "barabasi_albert": ("m", "reverse"),
    "watts_strogatz": ("k", "beta"),
    "random_tree_plus": ("extra",),
    "k_out": ("k",),
}

# a graph with more source components than this is judged from the largest this many
_MAX_ROOT_CANDIDATES = 32
_DENSE_PAIRS = 1 << 22     # below this many ordered pairs, sample pair by pair


# ----------------------------------------------------------------------------------------
# reachability
# ----------------------------------------------------------------------------------------

def _ji(edges: Any, N: int) -> tuple[np.ndarray, np.ndarray]:
    """Sender and receiver index arrays of an (E, 2+) edge array, range-checked."""
    if isinstance(N, bool) or not isinstance(N, (int, np.integer)) or N < 1:
        raise ScenarioError(f"N = {N!r} is not a positive integer; pass the number of agents")
    a = np.asarray(edges)
    if a.size == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    if a.ndim != 2 or a.shape[1] < 2:
        raise ScenarioError(f"edges have shape {a.shape}; give an (E, 3) array of rows "
                            "[j, i, a_ij] (agent i hears agent j)")
    try:
        idx = a[:, :2].astype(np.float64)
    except (TypeError, ValueError):
        raise ScenarioError("edge indices are not numbers; give rows [j, i, a_ij] with "
                            "integer agent indices") from None
    nonint = ~np.isfinite(idx).all(axis=1) | (idx != np.round(idx)).any(axis=1)
    if nonint.any():
        k = int(np.flatnonzero(nonint)[0])
        raise ScenarioError(f"edge {k} = {a[k].tolist()} has an index that is not an "
                            "integer; agents are numbered 0..N-1")
    j = idx[:, 0].astype(np.int64)
    i = idx[:, 1].astype(np.int64)
    bad = (j < 0) | (j >= N) | (i < 0) | (i >= N)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise ScenarioError(f"edge {k} = {a[k].tolist()} has an index that is not an agent "
                            f"0..{N - 1}; use 0-based integer indices below N = {N}")
    return j, i


def _adjacency(j: np.ndarray, i: np.ndarray, N: int):
    """Sparse adjacency with A[j, i] != 0 for each edge j -> i (traversal follows flow)."""
    import scipy.sparse as sp
    return sp.csr_matrix((np.ones(len(j), np.int8), (j, i)), shape=(N, N))


def _reaches_all(j: np.ndarray, i: np.ndarray, N: int) -> bool:
    """Whether some agent reaches every agent, by the mother-vertex argument: a
    depth-first search over all agents in turn; the agent that starts the last search
    reaches all of them if any agent does, which one more search decides. O(N + E)."""
    order = np.argsort(j, kind="stable")
    start = np.searchsorted(j[order], np.arange(N + 1)).tolist()
    out = i[order].tolist()

    def search(u: int, seen: bytearray) -> int:
        seen[u] = 1
        stack, n = [u], 1
        while stack:
            x = stack.pop()
            for y in out[start[x]:start[x + 1]]:
                if not seen[y]:
                    seen[y] = 1
                    n += 1
                    stack.append(y)
        return n

    seen, last = bytearray(N), 0
    for u in range(N):
        if not seen[u]:
            last = u
            search(u, seen)
    return search(last, bytearray(N)) == N


class _Reach:
    """Strong components, source components and the best root of a digraph.

    ``sources``: labels of the source components (no edge enters them from outside).
    ``root``: the agent, taken as the smallest agent of its source component, whose reach
    is largest (ties: the smallest agent); with more than ``_MAX_ROOT_CANDIDATES`` source
    components only that many are compared: those with the largest size + number of
    edges leaving them (a cheap proxy for reach; exact below the cap).  ``reached``:
    boolean mask of the agents ``root`` reaches (all of them iff there is a spanning tree).
    """

    def __init__(self, j: np.ndarray, i: np.ndarray, N: int):
        self.N = N
        from scipy.sparse.csgraph import breadth_first_order, connected_components
        A = _adjacency(j, i, N)
        self.A = A
        self.ncomp, self.labels = connected_components(A, directed=True, connection="strong")
        lab = self.labels
        cross = lab[j] != lab[i]
        entered = np.zeros(self.ncomp, bool)
        entered[lab[i[cross]]] = True
        self.sources = np.flatnonzero(~entered)
        # smallest agent of each component (components are labelled 0..ncomp-1)
        self.rep = np.full(self.ncomp, N, np.int64)
        np.minimum.at(self.rep, lab, np.arange(N))
        if len(self.sources) == 1:
            self.root = int(self.rep[self.sources[0]])
            self.reached = np.ones(N, bool)
            return
        cand = self.sources
        if len(cand) > _MAX_ROOT_CANDIDATES:
            # proxy for reach: component size plus the edges that leave it
            score = (np.bincount(lab, minlength=self.ncomp)
                     + np.bincount(lab[j[cross]], minlength=self.ncomp))[cand]
            order = np.lexsort((self.rep[cand], -score))
            cand = cand[order[:_MAX_ROOT_CANDIDATES]]
        best, best_n, best_nodes = None, -1, None
        for c in sorted(cand, key=lambda c: self.rep[c]):
            r = int(self.rep[c])
            nodes = breadth_first_order(A, r, directed=True, return_predecessors=False)
            if len(nodes) > best_n:
                best, best_n, best_nodes = r, len(nodes), nodes
        self.root = best
        self.reached = np.zeros(N, bool)
        self.reached[best_nodes] = True

    @property
    def ok(self) -> bool:
        return len(self.sources) == 1


def _n_sources(j: np.ndarray, i: np.ndarray, N: int) -> int:
    """Number of source components of the condensation (int index arrays)."""
    from scipy.sparse.csgraph import connected_components
    A = _adjacency(j, i, N)
    ncomp, lab = connected_components(A, directed=True, connection="strong")
    li = lab[i]
    cross = lab[j] != li
    entered = np.zeros(ncomp, bool)
    entered[li[cross]] = True
    return int(ncomp - entered.sum())


def _graph(edges: Any, N: int | None) -> tuple[Any, int]:
    """A graph object (networkx-like) or an edge list without N as ``(edges, N)`` by
    :func:`as_edges`; an edge array with N as it is (range-checked by _ji)."""
    if N is None or _is_graph_object(edges):
        return as_edges(edges, N)
    return edges, N


def has_spanning_tree(edges: Any, N: int | None = None) -> bool:
    """True iff the digraph contains a directed spanning tree (some agent reaches all).

    Criterion: the condensation (strong components, scipy.sparse.csgraph) has exactly one
    source component.  O(N + E).  ``edges``: rows ``[j, i(, a_ij)]``, edge ``j -> i``, or
    anything :func:`as_edges` accepts (N then defaults as there).
    """
    edges, N = _graph(edges, N)
    j, i = _ji(edges, N)
    return N == 1 or _n_sources(j, i, N) == 1


def unreached(edges: Any, N: int | None = None) -> np.ndarray:
    """Sorted agents that the best root does not reach (empty iff a spanning tree exists).

    The best root is the agent of largest reach; it always lies in a source component of
    the condensation, so only those are compared (one BFS each, at most 32 of them: with
    more source components, the 32 with the most agents + outgoing edges, so the answer
    is then a good candidate rather than provably the best).  Ties go to the smallest
    agent index.  O(N + E) (at most 32 breadth-first searches).
    """
    edges, N = _graph(edges, N)
    j, i = _ji(edges, N)
    r = _Reach(j, i, N)
    return np.flatnonzero(~r.reached).astype(np.int64)


def check_spanning_tree(edges: Any, N: int | None = None, name: str = "graph") -> None:
    """Raise ScenarioError (one line) naming the unreached agents if there is no spanning
    tree; the message also names edges that would repair it (one into each other source
    component, from the best root). ``edges``: as for :func:`has_spanning_tree`."""
    edges, N = _graph(edges, N)
    j, i = _ji(edges, N)
    if "scipy.sparse.csgraph" not in sys.modules and _reaches_all(j, i, N):
        return
    r = _Reach(j, i, N)
    if r.ok:
        return
    u = np.flatnonzero(~r.reached)
    shown = u[:10].tolist()
    more = f" and {len(u) - 10} more" if len(u) > 10 else ""
    reps = sorted(int(r.rep[c]) for c in r.sources if r.rep[c] != r.root)
    fix = ", ".join(f"{r.root} -> {x}" for x in reps[:3])
    if len(reps) > 3:
        fix += f", ... ({len(reps)} edges in all)"
    raise ScenarioError(
        f"{name} has no directed spanning tree: agents {shown}{more} are reached from no "
        f"root that reaches the others (agent {r.root} reaches {N - len(u)} of {N}); add an "
        f"edge into them, e.g. {fix}")


# ----------------------------------------------------------------------------------------
# user graphs
# ----------------------------------------------------------------------------------------

def _is_graph_object(g: Any) -> bool:
    return (not isinstance(g, (np.ndarray, list, tuple)) and hasattr(g, "nodes")
            and callable(getattr(g, "edges", None)))


def _from_graph_object(g: Any, N: int | None) -> tuple[np.ndarray, int]:
    nodes = g.nodes
    try:
        nodes = list(nodes)
    except TypeError:           # a method, not a view
        nodes = list(nodes())
    n = len(nodes)
    if len(set(nodes)) != n:
        raise ScenarioError("the graph object lists a node twice; give each node once")
    if N is not None and N != n:
        raise ScenarioError(f"N = {N} but the graph object has {n} nodes; leave N out or "
                            "add the missing nodes to the graph")
    if all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) for v in nodes) \
            and set(int(v) for v in nodes) == set(range(n)):
        index = {v: int(v) for v in nodes}
    else:
        try:
            order = sorted(nodes)
        except TypeError:       # unorderable mix of labels: keep the graph's own order
            order = nodes
        index = {v: k for k, v in enumerate(order)}
    directed = getattr(g, "is_directed", None)
    directed = directed() if callable(directed) else True
    rows = []
    for e in g.edges(data=True):
        if len(e) < 2:
            raise ScenarioError(f"graph edge {e!r} is not (u, v, data); give a digraph whose "
                                "edges(data=True) yields (u, v, dict)")
        u, v = e[0], e[1]
        data = e[2] if len(e) > 2 and e[2] is not None else {}
        w = data.get("weight", 1.0) if hasattr(data, "get") else 1.0
        for x in (u, v):
            if x not in index:
                raise ScenarioError(f"graph edge ({u!r}, {v!r}) names node {x!r} that is not "
                                    "in graph.nodes; add the node")
        try:
            w = float(w)
        except (TypeError, ValueError):
            raise ScenarioError(f"graph edge ({u!r}, {v!r}) has weight {w!r} that is not a "
                                "number; set a positive numeric 'weight' attribute") from None
        rows.append((index[u], index[v], w))
        if not directed:
            rows.append((index[v], index[u], w))
    edges = np.array(rows, dtype=np.float64).reshape(-1, 3)
    _validate(edges, n, from_object=True)
    return edges, n


def _validate(e: np.ndarray, N: int, from_object: bool = False) -> None:
    """Self loops, weights, duplicates (indices already range-checked by _ji)."""
    j, i = _ji(e, N)
    loops = np.flatnonzero(j == i)
    if len(loops):
        k = int(loops[0])
        raise ScenarioError(f"edge {k} = {j[k]} -> {i[k]} is a self loop; remove it "
                            "(a_ii = 0 by definition)")
    w = e[:, 2]
    bad = np.flatnonzero(~np.isfinite(w) | (w <= 0))
    if len(bad):
        k = int(bad[0])
        raise ScenarioError(f"edge {k} = {j[k]} -> {i[k]} has weight {w[k]:g}; weights a_ij "
                            "must be positive and finite (leave out absent edges)")
    codes = j * N + i
    order = np.argsort(codes, kind="stable")
    sc = codes[order]
    dup = np.flatnonzero(sc[1:] == sc[:-1])
    if len(dup):
        a, b = sorted((int(order[dup[0]]), int(order[dup[0] + 1])))
        hint = " (a multigraph? merge parallel edges)" if from_object else ""
        raise ScenarioError(f"edges {a} and {b} both give {j[a]} -> {i[a]}{hint}; give each "
                            "edge once (add the weights)")


def as_edges(graph: Any, N: int | None = None) -> tuple[np.ndarray, int]:
    """Normalise a user graph to ``(edges (E, 3) float, N)``.

    ``graph`` is one of
      * an ``(E, 2)`` or ``(E, 3)`` array or nested list of rows ``[j, i(, a_ij)]``
        (agent i hears agent j, 0-based; weights default 1).  ``N`` defaults to the
        largest index + 1 (pass it when the last agents have no edges);
      * a networkx-like digraph: anything with ``.nodes`` and ``.edges(data=True)``
        (networkx is not imported).  Nodes that are not exactly ``0..n-1`` are relabelled
        ``0..n-1`` in sorted order (``sorted(graph.nodes)``; the graph's own order if the
        labels cannot be sorted).  Edge weight: the ``"weight"`` attribute, default 1.
        An undirected graph (``is_directed()`` False) gives both directions of each edge.

    Raises ScenarioError (one line, naming the problem and the fix) for indices out of
    range or not integers, self loops, non-positive or non-finite weights, duplicates.
    """
    if _is_graph_object(graph):
        return _from_graph_object(graph, N)
    try:
        a = np.asarray(graph, dtype=np.float64)
    except (TypeError, ValueError):
        raise ScenarioError("the graph is neither a digraph object nor a numeric edge list; "
                            "give rows [j, i] or [j, i, a_ij] of equal length") from None
    if a.size == 0:
        if N is None:
            raise ScenarioError("the edge list is empty, so N cannot be inferred; pass N")
        a = np.zeros((0, 3))
    if a.ndim != 2 or a.shape[1] not in (2, 3):
        raise ScenarioError(f"the edge array has shape {a.shape}; give an (E, 2) or (E, 3) "
                            "array of rows [j, i(, a_ij)]")
    if a.shape[1] == 2:
        a = np.column_stack([a, np.ones(len(a))])
    if N is None:
        idx = a[:, :2]
        if not np.isfinite(idx).all():
            raise ScenarioError("an edge index is not finite; use 0-based integer indices")
        N = int(idx.max()) + 1
        if idx.min() < 0:
            k = int(np.flatnonzero((idx < 0).any(axis=1))[0])
            raise ScenarioError(f"edge {k} = {a[k].tolist()} has a negative index; use "
                                "0-based agent indices")
    _validate(a, N)
    return a.copy(), int(N)


# ----------------------------------------------------------------------------------------
# generators
# ----------------------------------------------------------------------------------------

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


_BUILDERS = {
    "ring": _ring, "path": _path, "star": _star, "erdos_renyi": _erdos_renyi,
    "barabasi_albert": _barabasi_albert, "watts_strogatz": _watts_strogatz,
    "random_tree_plus": _random_tree_plus, "k_out": _k_out,
}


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
    ``numpy.random.Generator`` (or a seed).  Whenever a random draw lacks a directed
    spanning tree it is repaired by adding the fewest edges (:func:`_repair`); the
    result is checked before it is returned.  Edges are sorted by receiver, then sender.
    """
    if not isinstance(family, str) or family not in _BUILDERS:
        close = difflib.get_close_matches(str(family), FAMILIES, n=1)
        hint = f"did you mean '{close[0]}'? " if close else ""
        raise ScenarioError(f"unknown graph family {family!r}; {hint}use one of "
                            f"{', '.join(FAMILIES)}")
    if isinstance(N, bool) or not isinstance(N, (int, np.integer)) or N < 2:
        raise ScenarioError(f"graph family '{family}' needs N >= 2 agents, got N = {N!r}; "
                            "synchronisation needs at least 2 agents")
    N = int(N)
    unknown = sorted(set(params) - set(_PARAMS[family]))
    if unknown:
        takes = ", ".join(_PARAMS[family]) or "none"
        raise ScenarioError(f"graph family '{family}' takes no parameter "
                            f"{', '.join(unknown)}; its parameters are: {takes}")
    lo, hi = _weights(weights)
    try:
        rng = np.random.default_rng(rng)
    except (TypeError, ValueError):
        raise ScenarioError(f"rng = {rng!r} is neither a numpy Generator nor a seed; give "
                            f"np.random.default_rng(seed) or an integer seed >= 0") from None
    j, i = _BUILDERS[family](N, rng, **params)
    j = np.asarray(j, np.int64)
    i = np.asarray(i, np.int64)
    if _n_sources(j, i, N) != 1:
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
