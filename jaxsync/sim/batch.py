"""Batched simulation: one jitted ``lax.scan`` per layout, ``vmap`` over samples, the batch
axis sharded over ``jax.devices()``, long horizons in equal time chunks (scan.py), each
step by the :class:`~jaxsync.sim.steps.Step` chosen once per run (:func:`_backend`).

The compiled chunk depends only on the :class:`~jaxsync.sim.pack.Layout` (shapes),
the chunk length and the step, so a second batch with the same shapes reuses it
(tests/test_sim.py checks that nothing is traced twice). Across hosts the same code runs after
``jax.distributed.initialize()``: ``jax.devices()`` then lists every host's devices and
the batch is sharded over all of them.
"""

from __future__ import annotations

import logging
import time as _time
from dataclasses import dataclass
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from ..cache import apply_jax_options
from ..errors import KernelBuildError
from ..models.time import check_time
from ..progress import Progress, as_progress
from . import kernel, programs
from .integrate import outputs
from .pack import BatchArrays, Layout, Packed, Params
from .scan import GROWTH, TRACE_COUNT, Advanced, Carry, Outputs, _run_chunk, chunk
from .status import Status, classify, status_names
from .steps import CompiledRK4, Step, jax_step

__all__ = ["GROWTH", "TRACE_COUNT", "Advanced", "BatchResult", "Carry", "Outputs",
           "Prepared", "advance", "check_run", "divisor_stride", "init_carry", "n_devices",
           "prepare", "run_batch", "Status"]

jax.config.update("jax_enable_x64", True)
apply_jax_options()     # the compilation cache, if asked for before JAX was imported

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class BatchResult:
    """NumPy results of a batch (leading axis: sample).

    ``status`` is each sample's result code, a :class:`~jaxsync.sim.status.Status` as an
    integer (int8): ``OK`` (synchronised: t_sync finite, the error below tol e(0) over at
    least the last output interval), ``UNCONFIRMED`` (below tol e(0) at the end, but only
    since after the output before the last), ``NOT_SYNCHRONISED``
    (finite, not below tol e(0) at the end) or ``DIVERGED`` (the divergence test fired:
    a state not finite or beyond GROWTH times its initial size; sync error and y NaN
    from ``t_diverged``). :attr:`outcomes` names them. It is the Python API's view: the
    result files keep their ``converged`` / ``diverged`` keys.
    """

    t: np.ndarray                 # (K,) output times, t = 0 included
    sync_error: np.ndarray        # (S, K)
    y: np.ndarray | None          # (S, K, N_max, p) in each sample's agent order (padded)
    t_sync: np.ndarray            # (S,) on the step grid (status.py), NaN where never
    diverged: np.ndarray          # (S,) bool
    t_diverged: np.ndarray        # (S,) first output time with NaN sync error (NaN: never)
    sync_error_initial: np.ndarray
    sync_error_final: np.ndarray
    n_agents: list
    wall: float                   # seconds spent stepping (the compiled chunks' calls)
    steps: int
    status: np.ndarray            # (S,) int8 result codes (status.Status)
    compile: float = 0.0          # seconds spent tracing and compiling (or loading) them
    backend: str = "jax"          # what ran the steps n >= 2: "kernel" or "jax"
    backend_reason: str = ""      # why (kernel.supports, or why the kernel did not build)

    @property
    def outcomes(self) -> list[str]:
        """The name of each sample's :attr:`status` (e.g. ``["OK", "DIVERGED"]``)."""
        return status_names(self.status)


class Prepared(NamedTuple):
    """A packed batch on the devices (:func:`prepare`): shared parameters, the batch's
    arrays and the initial carry."""

    params: Params
    batch: BatchArrays
    carry: Carry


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
    """Initial scan :class:`Carry` of a packed batch ``b`` (the JAX step's of its time
    domain, steps.Step.init): a pure function, so it can be differentiated (through
    ``b.x0``, ...) and traced."""
    return b, jax_step(layout.time).init(layout, params, b)


# init_carry as one compiled program (run op by op it would trace and compile some forty
# small programs); the persistent compilation cache then keeps it between processes
_init_carry_jit = jax.jit(init_carry, static_argnums=0)


@partial(jax.jit, static_argnums=0)
def _outputs0(layout: Layout, params: Params, x):
    """y of every sample at t = 0 (one compiled program, as _init_carry_jit)."""
    return jax.vmap(lambda xs: outputs(layout, params, xs))(x)


