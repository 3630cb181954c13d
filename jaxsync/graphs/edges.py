"""User graphs as edge arrays: the normalisation of an edge list or a networkx-like digraph
(:func:`as_edges`) and the index, weight and duplicate checks every graph goes through.

A graph on agents ``0..N-1`` is an edge array of shape ``(E, 3)``, float, with rows
``[j, i, a_ij]``: agent ``i`` receives from agent ``j`` (information flows ``j -> i``),
``a_ij > 0``, no self loops, no repeated ``(j, i)`` pair.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import ScenarioError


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


def _graph(edges: Any, N: int | None) -> tuple[Any, int]:
    """A graph object (networkx-like) or an edge list without N as ``(edges, N)`` by
    :func:`as_edges`; an edge array with N as it is (range-checked by _ji)."""
    if N is None or _is_graph_object(edges):
        return as_edges(edges, N)
    return edges, N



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


def edge_problem(j: np.ndarray, i: np.ndarray, w: np.ndarray, N: int,
                 name=lambda k: f"row {k}") -> tuple[int, str, str] | None:
    """The first edge (by row) that breaks a rule of a graph on ``N`` agents, as ``(row,
    problem, fix)``, or None: indices that are not integers or not in 0..N-1, self loops,
    weights that are not positive and finite, a (j, i) pair given twice (the second row
    named; ``name`` says how a row is named in the problem, e.g. a file's line). Whole-array
    checks: one pass of NumPy per rule, no loop over the edges."""
    j = np.asarray(j, dtype=np.float64)
    i = np.asarray(i, dtype=np.float64)
    w = np.asarray(w, dtype=np.float64)
    found: list[tuple[int, str, str]] = []
    for lbl, col in (("j", j), ("i", i)):
        bad = np.flatnonzero(~np.isfinite(col) | (col != np.round(col)))
        if len(bad):
            k = int(bad[0])
            found.append((k, f"index {lbl} = {col[k]:g} is not an integer",
                          "agents are numbered 0..N-1"))
        bad = np.flatnonzero(np.isfinite(col) & ((col < 0) | (col >= N)))
        if len(bad):
            k = int(bad[0])
            found.append((k, f"index {lbl} = {col[k]:g} is out of range for N = {N} agents",
                          f"use indices 0..{N - 1} (0-based)"))
    if found:
        return min(found)
    loops = np.flatnonzero(j == i)
    if len(loops):
        k = int(loops[0])
        found.append((k, f"{int(j[k])} -> {int(i[k])} is a self loop",
                      "remove it (a_ii = 0 by definition)"))
    bad = np.flatnonzero(~np.isfinite(w) | (w <= 0))
    if len(bad):
        k = int(bad[0])
        found.append((k, f"weight a = {w[k]:g} is not positive and finite",
                      "weights a_ij must be positive (leave out absent edges)"))
    codes = j.astype(np.int64) * N + i.astype(np.int64)
    order = np.argsort(codes, kind="stable")
    sc = codes[order]
    dup = np.flatnonzero(sc[1:] == sc[:-1])
    if len(dup):
        # the later row of the first pair that repeats (stable sort: ascending rows)
        firsts = order[dup]
        seconds = order[dup + 1]
        m = int(np.argmin(seconds))
        k, k0 = int(seconds[m]), int(firsts[m])
        found.append((k, f"repeats the edge {int(j[k])} -> {int(i[k])} of {name(k0)}",
                      "give each edge once (add the weights)"))
    return min(found) if found else None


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
