"""Batched simulation: one jitted ``lax.scan`` per layout, ``vmap`` over samples, the batch
axis sharded over ``jax.devices()``, long horizons in equal time chunks.

The compiled chunk depends only on the :class:`~jaxsync.sim.network.Layout` (shapes) and
the chunk length, so a second batch with the same shapes reuses it (tests/test_sim.py
checks that nothing is traced twice). Across hosts the same code runs after
``jax.distributed.initialize()``: ``jax.devices()`` then lists every host's devices and
the batch is sharded over all of them.
"""

from __future__ import annotations

import sys
import time as _time
from dataclasses import dataclass
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from . import kernel
from .integrate import discrete_step, outputs, rk4_step
from .metrics import state_size, sync_error
from .network import Layout, Packed

jax.config.update("jax_enable_x64", True)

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


def _init_carry(layout: Layout, b, dtype):
    state = {"x": tuple(jnp.asarray(x, dtype) for x in b["x0"]),
             "xhat": jnp.asarray(b["xhat0"], dtype), "chi": jnp.asarray(b["chi0"], dtype)}
    return state


def _kernel_outputs(target: str, n_dev: int, h: float, K, b, state, buf, n, n_out, steps,
                    thr, div, record_y, p, plan):
    """``n_out`` outputs of ``steps`` steps each from step n by the compiled kernel
    (kernel.kernel_outputs), each device running its own shard of the batch (``shard_map``:
    XLA cannot partition a foreign call)."""
    bk = {k: b[k] for k in kernel.INPUTS + ("valid",)}

    def f(bk, state, buf, n, steps, K, thr, div):
        return kernel.kernel_outputs(target, bk, state, buf, n, n_out, steps, h, K, thr, div,
                                     record_y, p, plan)

    if n_dev <= 1:
        return f(bk, state, buf, n, steps, K, thr, div)
    mesh = Mesh(np.array(jax.devices()[:n_dev]), ("batch",))
    P, R = PartitionSpec("batch"), PartitionSpec()
    return jax.shard_map(f, mesh=mesh, in_specs=(P, P, P, R, R, R, P, P),
                         out_specs=(P, P, P, P, P), check_vma=False)(
        bk, state, buf, n, steps, K, thr, div)


