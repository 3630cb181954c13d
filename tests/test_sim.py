"""The JAX simulator against independent references (tests/reference.py: adaptive
method-of-steps DDE solves and a plain NumPy recursion, written without jaxsync), its
own convergence order, batching, sharding, recompilation and divergence handling."""

import dataclasses
import json
import subprocess
import sys
from importlib import resources

import numpy as np
import pytest

import jaxsync
from jaxsync.design.scenario_design import design
from jaxsync.sim import batch as sim_batch
from jaxsync.sim.batch import run_batch
from jaxsync.sim.network import NetworkModel, assemble, pack
from jaxsync.sim.status import Status, classify

from designs import shared_design
from devices import run_on_cpu_devices
from paper import DISCRETE_HEAD, DISCRETE_NETWORK
from reference import (read_model, simulate_reference_continuous, simulate_reference_discrete,
                       sync_error as ref_sync_error)

#: run beside the modules sharing Case 2's design and compiled programs (conftest.py)
pytestmark = pytest.mark.shares("paper-case-2")


def paper(case=2):
    with resources.as_file(resources.files("jaxsync") / "scenarios" /
                           f"paper_case{case}.toml") as f:
        return jaxsync.load_scenario(f)


@pytest.fixture(scope="module")
def case2():
    s = paper(2)
    return s, shared_design(s)


def rel_err(y, yref):
    return np.max(np.abs(y - yref)) / np.max(np.abs(yref))


@pytest.mark.slow
def test_case2_against_reference_dde(case2):
    """Paper Case 2 at the default dt = 0.01: outputs agree with an adaptive (rtol 1e-11)
    method-of-steps solve to 5e-7 of their scale over the whole horizon (measured 4.6e-8)."""
    s, d = case2
    m = assemble(d, s.network.agents, s.network.edges, s.network.delays, seed=0)
    T = 40.0
    r = run_batch(pack([m], 0.01), T, 0.01, points=401)
    yref = simulate_reference_continuous(json.loads(json.dumps(m.to_json())), T, r.t)
    assert rel_err(r.y[0], yref) < 5e-7
    np.testing.assert_allclose(r.sync_error[0], ref_sync_error(yref),
                               atol=5e-7 * np.max(np.abs(yref)))


@pytest.mark.slow
def test_zero_and_substep_delays_against_reference(case2):
    """Delays 0, below one step (0.003, 0.0071) and off-grid (0.3456): still 5e-7
    over T = 6, ten arrivals of the largest delay."""
    s, d = case2
    delays = np.array([0.0, 0.003, 0.0071, 0.3456, 0.6])
    m = assemble(d, s.network.agents, s.network.edges, delays, seed=3)
    T = 6.0
    r = run_batch(pack([m], 0.01), T, 0.01, points=61)
    yref = simulate_reference_continuous(m.to_json(), T, r.t)
    assert rel_err(r.y[0], yref) < 5e-7


def _orders_against_reference(m, T, hs, points=31):
    t = np.linspace(0.0, T, points)
    yref = simulate_reference_continuous(m.to_json(), T, t)
    errs = []
    for h in hs:
        r = run_batch(pack([m], h), T, h, points=points)
        assert np.allclose(r.t, t)
        errs.append(rel_err(r.y[0], yref))
    return np.array(errs), np.log2(np.array(errs[:-1]) / np.array(errs[1:]))


@pytest.mark.slow
def test_substep_delays_converge_with_order_4_against_reference(case2):
    """Delays inside the first step (before and after its midpoint) and just above one
    step: the first-step and arrival-step treatment (integrate.py) keeps RK4's order 4
    against the independent method-of-steps solve. For h = 0.02, 0.01, 0.005 the delays
    0.001 and 0.003 lie before or after the first step's midpoint, 0.0071 and 0.012 after
    it or just above one step; T = 2 covers three arrivals of the largest delay. (The
    reference's segments are no longer than the smallest delay: T / 0.001 of them.)"""
    s, d = case2
    delays = np.array([0.001, 0.003, 0.0071, 0.012, 0.6])
    m = assemble(d, s.network.agents, s.network.edges, delays, seed=3)
    errs, orders = _orders_against_reference(m, 2.0, (0.02, 0.01, 0.005), points=21)
    assert np.all(orders >= 3.8), (errs, orders)
    assert errs[1] < 5e-7, errs