def advance(layout: Layout, stride: int, n_out: int, h: float, params: Params,
            b: BatchArrays, carry: Carry, record_y: bool = False) -> Advanced:
    """Pure (un-jitted) ``n_out * stride`` steps of every sample by the JAX step of its
    time domain (steps.jax_step), recording the sync error (and y) every ``stride``
    steps: :class:`Advanced`, its ``out.e`` of shape (S, n_out). Safe to differentiate
    with ``jax.jvp`` / ``jax.jacfwd`` (e.g. through ``params.K``): the compiled kernel has
    no derivative (kernel.supports)."""
    return chunk(layout, stride, n_out, record_y, h, params, b, carry, jax_step(layout.time))


def _backend(packed: Packed, kernel_mode: str | None, S: int, n_dev: int,
             kernel_threads: int | None, dtype: str = "float64"
             ) -> tuple[Step, str]:
    """What runs this batch's steps n >= 2: the compiled kernel (:class:`~.steps.
    CompiledRK4`, its FFI target and thread plan), or the JAX step of the batch's time
    domain (steps.jax_step); and why (kernel.supports, or why the kernel did not build),
    also a debug log line."""
    m = kernel.mode(kernel_mode)
    req = kernel.Request(time=packed.layout.time, platform=jax.default_backend(), mode=m)
    ok, reason = kernel.supports(packed.layout, packed.params, req)
    if m == "c" and check_time(req.time).continuous and req.platform != "cpu":
        raise ValueError("kernel_mode='c': the compiled kernel runs on CPU devices only")
    step = jax_step(packed.layout.time)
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
            step = CompiledRK4(call=kernel.KernelCall(target=target, n_dev=n_dev, plan=plan))
    log.debug("run_batch: steps n >= 2 by the %s (%s)",
              "compiled kernel" if step.backend == "kernel" else "JAX step", reason)
    return step, reason


DTYPES = ("float64", "float32")


def check_run(packed: Packed, T: float, dt: float | None, tol: float, points: int,
              dtype: str, chunk_outputs: int) -> tuple[float, int]:
    """Validate a :func:`run_batch` request before anything is compiled; return the step h
    and the number of steps. The delay tables of ``packed`` are for its own step, so any
    other ``dt`` is refused (it would silently simulate other delays); T must be a whole
    number of steps (the scan runs whole steps)."""
    from ..errors import ScenarioError
    from ..models import whole_steps
    from .pack import _positive
    if not isinstance(packed, Packed):
        raise ScenarioError(f"run_batch: got {type(packed).__name__}; give pack([...], dt)")
    discrete = check_time(packed.layout.time).discrete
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


def _check_kernel_args(kernel_mode, kernel_threads) -> None:
    """run_batch's ``kernel_mode`` and ``kernel_threads``, refused in one line."""
    from ..errors import ArgumentError
    if kernel_mode is not None and kernel_mode not in kernel.MODES:
        raise ArgumentError(f"run_batch: kernel_mode={kernel_mode!r} is not a kernel mode; "
                            f"give 'auto', 'jax' or 'c', or leave it out")
    k = kernel_threads
    if k is not None and (isinstance(k, bool) or not isinstance(k, (int, np.integer))
                          or k < 1):
        raise ArgumentError(f"run_batch: kernel_threads={kernel_threads!r} is not a positive "
                            f"whole number of threads; give one, or leave it out (default: "
                            f"the CPU cores)")


def _put_outputs(y: np.ndarray, k0: int, block: np.ndarray, packed: Packed,
                 picked: np.ndarray | None = None) -> None:
    """Outputs ``block`` (S_padded, k, slots, p), in slot order, into ``y[:, k0:k0 + k]``
    in each sample's own agent order (padded agents stay NaN); with a recorded subset,
    ``block`` holds the slots of :func:`_record_slots` and ``picked`` (S, R) the position
    of each sample's recorded agents among them."""
    k = block.shape[1]
    if picked is not None:
        for s in range(len(packed.n_agents)):
            y[s, k0:k0 + k] = block[s][:, picked[s]]
        return
    for s, (n, order) in enumerate(zip(packed.n_agents, packed.order)):
        y[s, k0:k0 + k, :n] = block[s][:, order]


def _record_slots(packed: Packed, agents) -> tuple[tuple[int, ...], np.ndarray]:
    """The slots that hold the recorded ``agents`` (indices into each sample's own
    numbering) in any sample, sorted (the chunk program's static selection), and (S, R)
    each sample's recorded agents' positions among them."""
    from ..errors import ScenarioError
    idx = np.asarray(agents)
    if idx.ndim != 1 or idx.size == 0 or idx.dtype.kind not in "iu" \
            or (idx < 0).any() or (idx >= min(packed.n_agents)).any():
        raise ScenarioError(f"run_batch: record_y = {agents!r} is not a list of agent "
                            f"indices 0..{min(packed.n_agents) - 1}; give True, False or "
                            f"agent indices")
    slots = np.stack([np.asarray(o)[idx] for o in packed.order])
    union = np.unique(slots)
    return tuple(int(v) for v in union), np.searchsorted(union, slots)


