"""The Python API is as strict as the scenario loader (a JaxsyncError with one line, never
an AttributeError or a silently wrong run), and it takes what as_system / as_edges take:
python-control systems and transfer functions, networkx graphs (the real packages)."""

import warnings
from importlib import resources

import control
import networkx as nx
import numpy as np
import pytest
import scipy.linalg as sla

import jaxsync
from jaxsync import JaxsyncError, ScenarioError, load_scenario
from jaxsync.sim.batch import run_batch
from jaxsync.sim.network import assemble, pack

from designs import shared_design
from paper import AGENTS, AT, BT, CT

#: run beside the modules sharing Case 1's design and compiled programs (conftest.py)
pytestmark = pytest.mark.shares("paper-case-1")


@pytest.fixture(scope="module")
def case1():
    with resources.as_file(resources.files("jaxsync") / "scenarios" / "paper_case1.toml") as f:
        s = load_scenario(f)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        d = shared_design(s)
    return s, d


def one_line(exc_info, *needles):
    msg = str(exc_info.value)
    assert isinstance(exc_info.value, JaxsyncError) and "\n" not in msg, msg
    for n in needles:
        assert n in msg, msg


# ----------------------------------------------------------------------------- batch

def test_packed_batch_carries_its_step_and_refuses_another(case1):
    s, d = case1
    m = assemble(d, s.network.agents, s.network.edges, s.network.delays)
    with pytest.raises(ScenarioError) as exc:
        run_batch(pack([m], 0.01), 10.0, 0.02, points=11)
    one_line(exc, "dt = 0.02", "packed for dt = 0.01")
    # the step defaults to the packed one: the same run as giving it, and a different
    # result from the other step's own packing (the delays are 10 vs 5..15 steps)
    a = run_batch(pack([m], 0.02), 10.0, points=11)
    b = run_batch(pack([m], 0.02), 10.0, 0.02, points=11)
    np.testing.assert_array_equal(a.sync_error, b.sync_error)
    assert a.steps == 500


@pytest.mark.parametrize("kw,needle", [
    (dict(dtype="float16"), "dtype = 'float16' is not supported"),
    (dict(dtype="int8"), "dtype = 'int8' is not supported"),
    (dict(T=1.005), "not a whole number of steps"),
    (dict(T=-1.0), "T = -1.0 is not a positive"),
    (dict(points=1), "points = 1 is not an integer >= 2"),
    (dict(tol=0.0), "tol = 0.0 is not a positive"),
])
def test_run_batch_refuses_bad_requests(case1, kw, needle):
    s, d = case1
    m = assemble(d, s.network.agents, s.network.edges, s.network.delays)
    args = dict(T=1.0, points=11)
    args.update(kw)
    with pytest.raises(ScenarioError) as exc:
        run_batch(pack([m], 0.01), **args)
    one_line(exc, needle)


@pytest.mark.parametrize("edges,delays,needle", [
    ([[0, 1, 1.0], [1, 2, 1.0]], [0.1, -0.2, 0.3], "delays[1] = -0.2"),
    ([[0, 1, 1.0], [1, 2, 1.0]], [0.1, np.nan, 0.3], "delays[1] = nan"),
    ([[0, 1, 1.0], [1, 2, 1.0]], [0.1, 0.2], "delays have shape (2,) for N = 3"),
    ([[0, 1, 1.0]], [0.1, 0.2, 0.3], "no directed spanning tree"),
    ([[0, 1, 1.0], [1, 2, -1.0]], [0.1, 0.2, 0.3], "weight -1"),
    ([[0, 1, 1.0], [1, 5, 1.0]], [0.1, 0.2, 0.3], "not an agent 0..2"),
])
def test_assemble_refuses_bad_networks(case1, edges, delays, needle):
    s, d = case1
    with pytest.raises(ScenarioError) as exc:
        assemble(d, s.network.agents, edges, delays)
    one_line(exc, needle)


def test_public_functions_refuse_wrong_types_with_one_line(case1):
    s, d = case1
    target = (AT, BT, CT)
    cases = [
        (lambda: jaxsync.design_precompensator(AGENTS["a2"], target, "contiuous"),
         "did you mean 'continuous'"),
        (lambda: jaxsync.analyse(AGENTS["a2"], "discret"), "did you mean 'discrete'"),
        (lambda: jaxsync.design({"time": "continuous"}), "design: got dict"),
        (lambda: jaxsync.simulate(None), "simulate: got NoneType"),
        (lambda: jaxsync.run_study("file.toml", "out"), "run_study: got str"),
        (lambda: assemble(d, ["a1", "a2", "zz"], s.network.edges, s.network.delays),
         "types[2] = 'zz'"),
        (lambda: pack(assemble(d, s.network.agents, s.network.edges, s.network.delays), 0.01),
         "non-empty list of NetworkModels"),
        (lambda: pack([assemble(d, s.network.agents, s.network.edges, s.network.delays)],
                      "0.01"), "dt = '0.01'"),
        (lambda: jaxsync.as_system((np.array([[1j]]), [[1.0]], [[1.0]])),
         "A has complex entries"),
        (lambda: jaxsync.design_precompensator(AGENTS["a2"], (AT, BT, np.eye(3))),
         "has 1 outputs but the target has 3"),
        (lambda: jaxsync.scenario_from_dict(None), "is a NoneType, not a table"),
        (lambda: jaxsync.load_scenario(None), "None is not a file path"),
        (lambda: jaxsync.generate("ring", 5, "seed"), "rng = 'seed' is neither"),
        (lambda: jaxsync.simulate(s, points=0), "points = 0 is not an integer >= 2"),
        (lambda: jaxsync.simulate(s, design="d"), "design is a str"),
    ]
    for fn, needle in cases:
        with pytest.raises(JaxsyncError) as exc:
            fn()
        one_line(exc, needle)


