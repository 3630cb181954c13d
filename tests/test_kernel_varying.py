"""The compiled kernel where delays move and graphs switch, against the JAX step
(integrate.rk4_step with schedules.at_step, itself checked against independent DDE solves
in test_variation_sim.py and test_breakpoints.py): the same trajectories to 1e-12 of their
scale for sinusoidal and piecewise delays, switching graphs, both at once (the history's
one-sided derivatives and the steps crossing a breakpoint) and a batch mixing them with
constant delays; small and zero delays that move, split over threads; a chunk's calls in
groups; and what ``supports`` says."""

import numpy as np
import pytest

from jaxsync.models import DelayVariation, GraphSchedule
from jaxsync.sim import kernel, steps
from jaxsync.sim.batch import run_batch
from jaxsync.sim.kernel import policy
from jaxsync.sim.network import assemble, pack

from designs import shared_design
from devices import run_on_cpu_devices
from test_breakpoints import G2, G3, ROWS
from test_kernel import _random_models
from test_sim import paper

#: run beside the modules sharing Case 2's design and compiled programs (conftest.py)
pytestmark = pytest.mark.shares("paper-case-2")

KINDS = ("constant", "sinusoid", "piecewise", "switching", "both", "off grid",
         "sine switching")
#: ROWS moved off the step grid (dt = 0.01), so the queries t - tau_i cross the jumps of
#: v' inside steps (integrate._crossing), and a delay of 0.0037 (below one step)
OFF = tuple(tuple(v + 0.0037 for v in row) for row in ROWS)


@pytest.fixture(scope="module")
def case2():
    s = paper(2)
    return s, shared_design(s)


def _model(case2, kind: str, seed: int = 3):
    """Case 2 with its delays moving (a sinusoid of amplitude 0.08, or three piecewise rows
    every 1.5, with a zero delay and one of five steps among them), its graph switching
    among three every 2.5, or both (piecewise rows on switching graphs; "off grid": those
    rows off the step grid; "sine switching": the sinusoid on switching graphs)."""
    s, d = case2
    kw = {}
    delays = np.asarray(s.network.delays, float)
    if kind in ("sinusoid", "sine switching"):
        kw["variation"] = DelayVariation("sinusoid", amplitude=0.08, period=2.0)
    if kind in ("piecewise", "both", "off grid"):
        rows = OFF if kind == "off grid" else ROWS
        kw["variation"] = DelayVariation("piecewise", period=1.5, delays=rows)
        delays = np.array(rows[0])
    if kind in ("switching", "both", "off grid", "sine switching"):
        kw["schedule"] = GraphSchedule(graphs=(np.asarray(s.network.edges, float), G2, G3),
                                       switch_period=2.5)
    return assemble(d, s.network.agents, s.network.edges, delays, seed=seed, **kw)


def _kernel_equals_jax(pk, T, points, threads=None):
    """The JAX step and the kernel on pk: the kernel ran (and was called), its outputs
    equal the JAX step's to 1e-12 of their scale, its sync errors to 1e-10 and its t_sync
    exactly."""
    a = run_batch(pk, T, 0.01, points=points, kernel_mode="jax", shard=False)
    calls = kernel.CALLS["traced"]
    b = run_batch(pk, T, 0.01, points=points, kernel_mode="c", shard=False,
                  kernel_threads=threads)
    assert (a.backend, b.backend) == ("jax", "kernel")
    assert kernel.CALLS["traced"] > calls
    scale = np.nanmax(np.abs(a.y))
    assert scale > 0.1
    assert np.nanmax(np.abs(a.y - b.y)) <= 1e-12 * scale
    np.testing.assert_allclose(b.sync_error, a.sync_error, rtol=1e-10, atol=1e-14)
    np.testing.assert_array_equal(b.t_sync, a.t_sync)
    return a, b


@pytest.mark.parametrize("kind", KINDS[1:])
@pytest.mark.slow
def test_moving_delays_and_switching_graphs_equal_jax_step(case2, kind):
    """Each kind alone, T = 10 (four switches, six jumps of the piecewise delays, each
    followed by the steps whose queries cross it, inside a step where the delays are off
    the grid: without the crossing treatment the kernel is 6.7e-7 and 1.2e-7 from the JAX
    step there): the JAX step's trajectories to 1e-12 of their scale."""
    _kernel_equals_jax(pack([_model(case2, kind)], 0.01), 10.0, 101)


@pytest.mark.slow
def test_mixed_batch_equals_jax_step(case2):
    """One batch of constant, sinusoidal and piecewise delays, a switching graph and
    piecewise delays on switching graphs (each sample reads its own per-step tables, the
    constant one its packed tables): the JAX step's trajectories to 1e-12."""
    ms = [_model(case2, k, seed=i) for i, k in enumerate(KINDS)]
    _kernel_equals_jax(pack(ms, 0.01), 10.0, 101)


@pytest.mark.slow
def test_small_moving_delays_on_threads(case2, monkeypatch):
    """300 and 260 agents whose delays jump between two rows every 0.5, among them 0,
    below one step, on the grid and off it (each stage's own look-up: tau = 0, stage 1
    of 0 < tau <= h, extrapolation, crossings), the first on two switching graphs,
    their agents split over two threads each (two teams, four threads): the JAX step's
    trajectories to 1e-12."""
    monkeypatch.setattr(policy, "MIN_AGENTS", 64)
    s, d = case2
    rng = np.random.default_rng(11)
    ms = []
    for k, m in enumerate(_random_models(s, d, [300, 260], seed=5)):
        rows = (m.delays, np.where(rng.random(m.N) < 0.3, m.delays,
                                   rng.uniform(0.0, 0.6, m.N)))
        kw = {"variation": DelayVariation("piecewise", period=0.5, delays=rows)}
        if k == 0:
            other = _random_models(s, d, [m.N], seed=9)[0].edges
            kw["schedule"] = GraphSchedule(graphs=(m.edges, other), switch_period=0.7)
        ms.append(assemble(d, m.types, m.edges, m.delays, seed=k, **kw))
    pk = pack(ms, 0.01, tau_max=0.6)
    assert kernel.plan(2, pk.layout.n_agents, 4) == (4, 2)
    _kernel_equals_jax(pk, 2.0, 21, threads=4)


