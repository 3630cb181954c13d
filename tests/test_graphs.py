"""jaxsync.graphs: graph families, the spanning-tree check, user-graph normalisation.

Every spanning-tree claim is checked against a plain breadth-first search written here
(adjacency lists, one BFS per node), never against the module's own scipy-based check.
"""

import math
import re
import time
from collections import deque

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from jaxsync import graphs
from jaxsync.graphs import edges as edges_mod, families, reach as reach_mod
from jaxsync.errors import ScenarioError
from jaxsync.graphs import FAMILIES, as_edges, check_spanning_tree, generate, has_spanning_tree

CHEAP = ("ring", "path", "star", "erdos_renyi", "k_out", "random_tree_plus", "watts_strogatz")


# ---------------------------------------------------------------------------------------
# independent reference: plain BFS
# ---------------------------------------------------------------------------------------

def reach_sets(edges, N):
    """reach[v] = set of agents reachable from v along j -> i (v included)."""
    out = [[] for _ in range(N)]
    for row in np.asarray(edges).tolist():
        out[int(row[0])].append(int(row[1]))
    reach = []
    for v in range(N):
        seen = {v}
        q = deque([v])
        while q:
            x = q.popleft()
            for y in out[x]:
                if y not in seen:
                    seen.add(y)
                    q.append(y)
        reach.append(seen)
    return reach


def bfs_root(edges, N):
    """Some agent that reaches all N agents, or None."""
    for v, s in enumerate(reach_sets(edges, N)):
        if len(s) == N:
            return v
    return None


def n_source_sccs(edges, N):
    """Source strong components, brute force: v is in one iff all who reach v, v reaches."""
    reach = reach_sets(edges, N)
    classes = set()
    for v in range(N):
        if all(v not in reach[u] or u in reach[v] for u in range(N)):
            classes.add(frozenset(u for u in reach[v] if v in reach[u]))
    return len(classes)


def check_simple(e, N):
    """Shape, integer indices in range, no self loops, no duplicate pairs."""
    assert e.ndim == 2 and e.shape[1] == 3 and e.dtype == np.float64
    j, i = e[:, 0], e[:, 1]
    assert np.all(j == np.round(j)) and np.all(i == np.round(i))
    assert j.min() >= 0 and i.min() >= 0 and j.max() < N and i.max() < N
    assert not np.any(j == i)
    pairs = set(zip(j.astype(int).tolist(), i.astype(int).tolist()))
    assert len(pairs) == len(e)


def indeg(e, N):
    return np.bincount(e[:, 1].astype(int), minlength=N)


def outdeg(e, N):
    return np.bincount(e[:, 0].astype(int), minlength=N)


# ---------------------------------------------------------------------------------------
# the guarantee: every family has a directed spanning tree
# ---------------------------------------------------------------------------------------

_PARAM_STRATS = {
    "erdos_renyi": st.fixed_dictionaries({}, optional={
        "p": st.sampled_from([0.0, 0.01, 0.05, 0.2, 1.0]), "tries": st.integers(1, 3)}),
    "barabasi_albert": st.fixed_dictionaries({}, optional={
        "m": st.integers(1, 5), "reverse": st.sampled_from([0.0, 0.3, 1.0])}),
    "watts_strogatz": st.fixed_dictionaries({}, optional={
        "k": st.integers(1, 8), "beta": st.sampled_from([0.0, 0.1, 0.5, 1.0])}),
    "random_tree_plus": st.fixed_dictionaries({}, optional={"extra": st.integers(0, 200)}),
    "k_out": st.fixed_dictionaries({}, optional={"k": st.integers(1, 70)}),
}


@st.composite
def family_case(draw):
    fam = draw(st.sampled_from(tuple(FAMILIES)))
    N = draw(st.integers(2, 60))
    params = draw(_PARAM_STRATS.get(fam, st.just({})))
    seed = draw(st.integers(0, 2**32 - 1))
    lo = draw(st.sampled_from([0.1, 1.0, 2.5]))
    hi = lo + draw(st.sampled_from([0.0, 0.5, 3.0]))
    return fam, N, params, seed, (lo, hi)