@pytest.mark.slow
def test_nonzero_protocol_initial_states_converge_with_order_2(case2):
    """With non-zero protocol initial states w_i jumps at its arrival; the moment-matched
    arrival steps and the left limit at on-grid arrivals give order 2 (module doc of
    integrate.py: the remaining kink at 2 tau_i limits it), against the reference."""
    s, d = case2
    rng = np.random.default_rng(1)
    # arrivals inside the first step, on step ends (0.2 and 0.6 at every step), inside others
    for delays in ([0.003, 0.0071, 0.2, 0.3456, 0.6], [0.05, 0.1234, 0.2, 0.3456, 0.6]):
        m = assemble(d, s.network.agents, s.network.edges, np.array(delays), seed=3)
        m = dataclasses.replace(m, xhat0=rng.uniform(-1, 1, m.xhat0.shape),
                                chi0=rng.uniform(-1, 1, m.chi0.shape))
        errs, orders = _orders_against_reference(m, 3.0, (0.02, 0.01, 0.005))
        assert np.all(orders >= 1.8), (delays, errs, orders)


def test_delay_below_snap_tolerance_is_zero(case2):
    """A delay that snaps to 0 (1e-14 < 1e-9 dt) is simulated as tau = 0, also with non-zero
    protocol initial states (it took the first-step arrival branch with w_1 = v(0))."""
    s, d = case2
    base = np.array([0.0, 0.003, 0.2, 0.3456, 0.6])
    runs = []
    for tau0 in (0.0, 1e-14):
        m = assemble(d, s.network.agents, s.network.edges, np.r_[tau0, base[1:]], seed=3)
        m = dataclasses.replace(m, xhat0=np.full(m.xhat0.shape, 0.3),
                                chi0=np.full(m.chi0.shape, -0.2))
        runs.append(run_batch(pack([m], 0.01), 1.0, 0.01, points=11).y[0])
    scale = np.max(np.abs(runs[0]))
    assert np.max(np.abs(runs[0] - runs[1])) <= 1e-12 * scale


def test_arrival_weights_integrate_the_piecewise_input():
    """pack._arrival_weights against quadrature: with w_1 = 0 and (w_2, w_3, w_4) from
    the weights, RK4's input moments q_0, q_1, q_2 equal int_0^1 (1 - theta)^k / k! w of
    the input that is 0 before the arrival and the Hermite cubic of v after it."""
    from math import factorial

    from scipy.integrate import quad

    from jaxsync.sim.pack import _arrival_weights
    rng = np.random.default_rng(0)
    for beta in (0.03, 0.37, 0.5, 0.91):
        S = rng.normal(size=4)                      # v(0), h v'(0), v(h), h v'(h)

        def hermite(x):
            v0, m0, v1, m1 = S
            return ((2 * x ** 3 - 3 * x ** 2 + 1) * v0 + (x ** 3 - 2 * x ** 2 + x) * m0
                    + (-2 * x ** 3 + 3 * x ** 2) * v1 + (x ** 3 - x ** 2) * m1)
        a = 1.0 - beta
        mu = [quad(lambda th: (1 - th) ** k / factorial(k) * hermite(th - a), a, 1.0,
                   epsabs=1e-14, epsrel=1e-13)[0] for k in range(3)]
        w2, w3, w4 = _arrival_weights(np.array(beta)) @ S
        q = [(2 * w2 + 2 * w3 + w4) / 6, (w2 + w3) / 6, w2 / 12]
        np.testing.assert_allclose(q, mu, rtol=1e-11, atol=1e-13)


