"""Delays and graphs that change with time, as each step sees them: the delay law's
value at every RK4 stage (continuous) or step (discrete), and the active graph of a
switching schedule. For constant delays on a fixed graph nothing here runs."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .pack import STAGES, DelayTable, Layout, stage_lookup


def _law(var, n, c):
    """(N, len(c)) delays in steps at t_n + c h: rows[(n // piece_steps) % n_rows] +
    amp sin(2 pi (n + c) / period + phase) (network.Variation). A piece is chosen at the
    step's start, so a piecewise delay is constant over a step."""
    row = (n // var.piece_steps) % var.n_rows
    nominal = jnp.take(var.rows, row, axis=0)
    wave = var.amp * jnp.sin(2.0 * jnp.pi * (n + c)[None, :] / var.period
                             + var.phase[:, None])
    return nominal[:, None] + wave


def step_delays(var, tab, valid, n):
    """The :class:`~.network.DelayTable` of step n for time-varying delays: the look-up of
    network.delay_table with each stage's own delay tau_i(t_n + c h), so every RK4 stage
    queries the history at t - tau_i(t). Samples whose delays do not vary keep the packed
    table ``tab`` (arrival steps included); a varying one has no arrival-step treatment
    (its arrival costs RK4 one O(h^3) local error: order 3, tests/test_variation_sim.py)."""
    r, _, base, u = stage_lookup(jnp, _law(var, n, jnp.asarray(STAGES, var.amp.dtype)))
    exact = jnp.all(r == 0, axis=1) & valid
    new = DelayTable(
        base=base.astype(jnp.int32), u=u, exact=exact, birk=(base[:, 0] == -1) & ~exact,
        ahead=jnp.where((base == -1) & (u > 1) & (r > 0) & valid[:, None], u - 1.0, 0.0),
        arrive=jnp.full(tab.arrive.shape, -1, jnp.int32), arrive_w=tab.arrive_w)
    # arrive_w is read only in an arrival step (arrive = -1: none), so it stays the packed
    # one (a select of one array with itself, which XLA removes)
    return jax.tree_util.tree_map(lambda a, b: jnp.where(var.varies, a, b), new, tab)


def step_tau_steps(var, tau_steps, n):
    """Discrete time: the delays of step n, round half up of rows + amp sin(2 pi n /
    period + phase) (models.tau_at), for the samples whose delays vary."""
    tau = _law(var, n, jnp.zeros(1, var.amp.dtype))[:, 0]
    return jnp.where(var.varies, jnp.floor(tau + 0.5).astype(tau_steps.dtype), tau_steps)


def step_graph(sched, n):
    """The :class:`~.network.Graph` active on step n: (n // switch_steps) % n_graphs."""
    g = (n // sched.switch_steps) % sched.n_graphs
    return jax.tree_util.tree_map(lambda a: jnp.take(a, g, axis=0), sched.graphs)


def at_step(layout: Layout, b, n):
    """The batch arrays of one sample as step n sees them: with time-varying delays the
    step's delay table (continuous) or delays (discrete), with switching graphs the
    active graph. Nothing changes for constant delays on a fixed graph."""
    if layout.varying:
        if layout.time == "discrete":
            b = b._replace(tau_steps=step_tau_steps(b.variation, b.tau_steps, n))
        else:
            b = b._replace(delays=step_delays(b.variation, b.delays, b.valid, n))
    if layout.switching:
        b = b._replace(graph=step_graph(b.schedule, n))
    return b