@settings(max_examples=400, deadline=None, database=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(family_case())
def test_every_family_has_a_spanning_tree_property(case):
    fam, N, params, seed, (lo, hi) = case
    e = generate(fam, N, np.random.default_rng(seed), weights=(lo, hi), **params)
    check_simple(e, N)
    assert bfs_root(e, N) is not None
    assert has_spanning_tree(e, N)
    assert np.all((e[:, 2] >= lo) & (e[:, 2] <= hi))
    if lo == hi:
        assert np.all(e[:, 2] == lo)


@pytest.mark.parametrize("fam", FAMILIES)
def test_every_family_has_a_spanning_tree_many_seeds(fam):
    for N in (2, 3, 4, 5, 8, 17, 60):
        for seed in range(15):
            e = generate(fam, N, np.random.default_rng(seed))
            check_simple(e, N)
            assert bfs_root(e, N) is not None, (fam, N, seed)


@pytest.mark.parametrize("fam,params", [("erdos_renyi", {"p": 0.0}),
                                        ("erdos_renyi", {"p": 0.02, "tries": 1}),
                                        ("k_out", {"k": 1}),
                                        ("barabasi_albert", {"reverse": 0.5}),
                                        ("watts_strogatz", {"k": 1, "beta": 1.0})])
def test_repair_adds_the_fewest_edges(fam, params):
    """Draws that need repair occur, and the repair adds exactly (#source SCCs - 1) edges,
    the fewest possible (each extra source component needs an edge into it)."""
    N = 30
    repaired = 0
    for seed in range(20):
        raw_j, raw_i = FAMILIES[fam].generator(N, np.random.default_rng(seed), **params)
        raw = np.column_stack([raw_j, raw_i])
        e = generate(fam, N, np.random.default_rng(seed), **params)
        assert bfs_root(e, N) is not None
        S = n_source_sccs(raw, N)
        assert len(e) == len(raw) + S - 1
        # the raw edges are all kept
        assert set(map(tuple, raw.tolist())) <= set(map(tuple, e[:, :2].astype(int).tolist()))
        repaired += S > 1
    assert repaired >= 5


# ---------------------------------------------------------------------------------------
# has_spanning_tree / unreached against known graphs and brute force
# ---------------------------------------------------------------------------------------

KNOWN = [
    ("two disjoint cycles", 5, [[0, 1], [1, 2], [2, 0], [3, 4], [4, 3]], False),
    ("two sources", 3, [[0, 2], [1, 2]], False),
    ("in-star (hub hears all)", 4, [[1, 0], [2, 0], [3, 0]], False),
    ("isolated agent", 4, [[0, 1], [1, 2]], False),
    ("tree", 6, [[0, 1], [0, 2], [1, 3], [1, 4], [4, 5]], True),
    ("tree rooted at 3", 4, [[3, 0], [0, 1], [0, 2]], True),
    ("single SCC", 5, [[0, 1], [1, 2], [2, 3], [3, 4], [4, 0], [2, 0]], True),
    ("cycle feeding a tail", 5, [[0, 1], [1, 0], [1, 2], [2, 3], [3, 4]], True),
    ("N=2 forward", 2, [[0, 1]], True),
    ("N=2 backward", 2, [[1, 0]], True),
    ("N=2 both", 2, [[0, 1], [1, 0]], True),
    ("N=2 none", 2, np.zeros((0, 3)), False),
    ("N=1", 1, np.zeros((0, 3)), True),
]


@pytest.mark.parametrize("name,N,edges,expected", KNOWN, ids=[k[0] for k in KNOWN])
def test_has_spanning_tree_known(name, N, edges, expected):
    assert (bfs_root(edges, N) is not None) == expected      # the reference agrees
    assert has_spanning_tree(edges, N) == expected
    assert (len(graphs.unreached(edges, N)) == 0) == expected
    j, i = edges_mod._ji(*edges_mod._graph(edges, N))
    assert reach_mod._reaches_all(j, i, N) == expected        # check_spanning_tree's search


def test_has_spanning_tree_and_unreached_match_brute_force():
    rng = np.random.default_rng(7)
    seen = {True: 0, False: 0}
    for _ in range(600):
        N = int(rng.integers(2, 13))
        p = rng.uniform(0.03, 0.35)
        mask = rng.random((N, N)) < p
        np.fill_diagonal(mask, False)
        j, i = np.nonzero(mask)
        e = np.column_stack([j, i, rng.uniform(0.5, 2, len(j))])
        reach = reach_sets(e, N)
        best = max(len(s) for s in reach)
        truth = best == N
        seen[truth] += 1
        assert has_spanning_tree(e, N) == truth
        assert reach_mod._reaches_all(j, i, N) == truth
        u = graphs.unreached(e, N)
        assert len(u) == N - best
        # the complement of u is the reach set of some agent of largest reach
        assert any(s == set(range(N)) - set(u.tolist()) for s in reach if len(s) == best)
    assert seen[True] >= 100 and seen[False] >= 100, seen


def test_unreached_many_source_components():
    """More source components than the candidate cap: the big root is still found."""
    N = 200
    e = [[50, t] for t in range(51, 90)] + [[89, 120], [120, 121]]
    u = graphs.unreached(e, N)
    reach50 = reach_sets(e, N)[50]
    assert set(u.tolist()) == set(range(N)) - reach50


def test_has_spanning_tree_large_graph():
    N = 200_000
    path = np.column_stack([np.arange(N - 1), np.arange(1, N)])
    assert has_spanning_tree(path, N)
    broken = np.delete(path, 123_456, axis=0)            # cut 123456 -> 123457
    assert not has_spanning_tree(broken, N)
    u = graphs.unreached(broken, N)
    assert u[0] == 123_457 and len(u) == N - 123_457      # root 0 reaches the longer half


# ---------------------------------------------------------------------------------------
# structure of each family
# ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("N", [2, 3, 7, 50])
def test_ring_path_star_structure(N):
    rng = np.random.default_rng(0)
    ring = generate("ring", N, rng)
    assert len(ring) == N
    assert np.all(indeg(ring, N) == 1) and np.all(outdeg(ring, N) == 1)
    assert set(map(tuple, ring[:, :2].astype(int).tolist())) == \
        {(t, (t + 1) % N) for t in range(N)}
    path = generate("path", N, rng)
    assert len(path) == N - 1
    assert set(map(tuple, path[:, :2].astype(int).tolist())) == {(t, t + 1)
                                                                  for t in range(N - 1)}
    star = generate("star", N, rng)
    assert len(star) == N - 1 and np.all(star[:, 0] == 0)
    assert sorted(star[:, 1].astype(int).tolist()) == list(range(1, N))


@pytest.mark.parametrize("N,k", [(2, 3), (4, 3), (10, 1), (10, 3), (10, 6), (10, 9),
                                 (10, 20), (300, 3), (3000, 5)])
def test_k_out_in_degree_exact_before_repair(N, k):
    kk = min(k, N - 1)
    for seed in range(5):
        j, i = families._k_out(N, np.random.default_rng(seed), k=k)
        raw = np.column_stack([j, i, np.ones(len(j))])
        check_simple(raw, N)
        assert np.all(indeg(raw, N) == kk)
        e = generate("k_out", N, np.random.default_rng(seed), k=k)
        assert np.all(indeg(e, N) >= kk)
    # k = 3 at N = 300: the draw almost never needs repair, so in-degree stays exactly 3
    exact = sum(np.all(indeg(generate("k_out", 300, np.random.default_rng(s)), 300) == 3)
                for s in range(10))
    assert exact >= 9


def test_k_out_subsets_are_uniform():
    """Each agent's k senders: a uniform k-subset of the others (chi-square, N=5, k=2)."""
    N, k, trials = 5, 2, 3000
    counts = {}
    for s in range(trials // N):
        j, i = families._k_out(N, np.random.default_rng(s), k=k)
        for a in range(N):
            key = (a, tuple(sorted(j[i == a].tolist())))
            counts[key] = counts.get(key, 0) + 1
    cells = N * math.comb(N - 1, k)                      # 5 * 6 = 30
    assert len(counts) == cells
    expect = (trials // N) / math.comb(N - 1, k)
    chi2 = sum((c - expect) ** 2 / expect for c in counts.values())
    assert chi2 < 70                                      # df ~ 25; p ~ 1e-5


def test_watts_strogatz_lattice_and_rewiring():
    N, k = 1000, 4
    e0 = generate("watts_strogatz", N, np.random.default_rng(1), k=k, beta=0.0)
    lattice = {((t + d) % N, t) for t in range(N) for d in (-2, -1, 1, 2)}
    assert set(map(tuple, e0[:, :2].astype(int).tolist())) == lattice
    beta = 0.3
    e = generate("watts_strogatz", N, np.random.default_rng(2), k=k, beta=beta)
    assert np.all(indeg(e, N) >= k) and len(e) <= N * k + 1
    moved = sum(1 for p in map(tuple, e[:, :2].astype(int).tolist()) if p not in lattice)
    assert abs(moved / (N * k) - beta) < 0.04           # std ~ 0.007


def test_erdos_renyi_edge_count_dense_and_sparse_paths():
    for N in (500, 3000):                                # 3000: N(N-1) > 2^22, sparse path
        p = 2 * math.log(N) / N
        mean = p * N * (N - 1)
        sd = math.sqrt(mean * (1 - p))
        for seed in range(3):
            e = generate("erdos_renyi", N, np.random.default_rng(seed))
            assert abs(len(e) - mean) < 5 * sd
    e = generate("erdos_renyi", 40, np.random.default_rng(0), p=1.0)
    assert len(e) == 40 * 39


def test_barabasi_albert_attachment_and_heavy_tail():
    N, m = 5000, 2
    ba = generate("barabasi_albert", N, np.random.default_rng(3), m=m)
    d_in = indeg(ba, N)
    assert d_in[0] == 0 and np.all(d_in[1:] == np.minimum(m, np.arange(1, N)))
    # every edge goes from an older to a newer node (new nodes hear their targets)
    assert np.all(ba[:, 0] < ba[:, 1])
    deg_ba = indeg(ba, N) + outdeg(ba, N)
    p = len(ba) / (N * (N - 1))                           # same mean degree
    er = generate("erdos_renyi", N, np.random.default_rng(3), p=p)
    deg_er = indeg(er, N) + outdeg(er, N)
    assert abs(deg_ba.mean() - deg_er.mean()) < 0.1 * deg_ba.mean()
    assert deg_ba.max() > 4 * deg_er.max()               # ~ sqrt(N) vs ~ log N
    # tail: many more agents with degree >= 5x the mean
    thr = 5 * deg_ba.mean()
    assert (deg_ba >= thr).sum() >= 20 and (deg_er >= thr).sum() == 0


@pytest.mark.slow
def test_random_tree_plus_tree_is_uniform():
    """extra = 0: a spanning arborescence, uniform over the N^(N-1) = 64 rooted labelled
    trees on N = 4 agents (Cayley); chi-square over 64 cells."""
    N, trials = 4, 6400
    counts = {}
    for s in range(trials):
        e = generate("random_tree_plus", N, np.random.default_rng(s), extra=0)
        assert len(e) == N - 1
        d = indeg(e, N)
        assert sorted(d.tolist()) == [0, 1, 1, 1]
        key = tuple(sorted(map(tuple, e[:, :2].astype(int).tolist())))
        counts[key] = counts.get(key, 0) + 1
    assert len(counts) == N ** (N - 1)
    expect = trials / N ** (N - 1)
    chi2 = sum((c - expect) ** 2 / expect for c in counts.values())
    assert chi2 < 120                                     # df 63; p ~ 1e-5


def test_random_tree_plus_extra_edges():
    N = 50
    for extra in (0, 10, 50, 5000):
        e = generate("random_tree_plus", N, np.random.default_rng(extra), extra=extra)
        assert len(e) == min(N - 1 + extra, N * (N - 1))


@pytest.mark.parametrize("fam", FAMILIES)
def test_deterministic_and_weights(fam):
    a = generate(fam, 200, np.random.default_rng(11), weights=(0.5, 2.0))
    b = generate(fam, 200, np.random.default_rng(11), weights=(0.5, 2.0))
    c = generate(fam, 200, np.random.default_rng(12), weights=(0.5, 2.0))
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)
    assert np.all((a[:, 2] >= 0.5) & (a[:, 2] <= 2.0)) and a[:, 2].std() > 0.2
    k = generate(fam, 200, np.random.default_rng(11), weights=(1.5, 1.5))
    assert np.all(k[:, 2] == 1.5)
    check_simple(a, 200)


@pytest.mark.parametrize("fam", FAMILIES)
@pytest.mark.slow
def test_100k_agents_generation_time(fam):
    N = 100_000
    t0 = time.perf_counter()
    e = generate(fam, N, np.random.default_rng(0), weights=(0.5, 1.5))
    dt = time.perf_counter() - t0
    t1 = time.perf_counter()
    ok = has_spanning_tree(e, N)
    dt_check = time.perf_counter() - t1
    print(f"\n{fam}: N = {N}, E = {len(e)}, generate {dt:.2f} s, check {dt_check:.2f} s")
    assert ok
    assert len(np.unique(e[:, 1].astype(np.int64) * N + e[:, 0].astype(np.int64))) == len(e)
    if fam in CHEAP:
        assert dt < 20
    if fam == "erdos_renyi":
        assert len(e) < 40 * N                           # stays sparse: ~ 2 N ln N


# ---------------------------------------------------------------------------------------
# refusals and user graphs
# ---------------------------------------------------------------------------------------

def test_check_spanning_tree_message_names_unreached_and_fix_works():
    N = 8
    edges = [[0, 1, 1.0], [1, 2, 1.0], [3, 4, 1.0], [5, 6, 1.0], [6, 5, 1.0]]
    reach = reach_sets(edges, N)
    best = max(range(N), key=lambda v: (len(reach[v]), -v))
    expected = sorted(set(range(N)) - reach[best])
    assert expected == [3, 4, 5, 6, 7]
    with pytest.raises(ScenarioError) as ei:
        check_spanning_tree(edges, N, name="my network")
    msg = str(ei.value)
    assert "\n" not in msg and msg.startswith("my network has no directed spanning tree")
    assert "[3, 4, 5, 6, 7]" in msg
    fixes = [[int(a), int(b), 1.0] for a, b in re.findall(r"(\d+) -> (\d+)", msg)]
    assert len(fixes) == 3                              # one per extra source component
    assert bfs_root(edges + fixes, N) is not None
    check_spanning_tree(edges + fixes, N)               # no error now


def test_check_spanning_tree_long_list_is_cut():
    N = 40
    with pytest.raises(ScenarioError) as ei:
        check_spanning_tree([[0, 1]], N)
    msg = str(ei.value)
    assert "[2, 3, 4, 5, 6, 7, 8, 9, 10, 11] and 28 more" in msg and "\n" not in msg


def test_as_edges_lists_arrays():
    e, N = as_edges([[0, 1], [1, 2], [2, 0]])
    assert N == 3 and e.shape == (3, 3) and np.all(e[:, 2] == 1)
    e, N = as_edges([[0, 1, 2.5], [2, 1, 0.5]], N=5)
    assert N == 5 and e.tolist() == [[0, 1, 2.5], [2, 1, 0.5]]
    arr = np.array([[0, 1, 1.0], [1, 0, 3.0]])
    e, N = as_edges(arr)
    assert N == 2 and np.array_equal(e, arr) and e is not arr
    e, N = as_edges(np.array([[3, 0], [0, 1]], dtype=np.int32))
    assert N == 4 and e.dtype == np.float64
    e, N = as_edges([], N=3)
    assert N == 3 and e.shape == (0, 3) and not has_spanning_tree(e, N)


@pytest.mark.parametrize("graph,N,word", [
    ([[0, 0, 1.0]], None, "self loop"),
    ([[0, 1], [0, 1]], None, "both give 0 -> 1"),
    ([[0, 1, -1.0]], None, "positive"),
    ([[0, 1, 0.0]], None, "positive"),
    ([[0, 1, float("nan")]], None, "finite"),
    ([[0, 1, float("inf")]], None, "finite"),
    ([[0, 5]], 3, "0..2"),
    ([[-1, 1]], None, "negative"),
    ([[0, 1.5]], None, "integer"),
    ([[0, 1, 1, 1]], None, "shape"),
    ([[0, 1], [1, 2, 3]], None, "equal length"),
    ([], None, "pass N"),
    ("not a graph", None, "edge list"),
])
def test_as_edges_refusals(graph, N, word):
    with pytest.raises(ScenarioError) as ei:
        as_edges(graph, N)
    msg = str(ei.value)
    assert word in msg and "\n" not in msg


class FakeDiGraph:
    """The part of networkx.DiGraph that as_edges uses."""

    def __init__(self, nodes, edges, directed=True):
        self._nodes = list(nodes)
        self._edges = list(edges)
        self._directed = directed

    @property
    def nodes(self):
        return iter(self._nodes)

    def edges(self, data=False):
        return [(u, v, dict(d)) if data else (u, v) for u, v, d in self._edges]

    def is_directed(self):
        return self._directed


def test_as_edges_networkx_like():
    g = FakeDiGraph(["c", "a", "b", "d"],
                    [("a", "b", {"weight": 2.0}), ("b", "c", {}), ("c", "a", {"weight": 0.5})])
    e, N = as_edges(g)
    assert N == 4                                        # 'd' has no edges but counts
    assert sorted(e.tolist()) == [[0, 1, 2.0], [1, 2, 1.0], [2, 0, 0.5]]  # a, b, c, d
    assert not has_spanning_tree(e, N)                   # 'd' = agent 3 is unreached
    assert graphs.unreached(e, N).tolist() == [3]
    # integer labels 0..n-1 in any order are kept as they are
    g = FakeDiGraph([2, 0, 1], [(2, 0, {}), (0, 1, {"weight": 3})])
    e, N = as_edges(g)
    assert N == 3 and sorted(e.tolist()) == [[0, 1, 3.0], [2, 0, 1.0]]
    # other integer labels are relabelled in sorted order
    e, N = as_edges(FakeDiGraph([10, 30, 20], [(30, 10, {})]))
    assert N == 3 and e.tolist() == [[2, 0, 1.0]]
    # undirected: both directions
    e, N = as_edges(FakeDiGraph([0, 1], [(0, 1, {"weight": 4})], directed=False))
    assert sorted(e.tolist()) == [[0, 1, 4.0], [1, 0, 4.0]]
    with pytest.raises(ScenarioError, match="self loop"):
        as_edges(FakeDiGraph([0, 1], [(1, 1, {})]))
    with pytest.raises(ScenarioError, match="positive"):
        as_edges(FakeDiGraph([0, 1], [(0, 1, {"weight": -2})]))
    with pytest.raises(ScenarioError, match="has 2 nodes"):
        as_edges(FakeDiGraph([0, 1], [(0, 1, {})]), N=3)


def test_as_edges_real_networkx_when_installed():
    try:
        import networkx as nx
    except ImportError:
        nx = None
    # without networkx, the module must not need it: as_edges on a fake object works
    e, N = as_edges(FakeDiGraph(["x", "y"], [("x", "y", {})]))
    assert (e.tolist(), N) == ([[0, 1, 1.0]], 2)
    if nx is not None:
        G = nx.DiGraph()
        G.add_edge("b", "a", weight=2.0)
        G.add_edge("a", "c")
        e, N = as_edges(G)
        assert N == 3 and sorted(e.tolist()) == [[0, 2, 1.0], [1, 0, 2.0]]
        G2 = nx.gnp_random_graph(30, 0.2, seed=1, directed=True)
        e, N = as_edges(G2)
        assert has_spanning_tree(e, N) == (bfs_root(e, N) is not None)


def test_generate_refusals():
    with pytest.raises(ScenarioError) as ei:
        generate("scale_free", 10, np.random.default_rng(0))
    msg = str(ei.value)
    assert "'scale_free'" in msg and "\n" not in msg
    assert all(f in msg for f in FAMILIES)
    with pytest.raises(ScenarioError, match="N >= 2"):
        generate("ring", 1, np.random.default_rng(0))
    with pytest.raises(ScenarioError, match="takes no parameter p"):
        generate("ring", 5, np.random.default_rng(0), p=0.5)
    with pytest.raises(ScenarioError, match="probability"):
        generate("erdos_renyi", 5, np.random.default_rng(0), p=1.5)
    with pytest.raises(ScenarioError, match="integer >= 1"):
        generate("k_out", 5, np.random.default_rng(0), k=0)
    for w in [(2.0, 1.0), (0.0, 1.0), (1.0, float("inf")), "x"]:
        with pytest.raises(ScenarioError, match="weights"):
            generate("ring", 5, np.random.default_rng(0), weights=w)


def test_module_does_not_import_networkx(tmp_path):
    """A stand-in 'networkx' first on the path would show up in sys.modules if imported."""
    import os
    import subprocess
    import sys
    (tmp_path / "networkx.py").write_text("")
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    code = "import sys, jaxsync.graphs; print('networkx' in sys.modules)"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(tmp_path), root]))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, env=env, cwd=root)
    assert out.stdout.strip() == "False"
