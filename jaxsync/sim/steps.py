"""What advances the network one step, in the spirit of diffrax's ``AbstractSolver``: one
small interface, :class:`Step`, and its three implementations.

* :class:`RK4`: classical RK4 on `pscp-con` and the compensated agents, with the delayed
  inputs from the Hermite history (integrate.rk4_step; docs/math.md section 7);
* :class:`DiscreteRecursion`: the exact recursion `pscp3` with integer delays
  (integrate.discrete_step);
* :class:`CompiledRK4`: the same RK4 step for n >= 2 in the compiled CPU kernel
  (kernel.kernel_outputs), steps 0 and 1 (the first-step treatments) by :class:`RK4`.

A step is a frozen dataclass of plain values, so it is a static argument of the chunk
program (scan._run_chunk): its ``repr`` is part of the compiled program's key
(programs.py). Its methods are pure functions of named state: :meth:`Step.init` the
scan's initial :class:`~jaxsync.sim.scan.Carry`, :meth:`Step.step` one step of one sample
(:class:`~jaxsync.sim.integrate.Stepped`), :meth:`Step.chunk` a chunk of outputs of the
batch (:class:`~jaxsync.sim.scan.Advanced`). The scan calls :meth:`Step.chunk` and never
asks which step it holds; the choice is made once, where run_batch picks its backend
(batch._backend) or, for the JAX step of a time domain, by :func:`jax_step`.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass
from typing import Any, ClassVar

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, PartitionSpec

from ..models.time import Time, check_time
from . import kernel, programs
from .integrate import Stepped, discrete_step, rk4_step
from .pack import BatchArrays, Graph, Layout, Params
from .scan import (GROWTH, Advanced, Carry, Outputs, initial_carry, kept_outputs,
                   scan_outputs, tracked)
from .schedules import at_step, graph_index, stage_delays, step_breaks


class Step(abc.ABC):
    """One step of the network, and the chunk of outputs the scan runs with it."""

    #: what runs the steps n >= 2 (BatchResult.backend): "jax" or "kernel"
    backend: ClassVar[str] = "jax"
    #: XLA options of the chunk program that holds this step (programs.compiled)
    options: ClassVar[dict[str, Any] | None] = None

    @abc.abstractmethod
    def width(self, p: int, layout: Layout | None = None) -> int:
        """Columns per agent and slot of the history ring, for p protocol inputs (and the
        batch's ``layout``)."""

    @abc.abstractmethod
    def step(self, layout: Layout, params: Params, b, state, buf, n, h) -> Stepped:
        """One step t_n -> t_{n+1} of one sample (``b``: its arrays at step n)."""

    def init(self, layout: Layout, params: Params, b: BatchArrays) -> Carry:
        """The scan's :class:`~jaxsync.sim.scan.Carry` at t = 0."""
        return initial_carry(layout, params, b, self.width(params.C.shape[0], layout))

    def tables(self, delays) -> Any:
        """Host arrays (leading axis: sample) the chunk needs besides the batch, from its
        :class:`~jaxsync.sim.pack.DelayTable` (None: nothing)."""
        return None

    def batched(self, layout: Layout, params: Params, h: float):
        """:meth:`step` of every sample, the schedules looked up at step n (the step
        counter n shared by the batch): ``(b, state, buf, n) -> Stepped``."""
        def one(bb, st, bu, n):
            bb = at_step(layout, bb, n)
            return self.step(layout, params, bb, st, bu, n, h)
        return jax.vmap(one, in_axes=(0, 0, 0, None))

    def chunk(self, layout: Layout, stride: int, n_out: int, record_y: bool, h: float,
              params: Params, b: BatchArrays, carry: Carry, tables=None) -> Advanced:
        """``n_out * stride`` steps of every sample, recording every ``stride`` steps
        (scan.scan_outputs); ``tables``: :meth:`tables` on the devices."""
        return scan_outputs(self.batched(layout, params, h), layout, stride, n_out,
                            record_y, params, b, carry)


@dataclass(frozen=True)
class RK4(Step):
    """Classical RK4 on `pscp-con`, the history ring holding (v, h v') (Hermite), and
    h v'(t^-) too where the layout ``jumps`` (v' may jump on the grid)."""

    def width(self, p: int, layout: Layout | None = None) -> int:
        return 3 * p if layout is not None and layout.jumps else 2 * p

    def step(self, layout, params, b, state, buf, n, h) -> Stepped:
        return rk4_step(layout, params, b, state, buf, n, h)


@dataclass(frozen=True)
class DiscreteRecursion(Step):
    """The exact recursion `pscp3` (t -> t + 1; h is 1), the history ring holding v."""

    def width(self, p: int, layout: Layout | None = None) -> int:
        return p

    def step(self, layout, params, b, state, buf, n, h) -> Stepped:
        return discrete_step(layout, params, b, state, buf, n)


#: the JAX step of each time domain
JAX_STEPS: dict[Time, Step] = {Time.CONTINUOUS: RK4(), Time.DISCRETE: DiscreteRecursion()}


def jax_step(time) -> Step:
    """The JAX step of the time domain ``time`` (a :class:`~jaxsync.models.time.Time` or
    its value): :class:`RK4` or :class:`DiscreteRecursion`."""
    return JAX_STEPS[check_time(time)]


def _kernel_outputs(kc: kernel.KernelCall, ins: kernel.KernelInputs, n_out: int, h: float,
                    record_y: bool, p: int) -> kernel.KernelOut:
    """``n_out`` outputs of ``ins.steps`` steps each from step ``ins.n`` by the compiled
    kernel (kernel.kernel_outputs), each device running its own shard of the batch
    (``shard_map``: XLA cannot partition a foreign call)."""
    def f(ins):
        return kernel.kernel_outputs(kc.target, ins, n_out, h, record_y, p, kc.plan)

    if kc.n_dev <= 1:
        return f(ins)
    mesh = Mesh(np.array(jax.devices()[:kc.n_dev]), ("batch",))
    P, R = PartitionSpec("batch"), PartitionSpec()
    specs = kernel.KernelInputs(state=P, buf=P, n=R, steps=R, graph=P, delays=P, table=P,
                                moving=P, valid=P, K=R, thr=P, div=P, last_bad=P,
                                sync_thr=P)
    return jax.shard_map(f, mesh=mesh, in_specs=(specs,), out_specs=kernel.KernelOut(
        P, P, P, P, P, P), check_vma=False)(ins)


#: where delays or graphs move, the most entries (samples x steps x agents) of one kernel
#: call's per-step tables (memory.py counts them): a chunk's outputs go through as many
#: calls as it takes
MOVING_ENTRIES = 2 ** 20


def moving_tables(layout: Layout, b: BatchArrays, n0, count: int) -> kernel.MovingTable:
    """The kernel's per-step tables of ``count`` (static) steps from step ``n0`` of every
    sample where delays or graphs move (kernel.MovingTable): what the JAX step reads at
    each step (schedules.at_step), the delays of each RK4 stage by the delay law's own
    ``steps`` (schedules.stage_delays; the kernel makes their history look-up as
    pack.stage_lookup does), the breaks (schedules.step_breaks) and the schedule's graph
    (schedules.graph_index), so the kernel runs no second copy of a law or a schedule."""
    ns = n0 + jnp.arange(count, dtype=jnp.asarray(n0).dtype)
    fdt = b.delays.u.dtype

    def one(bb, n):
        r = stage_delays(layout.laws, bb.variation, n, fdt) if layout.varying else \
            jnp.zeros((bb.valid.shape[0], 0), fdt)
        brk = step_breaks(layout, bb, n).astype(jnp.int32) << 2 if layout.jumps else \
            jnp.zeros((0,), jnp.int32)
        g = graph_index(bb.schedule, n) if layout.switching else jnp.zeros((), jnp.int32)
        return r, brk, jnp.asarray(g, jnp.int32)

    r, flag, g = jax.vmap(jax.vmap(one, in_axes=(None, 0)), in_axes=(0, None))(b, ns)
    S = b.valid.shape[0]
    if not layout.varying:           # the packed tables hold: none per step
        r = jnp.zeros((S, 0, b.valid.shape[1], 3), fdt)
    if not layout.jumps:
        flag = jnp.zeros((S, 0, b.valid.shape[1]), jnp.int32)
    vary = jnp.zeros((S,), jnp.int32)
    if layout.varying:
        vary = vary | b.variation.varies.astype(jnp.int32)
    if layout.jumps:
        vary = vary | (b.kinks.astype(jnp.int32) << 1)
    return kernel.MovingTable(graph=g, r=r, flag=flag, vary=vary)


def _still(b: BatchArrays) -> kernel.MovingTable:
    """The per-step tables of a batch where nothing moves: none (Tv = 0)."""
    S, N = b.valid.shape
    z = jnp.zeros
    return kernel.MovingTable(graph=z((S, 0), jnp.int32), r=z((S, 0, N, 3), b.delays.u.dtype),
                              flag=z((S, 0, N), jnp.int32), vary=z((S,), jnp.int32))


@dataclass(frozen=True)
class CompiledRK4(RK4):
    """:class:`RK4` with the steps n >= 2 in the compiled kernel ``call`` (continuous
    time, CPU; kernel.supports): the same results as the JAX step's to rounding
    (tests/test_kernel.py)."""

    call: kernel.KernelCall

    backend: ClassVar[str] = "kernel"
    options: ClassVar[dict[str, Any] | None] = programs.KERNEL_OPTIONS

    def tables(self, delays) -> kernel.KernelTable:
        return kernel.tables(delays)

    def chunk(self, layout, stride, n_out, record_y, h, params: Params, b: BatchArrays,
              carry: Carry, tables: kernel.KernelTable | None = None) -> Advanced:
        """The outputs whose steps include steps 0 or 1 (the first-step treatments, in
        JAX) one at a time, then every other output of the chunk in one kernel call, which
        also does the per-output work (divergence test and freeze, y, sync error) and
        t_sync's running last violation after every step, as scan.tracked does for the JAX
        steps (``tables``: :meth:`tables` on the devices). Where delays or graphs move,
        each call also reads the per-step tables of its steps (:func:`moving_tables`), a
        call at most MOVING_ENTRIES of them (a scan over groups of outputs)."""
        sync_thr = b.tol * carry.e0
        tstep = tracked(self.batched(layout, params, h), layout, params, b, sync_thr)
        state, buf, n, div = carry.state, carry.buf, carry.n, carry.div
        last_bad = carry.last_bad
        thr = GROWTH * jnp.maximum(carry.size0, 1.0)
        p = params.C.shape[0]
        es, ys = [], []

        moving = layout.varying or layout.switching or layout.jumps
        graph = b.schedule.graphs if layout.switching else \
            Graph(*(a[:, None] for a in b.graph))           # (S, G, ...): G graphs

        def call(state, buf, n, k_out, steps, div, last_bad):
            mv = moving_tables(layout, b, n, k_out * stride) if moving else _still(b)
            ins = kernel.KernelInputs(state=state, buf=buf, n=n, steps=steps, graph=graph,
                                      delays=b.delays, table=tables, moving=mv,
                                      valid=b.valid, K=params.K, thr=thr, div=div,
                                      last_bad=last_bad, sync_thr=sync_thr)
            return _kernel_outputs(self.call, ins, k_out, h, bool(record_y), p)

        m0 = min(n_out, -(-2 // stride))        # outputs that may hold step 0 or 1
        for _ in range(m0):
            k = jnp.clip(2 - n, 0, stride)
            # the step counter in the loop's carry: a body closing over this output's n
            # would be one function for every output, and JAX reuses a body's trace
            state, buf, last_bad, _ = jax.lax.fori_loop(
                0, k, lambda j, c: (*tstep(c[0], c[1], c[3] + j, c[2]), c[3]),
                (state, buf, last_bad, n))
            state, buf, e, y, div, last_bad = call(state, buf, n + k, 1, stride - k, div,
                                                   last_bad)
            n = n + stride
            es.append(e)
            ys.append(y)
        rest = n_out - m0
        per = rest
        if moving:
            per = max(1, min(rest, MOVING_ENTRIES // max(1, b.valid.size * stride)))
        groups, tail = divmod(rest, per) if rest > 0 else (0, 0)
        if groups > 1:
            def body(c, _):
                state, buf, e, y, div, last_bad = call(c[0], c[1], c[2], per, stride, c[3],
                                                       c[4])
                return (state, buf, c[2] + per * stride, div, last_bad), (e, y)
            (state, buf, n, div, last_bad), (E, Y) = jax.lax.scan(
                body, (state, buf, n, div, last_bad), None, length=groups)
            S = E.shape[1]
            es.append(jnp.moveaxis(E, 0, 1).reshape(S, groups * per))
            ys.append(jnp.moveaxis(Y, 0, 1).reshape(S, groups * Y.shape[2], *Y.shape[3:]))
        for k_out in ([per] if groups == 1 else []) + ([tail] if tail else []):
            state, buf, e, y, div, last_bad = call(state, buf, n, k_out, stride, div,
                                                   last_bad)
            n = n + k_out * stride
            es.append(e)
            ys.append(y)
        e = jnp.concatenate(es, axis=1)
        rec = Outputs(e=e, y=kept_outputs(jnp.concatenate(ys, axis=1), record_y, axis=2)
                      if record_y else None)
        return Advanced(carry=carry._replace(state=state, buf=buf, n=n, last_bad=last_bad,
                                             div=div), out=rec)
