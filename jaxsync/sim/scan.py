"""The chunked scan: the carry of a batch, the JAX loop over a chunk's outputs, and the one
jitted chunk program.

A chunk advances every sample by ``n_out * stride`` steps and records the sync error (and
the outputs y) every ``stride`` steps. What advances one step is a
:class:`~jaxsync.sim.steps.Step` (the JAX RK4 step, the discrete recursion, or the
compiled RK4), a static argument of the chunk program: the program is compiled once per
layout, chunk length and step, so a second batch with the same shapes reuses it
(tests/test_sim.py checks that nothing is traced twice). The per-output work (the
divergence test and freeze, y and the sync error) and the per-step work (t_sync's running
last violation, :func:`tracked`) are the metrics of docs/math.md section 7.
"""

from __future__ import annotations

from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .integrate import StepState, outputs
from .metrics import state_size, sync_error
from .pack import BatchArrays, Layout, Params

#: a state beyond GROWTH times its initial size (or 1) counts as diverged
GROWTH = 1e8

TRACE_COUNT = {"chunk": 0}   # incremented at trace time only (recompilation test)


class Carry(NamedTuple):
    """The scan carry of a batch (leading axis: sample, but the shared step counter n)."""

    state: StepState              # at t_n
    buf: Any                      # (S, N, L, w) history ring: (v, h v') continuous, v discrete
    n: Any                        # () int32: the next step
    last_bad: Any                 # (S,) int32: last step k with e(t_k) >= tol e(0), or -1
    div: Any                      # (S,) bool: diverged (state frozen at zero)
    e0: Any                       # (S,) sync error at t = 0
    size0: Any                    # (S,) largest state entry at t = 0


class Outputs(NamedTuple):
    """What a chunk records at each output (leading axes: sample, output): the sync error
    e and, where recorded, the outputs y (else None)."""

    e: Any
    y: Any = None


class Advanced(NamedTuple):
    """A chunk's result: the carry after it and its recorded outputs."""

    carry: Carry
    out: Outputs


def initial_carry(layout: Layout, params: Params, b: BatchArrays, width: int) -> Carry:
    """The scan :class:`Carry` at t = 0 of a packed batch ``b`` whose history ring holds
    ``width`` columns per agent (the step's :meth:`~jaxsync.sim.steps.Step.width`)."""
    fdt = b.xhat0.dtype
    state = StepState(x=tuple(jnp.asarray(x, fdt) for x in b.x0),
                      xhat=jnp.asarray(b.xhat0, fdt), chi=jnp.asarray(b.chi0, fdt))
    y0 = jax.vmap(lambda x: outputs(layout, params, x))(state.x)
    e0 = jax.vmap(sync_error)(y0, b.valid)
    size0 = jax.vmap(state_size)(state)
    Sp = b.valid.shape[0]
    buf = jnp.zeros((Sp, layout.n_agents, layout.buffer_len, width), fdt)   # agent-major
    # t = 0 is a violation unless e(0) < tol e(0) (tol > 1): then t_sync may be 0
    last_bad = jnp.zeros(Sp, jnp.int32) if b.tol is None else \
        jnp.where(e0 >= b.tol * e0, 0, -1).astype(jnp.int32)
    return Carry(state=state, buf=buf, n=jnp.zeros((), jnp.int32),
                 last_bad=last_bad, div=jnp.zeros(Sp, bool), e0=e0, size0=size0)


def tracked(vstep, layout: Layout, params: Params, b: BatchArrays, threshold):
    """``vstep`` (one step of the batch, :meth:`~jaxsync.sim.steps.Step.batched`) with
    t_sync's running update at the step's resolution: ``(state, buf, n, last_bad) ->
    (state, buf, last_bad)``, last_bad set to n + 1 for the samples whose sync error at
    t_{n+1} is at least ``threshold`` (S,), tol e(0) (a NaN error never is)."""
    vout = jax.vmap(lambda x: outputs(layout, params, x))
    verr = jax.vmap(sync_error)

    def step(state, buf, n, last_bad):
        state, buf = vstep(b, state, buf, n)
        e = verr(vout(state.x), b.valid)
        return state, buf, jnp.where(e >= threshold, n + 1, last_bad)

    return step