def _chunk(layout: Layout, stride: int, n_out: int, record_y: bool, h: float,
           params, b, carry, target: str | None = None, n_dev: int = 1,
           plan: tuple[int, int] = (1, 1)):
    """Advance every sample by n_out * stride steps, recording every stride steps.

    The step counter n is shared by the batch (it is not vmapped), so the ring-buffer
    writes are in-place dynamic-update-slices rather than batched scatters. With a
    compiled kernel ``target`` (continuous time), steps 0 and 1 run in JAX and every later
    step in the kernel (:func:`_kernel_chunk`).
    """
    TRACE_COUNT["chunk"] += 1
    discrete = layout.time == "discrete"

    def step1(bb, st, bu, n):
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

    use_kernel = target is not None and not discrete

    def one_out(c, _):
        state, buf, n, last_bad, div, e0, size0 = c
        state, buf = jax_steps(state, buf, n)
        n = n + stride
        size = jax.vmap(state_size)(state)
        div = div | ~jnp.isfinite(size) | (size > GROWTH * jnp.maximum(size0, 1.0))
        # a diverged sample is frozen at zero so it stays finite; its flag tells
        freeze = lambda s: jnp.where(div.reshape((-1,) + (1,) * (s.ndim - 1)),  # noqa: E731
                                     jnp.zeros_like(s), s)
        state = jax.tree_util.tree_map(freeze, state)
        buf = jax.tree_util.tree_map(freeze, buf)
        y = vout(state["x"])
        e = jnp.where(div, jnp.nan, verr(y, b["valid"]))
        # t_sync is decided on the output grid (the contract's "first output time")
        last_bad = jnp.where(e >= b["tol"] * e0, n // stride, last_bad)
        return (state, buf, n, last_bad, div, e0, size0), ((e, y) if record_y else (e,))

    if use_kernel:
        return _kernel_chunk(stride, n_out, record_y, h, params, b, carry, target, n_dev,
                             vstep, plan)
    carry, rec = jax.lax.scan(one_out, carry, None, length=n_out)
    # outputs come time-major from the scan: make them sample-major
    return carry, tuple(jnp.swapaxes(r, 0, 1) for r in rec)


def _kernel_chunk(stride, n_out, record_y, h, params, b, carry, target, n_dev, vstep, plan):
    """_chunk with the compiled kernel: the outputs whose steps include steps 0 or 1 (the
    first-step treatments, in JAX) one at a time, then every other output of the chunk in
    one kernel call, which also does the per-output work (divergence test and freeze, y,
    sync error); only t_sync's bookkeeping stays here. The same results as the JAX step's
    path to rounding (tests/test_kernel.py)."""
    state, buf, n, last_bad, div, e0, size0 = carry
    thr = GROWTH * jnp.maximum(size0, 1.0)
    p = params["C"].shape[0]
    n_first = n
    es, ys = [], []

    def call(state, buf, n, k_out, steps, div):
        return _kernel_outputs(target, n_dev, h, params["K"], b, state, buf, n, k_out, steps,
                               thr, div, record_y, p, plan)

    m0 = min(n_out, -(-2 // stride))        # outputs that may hold step 0 or 1
    for _ in range(m0):
        k = jnp.clip(2 - n, 0, stride)
        state, buf = jax.lax.fori_loop(
            0, k, lambda j, sb: vstep(b, sb[0], sb[1], n + j), (state, buf))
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
    hit = e >= (b["tol"] * e0)[:, None]
    last_bad = jnp.maximum(last_bad, jnp.max(jnp.where(hit, idx[None, :], -1), axis=1))
    rec = (e, jnp.concatenate(ys, axis=1)) if record_y else (e,)
    return (state, buf, n, last_bad, div, e0, size0), rec


@partial(jax.jit, static_argnums=(0, 1, 2, 3, 4, 8, 9, 10))
def _run_chunk(layout, stride, n_out, record_y, h, params, batch, carry, target=None,
               n_dev=1, plan=(1, 1)):
    return _chunk(layout, stride, n_out, record_y, h, params, batch, carry, target, n_dev,
                  plan)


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


def prepare(packed: Packed, tol: float = 1e-3, dtype: str = "float64", shard: bool = True):
    """Device arrays ``(params, batch, carry)`` for :func:`advance` (the batch padded to a
    multiple of the device count and sharded over the devices)."""
    layout = packed.layout
    if dtype not in DTYPES:
        from ..errors import ScenarioError
        raise ScenarioError(f"dtype = {dtype!r} is not supported; use 'float64' or 'float32'")
    fdt = jnp.float64 if dtype == "float64" else jnp.float32
    S = len(packed.n_agents)
    n_dev = n_devices(S, shard)
    pad = (-S) % n_dev

    def cast(a):
        a = np.asarray(a)
        if a.dtype.kind == "f":
            a = a.astype(fdt)
        if pad:
            a = np.concatenate([a, np.repeat(a[-1:], pad, axis=0)], axis=0)
        return jax.device_put(a)   # a plain copy (jnp.asarray compiles a conversion per shape)

    params = jax.tree_util.tree_map(lambda a: jax.device_put(np.asarray(a, fdt)),
                                    packed.params)
    b = {k: (tuple(cast(x) for x in v) if isinstance(v, tuple) else cast(v))
         for k, v in packed.batch.items()}
    b["tol"] = cast(np.full(S, tol))
    return (params,) + _shard(_init_carry_jit(layout, params, b), n_dev)


def init_carry(layout: Layout, params, b):
    """Initial scan carry (state, history buffer, step, last violation, diverged flag,
    initial sync error, initial state size) of a packed batch ``b``: a pure function, so
    it can be differentiated (through ``b["x0"]``, ...) and traced."""
    fdt = b["xhat0"].dtype
    state = _init_carry(layout, b, fdt)
    y0 = jax.vmap(lambda x: outputs(layout, params, x))(state["x"])
    e0 = jax.vmap(sync_error)(y0, b["valid"])
    size0 = jax.vmap(state_size)(state)
    Sp = b["valid"].shape[0]
    p = params["C"].shape[0]
    width = p if layout.time == "discrete" else 2 * p   # v, and h v' (Hermite history)
    buf = jnp.zeros((Sp, layout.n_agents, layout.buffer_len, width), fdt)   # agent-major
    carry = (state, buf, jnp.zeros((), jnp.int32), jnp.zeros(Sp, jnp.int32),
             jnp.zeros(Sp, bool), e0, size0)
    return b, carry


# init_carry as one compiled program: run op by op it traced and compiled some forty small
# programs (about 0.8 s of a whole ``jaxsync simulate``); the persistent compilation cache
# then keeps the one program between processes
_init_carry_jit = jax.jit(init_carry, static_argnums=0)


@partial(jax.jit, static_argnums=0)
def _outputs0(layout: Layout, params, x):
    """y of every sample at t = 0 (one compiled program, as _init_carry_jit)."""
    return jax.vmap(lambda xs: outputs(layout, params, xs))(x)


def advance(layout: Layout, stride: int, n_out: int, h: float, params, b, carry,
            record_y: bool = False):
    """Pure (un-jitted) ``n_out * stride`` steps of every sample, recording the sync error
    (and y) every ``stride`` steps: ``(carry, (e,))`` with e of shape (S, n_out). Safe to
    differentiate with ``jax.jvp`` / ``jax.jacfwd`` (e.g. through ``params["K"]``)."""
    return _chunk(layout, stride, n_out, record_y, h, params, b, carry)


def _kernel_target(packed: Packed, kernel_mode: str | None) -> str | None:
    """The compiled kernel's FFI target for this batch, or None (JAX step)."""
    m = kernel.mode(kernel_mode)
    if m == "jax" or packed.layout.time == "discrete":
        return None
    if jax.default_backend() != "cpu":
        if m == "c":
            raise ValueError("kernel_mode='c': the compiled kernel runs on CPU devices only")
        return None
    return kernel.build(packed.params, required=(m == "c"))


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
    agents where there are fewer samples than threads (kernel.plan). ``dt`` defaults to
    the step ``packed`` was packed for; another one is refused."""
    h, n_steps = check_run(packed, T, dt, tol, points, dtype, chunk_outputs)
    layout = packed.layout
    S = len(packed.n_agents)
    stride = divisor_stride(n_steps, points)
    K = n_steps // stride                       # outputs after t = 0
    per = max(d for d in range(1, min(K, max(1, chunk_outputs)) + 1) if K % d == 0)
    n_chunks = K // per
    params, b, carry = prepare(packed, tol=tol, dtype=dtype, shard=shard)
    target = _kernel_target(packed, kernel_mode)
    n_dev = n_devices(S, shard)
    # the kernel's threads per call: over each device's samples, or one sample's agents
    plan = (kernel.plan(-(-S // n_dev), layout.n_agents, kernel.threads(n_dev, kernel_threads))
            if target else (1, 1))
    p = params["C"].shape[0]
    e0 = carry[5]
    y0 = _outputs0(layout, params, carry[0]["x"])
    es = [np.asarray(e0)[:, None]]
    # y is written chunk by chunk into its final array, in each sample's agent order (no
    # list of chunks, no concatenated copy: the host holds the outputs once)
    y = None
    if record_y:
        y0 = np.asarray(y0)
        y = np.full((S, K + 1, max(packed.n_agents), p), np.nan, y0.dtype)
        _put_outputs(y, 0, y0[:, None], packed)
    # The chunk program is compiled (or found: in this process's jit cache, or JAX's
    # persistent cache) before the first chunk, so the progress line's rate and ``wall``
    # count the stepping only; the jitted call below then reuses this executable.
    t0 = _time.perf_counter()
    if progress:
        print(f"\r{label}: compiling", end="", file=sys.stderr, flush=True)
    _run_chunk.lower(layout, stride, per, record_y, h, params, b, carry, target, n_dev,
                     plan).compile()
    compile_s = _time.perf_counter() - t0
    wall = 0.0
    done = 0
    for c in range(n_chunks):
        t0 = _time.perf_counter()
        carry, rec = _run_chunk(layout, stride, per, record_y, h, params, b, carry, target,
                                n_dev, plan)
        jax.block_until_ready(carry)
        wall += _time.perf_counter() - t0
        es.append(np.asarray(rec[0]))
        if record_y:
            _put_outputs(y, 1 + done, np.asarray(rec[1]), packed)
        done += per
        if progress:
            rate = S * layout.n_agents * min(done, K) * stride / max(wall, 1e-9)
            print(f"\r{label}: chunk {c + 1}/{n_chunks}, t = {min(done, K) * stride * h:.6g}"
                  f" of {n_steps * h:.6g}, {rate:.3g} agent-steps/s (compiled in "
                  f"{compile_s:.2g} s)", end="", file=sys.stderr, flush=True)
    if progress:
        print(file=sys.stderr)
    e = np.concatenate(es, axis=1)[:S]
    div = np.asarray(carry[4])[:S]
    last_bad = np.asarray(carry[3])[:S]       # last output index with e >= tol * e(0)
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
                       compile=compile_s)
