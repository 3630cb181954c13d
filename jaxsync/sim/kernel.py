"""A compiled CPU kernel for the RK4 steps n >= 2 of integrate.rk4_step, called from the
JAX scan through XLA's FFI (``jax.ffi.ffi_call``): an accelerator of the JAX step, which
stays the definition of the step.

Why: XLA's CPU backend runs one step of N = 2,000 agents as about 220 small kernels whose
minor dimension is 1 to 8 (docs/performance-notes.md, "The JAX step"), at about
1.5e6 agent-steps/s; the step itself is about 600 floating-point operations per agent.
The kernel computes the *same* step in C++, as two shared libraries. The model's library
runs the steps: the model-independent part is the source file ``csrc/rk4_kernel.cc`` of
this package; this module generates the closed loop's part into includes
(:func:`sources`): its sizes and precision (``jaxsync_model.h``) and the per-type stage
loops with the matrices as literals, their zeros skipped (the compensated agents are
sparse), except the protocol gain K, an input (so tuning, which changes only K, reuses one
build) (``jaxsync_stages.h``). The binding's library (``csrc/rk4_binding.cc`` and the
generated handler ``jaxsync_ffi.h``) is XLA's FFI handler: it fills the struct of the
call's arguments (``jaxsync_args.h``, shared by both) and calls the model its attribute
``model`` names, registered by :func:`build`. It depends only on the number of agent
types and the precision, so it is built once for all closed loops of that kind: XLA's FFI
templates are more than half of what one library would take to compile (Case 2 at -O3:
7.8 s as one library; the model's alone 3.1 s, the binding's 2.6 s at -O0, compiled side
by side).
The FFI arguments are one table, :data:`FFI_ARGS`, from which the C++ struct and binding,
their comments and the Python call are all made.

Each RK4 stage runs in blocks of BLK agents (so what one pass writes and the next reads
stays in L1): the block's graph sums (a loop over the receiver-sorted edge list with 8
columns per row), one loop over the block's agents of its type and one protocol loop shared
by the types, both in structure-of-arrays layout that the compiler vectorises, then the
block's delayed inputs (vectorised: reused or gathered, ``delay_pass``). Each library is
compiled with the system's C++ compiler (``$CXX``, default ``g++``; cached in the
``kernels`` folder of jaxsync's cache (cache.py: ``$JAXSYNC_CACHE/kernels``, default
``~/.cache/jaxsync/kernels``) by a hash of its whole source (template and includes), the
flags, the CPU's feature flags and the JAX version); a failed build is a
:class:`~jaxsync.errors.KernelBuildError`.

What it computes (every sample of a batch, steps n, n+1, ... from n >= 2): classical RK4 on
`pscp-con` and the compensated agents (MATH.md sections 2, 5), the delayed inputs from the
ring buffer of (v, h v') as cubic Hermite interpolants (extrapolated for delays below one
step), stage 1 of 0 < tau <= h from the cubic through v(t_{n-2}), v(t_{n-1}),
v'(t_{n-1}), v(t_n), tau = 0 from the stage's own value, 0 before the arrival and the
moment-matched stage inputs of the arrival step (network._arrival_weights): exactly
integrate.rk4_step for n >= 2, in another order of floating-point operations; two of a
step's four look-ups reuse the previous one's value where it is the same query (stage 3
that of stage 2; stage 1 of step n + 1 that of stage 4 of step n: ``delay_pass``). Steps 0
and 1 (the first-step treatments) stay in JAX. One call runs a whole chunk of outputs (many
strides of steps) and does batch._chunk's per-output work itself: the divergence test
(``max |state| > GROWTH max(size(0), 1)`` or not finite: the sample's state and history
set to 0, and it is not stepped again), y = C_k x and the sync error of metrics.py.
tests/test_kernel.py checks the two agree to rounding (1e-12 of the outputs' scale;
measured about 1e-14), divergence included. A call runs on threads (:func:`threads`,
:func:`plan`): teams of threads take the samples in turn; with fewer samples than threads
a team splits each sample's agents (contiguous ranges per type; one barrier per RK4
stage, the graph columns double-buffered), from MIN_AGENTS agents per thread.

What it supports (:func:`supports`): forward runs (it has no derivative: the tuner's
``advance`` is the JAX step) of continuous-time closed loops on CPU devices, the linear
agents, fixed graph and constant delays of network.pack. ``run_batch`` uses it for those
and the JAX step for everything else, and says which and why (BatchResult.backend,
backend_reason). ``JAXSYNC_KERNEL=jax`` (or ``kernel_mode='jax'``) turns it off, ``=c``
makes a failed build an error instead of a one-time warning and the JAX step.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import os
import platform
import shutil
import subprocess
import tempfile
import threading
import warnings
from importlib import resources
from operator import attrgetter
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from ..cpus import cores
from ..errors import KernelBuildError, ScenarioError

_REGISTERED: dict[str, "Target"] = {}   # model key -> its built kernel
_BINDINGS: dict[str, ctypes.CDLL] = {}    # binding key -> the loaded binding
_MODELS: dict[str, ctypes.CDLL] = {}      # model key -> the loaded model library
_BUILD_LOCK = threading.Lock()
_FAILED: dict[str, str] = {}         # model key -> why the build failed
_WARNED = {"done": False}
CALLS = {"traced": 0}                # kernel calls traced (tests check it is used)


MODES = ("auto", "jax", "c")

#: the model-independent C++ source (package data, next to this module)
TEMPLATE = "csrc/rk4_kernel.cc"

#: agents per thread below which a sample's agents are not split between threads: the
#: graph sum of each stage reads the columns the other threads have just written, and on
#: the 2-core test machine one network ran slower on 2 threads than on 1 up to N = 5,000
#: (N = 1,000: 0.4x; 5,000: 1.0x; 10,000: 1.3x; 20,000: 1.7x; docs/performance-notes.md)
MIN_AGENTS = 4096

#: Agents per block of an RK4 stage (the generated ``stage``): a block's graph sums, its
#: agents' type and protocol loops and its delayed inputs run one after the other, so what
#: one pass writes and the next reads stays in L1. Against 128 (docs/performance-notes.md,
#: "The compiled kernel"): 64 0.98x, 256 0.94x at N = 2,000.
BLK = 128

#: the width the generated C++ is folded to (:func:`_fold`)
WIDTH = 100


def threads(n_dev: int = 1, explicit: int | None = None) -> int:
    """Threads per kernel call: ``explicit`` (run_batch's ``kernel_threads``), else
    ``JAXSYNC_THREADS``, else this process's CPU cores shared by the ``n_dev`` devices the
    batch runs on (each device makes its own call)."""
    if explicit is None:
        raw = os.environ.get("JAXSYNC_THREADS", "").strip()
        if raw:
            try:
                explicit = int(raw)
            except ValueError:
                explicit = 0
            if explicit < 1:
                raise ScenarioError(f"JAXSYNC_THREADS={raw!r}: set a positive number of "
                                    f"threads or unset it (default: the CPU cores)")
        else:
            return max(1, cores() // max(1, n_dev))
    if explicit < 1:
        raise ValueError(f"kernel_threads={explicit}: use a positive number of threads")
    return int(explicit)


class Plan(NamedTuple):
    """The threads of one kernel call, in teams of ``team`` (:func:`plan`)."""

    threads: int
    team: int


def plan(S: int, N: int, threads: int) -> Plan:
    """The :class:`Plan` of one call on S samples of N agents: teams of ``team`` threads
    take the samples in turn, a team's threads split a sample's agents (at least
    MIN_AGENTS each). One thread per sample where there are as many samples as threads."""
    if threads <= 1 or S < 1:
        return Plan(1, 1)
    if S >= threads:
        return Plan(threads, 1)
    team = max(1, min(threads // S, N // MIN_AGENTS))
    return Plan(team * min(S, threads // team), team)


def mode(explicit: str | None = None) -> str:
    """The kernel mode: ``explicit`` (run_batch's ``kernel_mode``) or else
    ``JAXSYNC_KERNEL``: ``auto`` (default: use the kernel where it builds), ``jax``
    (never) or ``c`` (always; a failed build is an error)."""
    if explicit is not None:
        if explicit not in MODES:
            raise ValueError(f"kernel_mode={explicit!r}: use auto, jax or c")
        return explicit
    m = os.environ.get("JAXSYNC_KERNEL", "auto").strip().lower() or "auto"
    if m not in MODES:
        raise ScenarioError(f"JAXSYNC_KERNEL={m!r}: use auto, jax or c")
    return m


class Request(NamedTuple):
    """What a run asks of the step: its time axis (``layout.time``), the JAX platform it
    runs on, the kernel mode (:func:`mode`) and whether it is a forward run (not
    differentiated)."""

    time: str
    platform: str
    mode: str
    forward: bool = True


class Support(NamedTuple):
    """Whether the kernel runs a request (:func:`supports`), and why or why not."""

    ok: bool
    reason: str


def supports(layout, params, req: Request) -> Support:
    """Can the kernel run the steps n >= 2 of this model and request? A :class:`Support`:
    ``(True, what)`` or ``(False, why not)``. The kernel implements integrate.rk4_step for the closed loops of
    network.pack with linear agents, a fixed graph and constant delays, in continuous
    time, forward only (it has no derivative), on CPU devices; time-varying delays and
    switching graphs run the JAX step."""
    if req.mode == "jax":
        return Support(False, "the compiled kernel is off (kernel_mode or JAXSYNC_KERNEL = "
                              "'jax')")
    if not req.forward:
        return Support(False, "a differentiated run: the compiled kernel has no derivative")
    if req.time != "continuous":
        return Support(False, f"{req.time} time: the compiled kernel implements the "
                              f"continuous-time RK4 step only")
    if req.platform != "cpu":
        return Support(False, f"the compiled kernel runs on CPU devices only (JAX runs on "
                              f"{req.platform})")
    if layout.varying:
        return Support(False, "time-varying delays: the compiled kernel implements constant "
                              "delays (their precomputed history tables) only")
    if layout.switching:
        return Support(False, "switching graphs: the compiled kernel implements a fixed "
                              "graph only")
    if len(params.Ak) != len(layout.type_orders):
        return Support(False, "the parameters do not match the layout's agent types")
    return Support(True, f"continuous time on CPU: steps n >= 2 by the compiled kernel "
                         f"({len(params.Ak)} agent types)")


class KernelTable(NamedTuple):
    """The kernel's own history tables, from network.delay_table (:func:`tables`)."""

    hw: Any            # (..., N, 3, 4) history weights of each stage query (tables)
    flag: Any          # (..., N) int32: bit 0 tau = 0 (exact), bit 1 stage 1 of 0 < tau <= h


def tables(tab) -> KernelTable:
    """The kernel's tables of a :class:`~jaxsync.sim.network.DelayTable` (NumPy): per
    stage query the cubic Hermite weights of (v0, h v0', v1, h v1') at u,
    (2u^3 - 3u^2 + 1, u^3 - 2u^2 + u, -2u^3 + 3u^2, u^3 - u^2); at stage 1 of
    0 < tau <= h (``birk``) the weights of (v(t_{n-1}), h v'(t_{n-1}), v(t_n), v(t_{n-2}))
    of integrate.rk4_step's cubic, (1 - u^2, u - u^3, (u^2 + u^3) / 2, (u^2 - u^3) / 2);
    and the flags of tau = 0 and of that case."""
    u = np.asarray(tab.u)
    u2, u3 = u * u, u * u * u
    hw = np.stack([2 * u3 - 3 * u2 + 1, u3 - 2 * u2 + u, -2 * u3 + 3 * u2, u3 - u2], -1)
    ub = u[..., 0]
    hb = np.stack([1 - ub ** 2, ub - ub ** 3, 0.5 * (ub ** 2 + ub ** 3),
                   0.5 * (ub ** 2 - ub ** 3)], -1)
    birk = np.asarray(tab.birk)
    hw[..., 0, :] = np.where(birk[..., None], hb, hw[..., 0, :])
    flag = np.asarray(tab.exact).astype(np.int32) | (birk.astype(np.int32) << 1)
    return KernelTable(hw=hw, flag=flag)


class KernelCall(NamedTuple):
    """A compiled kernel for one batch (static under jit): its FFI target, the devices the
    batch is sharded over and the threads of each call (:func:`plan`)."""

    target: "Target"
    n_dev: int
    plan: Plan


class KernelInputs(NamedTuple):
    """What one kernel call reads (leading axis: sample, but n, steps and K): the state at
    step n, the history ring, the first step n >= 2 and the steps per output, the graph,
    the delay tables and the kernel's own, the real agents' mask, the gain, the
    divergence threshold and the diverged flags. :data:`FFI_ARGS` names its fields."""

    state: Any         # integrate.StepState
    buf: Any
    n: Any
    steps: Any
    graph: Any         # network.Graph
    delays: Any        # network.DelayTable
    table: Any         # KernelTable
    valid: Any
    K: Any
    thr: Any
    div: Any


class KernelOut(NamedTuple):
    """What a call returns: state and history after its steps (diverged samples frozen at
    zero), the sync error e (S, n_out) after each output (NaN once diverged), the outputs
    y (S, n_out, N, p), (S, 0, N, p) unless recorded, and the diverged flags (S,)."""

    state: Any
    buf: Any
    e: Any
    y: Any
    div: Any


class FfiArg(NamedTuple):
    """One argument of the kernel's FFI call. ``role``: "in", "inout" (aliased to a result
    of the same shape), "out" (a result) or "attr"; ``dtype``: "T" (the batch's float
    type), "S32" (int32), or an attribute's C++ type; ``source``: where the Python call
    takes it from (a path into :class:`KernelInputs`, or a KernelOut field for "out");
    ``per_type``: one buffer per agent type (the C++ names get the type's index)."""

    name: str
    role: str
    dtype: str
    source: str
    doc: str
    per_type: bool = False


#: The kernel's FFI arguments in call order: inputs (the in/out ones first, so input k is
#: aliased to result k), then results, then attributes. Shapes per sample s of S, N agents
#: (all types, padded), L ring slots, E edges, q inputs per agent, n protocol states.
FFI_ARGS = (
    FfiArg("x", "inout", "T", "state.x", "agents of type k: states (S, slots_k, order_k)",
           per_type=True),
    FfiArg("xhat", "inout", "T", "state.xhat", "observer states xhat (S, N, n)"),
    FfiArg("chi", "inout", "T", "state.chi", "protocol states chi (S, N, n)"),
    FfiArg("buf", "inout", "T", "buf", "history ring (S, N, L, 2q): (v, h v') per slot"),
    FfiArg("n", "in", "S32", "n", "the first step of the call, n >= 2 (1,)"),
    FfiArg("base", "in", "S32", "delays.base", "history interval per stage query (S, N, 3)"),
    FfiArg("hw", "in", "T", "table.hw", "history weights per stage query (S, N, 3, 4)"),
    FfiArg("flag", "in", "S32", "table.flag", "bit 0: tau = 0, bit 1: 0 < tau <= h (S, N)"),
    FfiArg("u", "in", "T", "delays.u", "local coordinate per stage query (S, N, 3)"),
    FfiArg("arrive", "in", "S32", "delays.arrive", "the arrival step, -1: none (S, N)"),
    FfiArg("aw", "in", "T", "delays.arrive_w", "arrival step's input weights (S, N, 3, 4)"),
    FfiArg("nsteps", "in", "S32", "steps", "steps per output, >= 0 (1,)"),
    FfiArg("src", "in", "S32", "graph.src", "edge senders, sorted by receiver (S, E)"),
    FfiArg("dst", "in", "S32", "graph.dst", "edge receivers, ascending (S, E)"),
    FfiArg("wgt", "in", "T", "graph.w", "edge weights a_ij (S, E)"),
    FfiArg("deg", "in", "T", "graph.deg", "in-degrees sum_j a_ij (S, N)"),
    FfiArg("K", "in", "T", "K", "the protocol gain, v = -K chi (q, n)"),
    FfiArg("thr", "in", "T", "thr", "divergence threshold GROWTH max(size(0), 1) (S,)"),
    FfiArg("div_in", "in", "S32", "div", "diverged before the call (S,)"),
    FfiArg("valid", "in", "S32", "valid", "real (not padded) agents (S, N)"),
    FfiArg("e", "out", "T", "e", "sync error after each output, NaN: diverged (S, nout)"),
    FfiArg("y", "out", "T", "y", "outputs y (S, nout, N, p), or (S, 0, N, p)"),
    FfiArg("div", "out", "S32", "div", "diverged after the call (S,)"),
    FfiArg("h", "attr", "double", "h", "the step"),
    FfiArg("threads", "attr", "int64_t", "threads", "threads of the call"),
    FfiArg("team", "attr", "int64_t", "team", "threads per sample (divides threads)"),
    FfiArg("model", "attr", "std::string_view", "model", "the model's key (kernel.build)"),
)


# --------------------------------------------------------------------------- codegen

def _lit(v: float) -> str:
    return f"T({float(v)!r})"


def _affine(lhs: str, terms: list[tuple[np.ndarray, str]], sign: float = 1.0,
            decl: str = "const T ") -> list[str]:
    """Lines ``{lhs}{r} = sum_k M_k[r, c] * {vec_k}{c}`` (zeros skipped) for every row r:
    straight-line code on scalars named by prefix and index (x3, dh0, ...)."""
    rows = terms[0][0].shape[0]
    out = []
    for r in range(rows):
        parts = []
        for M, vec in terms:
            for c in range(M.shape[1]):
                a = sign * float(M[r, c])
                if a == 1.0:
                    parts.append(f"{vec}{c}")
                elif a == -1.0:
                    parts.append(f"-{vec}{c}")
                elif a != 0.0:
                    parts.append(f"{_lit(a)} * {vec}{c}")
        out.append(f"    {decl}{lhs}{r} = {' + '.join(parts) if parts else 'T(0)'};")
    return out


def _minus_K(lhs: str, vec: str, q: int, n: int, decl: str = "const T ") -> list[str]:
    """Lines ``{lhs}{r} = -sum_c K[r, c] {vec}{c}`` with K read at run time (the scalars
    kK<r>_<c>, loaded once per loop): the tuner changes K, not the kernel."""
    return [f"    {decl}{lhs}{r} = -(" + " + ".join(f"kK{r}_{c} * {vec}{c}" for c in range(n))
            + ");" for r in range(q)]


def _load_K(q: int, n: int) -> str:
    return "  " + " ".join(f"const T kK{r}_{c} = c.K[{r * n + c}];"
                           for r in range(q) for c in range(n))


def _next_y(Ck: np.ndarray, py: int, xv: str) -> list[str]:
    """Code for the next stage's y graph columns y = C_k x of agent i (into its row zi of
    Z, declared by the caller) from next-stage values ``xv``."""
    return (_affine("yy", [(np.asarray(Ck, float), xv)])
            + [f"    zi[{j}] = yy{j};" for j in range(py)])


def _type_stage(k: int, A: np.ndarray, B: np.ndarray, C: np.ndarray, q: int,
                py: int) -> list[str]:
    """The stage function ``stage_k<T, ST>`` of agent type k (x' = A x + B w, y = C x).

    Only y couples an agent to the others, so stages 1 to 3 write just the next stage's y,
    from x_n and the stage inputs w_1 .. w_s so far, by the RK4 stages written out
    (X_2 = x + h/2 k_1, X_3 = x + h/2 k_2, X_4 = x + h k_3, k_s = A X_s + B w_s) with
    r_j = C A^j x and b_j = C A^j B:

        y(X_2) = r_0 + h/2 (r_1 + b_0 w_1)
        y(X_3) = r_0 + h/2 (r_1 + b_0 w_2) + h^2/4 (r_2 + b_1 w_1)
        y(X_4) = r_0 + h (r_1 + b_0 w_3) + h^2/2 (r_2 + b_1 w_2) + h^3/4 (r_3 + b_2 w_1)

    (stage 1 writes y(X_2) and the w_1 parts of the other two into the scratch S, stages 2
    and 3 add theirs; S also keeps w_1 .. w_3). Stage 4 runs the step's four RK4 stages on
    x_n and w_1 .. w_4 in registers: x_{n+1} = x + h/6 (k_1 + 2 k_2 + 2 k_3 + k_4), summed
    in that order, and writes y = C x_{n+1}. So x_{n+1} is summed as the stage-by-stage RK4
    of integrate.rk4_step sums it, and the stage outputs y agree with it to rounding (they
    are summed by powers of h), without storing a stage state per agent and stage.
    """
    o = A.shape[0]
    CA = [C]
    for _ in range(3):
        CA.append(CA[-1] @ A)
    b = [CA[j] @ B for j in range(3)]
    Y3, Y4, WS = 0, py, 2 * py                 # scratch rows: y3 part, y4 part, w_1..w_3

    def ld_w(name: str, s: int) -> list[str]:       # w_s from the scratch
        return [f"      const T {name}{j} = c.S[{WS + (s - 1) * q + j} * N + i];"
                for j in range(q)]

    def st_w(s: int) -> list[str]:
        return [f"      c.S[{WS + (s - 1) * q + j} * N + i] = w{j};" for j in range(q)]

    def aff(lhs, terms):
        return ["  " + t for t in _affine(lhs, terms)]

    L = [f"template <typename T, int ST> static void stage_{k}(const Ctx<T>& c, "
         f"const Ptr<T>& p, int64_t off, int64_t M, int64_t r0, int64_t r1) {{",
         "  const int64_t N = c.N;",
         "  const T h = c.h, h2 = c.h / 2, h3 = c.h / 3, h6 = c.h / 6;",
         "  const T hh2 = c.h * c.h / 2, hh4 = c.h * c.h / 4, hhh4 = c.h * c.h * c.h / 4;",
         "#pragma GCC ivdep\n  for (int64_t r = r0; r < r1; ++r) {",
         "    const int64_t i = off + r;",
         "    T* zi = c.Z + i * NZP;"]
    L += [f"    const T w{j} = c.W[{j} * N + i];" for j in range(q)]
    def bw(j: int, l: int) -> str:                  # " + b_j w" for output l, or nothing
        return f" + bw{j}_{l}" if np.any(b[j][l] != 0) else ""

    def aff_b(js: range) -> list[str]:              # the b_j w rows that are not zero
        return [t for j in js for l, t in enumerate(aff(f"bw{j}_", [(b[j], "w")]))
                if bw(j, l)]

    L.append("    if constexpr (ST == 0) {")
    L += [f"      const T x{j} = p.x0[{j} * M + r];" for j in range(o)]
    for j in range(4):
        L += aff(f"ra{j}_", [(CA[j], "x")])
    L += aff_b(range(3))
    L += [f"      zi[{l}] = ra0_{l} + h2 * (ra1_{l}{bw(0, l)});" for l in range(py)]
    L += [f"      c.S[{Y3 + l} * N + i] = ra0_{l} + h2 * ra1_{l} + hh4 * (ra2_{l}{bw(1, l)});"
          for l in range(py)]
    L += [f"      c.S[{Y4 + l} * N + i] = ra0_{l} + h * ra1_{l} + hh2 * ra2_{l}"
          f" + hhh4 * (ra3_{l}{bw(2, l)});" for l in range(py)]
    L += st_w(1)
    L.append("    } else if constexpr (ST == 1) {")
    L += aff_b(range(2))
    L += [f"      zi[{l}] = c.S[{Y3 + l} * N + i]"
          + (f" + h2 * bw0_{l};" if bw(0, l) else ";") for l in range(py)]
    L += [f"      c.S[{Y4 + l} * N + i] += hh2 * bw1_{l};" for l in range(py) if bw(1, l)]
    L += st_w(2)
    L.append("    } else if constexpr (ST == 2) {")
    L += aff_b(range(1))
    L += [f"      zi[{l}] = c.S[{Y4 + l} * N + i]"
          + (f" + h * bw0_{l};" if bw(0, l) else ";") for l in range(py)]
    L += st_w(3)
    L.append("    } else {          // the step: x_{n+1}, and y(x_{n+1}) for stage 1 of the next")
    L += [f"      const T x{j} = p.x0[{j} * M + r];" for j in range(o)]
    L += ld_w("wa", 1) + ld_w("wb", 2) + ld_w("wc", 3)
    L += aff("k1_", [(A, "x"), (B, "wa")])
    L += [f"      const T s2_{j} = x{j} + h2 * k1_{j};" for j in range(o)]
    L += aff("k2_", [(A, "s2_"), (B, "wb")])
    L += [f"      const T s3_{j} = x{j} + h2 * k2_{j};" for j in range(o)]
    L += aff("k3_", [(A, "s3_"), (B, "wc")])
    L += [f"      const T s4_{j} = x{j} + h * k3_{j};" for j in range(o)]
    L += aff("k4_", [(A, "s4_"), (B, "w")])
    L += [f"      const T ax{j} = ((x{j} + h6 * k1_{j}) + h3 * k2_{j}) + h3 * k3_{j}"
          f" + h6 * k4_{j}; p.xa[{j} * M + r] = ax{j};" for j in range(o)]
    L += ["  " + t for t in _next_y(C, py, "ax")]
    L.append("    }\n  }\n}")
    return L


def _next_protocol(n: int, q: int, py: int, cv: str) -> list[str]:
    """Code for the next stage's chi graph columns of agent i (declaring its row zi of Z)
    and its own input v = -K chi (into W, for the delay pass), from next-stage values
    ``cv``."""
    L = _minus_K("vw", cv, q, n)
    L.append("    T* zi = c.Z + i * NZP;")
    L += [f"    zi[{py + j}] = {cv}{j};" for j in range(n)]
    L += [f"    c.W[{j} * c.N + i] = vw{j};" for j in range(q)]
    return L


def _next_inputs(Ck: np.ndarray, n: int, q: int, py: int, xv: str,
                 cv: str) -> list[str]:
    """Both: all next-stage graph columns (y, chi) and the own input of agent i."""
    return _next_protocol(n, q, py, cv) + _next_y(Ck, py, xv)


def _fold(line: str, width: int = WIDTH) -> list[str]:
    """A generated line of C++ as lines of at most ``width`` characters where it can be
    broken: statements one per line, then a sum after its ``+`` signs or an argument list
    after its commas (continuation lines indented 4 more). C++ ignores the line breaks, so
    the code (and its order of floating-point operations) is the same. A comment or
    preprocessor line stays as it is."""
    if len(line) <= width or "//" in line or line.lstrip().startswith("#"):
        return [line]
    ind = line[:len(line) - len(line.lstrip())]
    stmts = line.strip().split("; ")
    if len(stmts) > 1:
        out = []
        for k, t in enumerate(stmts):
            out += _fold(ind + (t if k == len(stmts) - 1 else t + ";"), width)
        return out
    for sep, lead in ((" + ", "+ "), (", ", "")):
        parts = line.split(sep)
        if len(parts) < 2:
            continue
        out, cur = [], parts[0]
        for part in parts[1:]:
            if len(cur) + len(sep) + len(part) <= width:
                cur += sep + part
            else:
                out.append(cur + sep.rstrip() if not lead else cur)
                cur = ind + "    " + lead + part
        return out + [cur]
    return [line]


def _lines(chunks: list[str]) -> str:
    """Generated chunks (each one or more lines) as folded text (:func:`_fold`)."""
    return "\n".join(f for c in chunks for ln in c.split("\n") for f in _fold(ln)) + "\n"


_GENERATED = "// Generated by jaxsync/sim/kernel.py: {what}."


def _args_h(nt: int) -> str:
    """``jaxsync_args.h``: the number of agent types and the struct Args of the FFI
    arguments (:data:`FFI_ARGS`: per buffer its data and shape; per attribute its value),
    which the binding fills and the model's kernel reads."""
    L = [_GENERATED.format(what="the FFI arguments' struct, from kernel.FFI_ARGS"),
         "",
         f"constexpr int NT = {nt};   // agent types",
         "",
         "template <typename T>",
         "struct Args : Sizes<NT> {"]
    for a in FFI_ARGS:
        if a.role == "attr":
            L.append(f"  {a.dtype} {a.name};   // {a.doc}")
            continue
        ct = "T" if a.dtype == "T" else "int32_t"
        const = "const " if a.role == "in" else ""
        dim = "[NT]" if a.per_type else ""
        L.append(f"  // {a.role}: {a.doc}")
        L.append(f"  {const}{ct}* {a.name}{dim}; Dims {a.name}_dims{dim};")
    L.append("};")
    return _lines(L)


def _model_h(n: int, q: int, py: int, orders: list[int], dtype: str) -> str:
    """``jaxsync_model.h``: the closed loop's sizes and the kernel's precision."""
    nz = py + n + q
    nzp = -(-nz // 8) * 8 if nz > 4 else 4
    nt = len(orders)
    L = [_GENERATED.format(what="one closed loop's sizes and precision"),
         "",
         "// protocol states, inputs and outputs per agent; graph columns (y, chi, w), "
         "padded",
         f"constexpr int NP = {n}, NQ = {q}, NY = {py}, NZ = {nz}, NZP = {nzp};",
         f"constexpr int64_t BLK = {BLK};   // agents per block of a stage (see stage)",
         f"constexpr int ORD[{nt}] = {{{', '.join(map(str, orders))}}};   "
         "// state order per agent type",
         f"using Real = {'double' if dtype == 'float64' else 'float'};   // the precision"]
    return _lines(L)


def _ffi_type(a: FfiArg) -> str:
    el = "DT" if a.dtype == "T" else "ffi::S32"
    return f"ffi::{'Buffer' if a.role == 'in' or a.role == 'inout' else 'ResultBuffer'}<{el}>"


def _ffi_h(nt: int, dtype: str = "float64") -> str:
    """``jaxsync_ffi.h``: the FFI handler of ``dtype``, Regular64 (float64) or Regular32
    (float32), its arguments, binding and comments made from :data:`FFI_ARGS`; it runs
    the model the attribute ``model`` names. One precision per build: XLA's FFI templates
    take most of a build's time for each handler."""
    params, binds, chain = [], [], []
    ins = [a for a in FFI_ARGS if a.role in ("in", "inout")]
    res = [a for a in FFI_ARGS if a.role in ("inout", "out")]
    attrs = [a for a in FFI_ARGS if a.role == "attr"]

    def names(a: FfiArg, suffix: str = "") -> list[tuple[str, str]]:
        if a.per_type:
            return [(f"{a.name}{k}{suffix}", f"[{k}]") for k in range(nt)]
        return [(a.name + suffix, "")]

    for a in ins:
        for nm, idx in names(a):
            params.append(f"{_ffi_type(a)} {nm},   // {a.role}: {a.doc}")
            chain.append(f"      .template Arg<{_ffi_type(a)}>()   // {nm}")
            if a.role == "in":
                binds.append(f"  bind_in(a.{a.name}{idx}, a.{a.name}_dims{idx}, {nm});")
            else:
                binds.append(f"  bind_inout(a.{a.name}{idx}, a.{a.name}_dims{idx}, {nm}, "
                             f"{nm}_out);")
    for a in res:
        sfx = "_out" if a.role == "inout" else ""
        for nm, idx in names(a, sfx):
            ty = f"ffi::ResultBuffer<{'DT' if a.dtype == 'T' else 'ffi::S32'}>"
            params.append(f"{ty} {nm},   // result: {a.doc}")
            chain.append(f"      .template Ret<ffi::Buffer<{ty.split('<', 1)[1]}>()   // {nm}")
            if a.role == "out":
                binds.append(f"  bind_out(a.{a.name}{idx}, a.{a.name}_dims{idx}, {nm});")
    for k, a in enumerate(attrs):
        params.append(f"{a.dtype} {a.name}{',' if k < len(attrs) - 1 else ''}   // {a.doc}")
        chain.append(f'      .template Attr<{a.dtype}>("{a.name}")')
        binds.append(f"  a.{a.name} = {a.name};")
    chain[-1] += ";"
    L = [_GENERATED.format(what="the FFI handler, from kernel.FFI_ARGS"),
         "",
         "// One call of the kernel: the arguments bound to Args, then the model's entry.",
         "template <ffi::DataType DT>",
         "static ffi::Error Impl("]
    L += ["    " + t for t in params]
    L += ["    ) {", "  Args<ffi::NativeType<DT>> a;"] + binds
    L += ["  return call(a.model, a);", "}", ""]
    L += ["// The binding of Impl: the same arguments in the same order.",
          "template <ffi::DataType DT>",
          "static auto binding() {",
          "  return ffi::Ffi::Bind()"] + chain + ["}", ""]
    bits, ty = _PRECISION[dtype]
    L += [f"XLA_FFI_DEFINE_HANDLER_SYMBOL(Regular{bits}, Impl<ffi::{ty}>, "
          f"binding<ffi::{ty}>());"]
    return _lines(L)


def _stages_h(params) -> str:
    """``jaxsync_stages.h``: the stage functions of one closed loop (NumPy ``params``, a
    network.Params).

    Per RK4 stage and block of agents, two loops (structure of arrays, so the compiler
    vectorises them over agents) do everything local: per agent type k, the agent
    x' = A_k x + B_k w: the next stage's graph column y = C_k x from x_n and the stage
    inputs so far, and at stage 4 the step (``_type_stage``: no stage state is stored);
    for all types alike (``proto``), the protocol (`pscp-con`: xhat' = A xhat + B zh2 +
    F (zeta - C xhat), chi' = A chi + B w + xhat - zh1), its RK4 sum and next stage state,
    the history write of t_n (stage 1), the next stage's own input v = -K chi and chi
    columns. The graph sum sum_j a_ij (Z_i - Z_j) is the only loop across agents (rows of
    8 columns: one vector operation per edge; csrc/rk4_kernel.cc), the delayed inputs a
    pass of their own.
    """
    A, B, C, F = (np.asarray(M, float) for M in (params.A, params.B, params.C, params.F))
    q = np.shape(params.K)[0]          # K itself is an input (the tuner changes it)
    n, py = A.shape[0], C.shape[0]
    nz = py + n + q
    nt = len(params.Ak)
    orders = [np.asarray(a).shape[0] for a in params.Ak]
    L = [_GENERATED.format(what="one closed loop's stage functions")]
    FC = F @ C
    # the protocol's stage function (the same for every agent type): xhat, chi of agents
    # i0 <= i < i1, their history slot, the next stage's chi columns and own input v
    L.append("template <typename T, int ST> static void proto(const Ctx<T>& c, "
             "const Ptr<T>& p, int64_t i0, int64_t i1) {")
    L.append("  const T* H = ST == 0 ? p.h0 : p.hs;")
    L.append("  const T* Cc = ST == 0 ? p.c0 : p.cs;")
    L.append("  const T cst = ST == 0 ? c.h / 2 : (ST == 1 ? c.h / 2 : c.h);")
    L.append("  const T wt = (ST == 0 || ST == 3) ? c.h / 6 : c.h / 3;")
    L.append("  const int64_t N = c.N;")
    L.append(_load_K(q, n))
    L.append("#pragma GCC ivdep\n  for (int64_t i = i0; i < i1; ++i) {")
    L += [f"    const T h{j} = H[{j} * N + i]; const T c{j} = Cc[{j} * N + i];"
          for j in range(n)]
    L += [f"    const T w{j} = c.W[{j} * N + i];" for j in range(q)]
    L += [f"    const T g{j} = c.G[(i - i0) * NZP + {j}];" for j in range(nz)]
    # zeta = g[0:py], zh1 = g[py:py+n], zh2 = g[py+n:]
    Gz = np.zeros((n, nz)); Gz[:, :py] = F; Gz[:, py + n:] = B
    Gc = np.zeros((n, nz)); Gc[:, py:py + n] = -np.eye(n)
    L += _affine("dh", [(A - FC, "h"), (Gz, "g")])
    L += _affine("dc", [(A, "c"), (B, "w"), (np.eye(n), "h"), (Gc, "g")])
    L.append("    if (ST == 0) {   // history slot of t_n: (v_n, h v'(t_n)), v = -K chi")
    L += _minus_K("hv", "c", q, n)
    L += _minus_K("hm", "dc", q, n)
    L.append("      T* slot = c.buf + (i * c.L + c.nm) * 2 * NQ;")
    L += [f"      slot[{j}] = hv{j}; slot[NQ + {j}] = c.h * hm{j};" for j in range(q)]
    L.append("    }")
    for v, d in (("h", "dh"), ("c", "dc")):     # at stage 1 the state is already loaded
        L += [f"    const T a{v}{j} = (ST == 0 ? {v}{j} : p.{v}a[{j} * N + i])"
              f" + wt * {d}{j}; p.{v}a[{j} * N + i] = a{v}{j};" for j in range(n)]
    L.append("    if (ST < 3) {")
    for v, d in (("h", "dh"), ("c", "dc")):
        L += [f"      const T s{v}{j} = (ST == 0 ? {v}{j} : p.{v}0[{j} * N + i]) + cst * {d}{j}; "
              f"p.{v}s[{j} * N + i] = s{v}{j};" for j in range(n)]
    L += ["  " + t for t in _next_protocol(n, q, py, "sc")]
    L.append("    } else {          // the step's end: stage 1 inputs of the next step")
    L += ["  " + t for t in _next_protocol(n, q, py, "ac")]
    L.append("    }\n  }\n}")
    for k in range(nt):
        o = orders[k]
        Akk, Bkk, Ckk = (np.asarray(M[k], float) for M in (params.Ak, params.Bk, params.Ck))
        # the stage function of agent type k: the next stage's y columns, and at stage 4
        # the step's x (see _type_stage)
        L += _type_stage(k, Akk, Bkk, Ckk, q, py)
        # the inputs of stage 1 from the state (the first step of a call)
        L.append(f"template <typename T> static void prologue_{k}(const Ctx<T>& c, "
                 f"const Ptr<T>& p, int64_t off, int64_t M, int64_t r0, int64_t r1) {{")
        L.append("  const int64_t N = c.N;")
        L.append(_load_K(q, n))
        L.append("  for (int64_t r = r0; r < r1; ++r) {")
        L.append("    const int64_t i = off + r;")
        L += [f"    const T x{j} = p.x0[{j} * M + r];" for j in range(o)]
        L += [f"    const T c{j} = p.c0[{j} * N + i];" for j in range(n)]
        L += _next_inputs(Ckk, n, q, py, "x", "c")
        L.append("  }\n}")
        # the outputs y = C_k x of its agents (rows of NY, packed agent order)
        L.append(f"template <typename T> static void output_{k}(const Ptr<T>& p, "
                 f"int64_t off, int64_t M, T* __restrict Y) {{")
        L.append("  for (int64_t r = 0; r < M; ++r) {")
        L += [f"    const T x{j} = p.x0[{j} * M + r];" for j in range(o)]
        L += _affine("yy", [(Ckk, "x")])
        L += [f"    Y[(off + r) * NY + {j}] = yy{j};" for j in range(py)]
        L.append("  }\n}")
    # the dispatchers. prologue: every type's loop over this thread's agents
    # r0[k] <= r < r1[k] of that type, then their delayed inputs. stage: the same in blocks
    # of BLK agents (graph sum, the type's next y or step, the protocol, the delayed
    # inputs of the block), so the arrays one pass writes and the next reads (G, W, Z)
    # stay in L1
    args = ("const Ctx<T>& c, Ptr<T>* p, const int64_t* off, const int64_t* M, "
            "const int64_t* r0, const int64_t* r1")
    L.append(f"template <typename T> static void prologue({args}) {{")
    L += [f"  prologue_{k}<T>(c, p[{k}], off[{k}], M[{k}], r0[{k}], r1[{k}]);"
          for k in range(nt)]
    L += [f"  delay_pass<T, 0, false>(c, c.n, off[{k}] + r0[{k}], off[{k}] + r1[{k}]);"
          for k in range(nt)]
    L.append("}")
    L.append(f"template <typename T, int ST, typename GF> static void stage({args}, "
             "const GF& graph_rows) {")
    L.append("  const int64_t nd = ST == 3 ? c.n + 1 : c.n;")
    for k in range(nt):
        L.append(f"  for (int64_t b = r0[{k}]; b < r1[{k}]; b += BLK) {{")
        L.append(f"    const int64_t e = std::min(b + BLK, r1[{k}]), i0 = off[{k}] + b, "
                 f"i1 = off[{k}] + e;")
        L.append("    graph_rows(i0, i1);")
        L.append(f"    stage_{k}<T, ST>(c, p[{k}], off[{k}], M[{k}], b, e);")
        L.append("    proto<T, ST>(c, p[0], i0, i1);")
        L.append("    delay_pass<T, (ST + 1) % 4, true>(c, nd, i0, i1);")
        L.append("  }")
    L.append("}")
    L.append("template <typename T> static void output(Ptr<T>* p, const int64_t* off, "
             "const int64_t* M, T* Y) {")
    L += [f"  output_{k}<T>(p[{k}], off[{k}], M[{k}], Y);" for k in range(nt)]
    L.append("}")
    return _lines(L)


class Sources(NamedTuple):
    """The C++ sources of one shared library: ``(file name, text)`` pairs, the first the
    file compiled, the others what it includes."""

    files: tuple[tuple[str, str], ...]

    def text(self, name: str) -> str:
        """The text of file ``name``."""
        return dict(self.files)[name]


class KernelSources(NamedTuple):
    """The two libraries of one closed loop's kernel in one precision: the model's
    (``rk4_kernel.cc`` with the generated ``jaxsync_args.h``, ``jaxsync_model.h`` and
    ``jaxsync_stages.h``) and the FFI binding's (``rk4_binding.cc`` with
    ``jaxsync_args.h`` and ``jaxsync_ffi.h``), which depends on the number of agent types
    and the precision only."""

    model: Sources
    binding: Sources


class Target(NamedTuple):
    """A built kernel (:func:`build`): the FFI target of its binding (one per number of
    agent types and precision), the model's key (the call's attribute ``model``) and the
    precision."""

    name: str
    model: str
    dtype: str


#: the model-independent C++ files (package data, next to this module)
SHARED_H = "csrc/rk4_shared.h"
BINDING = "csrc/rk4_binding.cc"


def _package_file(path: str) -> str:
    return resources.files(__package__).joinpath(path).read_text()


def template() -> str:
    """The model-independent C++ source of the model's library (package data)."""
    return _package_file(TEMPLATE)


#: the kernel's precisions: the handler's bits (its symbol RegularBITS) and FFI type
_PRECISION = {"float64": ("64", "F64"), "float32": ("32", "F32")}


def sources(params, dtype: str = "float64") -> KernelSources:
    """The kernel's C++ sources for one closed loop (NumPy network.Params) in one
    precision (``float64`` or ``float32``)."""
    if dtype not in _PRECISION:
        raise ValueError(f"dtype {dtype!r}: the kernel is built for float64 or float32")
    n = np.shape(params.A)[0]
    q, py = np.shape(params.K)[0], np.shape(params.C)[0]
    orders = [np.asarray(a).shape[0] for a in params.Ak]
    shared = ("rk4_shared.h", _package_file(SHARED_H))
    args = ("jaxsync_args.h", _args_h(len(orders)))
    model = Sources((("rk4_kernel.cc", template()), shared, args,
                     ("jaxsync_model.h", _model_h(n, q, py, orders, dtype)),
                     ("jaxsync_stages.h", _stages_h(params))))
    binding = Sources((("rk4_binding.cc", _package_file(BINDING)), shared, args,
                       ("jaxsync_ffi.h", _ffi_h(len(orders), dtype))))
    return KernelSources(model=model, binding=binding)


def _cache_dir() -> Path:
    from ..cache import folder
    return folder("kernels")


@functools.cache
def cpu_tag() -> str:
    """A hash of the CPU's feature flags (what ``-march=native`` and XLA build for)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("flags"):
                return hashlib.sha256(line.encode()).hexdigest()[:8]
    except OSError:
        pass
    return platform.machine()


#: g++ flags of the model's library (the steps: optimised for this CPU)
FLAGS = ["-O3", "-march=native", "-std=c++17", "-shared", "-fPIC", "-pthread",
         "-fno-math-errno", "-w"]
#: g++ flags of the binding's library (it decodes the arguments once per call: not
#: worth optimising, so it builds quickly)
BINDING_FLAGS = ["-O0", "-std=c++17", "-shared", "-fPIC", "-w"]


def _key(src: Sources, cxx: str, flags: list[str] = FLAGS) -> str:
    """The cache key of a build: every source file, the compiler, its flags, the CPU's
    feature flags and the JAX version (whose FFI header the binding is built against)."""
    import jax
    text = "\0".join(f"{n}\0{t}" for n, t in src.files) + " ".join(flags) + cxx \
        + cpu_tag() + jax.__version__
    return hashlib.sha256(text.encode()).hexdigest()[:16]


class _Job(NamedTuple):
    """One library to compile: its sources, flags and cache file."""

    src: Sources
    flags: list[str]
    so: Path


def _compile(jobs: list[_Job], cxx: str) -> None:
    """Compile each job's sources into its shared library, the compilers running at once
    (atomically: a concurrent build never sees half of a library); RuntimeError with the
    compiler's errors if one fails."""
    import jax

    from ..cache import write_atomic
    if shutil.which(cxx) is None:
        raise RuntimeError(f"no C++ compiler '{cxx}' on PATH (set CXX)")
    with tempfile.TemporaryDirectory() as tmp:
        procs = []
        for k, job in enumerate(jobs):
            d = Path(tmp) / str(k)
            d.mkdir()
            for name, text in job.src.files:
                (d / name).write_text(text)
            cmd = [cxx, *job.flags, f"-I{d}", f"-I{jax.ffi.include_dir()}",
                   str(d / job.src.files[0][0]), "-o", str(d / "lib.so")]
            procs.append(subprocess.Popen(cmd, stdout=subprocess.DEVNULL,
                                          stderr=subprocess.PIPE, text=True))
        errs = [p.communicate()[1] for p in procs]
        failed = []
        for k, (job, proc, err) in enumerate(zip(jobs, procs, errs)):
            if proc.returncode == 0:        # kept even where the other one failed
                write_atomic(job.so, (Path(tmp) / str(k) / "lib.so").read_bytes())
            else:
                failed += [ln for ln in err.splitlines() if "error" in ln] or [err.strip()]
        if failed:
            raise RuntimeError(f"{cxx} failed: {' | '.join(failed)[:800]}")


def build(params, dtype: str = "float64") -> Target:
    """Compile (or find in the cache) and register the kernel of ``params`` (NumPy
    network.Params) in precision ``dtype``: the model's library, and the binding's of its
    number of agent types and precision where this machine has not built it yet; the
    model registered with the binding, the binding's handler with XLA (once per process).
    :class:`~jaxsync.errors.KernelBuildError` where it cannot be built (again at once for a
    build that failed before in this process)."""
    with _BUILD_LOCK:              # one build at a time in a process (threads share it)
        return _build(params, dtype)


def _build(params, dtype: str) -> Target:
    import jax

    from ..cache import exclusive
    src = sources(params, dtype)
    cxx = os.environ.get("CXX", "g++")
    key, bkey = _key(src.model, cxx), _key(src.binding, cxx, BINDING_FLAGS)
    if key in _REGISTERED:
        return _REGISTERED[key]
    if key in _FAILED:
        raise KernelBuildError(f"the compiled CPU kernel did not build: {_FAILED[key]}")
    so, bso = _cache_dir() / f"rk4_{key}.so", _cache_dir() / f"rk4_binding_{bkey}.so"
    bits = _PRECISION[dtype][0]
    name = f"jaxsync_rk4_{bkey}_{bits}"
    try:
        jobs = [j for j in (_Job(src.model, FLAGS, so), _Job(src.binding, BINDING_FLAGS, bso))
                if not j.so.exists()]
        if jobs:
            # another process building the same libraries (a study's shards starting
            # together) builds them once: this one waits, then finds them
            with exclusive(*(j.so for j in jobs)):
                jobs = [j for j in jobs if not j.so.exists()]
                if jobs:
                    _compile(jobs, cxx)
        if bkey not in _BINDINGS:
            blib = ctypes.CDLL(str(bso))
            blib.jaxsync_register.argtypes = [ctypes.c_char_p, ctypes.c_void_p]
            blib.jaxsync_register.restype = None
            jax.ffi.register_ffi_target(name, jax.ffi.pycapsule(getattr(blib, f"Regular{bits}")),
                                        platform="cpu")
            _BINDINGS[bkey] = blib
        lib = ctypes.CDLL(str(so))
        _BINDINGS[bkey].jaxsync_register(key.encode(),
                                         ctypes.cast(lib.jaxsync_entry, ctypes.c_void_p))
        _MODELS[key] = lib
    except Exception as e:   # noqa: BLE001 (any failure is the build's: reported as one)
        _FAILED[key] = str(e)
        raise KernelBuildError(f"the compiled CPU kernel did not build: {e}") from e
    _REGISTERED[key] = Target(name=name, model=key, dtype=dtype)
    return _REGISTERED[key]


def warn_unavailable(err: KernelBuildError) -> None:
    """The one-time warning that the JAX step runs instead of a kernel that did not
    build (kernel mode ``auto``)."""
    if not _WARNED["done"]:
        _WARNED["done"] = True
        why = str(err).removeprefix("the compiled CPU kernel did not build: ")
        warnings.warn(f"jaxsync: the compiled CPU kernel is not available ({why}); "
                      f"using the JAX step (slower)", RuntimeWarning, stacklevel=3)


def _expand(arg: FfiArg, value) -> list:
    """The values of one FFI argument: one per agent type for a per-type one."""
    return list(value) if arg.per_type else [value]


def kernel_outputs(target: Target, ins: KernelInputs, n_out: int, h: float, record_y: bool,
                   p: int, plan: Plan = Plan(1, 1)) -> KernelOut:
    """``n_out`` (static) outputs of ``ins.steps`` (traced, >= 0) RK4 steps each from step
    ``ins.n >= 2`` (traced) of every sample (leading axis) by the compiled kernel, with
    batch._chunk's per-output work done in the kernel too: after each output a sample
    whose state leaves [-thr, thr] (per sample, ``GROWTH max(size(0), 1)``) or is not
    finite is set to zero, state and history, and flagged. The state and buffer returned
    are those integrate.rk4_step would give after as many calls (and the freezes); see
    :class:`KernelOut`, p: the outputs per agent. ``plan``: the threads of this call's
    samples (:func:`plan`). ``target``: the model's built kernel (:func:`build`), in the
    batch's precision. The call's arguments are :data:`FFI_ARGS`."""
    import jax
    import jax.numpy as jnp

    from .integrate import StepState
    CALLS["traced"] += 1
    dt = ins.buf.dtype
    if jnp.dtype(dt) != jnp.dtype(target.dtype):
        raise ValueError(f"the kernel was built for {target.dtype}, the batch is {dt}")
    S, N = ins.buf.shape[:2]
    nth, team = plan
    cast = {"T": dt, "S32": jnp.int32}
    args = []
    for a in FFI_ARGS:
        if a.role in ("in", "inout"):
            for v in _expand(a, attrgetter(a.source)(ins)):
                v = jnp.asarray(v, cast[a.dtype])
                args.append(v.reshape(1) if v.ndim == 0 else v)
    n_alias = sum(len(_expand(a, attrgetter(a.source)(ins)))
                  for a in FFI_ARGS if a.role == "inout")
    out_shapes = {"e": (S, n_out), "y": (S, n_out if record_y else 0, N, p), "div": (S,)}
    outs = [jax.ShapeDtypeStruct(v.shape, v.dtype) for v in args[:n_alias]]
    outs += [jax.ShapeDtypeStruct(out_shapes[a.source], cast[a.dtype])
             for a in FFI_ARGS if a.role == "out"]
    attr_values = {"h": np.float64(h), "threads": np.int64(nth), "team": np.int64(team),
                   "model": target.model}
    attrs = {a.name: attr_values[a.source] for a in FFI_ARGS if a.role == "attr"}
    call = jax.ffi.ffi_call(target.name, outs,
                            input_output_aliases={k: k for k in range(n_alias)},
                            vmap_method="sequential")
    res = list(call(*args, **attrs))
    got = {}
    for a in FFI_ARGS:
        if a.role in ("inout", "out"):
            k = len(_expand(a, attrgetter(a.source)(ins))) if a.role == "inout" else 1
            vals, res = res[:k], res[k:]
            got[a.source] = tuple(vals) if a.per_type else vals[0]
    state = StepState(x=got["state.x"], xhat=got["state.xhat"], chi=got["state.chi"])
    return KernelOut(state=state, buf=got["buf"], e=got["e"], y=got["y"],
                     div=got["div"] != 0)