def scan_outputs(vstep, layout: Layout, stride: int, n_out: int, record_y: bool,
                 params: Params, b: BatchArrays, carry: Carry) -> Advanced:
    """Advance every sample by n_out * stride steps of ``vstep`` (one step of the batch,
    :meth:`~jaxsync.sim.steps.Step.batched`), recording every stride steps.

    The step counter n is shared by the batch (it is not vmapped), so the ring-buffer
    writes are in-place dynamic-update-slices rather than batched scatters. After each
    output a sample whose state is not finite, or beyond GROWTH times its initial size
    (or 1), is flagged diverged and frozen at zero; its sync error is NaN from there.
    t_sync's last violation is updated after every step (:func:`tracked`).
    """
    vout = jax.vmap(lambda x: outputs(layout, params, x))
    verr = jax.vmap(sync_error)
    tstep = tracked(vstep, layout, params, b, b.tol * carry.e0)

    def one_step(c, _):
        state, buf, n, last = c
        state, buf, last = tstep(state, buf, n, last)
        return (state, buf, n + 1, last), None

    def jax_steps(state, buf, n, last):
        (state, buf, _, last), _ = jax.lax.scan(one_step, (state, buf, n, last), None,
                                                length=stride)
        return state, buf, last

    def one_out(c: Carry, _):
        state, buf, last_bad = jax_steps(c.state, c.buf, c.n, c.last_bad)
        n = c.n + stride
        size = jax.vmap(state_size)(state)
        div = c.div | ~jnp.isfinite(size) | (size > GROWTH * jnp.maximum(c.size0, 1.0))
        # a diverged sample is frozen at zero so it stays finite; its flag tells
        freeze = lambda s: jnp.where(div.reshape((-1,) + (1,) * (s.ndim - 1)),  # noqa: E731
                                     jnp.zeros_like(s), s)
        state = jax.tree_util.tree_map(freeze, state)
        buf = jax.tree_util.tree_map(freeze, buf)
        y = vout(state.x)
        e = jnp.where(div, jnp.nan, verr(y, b.valid))
        out = Carry(state=state, buf=buf, n=n, last_bad=last_bad, div=div, e0=c.e0,
                    size0=c.size0)
        return out, Outputs(e=e, y=kept_outputs(y, record_y))

    carry, rec = jax.lax.scan(one_out, carry, None, length=n_out)
    # outputs come time-major from the scan: make them sample-major
    return Advanced(carry=carry, out=jax.tree_util.tree_map(lambda r: jnp.swapaxes(r, 0, 1),
                                                            rec))


def kept_outputs(y, record_y, axis: int = 1):
    """The recorded part of the outputs ``y`` (agent slots on ``axis``): all of them
    (``record_y`` True), none (False: None), or the slots of the tuple ``record_y`` (a
    subset of a large network, batch.run_batch)."""
    if not record_y:
        return None
    if isinstance(record_y, tuple):
        return jnp.take(y, np.asarray(record_y), axis=axis)
    return y


def chunk(layout: Layout, stride: int, n_out: int, record_y: bool, h: float,
          params: Params, b: BatchArrays, carry: Carry, step, tables=None) -> Advanced:
    """One chunk of ``n_out`` outputs by ``step`` (a :class:`~jaxsync.sim.steps.Step`;
    ``tables``: its own device data, :meth:`~jaxsync.sim.steps.Step.tables`)."""
    TRACE_COUNT["chunk"] += 1
    return step.chunk(layout, stride, n_out, record_y, h, params, b, carry, tables)


@partial(jax.jit, static_argnums=(0, 1, 2, 3, 4, 8))
def _run_chunk(layout, stride, n_out, record_y, h, params, batch, carry, step, tables=None):
    return chunk(layout, stride, n_out, record_y, h, params, batch, carry, step, tables)