@pytest.mark.slow
def test_a_chunk_in_groups_of_calls(case2, monkeypatch):
    """With MOVING_ENTRIES lowered, a chunk's 69 outputs after the first go through a
    scan of 17 calls of 4 outputs each and a call for the last one (each call's tables
    from its own first step): the same trajectories as the JAX step's."""
    ms = [_model(case2, "both"), _model(case2, "sinusoid", seed=4)]
    pk = pack(ms, 0.01)
    stride = 7                                 # T = 4.9, 71 points: 70 outputs of 7 steps
    S, N = len(ms), pk.layout.n_agents
    monkeypatch.setattr(steps, "MOVING_ENTRIES", 4 * S * N * stride)
    _kernel_equals_jax(pk, 4.9, 71)


@pytest.mark.slow
def test_float32_and_sharded(case2, tmp_path):
    """float32: the mixed batch within 1e-4 of the JAX step's scale (as constant delays,
    tests/test_kernel.py; measured 4e-6); over 2 XLA CPU devices (shard_map around the
    kernel, each shard its own per-step tables) the sharded kernel equals the unsharded
    JAX step to 1e-12."""
    ms = [_model(case2, k, seed=i) for i, k in enumerate(KINDS)]
    pk = pack(ms, 0.01)
    a = run_batch(pk, 5.0, 0.01, points=51, kernel_mode="jax", dtype="float32")
    b = run_batch(pk, 5.0, 0.01, points=51, kernel_mode="c", dtype="float32")
    assert b.y.dtype == np.float32 and b.backend == "kernel"
    assert np.nanmax(np.abs(a.y - b.y)) <= 1e-4 * np.nanmax(np.abs(a.y))
    res = run_on_cpu_devices(2, """
        from jaxsync.models import DelayVariation, GraphSchedule
        g2 = np.array([[0, 1, 1.0], [1, 2, 0.5], [2, 3, 1.0], [3, 4, 2.0], [0, 4, 1.0],
                       [2, 0, 1.0]])
        sch = GraphSchedule(graphs=(np.asarray(s.network.edges, float), g2),
                            switch_period=0.7)
        sine = DelayVariation("sinusoid", amplitude=0.08, period=2.0)
        base = (d, s.network.agents, s.network.edges)
        ms = [assemble(*base, np.array([0.1, 0.21, 0.3, 0.4, 0.5]), seed=1),
              assemble(*base, np.array([0.1, 0.2, 0.3, 0.4, 0.5]), seed=2, variation=sine),
              assemble(*base, np.array([0.1234, 0.2, 0.3, 0.4, 0.5]), seed=3, schedule=sch)]
        pk = pack(ms, 0.01, tau_max=0.6)
        a = run_batch(pk, 3.0, 0.01, points=31, shard=False, kernel_mode="jax")
        b = run_batch(pk, 3.0, 0.01, points=31, shard=True, kernel_mode="c")
        print(json.dumps({"diff": float(np.max(np.abs(a.y - b.y))), "backend": b.backend,
                          "scale": float(np.max(np.abs(a.y)))}))
    """, tmp_path)
    assert res["backend"] == "kernel" and res["scale"] > 0.1
    assert res["diff"] <= 1e-12 * res["scale"]


def test_supports_moving_delays_and_switching_graphs(case2):
    """supports: yes for moving delays and switching graphs in continuous time; no in
    discrete time (the recursion is the JAX step's only)."""
    ok = kernel.Request(time="continuous", platform="cpu", mode="auto")
    for kind in KINDS:
        pk = pack([_model(case2, kind)], 0.01)
        sup, reason = kernel.supports(pk.layout, pk.params, ok)
        assert sup, (kind, reason)
    sup, reason = kernel.supports(pk.layout, pk.params, ok._replace(time="discrete"))
    assert not sup and "discrete time" in reason


def test_memory_estimate_covers_the_per_step_tables(case2):
    """memory.estimate(moving=True) counts a call's per-step tables (MOVING_TABLE_BYTES,
    at least twice the bytes of the largest call's tables, made here for the mixed batch:
    the law's intermediate values as many again) and the ring's third block (3p columns
    instead of 2p)."""
    import jax
    import jax.numpy as jnp

    from jaxsync.sim import memory
    ms = [_model(case2, k, seed=i) for i, k in enumerate(KINDS)]
    pk = pack(ms, 0.01)
    S, N = len(ms), pk.layout.n_agents
    b = jax.tree_util.tree_map(jnp.asarray, pk.batch)
    mv = steps.moving_tables(pk.layout, b, 2, steps.MOVING_ENTRIES // (S * N))
    made = sum(x.nbytes for x in jax.tree_util.tree_leaves(mv))
    assert 0 < 2 * made <= memory.MOVING_TABLE_BYTES
    args = (S, N, 4.0, 3, 1, pk.layout.buffer_len, 10, 101, False)
    still, moving = memory.estimate(*args), memory.estimate(*args, moving=True)
    assert moving.tables - still.tables == memory.MOVING_TABLE_BYTES
    assert moving.ring == 1.5 * still.ring