@pytest.mark.parametrize("delays", [[0.1, 0.2, 0.3, 0.4, 0.5],
                                    [0.0, 0.003, 0.0071, 0.35, 0.6]])
@pytest.mark.slow
def test_convergence_order_at_least_4(case2, delays):
    """Self-convergence from halved steps: log2 of successive difference ratios >= 4.
    (Both delay sets are packed for delays up to tau_bar = 0.6: one layout per step, so
    the second set reuses the first's compiled programs; the unused ring-buffer slots
    change no output, bit for bit.)"""
    s, d = case2
    m = assemble(d, s.network.agents, s.network.edges, np.array(delays), seed=0)
    ys = [run_batch(pack([m], h, tau_max=s.tau_bar), 10.0, h, points=51).y[0]
          for h in (0.04, 0.02, 0.01, 0.005)]
    diffs = [np.max(np.abs(a - b)) for a, b in zip(ys, ys[1:])]
    orders = np.log2(np.array(diffs[:-1]) / np.array(diffs[1:]))
    assert np.all(orders >= 4.0), orders


@pytest.mark.parametrize("case", [1, 2])
def test_paper_cases_synchronise(case):
    s = paper(case)
    res = jaxsync.simulate(s)
    assert not res.diverged and res.converged
    assert res.status is Status.OK and res.outcome == "converged"
    assert res.sync_error[-1] < 1e-6 * res.sync_error[0]
    assert res.y.shape == (res.t.size, s.network.N, 1) and res.t[0] == 0 and res.t[-1] == 100


def random_network(rng, N, types, tau_bar, time="continuous"):
    """Random spanning tree rooted at 0 plus extra edges (independent of jaxsync.graphs)."""
    edges = {}
    for i in range(1, N):
        edges[(int(rng.integers(0, i)), i)] = rng.uniform(0.5, 1.5)
    for _ in range(N):
        j, i = rng.integers(0, N, 2)
        if i != j:
            edges[(int(j), int(i))] = rng.uniform(0.5, 1.5)
    perm = rng.permutation(N)   # relabel so the root is anywhere
    e = np.array([[perm[j], perm[i], w] for (j, i), w in edges.items()])
    if time == "discrete":
        delays = rng.integers(0, tau_bar + 1, N).astype(float)
    else:
        delays = rng.uniform(0, tau_bar, N)
    return [types[k] for k in rng.integers(0, len(types), N)], e, delays


@pytest.mark.slow
def test_batch_equals_separate_runs_and_no_recompilation(case2):
    """16 samples with N in 2..9, random graphs and delays: the batch equals 16 separate
    runs to 1e-12, and a second batch of the same shapes is not traced again."""
    s, d = case2
    rng = np.random.default_rng(5)
    models = []
    for k in range(16):
        types, e, delays = random_network(rng, int(rng.integers(2, 10)), ["a1", "a2", "a3"],
                                          0.6)
        models.append(assemble(d, types, e, delays, seed=k))
    slots = (9, 9, 9)
    E = max(len(m.edges) for m in models)
    pk = pack(models, 0.01, tau_max=0.6, type_slots=slots, n_edges=E)
    T = 2.0
    rb = run_batch(pk, T, 0.01, points=21)
    # every sample alone (same padded layout: one compiled program), and a few with their
    # own natural (unpadded) layout
    for k in range(16):
        alone = [pack([models[k]], 0.01, tau_max=0.6, type_slots=slots, n_edges=E,
                       type_names=pk.layout.type_names)]
        if k in (0, 9):
            alone.append(pack([models[k]], 0.01))
        for pk1 in alone:
            r1 = run_batch(pk1, T, 0.01, points=21)
            N = models[k].N
            np.testing.assert_allclose(rb.y[k, :, :N], r1.y[0, :, :N], rtol=0, atol=1e-12)
            np.testing.assert_allclose(rb.sync_error[k], r1.sync_error[0], rtol=0, atol=1e-12)
            assert rb.t_sync[k] == r1.t_sync[0] or (np.isnan(rb.t_sync[k]) and
                                                     np.isnan(r1.t_sync[0]))
    # same shapes, new values: no new trace
    before = sim_batch.TRACE_COUNT["chunk"]
    models2 = [assemble(d, m.types, m.edges, m.delays[::-1].copy(), seed=100 + k)
               for k, m in enumerate(models)]
    run_batch(pack(models2, 0.01, tau_max=0.6, type_slots=slots, n_edges=E,
                   type_names=pk.layout.type_names), T, 0.01, points=21)
    assert sim_batch.TRACE_COUNT["chunk"] == before