def run_batch(packed: Packed, T: float, dt: float | None = None, tol: float = 1e-3,
              points: int = 1001, record_y: bool = True, dtype: str = "float64",
              chunk_outputs: int = 200, progress: bool | Progress = False,
              shard: bool = True,
              label: str = "simulate", kernel_mode: str | None = None,
              kernel_threads: int | None = None) -> BatchResult:
    """Simulate every sample of ``packed`` over [0, T] in one compiled program per chunk.

    ``kernel_mode`` (default: ``$JAXSYNC_KERNEL``, else ``auto``): ``auto`` runs the
    continuous-time steps n >= 2 in the compiled CPU kernel (sim/kernel/) where it builds,
    ``jax`` never, ``c`` always (an error where it cannot be built). ``kernel_threads``
    (default: ``$JAXSYNC_THREADS``, else the CPU cores over the devices the batch is
    sharded on): the threads each kernel call uses, over samples, or over one sample's
    agents where there are fewer samples than threads (kernel.plan). What ran, and why, is
    ``BatchResult.backend`` and ``backend_reason`` (and a debug line of the
    ``jaxsync.sim.batch`` logger). ``dt`` defaults to the step ``packed`` was packed for;
    another one is refused. ``progress`` (progress.as_progress: a bool, a Progress or a
    callable of one line) is told when the chunk program is compiled and after each chunk.
    ``record_y``: True (every agent's y), False (none) or a sequence of agent indices
    (their y only, ``y`` of shape (S, K, R, p) in that order); the sync error is always
    over all agents.
    """
    _check_kernel_args(kernel_mode, kernel_threads)
    h, n_steps = check_run(packed, T, dt, tol, points, dtype, chunk_outputs)
    picked = None
    if not isinstance(record_y, (bool, np.bool_)):
        record_y, picked = _record_slots(packed, record_y)
    layout = packed.layout
    S = len(packed.n_agents)
    stride = divisor_stride(n_steps, points)
    K = n_steps // stride                       # outputs after t = 0
    per = max(d for d in range(1, min(K, max(1, chunk_outputs)) + 1) if K % d == 0)
    n_chunks = K // per
    params, b, carry = prepare(packed, tol=tol, dtype=dtype, shard=shard)
    n_dev = n_devices(S, shard)
    step, reason = _backend(packed, kernel_mode, S, n_dev, kernel_threads, dtype)
    # the step's own device data (the kernel's tables; None for the JAX steps)
    tables = _shard(_device_arrays(step.tables(packed.batch.delays), S, n_dev,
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
        width = max(packed.n_agents) if picked is None else picked.shape[1]
        y = np.full((S, K + 1, width, p), np.nan, y0.dtype)
        if picked is not None:
            y0 = y0[:, list(record_y)]
        _put_outputs(y, 0, y0[:, None], packed, picked)
    # The chunk program is compiled (or found: in this process, jaxsync's program cache
    # or JAX's persistent cache; programs.py) before the first chunk, so the progress
    # line's rate and ``wall`` count the stepping only.
    progress = as_progress(progress)
    t0 = _time.perf_counter()
    progress(f"{label}: compiling")
    program = programs.compiled(_run_chunk, (layout, stride, per, record_y, h, params, b,
                                             carry, step, tables), static=(0, 1, 2, 3, 4, 8),
                                options=step.options)
    compile_s = _time.perf_counter() - t0
    wall = 0.0
    done = 0
    for c in range(n_chunks):
        t0 = _time.perf_counter()
        carry, rec = program(params, b, carry, tables)   # an Advanced
        jax.block_until_ready(carry)
        wall += _time.perf_counter() - t0
        es.append(np.asarray(rec.e))
        if record_y:
            _put_outputs(y, 1 + done, np.asarray(rec.y), packed, picked)
        done += per
        rate = S * layout.n_agents * min(done, K) * stride / max(wall, 1e-9)
        progress(f"{label}: chunk {c + 1}/{n_chunks}, t = {min(done, K) * stride * h:.6g} of "
                 f"{n_steps * h:.6g}, {rate:.3g} agent-steps/s (compiled in "
                 f"{compile_s:.2g} s)")
    progress.close()
    e = np.concatenate(es, axis=1)[:S]
    div = np.asarray(carry.div)[:S]
    # t_sync at the step's resolution: the step after the last one with e >= tol e(0)
    # (scan.tracked, every step, whatever the outputs), never if that is the last step
    last_bad = np.asarray(carry.last_bad)[:S]
    e0 = e[:, 0]
    t_sync = np.where(last_bad < n_steps, (last_bad + 1) * h, np.nan)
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
                       status=classify(div, t_sync, t[-2]),
                       compile=compile_s, backend=step.backend,
                       backend_reason=reason)
