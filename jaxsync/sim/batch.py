"""Batched simulation: one jitted ``lax.scan`` per layout, ``vmap`` over samples, the batch
axis sharded over ``jax.devices()``, long horizons in equal time chunks.

The compiled chunk depends only on the :class:`~jaxsync.sim.network.Layout` (shapes) and
the chunk length, so a second batch with the same shapes reuses it (tests/test_sim.py
checks that nothing is traced twice). Across hosts the same code runs after
``jax.distributed.initialize()``: ``jax.devices()`` then lists every host's devices and
the batch is sharded over all of them.
"""

from __future__ import annotations

import logging
import sys
import time as _time
from dataclasses import dataclass
from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from ..cache import apply_jax_options
from ..errors import KernelBuildError
from . import kernel, programs
from .integrate import StepState, Stepped, discrete_step, outputs, rk4_step
from .schedules import at_step
from .metrics import state_size, sync_error
from .network import BatchArrays, Layout, Packed, Params

jax.config.update("jax_enable_x64", True)
apply_jax_options()     # the compilation cache, if asked for before JAX was imported

log = logging.getLogger(__name__)

#: a state beyond GROWTH times its initial size (or 1) counts as diverged
GROWTH = 1e8

TRACE_COUNT = {"chunk": 0}   # incremented at trace time only (recompilation test)


@dataclass(frozen=True, eq=False)
class BatchResult:
    """NumPy results of a batch (leading axis: sample)."""

    t: np.ndarray                 # (K,) output times, t = 0 included
    sync_error: np.ndarray        # (S, K)
    y: np.ndarray | None          # (S, K, N_max, p) in each sample's agent order (padded)
    t_sync: np.ndarray            # (S,) NaN where never
    diverged: np.ndarray          # (S,) bool
    t_diverged: np.ndarray        # (S,) first output time with NaN sync error (NaN: never)
    sync_error_initial: np.ndarray
    sync_error_final: np.ndarray
    n_agents: list
    wall: float                   # seconds spent stepping (the compiled chunks' calls)
    steps: int
    compile: float = 0.0          # seconds spent tracing and compiling (or loading) them
    backend: str = "jax"          # what ran the steps n >= 2: "kernel" or "jax"
    backend_reason: str = ""      # why (kernel.supports, or why the kernel did not build)


class Carry(NamedTuple):
    """The scan carry of a batch (leading axis: sample, but the shared step counter n)."""

    state: StepState              # at t_n
    buf: Any                      # (S, N, L, w) history ring: (v, h v') continuous, v discrete
    n: Any                        # () int32: the next step
    last_bad: Any                 # (S,) int32: last output index with e >= tol e(0)
    div: Any                      # (S,) bool: diverged (state frozen at zero)
    e0: Any                       # (S,) sync error at t = 0
    size0: Any                    # (S,) largest state entry at t = 0


class Outputs(NamedTuple):
    """What a chunk records at each output (leading axes: sample, output): the sync error
    e and, where recorded, the outputs y (else None)."""

    e: Any
    y: Any = None


class Advanced(NamedTuple):
    """A chunk's result (:func:`advance`): the carry after it and its recorded outputs."""

    carry: Carry
    out: Outputs


class Prepared(NamedTuple):
    """A packed batch on the devices (:func:`prepare`): shared parameters, the batch's
    arrays and the initial carry."""

    params: Params
    batch: BatchArrays
    carry: Carry


def _initial_state(b: BatchArrays, dtype) -> StepState:
    return StepState(x=tuple(jnp.asarray(x, dtype) for x in b.x0),
                     xhat=jnp.asarray(b.xhat0, dtype), chi=jnp.asarray(b.chi0, dtype))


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
                                valid=P, K=R, thr=P, div=P)
    return jax.shard_map(f, mesh=mesh, in_specs=(specs,), out_specs=kernel.KernelOut(
        P, P, P, P, P), check_vma=False)(ins)