@pytest.mark.slow
def test_sharded_equals_unsharded(tmp_path):
    """With three host devices the sharded batch equals the unsharded one: 5 samples (padded
    to 6) and 2 samples (fewer than the devices, padded to 3)."""
    res = run_on_cpu_devices(3, """
        rng = np.random.default_rng(0)
        ms = [assemble(d, s.network.agents, s.network.edges, rng.uniform(0, 0.6, 5), seed=k)
              for k in range(5)]
        pk = pack(ms, 0.01, tau_max=0.6)
        b = run_batch(pk, 3.0, 0.01, points=31, shard=False)
        a = run_batch(pk, 3.0, 0.01, points=31, shard=True)
        a2 = run_batch(pack(ms[:2], 0.01, tau_max=0.6), 3.0, 0.01, points=31, shard=True)
        diff = max(float(np.max(np.abs(a.y - b.y))), float(np.max(np.abs(a2.y - b.y[:2]))))
        print(json.dumps({"diff": diff, "scale": float(np.max(np.abs(b.y)))}))
    """, tmp_path)
    assert res["diff"] <= 1e-12 * res["scale"]


@pytest.fixture(scope="module")
def uncertified(case2):
    """Case 2 designed with rho = 1, eps = 3: delay margin 0.397 (docs/math.md section 6)."""
    s, _ = case2
    s_bad = dataclasses.replace(s, design=dataclasses.replace(s.design, rho=1.0, eps=3.0))
    with pytest.warns(UserWarning, match="(?i)not certified"):
        return design(s_bad)


