"""The one structural condition the theory needs (docs/math.md section 1): the graph
contains a *directed spanning tree* (some root reaches every agent along edges ``j -> i``).

:func:`has_spanning_tree`, :func:`unreached`, :func:`check_spanning_tree` test it in
O(N + E) with ``scipy.sparse.csgraph`` (imported where needed: a process that checks one
graph and has not loaded it, such as ``jaxsync simulate``, runs a depth-first search in
Python instead, cheaper than the import).
"""

from __future__ import annotations

import sys
from typing import Any

import numpy as np

from ..errors import ScenarioError
from .edges import _graph, _ji

# a graph with more source components than this is judged from the largest this many
_MAX_ROOT_CANDIDATES = 32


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