def _chunk(layout: Layout, stride: int, n_out: int, record_y: bool, h: float,
           params: Params, b: BatchArrays, carry: Carry,
           kc: kernel.KernelCall | None = None, ktab: kernel.KernelTable | None = None):
    """Advance every sample by n_out * stride steps, recording every stride steps.

    The step counter n is shared by the batch (it is not vmapped), so the ring-buffer
    writes are in-place dynamic-update-slices rather than batched scatters. With a
    compiled kernel ``kc`` (continuous time; ``ktab`` its tables), steps 0 and 1 run in
    JAX and every later step in the kernel (:func:`_kernel_chunk`).
    """
    TRACE_COUNT["chunk"] += 1
    discrete = layout.time == "discrete"

    def step1(bb, st, bu, n):
        bb = at_step(layout, bb, n)
        if discrete:
            return discrete_step(layout, params, bb, st, bu, n)
        return rk4_step(layout, params, bb, st, bu, n, h)

    vstep = jax.vmap(step1, in_axes=(0, 0, 0, None))
    vout = jax.vmap(lambda x: outputs(layout, params, x))
    verr = jax.vmap(sync_error)

    def one_step(c, _):
        state, buf, n = c
        state, buf = vstep(b, state, buf, n)
        return (state, buf, n + 1), None

    def jax_steps(state, buf, n):
        (state, buf, _), _ = jax.lax.scan(one_step, (state, buf, n), None, length=stride)
        return state, buf

    def one_out(c: Carry, _):
        state, buf = jax_steps(c.state, c.buf, c.n)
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
        # t_sync is decided on the output grid (the contract's "first output time")
        last_bad = jnp.where(e >= b.tol * c.e0, n // stride, c.last_bad)
        out = Carry(state=state, buf=buf, n=n, last_bad=last_bad, div=div, e0=c.e0,
                    size0=c.size0)
        return out, Outputs(e=e, y=y if record_y else None)

    if kc is not None and not discrete:
        return _kernel_chunk(stride, n_out, record_y, h, params, b, carry, kc, ktab, vstep)
    carry, rec = jax.lax.scan(one_out, carry, None, length=n_out)
    # outputs come time-major from the scan: make them sample-major
    return Advanced(carry=carry, out=jax.tree_util.tree_map(lambda r: jnp.swapaxes(r, 0, 1),
                                                            rec))


def _kernel_chunk(stride, n_out, record_y, h, params: Params, b: BatchArrays, carry: Carry,
                  kc: kernel.KernelCall, ktab: kernel.KernelTable, vstep):
    """_chunk with the compiled kernel: the outputs whose steps include steps 0 or 1 (the
    first-step treatments, in JAX) one at a time, then every other output of the chunk in
    one kernel call, which also does the per-output work (divergence test and freeze, y,
    sync error); only t_sync's bookkeeping stays here. The same results as the JAX step's
    path to rounding (tests/test_kernel.py)."""
    state, buf, n, div = carry.state, carry.buf, carry.n, carry.div
    thr = GROWTH * jnp.maximum(carry.size0, 1.0)
    p = params.C.shape[0]
    n_first = n
    es, ys = [], []

    def call(state, buf, n, k_out, steps, div):
        ins = kernel.KernelInputs(state=state, buf=buf, n=n, steps=steps, graph=b.graph,
                                  delays=b.delays, table=ktab, valid=b.valid, K=params.K,
                                  thr=thr, div=div)
        return _kernel_outputs(kc, ins, k_out, h, record_y, p)

    m0 = min(n_out, -(-2 // stride))        # outputs that may hold step 0 or 1
    for _ in range(m0):
        k = jnp.clip(2 - n, 0, stride)
        state, buf = jax.lax.fori_loop(
            0, k, lambda j, sb: vstep(b, sb.state, sb.buf, n + j), Stepped(state, buf))
        state, buf, e, y, div = call(state, buf, n + k, 1, stride - k, div)
        n = n + stride
        es.append(e)
        ys.append(y)
    if n_out > m0:
        state, buf, e, y, div = call(state, buf, n, n_out - m0, stride, div)
        n = n + (n_out - m0) * stride
        es.append(e)
        ys.append(y)
    e = jnp.concatenate(es, axis=1)
    # t_sync's last violation, as one_out's running update: the latest output index with
    # e >= tol e(0) (NaN, once diverged, never is)
    idx = (n_first + stride * jnp.arange(1, n_out + 1, dtype=n.dtype)) // stride
    hit = e >= (b.tol * carry.e0)[:, None]
    last_bad = jnp.maximum(carry.last_bad, jnp.max(jnp.where(hit, idx[None, :], -1), axis=1))
    rec = Outputs(e=e, y=jnp.concatenate(ys, axis=1) if record_y else None)
    return Advanced(carry=carry._replace(state=state, buf=buf, n=n, last_bad=last_bad,
                                         div=div), out=rec)


@partial(jax.jit, static_argnums=(0, 1, 2, 3, 4, 8))
def _run_chunk(layout, stride, n_out, record_y, h, params, batch, carry, kc=None, ktab=None):
    return _chunk(layout, stride, n_out, record_y, h, params, batch, carry, kc, ktab)


def divisor_stride(n_steps: int, points: int) -> int:
    """Largest stride <= n_steps / (points - 1) dividing n_steps (>= 1)."""
    target = max(1, n_steps // max(1, points - 1))
    for s in range(target, 0, -1):
        if n_steps % s == 0:
            return s
    return 1


def _shard(tree, n_dev: int):
    if n_dev <= 1:
        return tree
    mesh = Mesh(np.array(jax.devices()), ("batch",))
    sh = NamedSharding(mesh, PartitionSpec("batch"))
    rep = NamedSharding(mesh, PartitionSpec())   # scalars (the shared step counter)
    return jax.tree_util.tree_map(lambda a: jax.device_put(a, sh if a.ndim else rep), tree)


def n_devices(S: int, shard: bool = True) -> int:
    """Devices a batch of S samples is sharded over: all of ``jax.devices()`` (the batch is
    padded to a multiple of their number), but one for a single sample (padding it would
    only repeat it)."""
    return len(jax.devices()) if shard and S > 1 else 1


def _device_arrays(tree, S: int, n_dev: int, fdt):
    """NumPy arrays with a leading sample axis (S) on the device: floats as ``fdt``, the
    batch padded to a multiple of ``n_dev`` by repeating the last sample."""
    pad = (-S) % n_dev

    def cast(a):
        a = np.asarray(a)
        if a.dtype.kind == "f":
            a = a.astype(fdt)
        if pad:
            a = np.concatenate([a, np.repeat(a[-1:], pad, axis=0)], axis=0)
        return jax.device_put(a)   # a plain copy (jnp.asarray compiles a conversion per shape)

    return jax.tree_util.tree_map(cast, tree)


def _float_dtype(dtype: str):
    if dtype not in DTYPES:
        from ..errors import ScenarioError
        raise ScenarioError(f"dtype = {dtype!r} is not supported; use 'float64' or 'float32'")
    return jnp.float64 if dtype == "float64" else jnp.float32


def prepare(packed: Packed, tol: float = 1e-3, dtype: str = "float64", shard: bool = True
            ) -> Prepared:
    """Device arrays (:class:`Prepared`: params, batch, carry) for :func:`advance` (the
    batch padded to a multiple of the device count and sharded over the devices)."""
    layout = packed.layout
    fdt = _float_dtype(dtype)
    S = len(packed.n_agents)
    n_dev = n_devices(S, shard)
    params = jax.tree_util.tree_map(lambda a: jax.device_put(np.asarray(a, fdt)),
                                    packed.params)
    b = _device_arrays(packed.batch._replace(tol=np.full(S, tol)), S, n_dev, fdt)
    init = programs.compiled(_init_carry_jit, (layout, params, b), static=(0,))
    b, carry = _shard(init(params, b), n_dev)
    return Prepared(params=params, batch=b, carry=carry)


def init_carry(layout: Layout, params: Params, b: BatchArrays) -> tuple[BatchArrays, Carry]:
    """Initial scan :class:`Carry` of a packed batch ``b``: a pure function, so it can be
    differentiated (through ``b.x0``, ...) and traced."""
    fdt = b.xhat0.dtype
    state = _initial_state(b, fdt)
    y0 = jax.vmap(lambda x: outputs(layout, params, x))(state.x)
    e0 = jax.vmap(sync_error)(y0, b.valid)
    size0 = jax.vmap(state_size)(state)
    Sp = b.valid.shape[0]
    p = params.C.shape[0]
    width = p if layout.time == "discrete" else 2 * p   # v, and h v' (Hermite history)
    buf = jnp.zeros((Sp, layout.n_agents, layout.buffer_len, width), fdt)   # agent-major
    carry = Carry(state=state, buf=buf, n=jnp.zeros((), jnp.int32),
                  last_bad=jnp.zeros(Sp, jnp.int32), div=jnp.zeros(Sp, bool), e0=e0,
                  size0=size0)
    return b, carry


# init_carry as one compiled program: run op by op it traced and compiled some forty small
# programs (about 0.8 s of a whole ``jaxsync simulate``); the persistent compilation cache
# then keeps the one program between processes
_init_carry_jit = jax.jit(init_carry, static_argnums=0)


@partial(jax.jit, static_argnums=0)
def _outputs0(layout: Layout, params: Params, x):
    """y of every sample at t = 0 (one compiled program, as _init_carry_jit)."""
    return jax.vmap(lambda xs: outputs(layout, params, xs))(x)


def advance(layout: Layout, stride: int, n_out: int, h: float, params: Params,
            b: BatchArrays, carry: Carry, record_y: bool = False) -> Advanced:
    """Pure (un-jitted) ``n_out * stride`` steps of every sample by the JAX step,
    recording the sync error (and y) every ``stride`` steps: :class:`Advanced`, its
    ``out.e`` of shape (S, n_out). Safe to differentiate with ``jax.jvp`` / ``jax.jacfwd`` (e.g.
    through ``params.K``): the compiled kernel has no derivative (kernel.supports)."""
    return _chunk(layout, stride, n_out, record_y, h, params, b, carry)


def _backend(packed: Packed, kernel_mode: str | None, S: int, n_dev: int,
             kernel_threads: int | None, dtype: str = "float64"
             ) -> tuple[kernel.KernelCall | None, str]:
    """What runs this batch's steps n >= 2: the compiled kernel's call (its FFI target
    and thread plan), or None for the JAX step; and why (kernel.supports, or why the
    kernel did not build), also a debug log line."""
    m = kernel.mode(kernel_mode)
    req = kernel.Request(time=packed.layout.time, platform=jax.default_backend(), mode=m)
    ok, reason = kernel.supports(packed.layout, packed.params, req)
    if m == "c" and req.time == "continuous" and req.platform != "cpu":
        raise ValueError("kernel_mode='c': the compiled kernel runs on CPU devices only")
    kc = None
    if ok:
        try:
            target = kernel.build(packed.params, dtype)
        except KernelBuildError as e:
            if m == "c":
                raise
            kernel.warn_unavailable(e)
            target, reason = None, str(e)
        if target is not None:
            plan = kernel.plan(-(-S // n_dev), packed.layout.n_agents,
                               kernel.threads(n_dev, kernel_threads))
            kc = kernel.KernelCall(target=target, n_dev=n_dev, plan=plan)
    log.debug("run_batch: steps n >= 2 by the %s (%s)",
              "compiled kernel" if kc else "JAX step", reason)
    return kc, reason


DTYPES = ("float64", "float32")


def check_run(packed: Packed, T: float, dt: float | None, tol: float, points: int,
              dtype: str, chunk_outputs: int) -> tuple[float, int]:
    """Validate a :func:`run_batch` request before anything is compiled; return the step h
    and the number of steps. The delay tables of ``packed`` are for its own step, so any
    other ``dt`` is refused (it would silently simulate other delays); T must be a whole
    number of steps (the scan runs whole steps)."""
    from ..errors import ScenarioError
    from ..models import whole_steps
    from .network import _positive
    if not isinstance(packed, Packed):
        raise ScenarioError(f"run_batch: got {type(packed).__name__}; give pack([...], dt)")
    discrete = packed.layout.time == "discrete"
    T = _positive("run_batch: T", T)
    if dt is not None:
        dt = _positive("run_batch: dt", dt)
    if discrete:
        h = 1.0
    else:
        h = packed.dt if dt is None else dt
        if h is None:
            raise ScenarioError("run_batch: the batch does not record its step; give dt")
        if packed.dt is not None and abs(h - packed.dt) > 1e-12 * packed.dt:
            raise ScenarioError(f"run_batch: dt = {h:g} but the batch was packed for dt = "
                                f"{packed.dt:g} (its delay tables are in those steps); "
                                f"pack it again with pack(models, {h:g}) or leave dt out")
    n_steps = whole_steps(T, h)
    if n_steps is None:
        raise ScenarioError(f"run_batch: T = {T:g} is not a whole number of steps "
                            f"{h:g} (T / dt = {T / h:.6g}); give T a multiple of the step")
    _positive("run_batch: tol", tol)
    for name, v, lo in (("points", points, 2), ("chunk_outputs", chunk_outputs, 1)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
            raise ScenarioError(f"run_batch: {name} = {v!r} is not an integer >= {lo}")
    if dtype not in DTYPES:
        raise ScenarioError(f"run_batch: dtype = {dtype!r} is not supported; use "
                            f"'float64' or 'float32'")
    return h, n_steps


def _put_outputs(y: np.ndarray, k0: int, block: np.ndarray, packed: Packed) -> None:
    """Outputs ``block`` (S_padded, k, slots, p), in slot order, into ``y[:, k0:k0 + k]``
    in each sample's own agent order (padded agents stay NaN)."""
    k = block.shape[1]
    for s, (n, order) in enumerate(zip(packed.n_agents, packed.order)):
        y[s, k0:k0 + k, :n] = block[s][:, order]


def run_batch(packed: Packed, T: float, dt: float | None = None, tol: float = 1e-3,
              points: int = 1001, record_y: bool = True, dtype: str = "float64",
              chunk_outputs: int = 200, progress: bool = False, shard: bool = True,
              label: str = "simulate", kernel_mode: str | None = None,
              kernel_threads: int | None = None) -> BatchResult:
    """Simulate every sample of ``packed`` over [0, T] in one compiled program per chunk.

    ``kernel_mode`` (default: ``$JAXSYNC_KERNEL``, else ``auto``): ``auto`` runs the
    continuous-time steps n >= 2 in the compiled CPU kernel (kernel.py) where it builds,
    ``jax`` never, ``c`` always (an error where it cannot be built). ``kernel_threads``
    (default: ``$JAXSYNC_THREADS``, else the CPU cores over the devices the batch is
    sharded on): the threads each kernel call uses, over samples, or over one sample's
    agents where there are fewer samples than threads (kernel.plan). What ran, and why, is
    ``BatchResult.backend`` and ``backend_reason`` (and a debug line of the
    ``jaxsync.sim.batch`` logger). ``dt`` defaults to the step ``packed`` was packed for;
    another one is refused."""
    h, n_steps = check_run(packed, T, dt, tol, points, dtype, chunk_outputs)
    layout = packed.layout
    S = len(packed.n_agents)
    stride = divisor_stride(n_steps, points)
    K = n_steps // stride                       # outputs after t = 0
    per = max(d for d in range(1, min(K, max(1, chunk_outputs)) + 1) if K % d == 0)
    n_chunks = K // per
    params, b, carry = prepare(packed, tol=tol, dtype=dtype, shard=shard)
    n_dev = n_devices(S, shard)
    kc, reason = _backend(packed, kernel_mode, S, n_dev, kernel_threads, dtype)
    ktab = None
    if kc is not None:
        ktab = _shard(_device_arrays(kernel.tables(packed.batch.delays), S, n_dev,
                                     _float_dtype(dtype)), n_dev)
    p = params.C.shape[0]
    e0 = carry.e0
    y0 = programs.compiled(_outputs0, (layout, params, carry.state.x), static=(0,))(
        params, carry.state.x)
    es = [np.asarray(e0)[:, None]]
    # y is written chunk by chunk into its final array, in each sample's agent order (no
    # list of chunks, no concatenated copy: the host holds the outputs once)
    y = None
    if record_y:
        y0 = np.asarray(y0)
        y = np.full((S, K + 1, max(packed.n_agents), p), np.nan, y0.dtype)
        _put_outputs(y, 0, y0[:, None], packed)
    # The chunk program is compiled (or found: in this process, jaxsync's program cache
    # or JAX's persistent cache; programs.py) before the first chunk, so the progress
    # line's rate and ``wall`` count the stepping only.
    t0 = _time.perf_counter()
    if progress:
        print(f"\r{label}: compiling", end="", file=sys.stderr, flush=True)
    chunk = programs.compiled(_run_chunk, (layout, stride, per, record_y, h, params, b,
                                           carry, kc, ktab), static=(0, 1, 2, 3, 4, 8),
                              options=None if kc is None else programs.KERNEL_OPTIONS)
    compile_s = _time.perf_counter() - t0
    wall = 0.0
    done = 0
    for c in range(n_chunks):
        t0 = _time.perf_counter()
        carry, rec = chunk(params, b, carry, ktab)   # an Advanced
        jax.block_until_ready(carry)
        wall += _time.perf_counter() - t0
        es.append(np.asarray(rec.e))
        if record_y:
            _put_outputs(y, 1 + done, np.asarray(rec.y), packed)
        done += per
        if progress:
            rate = S * layout.n_agents * min(done, K) * stride / max(wall, 1e-9)
            print(f"\r{label}: chunk {c + 1}/{n_chunks}, t = {min(done, K) * stride * h:.6g}"
                  f" of {n_steps * h:.6g}, {rate:.3g} agent-steps/s (compiled in "
                  f"{compile_s:.2g} s)", end="", file=sys.stderr, flush=True)
    if progress:
        print(file=sys.stderr)
    e = np.concatenate(es, axis=1)[:S]
    div = np.asarray(carry.div)[:S]
    last_bad = np.asarray(carry.last_bad)[:S]       # last output index with e >= tol * e(0)
    e0 = e[:, 0]
    t_sync = np.where(last_bad < K, (last_bad + 1) * stride * h, np.nan)
    t_sync = np.where(e0 == 0, 0.0, t_sync)
    t_sync = np.where(div, np.nan, t_sync)
    t = np.arange(K + 1) * stride * h
    # a diverged sample's state is frozen at zero inside the run (so it stays finite); from
    # the first output at which that shows (its sync error is NaN) its y is NaN too, so
    # that nothing recomputed from y can look synchronised
    dead = np.isnan(e)
    t_div = np.where(dead.any(axis=1), t[np.argmax(dead, axis=1)], np.nan)
    if y is not None:
        y[dead] = np.nan
    return BatchResult(t=t, sync_error=e, y=y, t_sync=t_sync, diverged=div, t_diverged=t_div,
                       sync_error_initial=e[:, 0], sync_error_final=e[:, -1],
                       n_agents=list(packed.n_agents), wall=wall, steps=n_steps,
                       compile=compile_s, backend="kernel" if kc else "jax",
                       backend_reason=reason)
