"""t_sync at the step's resolution: the first step time from which the sync error stays
below tol e(0), checked after every step inside the scan (scan.tracked) and inside the
compiled kernel, whatever the output grid. Checked against crossings computed another
way: the scan recording every step, the independent DDE reference (tests/reference.py)
sampled at every step, and the exact discrete recursion."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

import jaxsync
from jaxsync.sim.batch import run_batch
from jaxsync.sim.network import assemble, pack
from jaxsync.sim.status import Status

from designs import shared_design
from reference import simulate_reference_continuous, simulate_reference_discrete
from reference import sync_error as ref_sync_error
from test_kernel import _random_models
from test_sim import discrete_scenario, paper

#: run beside the modules sharing Case 2's design and compiled programs (conftest.py)
pytestmark = pytest.mark.shares("paper-case-2")


def crossing(t, e, tol):
    """The first time of the grid ``t`` from which ``e`` stays below tol e[0] (NaN: the last
    point is not below)."""
    bad = np.nonzero(e >= tol * e[0])[0]
    if not len(bad):
        return t[0]
    return np.nan if bad[-1] == len(t) - 1 else t[bad[-1] + 1]


@pytest.fixture(scope="module")
def case2():
    s = paper(2)
    return s, shared_design(s)


def _with(s, **sim):
    return dataclasses.replace(s, simulation=dataclasses.replace(s.simulation, **sim))


@pytest.mark.slow
def test_case2_t_sync_does_not_depend_on_the_horizon(case2):
    """The paper's Case 2 with only T changed (100, 1000, 5000; 1001 outputs each, so
    0.1 to 5 apart): the same t_sync, 22.76, within 2 dt (it used to be read on the output
    grid: 23.3, 24.0, 25.0). It equals the crossing of the sync error recorded at every
    step, and the crossing of the independent reference's sync error sampled at every
    step over [0, 40] (DOP853 by the method of steps, rtol 1e-11), to the step; the JSON
    says the resolution, dt."""
    s, d = case2
    dt = s.simulation.dt
    got = []
    for T in (100.0, 1000.0, 5000.0):
        r = jaxsync.simulate(_with(s, T=T), design=d, traces=False)
        assert r.status is Status.OK
        assert r.result_json()["t_sync_resolution"] == dt
        got.append(r.t_sync)
    assert max(got) - min(got) <= 2 * dt, got
    fine = jaxsync.simulate(_with(s, T=40.0), design=d, points=4001)
    assert fine.t_sync == got[0]
    assert crossing(fine.t, fine.sync_error, s.simulation.tol) == pytest.approx(got[0],
                                                                               abs=1e-9)
    ref = simulate_reference_continuous(json.loads(json.dumps(fine.model.to_json())), 40.0,
                                        fine.t)
    t_ref = crossing(fine.t, ref_sync_error(ref), s.simulation.tol)
    assert abs(t_ref - got[0]) <= dt + 1e-9, (t_ref, got)


@pytest.mark.slow
def test_t_sync_is_the_same_on_any_output_grid(case2):
    """Three Case 2 samples of 9 to 20 agents over T = 40 and two tolerances: the same
    t_sync with 3, 101 and 1001 outputs as with an output at every step, by the JAX step
    and by the compiled kernel (which agree to the step, here exactly), and each equals the
    crossing of the every-step sync error."""
    s, d = case2
    pk = pack(_random_models(s, d, [9, 14, 20], seed=5), 0.01, tau_max=0.6)
    for tol in (1e-2, 1e-3):
        every = run_batch(pk, 40.0, 0.01, tol=tol, points=4001, record_y=False,
                          kernel_mode="jax")
        want = [crossing(every.t, e, tol) for e in every.sync_error]
        np.testing.assert_allclose(every.t_sync, want, rtol=0, atol=1e-9)
        for points in (3, 101, 1001):
            for mode in ("jax", "c"):
                r = run_batch(pk, 40.0, 0.01, tol=tol, points=points, record_y=False,
                              kernel_mode=mode)
                np.testing.assert_array_equal(r.t_sync, every.t_sync)


def test_t_sync_can_be_zero(case2):
    """An error that starts and stays below the threshold (tol = 1e6: the sync error of
    Case 2 never exceeds 1e6 e(0)) gives t_sync = 0, OK, by both backends."""
    s, d = case2
    m = assemble(d, s.network.agents, s.network.edges, s.network.delays, seed=0)
    for mode in ("jax", "c"):
        r = run_batch(pack([m], 0.01), 2.0, 0.01, tol=1e6, points=3, kernel_mode=mode)
        assert np.max(r.sync_error) < 1e6 * r.sync_error[0, 0]
        assert r.t_sync.tolist() == [0.0] and r.outcomes == ["OK"]


def test_a_t_sync_inside_the_last_output_interval_is_unconfirmed(case2):
    """With the crossing after the output before the last (outputs 1 apart), t_sync is
    still the step's (the every-step crossing) and the sample is UNCONFIRMED; over one
    more output interval it is OK."""
    s, d = case2
    m = assemble(d, s.network.agents, s.network.edges, s.network.delays, seed=0)
    pk = pack([m], 0.01)
    every = run_batch(pk, 20.0, 0.01, points=2001, record_y=False)
    e = every.sync_error[0]
    tol = float(e[1500] / e[0]) * (1 + 1e-9)
    want = crossing(every.t, e, tol)
    assert 15.0 < want < 19.0
    T = float(np.ceil(want))
    for horizon, outcome in ((T, "UNCONFIRMED"), (T + 1, "OK")):
        r = run_batch(pk, horizon, 0.01, tol=tol, points=int(horizon) + 1, record_y=False)
        assert r.t_sync[0] == pytest.approx(want, abs=1e-12) and r.outcomes == [outcome]


def test_discrete_t_sync_is_exact_to_the_step():
    """Discrete time, 5 outputs over 400 steps: t_sync is the crossing of the exact
    recursion's sync error at every step (tests/reference.py), exactly."""
    s = discrete_scenario()
    d = shared_design(s)
    m = assemble(d, s.network.agents, s.network.edges, s.network.delays, seed=4)
    yref = simulate_reference_discrete(json.loads(json.dumps(m.to_json())), 400)
    e = ref_sync_error(yref)
    t = np.arange(401.0)
    for tol in (1e-2, 1e-3, 1e-4):
        r = run_batch(pack([m], 1.0), 400, tol=tol, points=5, record_y=False)
        assert r.t_sync[0] == crossing(t, e, tol), tol
        assert np.isfinite(r.t_sync[0]) and r.t_sync[0] % 1 == 0