# ----------------------------------------------------------------------------- interop

def test_graph_functions_take_networkx_graphs(case1):
    s, d = case1
    G = nx.DiGraph()
    G.add_weighted_edges_from([(0, 1, 1.0), (1, 2, 1.0)])
    assert jaxsync.has_spanning_tree(G) and jaxsync.has_spanning_tree(G, 3)
    H = nx.DiGraph([(0, 1), (2, 1)])
    assert not jaxsync.has_spanning_tree(H)
    with pytest.raises(ScenarioError, match="no directed spanning tree"):
        jaxsync.check_spanning_tree(H)
    m = assemble(d, s.network.agents, G, s.network.delays)
    np.testing.assert_array_equal(m.edges, s.network.edges)


def test_design_functions_take_control_systems_and_tuples():
    A, B, C = AGENTS["a3"]
    target = control.ss(AT, BT, CT, 0)
    ref = jaxsync.analyse(jaxsync.as_system((A, B, C)))
    for form in (control.ss(A, B, C, 0), (A, B, C), {"A": A, "B": B, "C": C}):
        st = jaxsync.analyse(form)
        assert st.infinite_zero_orders == ref.infinite_zero_orders
        np.testing.assert_allclose(np.sort_complex(st.invariant_zeros), [-1.0], atol=1e-9)
        ca = jaxsync.design_precompensator(form, target)
        assert ca.order == 3 + A.shape[0]
    # a triple integrator as a transfer function: realised, infinite zero of order 3
    tf = control.tf([1.0], [1.0, 0.0, 0.0, 0.0])
    assert jaxsync.analyse(tf).infinite_zero_orders == (3,)
    assert jaxsync.design_precompensator(tf, (AT, BT, CT)).order == 6
    with pytest.raises(ScenarioError, match="TransferFunction that has no state-space"):
        jaxsync.analyse(control.tf([1.0, 0.0, 0.0], [1.0, 1.0]))
    with pytest.raises(ScenarioError, match="discrete-time StateSpace but the scenario is "
                                            "continuous"):
        jaxsync.analyse(control.ss(A, B, C, 0, True), "continuous")


def test_exported_statespaces_are_the_simulated_closed_loop(case1):
    """The exported compensated agents have the target's transfer function (docs/math.md
    section 4), and the network closed from the exported agents and protocol (zero delays,
    the Laplacian, matrix exponential) gives the outputs jaxsync's RK4 simulation gives."""
    s, d = case1
    cs = d.to_control()
    t = s.target
    for z in (0.5 + 0.3j, -0.2 + 2.0j):
        G = t.C @ np.linalg.solve(z * np.eye(t.n) - t.A, t.B)
        for ss in cs.agents.values():
            np.testing.assert_allclose(ss(z), G[0, 0], rtol=1e-8)
    N, n, p = 3, t.n, t.p
    m = assemble(d, s.network.agents, s.network.edges, np.zeros(N), seed=3)
    L = np.zeros((N, N))
    for j, i, a in m.edges:
        L[int(i), int(i)] += a
        L[int(i), int(j)] -= a
    ags = [cs.agents[k] for k in m.types]
    pr = cs.protocol
    nx_ = [a.nstates for a in ags]
    off = np.concatenate([[0], np.cumsum(nx_)])
    nw = 2 * n
    M = np.zeros((off[-1] + N * nw,) * 2)
    Y = sla.block_diag(*[a.C for a in ags])                       # y = Y x
    Cv, Cchi = pr.C[:p], pr.C[p:]
    V = np.kron(np.eye(N), Cv)                                    # v = V w
    Chi = np.kron(np.eye(N), Cchi)                                # chi = Chi w
    xs, ws = slice(0, off[-1]), slice(off[-1], None)
    M[xs, xs] = sla.block_diag(*[a.A for a in ags])
    M[xs, ws] = sla.block_diag(*[a.B for a in ags]) @ V
    Bz, B1, B2, Bd = np.split(pr.B, np.cumsum([p, n, p]), axis=1)
    M[ws, ws] = np.kron(np.eye(N), pr.A) \
        + np.kron(np.eye(N), B1) @ np.kron(L, np.eye(n)) @ Chi \
        + np.kron(np.eye(N), B2) @ np.kron(L, np.eye(p)) @ V + np.kron(np.eye(N), Bd) @ V
    M[ws, xs] = np.kron(np.eye(N), Bz) @ np.kron(L, np.eye(p)) @ Y
    x0 = np.concatenate([*m.x0, np.zeros(N * nw)])
    T = 4.0
    y_exact = Y @ (sla.expm(M * T) @ x0)[xs]
    r = run_batch(pack([m], 0.01), T, points=5)
    np.testing.assert_allclose(r.y[0, -1, :, 0], y_exact, rtol=1e-6, atol=1e-8)
