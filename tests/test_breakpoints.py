"""The continuous simulator where v' jumps on the step grid (piecewise delays, switching
graphs), against the independent reference of tests/reference.py, which restarts its
DOP853 solves at every switch and every delay breakpoint (method of steps, rtol 1e-11).

The history keeps both one-sided derivatives of v at such an instant, and a step whose
delayed query crosses it integrates the two cubics on either side by their moments
(integrate._crossing), so these cases keep RK4's order 4."""

from __future__ import annotations

import json

import numpy as np
import pytest

from jaxsync.models import DelayVariation, GraphSchedule
from jaxsync.sim.batch import run_batch
from jaxsync.sim.network import assemble, pack

from designs import shared_design
from reference import simulate_reference_continuous
from test_sim import paper

#: run beside the modules sharing Case 2's design and compiled programs (conftest.py)
pytestmark = pytest.mark.shares("paper-case-2")

#: two more graphs on the paper's five agents (each with a spanning tree rooted at 0)
G2 = np.array([[0, 1, 1.0], [1, 2, 0.5], [2, 3, 1.0], [3, 4, 2.0], [0, 4, 1.0], [2, 0, 1.0]])
G3 = np.array([[0, 2, 1.0], [2, 1, 0.8], [1, 3, 1.2], [1, 4, 0.6], [4, 0, 0.9], [3, 2, 0.7]])
#: three rows of piecewise delays (a zero delay and 0.05, five steps at dt = 0.01, among
#: them), every 1.5
ROWS = ((0.1, 0.2, 0.3, 0.4, 0.5), (0.3, 0.1, 0.5, 0.2, 0.05), (0.45, 0.45, 0.0, 0.3, 0.15))


def _model(piecewise: bool, switching: bool):
    s = paper(2)
    kw = {}
    if piecewise:
        kw["variation"] = DelayVariation("piecewise", period=1.5, delays=ROWS)
    if switching:
        kw["schedule"] = GraphSchedule(graphs=(np.asarray(s.network.edges, float), G2, G3),
                                       switch_period=2.5)
    delays = np.array(ROWS[0]) if piecewise else np.asarray(s.network.delays, float)
    return assemble(shared_design(s), s.network.agents, s.network.edges, delays, seed=3, **kw)


def _errors(models, T, hs):
    """max |y - y_ref| / max(1, max |y_ref|) of each model (columns) at each step (rows),
    the models run as one batch per step."""
    points = int(round(T * 10)) + 1
    t = np.linspace(0.0, T, points)
    yref = [simulate_reference_continuous(json.loads(json.dumps(m.to_json())), T, t)
            for m in models]
    out = []
    for h in hs:
        r = run_batch(pack(models, h), T, h, points=points, kernel_mode="jax")
        assert r.backend == "jax" and np.allclose(r.t, t)
        out.append([np.max(np.abs(r.y[k][:, :m.N] - yk)) / max(1.0, np.max(np.abs(yk)))
                    for k, (m, yk) in enumerate(zip(models, yref))])
    return np.array(out)


@pytest.mark.slow
def test_piecewise_delays_on_switching_graphs_reach_order_4():
    """Three piecewise delay rows (every 1.5) on three graphs switching every 2.5, and each
    alone, over T = 10 (six switches, six jumps of the delays, arrivals after each): at
    most 1e-6 from the restarting reference at dt = 0.01 (measured 3.0e-7 together, 8.3e-8
    piecewise alone, 1.6e-7 switching alone), and the error falls at least as h^3 from
    dt = 0.02 to 0.01 to 0.005 (measured orders 4.2 to 4.4)."""
    kinds = [(True, True), (True, False), (False, True)]
    errs = _errors([_model(*k) for k in kinds], 10.0, (0.02, 0.01, 0.005))
    orders = np.log2(errs[:-1] / errs[1:])
    assert np.all(errs[1] <= 1e-6), errs
    assert np.all(orders >= 3.0), (errs, orders)
