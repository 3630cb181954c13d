"""The simulator with time-varying delays and switching graphs, against the independent
reference solvers of tests/reference.py (adaptive method of steps with the delay laws'
breakpoints, continuous time; the plain recursion, discrete time)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from jaxsync.models import DelayVariation, GraphSchedule, Time
from jaxsync.sim.batch import run_batch
from jaxsync.sim.network import NetworkModel, assemble, pack

from reference import simulate_reference_continuous, simulate_reference_discrete
from designs import shared_design
from test_sim import discrete_scenario, paper, rel_err

#: run beside the modules sharing Case 2's design and compiled programs (conftest.py)
pytestmark = pytest.mark.shares("paper-case-2")


@pytest.fixture(scope="module")
def case2():
    s = paper(2)
    return s, shared_design(s)


#: a second graph on the paper's five agents (a spanning tree rooted at agent 0)
G2 = np.array([[0, 1, 1.0], [1, 2, 0.5], [2, 3, 1.0], [3, 4, 2.0], [0, 4, 1.0], [2, 0, 1.0]])
SINE = DelayVariation("sinusoid", amplitude=0.08, period=2.0)
ROWS = ((0.1, 0.2, 0.3, 0.4, 0.5), (0.3, 0.1, 0.5, 0.2, 0.05), (0.45, 0.45, 0.0, 0.3, 0.15))


def _model(case2, seed=3, **kw):
    s, d = case2
    return assemble(d, s.network.agents, s.network.edges, s.network.delays, seed=seed, **kw)


def _errors(m, T, hs, points):
    """Relative errors against the reference at each step of ``hs``: (len(hs),) for one
    model, (len(hs), len(m)) for a list of models run as one batch."""
    ms = m if isinstance(m, list) else [m]
    t = np.linspace(0.0, T, points)
    yref = [simulate_reference_continuous(json.loads(json.dumps(mk.to_json())), T, t)
            for mk in ms]
    errs = []
    for h in hs:
        r = run_batch(pack(ms, h), T, h, points=points)
        assert np.allclose(r.t, t)
        errs.append([rel_err(r.y[k][:, :mk.N], yref[k]) for k, mk in enumerate(ms)])
    errs = np.array(errs)
    return errs if isinstance(m, list) else errs[:, 0]


@pytest.mark.slow
def test_sinusoidal_delays_match_the_reference_with_order_3(case2):
    """tau_i(t) = tau_i + 0.08 sin(pi t + 2 pi i / 5): within 1e-5 of the reference at
    dt = 0.01 (measured 7.5e-8), and the error falls at least as h^3 (measured about h^4:
    the arrival inside a step, where RK4 loses one order, is a small part here)."""
    errs = _errors(_model(case2, variation=SINE), 2.5, (0.02, 0.01, 0.005), 26)
    assert errs[1] < 1e-5, errs
    orders = np.log2(errs[:-1] / errs[1:])
    assert np.all(orders >= 3.0), (errs, orders)


@pytest.mark.slow
def test_piecewise_delays_and_switching_graphs_match_the_reference(case2):
    """Piecewise delays (rows switching every 0.5, a zero delay among them), switching
    graphs (every 0.7, on the grid of dt = 0.01) and switching with a sinusoid: within
    1e-6 of the reference at dt = 0.01 (measured 4.3e-8 to 7.8e-8 over T = 1.6). At the
    jumps v' jumps; the history keeps both one-sided derivatives there and the steps
    whose queries cross them match their input's moments: order 3 at least (measured 4.2
    to 4.3 from dt = 0.01 to 0.005; tests/test_breakpoints.py over longer runs)."""
    pv = DelayVariation("piecewise", period=0.5, delays=ROWS)
    sch = GraphSchedule(graphs=(np.asarray(case2[0].network.edges, float), G2),
                        switch_period=0.7)
    slow = DelayVariation("sinusoid", amplitude=0.05, period=1.5)
    kinds = (dict(variation=pv), dict(schedule=sch), dict(schedule=sch, variation=slow))
    # the three in one batch per step (a batch gives each sample's own run: the mixed
    # batch test below)
    errs = _errors([_model(case2, **kw) for kw in kinds], 1.6, (0.01, 0.005), 17)
    for kw, e in zip(kinds, errs.T):
        assert e[0] < 1e-6, (kw, e)
        assert np.log2(e[0] / e[1]) >= 3.0, (kw, e)


def test_discrete_variations_equal_the_exact_recursion():
    """Discrete time: a sinusoid (round half up of tau_i + 1.2 sin(2 pi k / 9 + phase_i),
    nominal delays that no sine value rounds from an exact half),
    piecewise rows every 6 steps and switching graphs every 5 steps, alone and together,
    equal the reference recursion to 1e-12."""
    s = discrete_scenario()
    d = shared_design(s)
    net = s.network
    sine = DelayVariation("sinusoid", amplitude=1.2, period=9.0)
    nominal = np.array([1.3, 2.0, 2.6, 1.7])
    rows = ((0, 1, 2, 3), (3, 0, 1, 2), (2, 2, 0, 0))
    g2 = np.array([[0, 1, 1.0], [1, 2, 1.0], [2, 3, 0.5], [3, 0, 1.0], [1, 3, 1.0]])
    sch = GraphSchedule(graphs=(np.asarray(net.edges, float), g2), switch_period=5)
    cases = [(nominal, dict(variation=sine)),
             (net.delays, dict(variation=DelayVariation("piecewise", period=6, delays=rows))),
             (net.delays, dict(schedule=sch)),
             (nominal, dict(variation=sine, schedule=sch))]
    for delays, kw in cases:
        m = assemble(d, net.agents, net.edges, delays, seed=4, **kw)
        r = run_batch(pack([m], 1.0), 200, points=201)
        yref = simulate_reference_discrete(json.loads(json.dumps(m.to_json())), 200)
        np.testing.assert_allclose(r.y[0], yref, rtol=0, atol=1e-12 * np.max(np.abs(yref)))
        assert r.backend == "jax"


@pytest.mark.slow
def test_a_mixed_batch_equals_its_samples_run_one_by_one(case2):
    """Constant, sinusoidal, piecewise and switching samples (different N too) in one
    padded batch give each sample's own run: the varying ones to rounding, the constant
    one (which keeps its arrival-step treatment in the batch) as well."""
    s, d = case2
    net = s.network
    sch = GraphSchedule(graphs=(np.asarray(net.edges, float), G2), switch_period=0.7)
    ms = [_model(case2, seed=1),
          _model(case2, seed=2, variation=SINE),
          _model(case2, seed=3, variation=DelayVariation("piecewise", period=0.5,
                                                          delays=ROWS)),
          _model(case2, seed=4, schedule=sch, variation=SINE),
          assemble(d, ["a1", "a2", "a3"], np.array([[0, 1, 1.0], [1, 2, 1.0], [2, 0, 1.0]]),
                   np.array([0.05, 0.25, 0.55]), seed=5)]
    T, h = 1.5, 0.01
    batch = run_batch(pack(ms, h), T, h, points=16, kernel_mode="jax")
    assert batch.backend == "jax"
    for k, m in enumerate(ms):
        one = run_batch(pack([m], h), T, h, points=16, kernel_mode="jax")
        N = m.N
        scale = np.max(np.abs(one.y[0]))
        np.testing.assert_allclose(batch.y[k, :, :N], one.y[0], rtol=0, atol=1e-12 * scale)
        np.testing.assert_allclose(batch.sync_error[k], one.sync_error[0], rtol=1e-10)


@pytest.mark.slow
def test_zero_variation_on_the_grid_is_the_constant_path(case2):
    """A sinusoid of amplitude 0 and one-row piecewise delays, with delays on the step
    grid (no arrival inside a step), take the per-step look-up and give the constant-delay
    run to rounding; one graph in a schedule is the fixed graph."""
    s, d = case2
    net = s.network
    base = run_batch(pack([_model(case2)], 0.01), 1.0, 0.01, points=11, kernel_mode="jax")
    for kw in (dict(variation=DelayVariation("sinusoid", amplitude=0.0, period=3.0)),
               dict(variation=DelayVariation("piecewise", period=0.4,
                                             delays=(tuple(net.delays),))),
               dict(schedule=GraphSchedule(graphs=(np.asarray(net.edges, float),),
                                           switch_period=0.3))):
        r = run_batch(pack([_model(case2, **kw)], 0.01), 1.0, 0.01, points=11)
        np.testing.assert_allclose(r.y[0], base.y[0], rtol=0,
                                   atol=1e-13 * np.max(np.abs(base.y[0])))


def test_model_json_records_the_schedule_and_round_trips(case2):
    """model.json holds delay_variation (with the phases) and graphs / switch_period; the
    streamed file is json.dumps of to_json, and from_json gives the same model back."""
    import io
    sch = GraphSchedule(graphs=(np.asarray(case2[0].network.edges, float), G2),
                        switch_period=0.7)
    m = _model(case2, variation=SINE, schedule=sch)
    d = m.to_json()
    assert d["delay_variation"]["kind"] == "sinusoid"
    np.testing.assert_allclose(d["delay_variation"]["phases"], 2 * np.pi * np.arange(5) / 5)
    assert d["switch_period"] == 0.7 and len(d["graphs"]) == 2
    fh = io.StringIO()
    m.write_json(fh)
    assert json.loads(fh.getvalue()) == json.loads(json.dumps(d))
    back = NetworkModel.from_json(json.loads(fh.getvalue()))
    assert back.variation == m.variation and back.schedule.switch_period == 0.7
    np.testing.assert_array_equal(back.schedule.graphs[1], G2)
    assert back.time is Time.CONTINUOUS and m.time is Time.CONTINUOUS


def test_model_json_of_an_unregistered_delay_law_is_refused(case2):
    """A model.json whose delay_variation kind is not registered is refused in one line
    naming the kind and register_law (not read as constant delays)."""
    from jaxsync import ScenarioError
    d = json.loads(json.dumps(_model(case2, variation=SINE).to_json()))
    d["delay_variation"]["kind"] = "no-such-law"
    with pytest.raises(ScenarioError, match=r"kind 'no-such-law' is not a known delay law "
                       r"\(known: constant, sinusoid, piecewise.*register_law") as e:
        NetworkModel.from_json(d)
    assert "\n" not in str(e.value)


def test_bad_schedules_are_refused(case2):
    """A switch period off the step grid, a negative delay, a too fast sinusoid."""
    from jaxsync import ScenarioError
    sch = GraphSchedule(graphs=(np.asarray(case2[0].network.edges, float), G2),
                        switch_period=0.705)
    m = _model(case2, schedule=sch)
    with pytest.raises(ScenarioError, match="not a whole number of steps"):
        pack([m], 0.01)
    with pytest.raises(ScenarioError, match="< 0"):
        _model(case2, variation=DelayVariation("sinusoid", amplitude=0.15, period=2.0))
    with pytest.raises(ScenarioError, match="2 pi amplitude / period < 1"):
        _model(case2, variation=DelayVariation("sinusoid", amplitude=0.09, period=0.5))


@pytest.mark.slow
def test_a_study_group_inside_the_time_varying_certificate_synchronises(tmp_path):
    """Sinusoidal delays (amplitude 0.1, period 2) with every tau_i(t) in [0, tau_bar],
    tau_bar = 0.6 below the Case 2 design's time-varying margin 0.7436: the Kao-Rantzer
    condition guarantees synchronisation for every such variation, and every sample of
    the group (two families, N = 10) synchronises; its largest delay is inside."""
    from importlib import resources

    from jaxsync import load_scenario
    from jaxsync.study.runner import run_study
    text = resources.files("jaxsync").joinpath("scenarios/paper_study.toml").read_text()
    f = tmp_path / "tv.toml"
    f.write_text(text[:text.index("[study]")] + """[study]
families = ["erdos_renyi", "k_out"]
sizes = [10]
samples = 6
delay_scale = [1.0]
agent_types = ["a1", "a2", "a3"]
seed = 11
T = 60.0
dt = 0.02
tol = 1e-3
points = 61
delay_variation = [{ kind = "sinusoid", amplitude = 0.1, period = 2.0 }]
""")
    sc = load_scenario(f)
    summary = run_study(sc, tmp_path / "out", progress=False, design=shared_design(sc))
    tv = summary["time_varying_margin"]
    assert tv == pytest.approx(0.743613, abs=1e-6) and tv > summary["tau_bar"]
    import sqlite3
    con = sqlite3.connect(tmp_path / "out" / "results.sqlite")
    assert max(r[0] for r in con.execute("SELECT max_delay FROM samples")) <= 0.6 < tv
    con.close()
    assert [g["success_rate"] for g in summary["groups"]] == [1.0, 1.0]
    assert all(g["variation"].startswith("sinusoid") for g in summary["groups"])
