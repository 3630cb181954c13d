"""Delays and graphs that change with time, as each step sees them: the delay law's
value at every RK4 stage (continuous) or step (discrete), and the active graph of a
switching schedule. For constant delays on a fixed graph nothing here runs."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ..models.delays import law_class
from .pack import STAGES, DelayTable, Layout, stage_lookup


def _law(laws, var, n, c):
    """(N, len(c)) delays in steps at t_n + c h of one sample: the ``steps`` of each delay
    law of the layout (``laws``, found by kind) on its packed arrays, the sample's own
    chosen where the batch mixes laws."""
    taus = [law_class(k).steps(p, n, c, jnp) for k, p in zip(laws, var.packed)]
    tau = taus[0]
    for k in range(1, len(taus)):
        tau = jnp.where(var.law == k, taus[k], tau)
    return tau


def stage_delays(laws, var, n, dtype):
    """(N, 3) delays in steps of one sample at the RK4 stage abscissae t_n + c h, c in
    pack.STAGES (its law's own ``steps``)."""
    return _law(laws, var, n, jnp.asarray(STAGES, dtype))


def step_delays(laws, var, tab, valid, n):
    """The :class:`~.pack.DelayTable` of step n for time-varying delays: the look-up of
    pack.delay_table with each stage's own delay tau_i(t_n + c h), so every RK4 stage
    queries the history at t - tau_i(t). Samples whose delays do not vary keep the packed
    table ``tab`` (arrival steps included); a varying one has no arrival-step treatment
    (its arrival costs RK4 one O(h^3) local error: order 3, tests/test_variation_sim.py)."""
    r, _, base, u = stage_lookup(jnp, stage_delays(laws, var, n, tab.u.dtype))
    exact = jnp.all(r == 0, axis=1) & valid
    new = DelayTable(
        base=base.astype(jnp.int32), u=u, exact=exact, birk=(base[:, 0] == -1) & ~exact,
        ahead=jnp.where((base == -1) & (u > 1) & (r > 0) & valid[:, None], u - 1.0, 0.0),
        arrive=jnp.full(tab.arrive.shape, -1, jnp.int32), arrive_w=tab.arrive_w)
    # arrive_w is read only in an arrival step (arrive = -1: none), so it stays the packed
    # one (a select of one array with itself, which XLA removes)
    return jax.tree_util.tree_map(lambda a, b: jnp.where(var.varies, a, b), new, tab)


def step_tau_steps(laws, var, tau_steps, fdt, n):
    """Discrete time: the delays of step n, round half up of the law's value (models.tau_at)
    for the samples whose delays vary (``fdt``: the float type of the run)."""
    tau = _law(laws, var, n, jnp.zeros(1, fdt))[:, 0]
    return jnp.where(var.varies, jnp.floor(tau + 0.5).astype(tau_steps.dtype), tau_steps)


def graph_index(sched, n):
    """The index of the graph active on step n: (n // switch_steps) % n_graphs."""
    return (n // sched.switch_steps) % sched.n_graphs


def step_graph(sched, n):
    """The :class:`~.pack.Graph` active on step n (:func:`graph_index`)."""
    g = graph_index(sched, n)
    return jax.tree_util.tree_map(lambda a: jnp.take(a, g, axis=0), sched.graphs)


def step_breaks(layout: Layout, b, n):
    """(N,) bool: where v_i' may jump at t_n (n >= 1) of one sample, so that its history
    keeps both one-sided derivatives there (integrate.rk4_step): a switch of its graph
    (every agent), or a jump of tau_i, its delay at the start of step n unlike the one
    step n - 1 ended with (the left limit; a delay that moves smoothly has none: only a
    law that may jump is compared, Variation.jumps)."""
    N = b.valid.shape[0]
    brk = jnp.zeros(N, bool)
    if layout.switching:
        s = b.schedule
        brk = brk | ((n % s.switch_steps == 0) & (s.n_graphs > 1))
    if layout.varying:
        fdt = b.delays.u.dtype
        now = _law(layout.laws, b.variation, n, jnp.zeros(1, fdt))[:, 0]
        before = _law(layout.laws, b.variation, n - 1, jnp.ones(1, fdt))[:, 0]
        jumps = b.variation.varies if b.variation.jumps is None else b.variation.jumps
        brk = brk | ((now != before) & jumps)
    return brk & (n > 0)


def at_step(layout: Layout, b, n):
    """The batch arrays of one sample as step n sees them: with time-varying delays the
    step's delay table (continuous) or delays (discrete), with switching graphs the
    active graph, where v' may jump on the grid the step's breaks (:func:`step_breaks`).
    Nothing changes for constant delays on a fixed graph."""
    if layout.jumps:
        b = b._replace(breaks=step_breaks(layout, b, n))
    if layout.varying:
        if layout.time.discrete:
            b = b._replace(tau_steps=step_tau_steps(layout.laws, b.variation, b.tau_steps,
                                                    b.delays.u.dtype, n))
        else:
            b = b._replace(delays=step_delays(layout.laws, b.variation, b.delays, b.valid, n))
    if layout.switching:
        b = b._replace(graph=step_graph(b.schedule, n))
    return b