@pytest.mark.slow
def test_uncertified_design_diverges_without_spoiling_the_batch(case2, uncertified, tmp_path):
    """rho = 1, eps = 3 has delay margin 0.397 (docs/math.md section 6): with delays up to
    0.5 it blows up; it is flagged, and a certified sample in the same batch is untouched."""
    s, d = case2
    d_bad = uncertified
    m_bad = assemble(d_bad, s.network.agents, s.network.edges, s.network.delays, seed=0)
    m_ok = assemble(d_bad, s.network.agents, s.network.edges, np.full(5, 0.1), seed=0)
    r = run_batch(pack([m_bad, m_ok], 0.01), 100.0, 0.01, points=101)
    assert r.diverged.tolist() == [True, False]
    assert np.isnan(r.t_sync[0]) and np.isfinite(r.t_sync[1])
    assert np.all(np.isfinite(r.y[1])) and np.all(np.isfinite(r.sync_error[1]))
    # from the first output after the divergence, y is NaN like the sync error (a frozen
    # y = 0 would look perfectly synchronised); before it, y is finite and growing
    k = int(np.argmax(np.isnan(r.sync_error[0])))
    assert 0 < k < 100 and r.t_diverged[0] == r.t[k] and np.isnan(r.t_diverged[1])
    assert np.all(np.isnan(r.y[0, k:])) and np.all(np.isfinite(r.y[0, :k]))
    assert np.max(np.abs(r.y[0, k - 1])) > 1e3 * np.max(np.abs(r.y[0, 0]))
    r1 = run_batch(pack([m_ok], 0.01), 100.0, 0.01, points=101)
    np.testing.assert_allclose(r.y[1], r1.y[0], rtol=0, atol=1e-12)
    # the command line reports it in result.json, with a warning
    f = tmp_path / "bad.toml"
    text = resources.files("jaxsync").joinpath("scenarios/paper_case2.toml").read_text()
    f.write_text(text.replace("F = [[30], [30], [10]]", "F = [[30], [30], [10]]\nrho = 1.0\n"
                              "eps = 3.0"))
    out = subprocess.run([sys.executable, "-m", "jaxsync", "simulate", str(f), "--out",
                          str(tmp_path / "o"), "--no-plot", "--quiet"],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert "warning:" in out.stderr and "not certified" in out.stderr.lower()
    rj = json.loads((tmp_path / "o" / "result.json").read_text())
    assert rj["diverged"] is True and rj["converged"] is False and rj["t_sync"] is None
    tr = np.load(tmp_path / "o" / "trajectories.npz")
    kk = int(np.argmax(np.isnan(tr["sync_error"])))
    assert kk > 0 and rj["t_diverged"] == pytest.approx(float(tr["t"][kk]))
    assert np.all(np.isnan(tr["y"][kk:])) and np.all(np.isfinite(tr["y"][:kk]))


def _trace_sync_error(y):
    """max over output components of max_i y_i - min_i y_i, per output (NumPy, from y)."""
    return np.max(np.max(y, axis=1) - np.min(y, axis=1), axis=-1)


@pytest.mark.parametrize("kernel_mode", ["jax", "auto"])
@pytest.mark.slow
def test_result_codes_name_the_diverging_sample(case2, uncertified, kernel_mode):
    """BatchResult.status: in one batch the sample with delays beyond the delay margin
    (up to 0.5 > 0.397) is DIVERGED and its batch-mates are OK (over T = 100) or
    NOT_SYNCHRONISED (over T = 1), each checked against its recorded trace: the diverging
    one's y grows beyond 1e4 times its initial size before it is frozen; an OK one's sync
    error, recomputed from y, is below tol e(0) from t_sync to the end; a
    NOT_SYNCHRONISED one's is not below it at the end."""
    from jaxsync.sim.status import Status
    s, _ = case2
    ms = [assemble(uncertified, s.network.agents, s.network.edges, dl, seed=0)
          for dl in (np.full(5, 0.1), s.network.delays, np.full(5, 0.05))]
    tol = 1e-3
    r = run_batch(pack(ms, 0.01), 100.0, 0.01, tol=tol, points=101, kernel_mode=kernel_mode)
    assert r.status.dtype == np.int8
    assert r.status.tolist() == [Status.OK, Status.DIVERGED, Status.OK]
    assert r.outcomes == ["OK", "DIVERGED", "OK"]
    bad = r.y[1]
    k = int(np.argmax(np.any(np.isnan(bad), axis=(1, 2))))
    assert k > 0 and np.max(np.abs(bad[k - 1])) > 1e4 * np.max(np.abs(bad[0]))
    for i in (0, 2):
        e = _trace_sync_error(r.y[i])
        j = int(np.searchsorted(r.t, r.t_sync[i]))
        assert r.t_sync[i] < r.t[-1] and np.all(e[j:] < tol * e[0]) and e[j - 1] >= tol * e[0]
    short = run_batch(pack(ms, 0.01), 1.0, 0.01, tol=tol, points=11, kernel_mode=kernel_mode)
    e = _trace_sync_error(short.y[0])
    assert e[-1] >= tol * e[0]
    assert short.status[0] == Status.NOT_SYNCHRONISED
    assert short.outcomes[0] == "NOT_SYNCHRONISED"


def test_progress_reports_compiling_and_each_chunk(case2):
    """run_batch's progress (progress.as_progress): a callable of one line is told when the
    chunk program is compiled and after each chunk, with the simulated time of each."""
    s, d = case2
    m = assemble(d, s.network.agents, s.network.edges, s.network.delays, seed=0)
    lines = []
    run_batch(pack([m], 0.01), 0.4, 0.01, points=5, chunk_outputs=2, progress=lines.append,
              label="probe")
    assert lines[0] == "probe: compiling" and len(lines) == 3
    assert lines[1].startswith("probe: chunk 1/2, t = 0.2 of 0.4, ")
    assert lines[2].startswith("probe: chunk 2/2, t = 0.4 of 0.4, ")
    assert all("agent-steps/s (compiled in " in x for x in lines[1:])


def test_result_codes_classify():
    """status.classify on hand-made flags, outputs at 0, 1, ..., 10: diverged wins over a
    finite t_sync; a t_sync after the output before the last (9) is UNCONFIRMED, one at
    it OK (below over the last output interval), t_sync = 0 OK, NaN NOT_SYNCHRONISED."""
    from jaxsync.sim.status import Status, classify, status_names
    div = np.array([False, False, False, False, True, False, False])
    t_sync = np.array([3.0, 10.0, 0.0, np.nan, 2.0, 9.0, 9.01])
    codes = classify(div, t_sync, 9.0)
    assert codes.tolist() == [Status.OK, Status.UNCONFIRMED, Status.OK,
                              Status.NOT_SYNCHRONISED, Status.DIVERGED, Status.OK,
                              Status.UNCONFIRMED]
    assert status_names(codes[:5]) == ["OK", "UNCONFIRMED", "OK", "NOT_SYNCHRONISED",
                                       "DIVERGED"]


def discrete_scenario():
    """A discrete network on tests/paper.py's discrete problem."""
    text = DISCRETE_HEAD + DISCRETE_NETWORK
    return jaxsync.scenario_from_dict(__import__("tomllib").loads(text))


def test_discrete_equals_numpy_recursion():
    s = discrete_scenario()
    d = shared_design(s)
    assert d.protocol.certified
    m = assemble(d, s.network.agents, s.network.edges, s.network.delays, seed=4)
    r = run_batch(pack([m], 1.0), 400, points=401)
    yref = simulate_reference_discrete(m.to_json(), 400)
    np.testing.assert_allclose(r.y[0], yref, rtol=0, atol=1e-12 * np.max(np.abs(yref)))
    assert r.sync_error[0, -1] < 1e-6 * r.sync_error[0, 0]


def test_model_json_roundtrip(case2):
    s, d = case2
    m = assemble(d, s.network.agents, s.network.edges, s.network.delays, seed=0)
    m2 = NetworkModel.from_json(json.loads(json.dumps(m.to_json())))
    assert m2.types == m.types
    for a, b in zip(m.x0, m2.x0):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(m2.K, m.K)


@pytest.mark.slow
def test_simulate_command_files(tmp_path):
    with resources.as_file(resources.files("jaxsync") / "scenarios" / "paper_case1.toml") as f:
        out = subprocess.run([sys.executable, "-m", "jaxsync", "simulate", str(f), "--out",
                              str(tmp_path), "--quiet"], capture_output=True, text=True,
                             timeout=300)
    assert out.returncode == 0, out.stderr
    rj = json.loads((tmp_path / "result.json").read_text())
    for k in ("sync_error_initial", "sync_error_final", "t_sync", "converged", "diverged",
              "N", "T", "dt"):
        assert k in rj
    assert rj["N"] == 3 and rj["T"] == 100 and rj["dt"] == 0.01 and rj["converged"]
    tr = np.load(tmp_path / "trajectories.npz")
    assert tr["t"][0] == 0 and tr["y"].shape == (tr["t"].size, 3, 1)
    # model.json re-simulated independently reproduces trajectories.npz
    model = read_model(tmp_path)        # model.json with model.npz beside it
    t = tr["t"][tr["t"] <= 20]
    yref = simulate_reference_continuous(model, 20.0, t)
    assert rel_err(tr["y"][:t.size], yref) < 1e-5
    assert (tmp_path / "outputs.png").stat().st_size > 10_000


@pytest.mark.slow
def test_step_too_large_is_reported(case2):
    """dt = 0.1 puts the observer mode of A - F C (|lambda| = 28.98, the paper's F) outside
    RK4's stability interval: simulate warns, and the run indeed blows up."""
    s, d = case2
    lam = np.max(np.abs(np.linalg.eigvals(d.target.A - d.protocol.F @ d.target.C)))
    assert lam == pytest.approx(28.978, abs=1e-3)
    sim = dataclasses.replace(s.simulation, dt=0.1, T=60.0)
    with pytest.warns(UserWarning, match="dt = 0.1 is too large"):
        res = jaxsync.simulate(dataclasses.replace(s, simulation=sim), design=d)
    assert res.diverged
    ok = dataclasses.replace(s.simulation, dt=0.05, T=60.0)
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert jaxsync.simulate(dataclasses.replace(s, simulation=ok), design=d).converged


def test_a_horizon_too_short_gives_its_status(case2):
    """Case 2 over T = 2: the sync error at the end is far above tol e(0) (checked on the
    recorded error itself), so the sample is NOT_SYNCHRONISED, as classify says, and the
    outcome says it in words; the result code stays out of result.json."""
    s, d = case2
    sim = dataclasses.replace(s.simulation, T=2.0, points=21)
    res = jaxsync.simulate(dataclasses.replace(s, simulation=sim), design=d)
    e = res.sync_error
    assert np.all(np.isfinite(e)) and e[-1] > 10 * res.tol * e[0]
    assert res.status is Status.NOT_SYNCHRONISED
    assert res.status == classify(res.diverged, res.t_sync, res.t[-2])
    assert res.outcome == "not converged within T" and not res.converged
    assert "status" not in res.result_json()


def test_simulate_refuses_graph_without_spanning_tree(tmp_path):
    text = resources.files("jaxsync").joinpath("scenarios/paper_case2.toml").read_text()
    # drop the ring edge 4 -> 0: a path 0 -> 1 -> 2 -> 3 -> 4 remains (still a tree);
    # drop 1 -> 2 as well: 0 -> 1 and 2 -> 3 -> 4 are apart; agent 2 reaches the most
    # (3 of 5), so agents 0 and 1 are the ones no such root reaches
    text = text.replace("[[4, 0, 1.0], [0, 1, 1.0], [1, 2, 1.0], [2, 3, 1.0], [3, 4, 1.0]]",
                        "[[0, 1, 1.0], [2, 3, 1.0], [3, 4, 1.0]]")
    f = tmp_path / "split.toml"
    f.write_text(text)
    out = subprocess.run([sys.executable, "-m", "jaxsync", "simulate", str(f), "--out",
                          str(tmp_path / "o"), "--quiet"], capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 2
    line = out.stderr.strip()
    assert "\n" not in line and "no directed spanning tree" in line
    assert "agents [0, 1]" in line and "agent 2 reaches 3 of 5" in line


@pytest.mark.slow
def test_float32_option_tracks_float64(case2):
    """float32 is a throughput option: same trajectories to single-precision accuracy."""
    s, d = case2
    m = assemble(d, s.network.agents, s.network.edges, s.network.delays, seed=0)
    r64 = run_batch(pack([m], 0.01), 20.0, 0.01, points=101)
    r32 = run_batch(pack([m], 0.01), 20.0, 0.01, points=101, dtype="float32")
    assert r32.y.dtype == np.float32 and r64.y.dtype == np.float64
    err = rel_err(r32.y[0].astype(np.float64), r64.y[0])
    assert 1e-9 < err < 1e-4   # not float64 in disguise, and still accurate


def test_certificate_warning_shows_the_difference(case2):
    """Delays 1e-9 above tau_bar = 0.6 are outside the certificate; the warning prints the
    two numbers with the digits that show they differ."""
    from jaxsync.sim.api import certificate_warnings
    s, d = case2
    (msg,) = certificate_warnings(d, np.array([0.1, d.tau_bar + 1e-9]))
    big, bound = msg.split("delays up to ")[1].split(" exceed tau_bar = ")
    bound = bound.split(":")[0]
    assert big != bound and float(big) > float(bound) == d.tau_bar
