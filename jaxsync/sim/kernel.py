"""A compiled CPU kernel for the RK4 steps n >= 2 of integrate.rk4_step, called from the
JAX scan through XLA's FFI (``jax.ffi.ffi_call``).

Why: XLA's CPU backend runs one step of N = 2,000 agents as about 220 small kernels whose
minor dimension is 1 to 8 (BENCHMARKS.md, "Why the throughput goals are missed"), at about
1.5e6 agent-steps/s; the step itself is about 600 floating-point operations per agent.
This module writes the *same* step as C++ generated per closed loop: the matrices as
literals (their zeros skipped: the compensated agents are sparse) except the protocol gain
K, an input (so tuning, which changes only K, reuses one build); each RK4 stage in blocks
of BLK agents (so what one pass writes and the next reads stays in L1): the block's graph
sums (a loop over the receiver-sorted edge list with 8 columns per row), one loop over
the block's agents of its type and one protocol loop shared by the types, both in
structure-of-arrays layout that the compiler vectorises, then the block's delayed inputs
(vectorised: reused or gathered, ``delay_pass``). It is compiled
once per model with the system's C++ compiler (``$CXX``, default ``g++``; cached in the
``kernels`` folder of jaxsync's cache (cache.py: ``$JAXSYNC_CACHE/kernels``, default
``~/.cache/jaxsync/kernels``) by a hash of the source, the flags, the
CPU's feature flags and the JAX version).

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

``run_batch`` uses it for forward simulation on CPU devices (it is not differentiable: the
tuner's ``advance`` stays pure JAX); ``JAXSYNC_KERNEL=jax`` (or ``kernel_mode='jax'``) turns
it off, ``=c`` makes a failed build an error instead of a one-time warning and the JAX
step.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import platform
import shutil
import subprocess
import tempfile
import warnings
from pathlib import Path

import numpy as np

from ..errors import ScenarioError

_REGISTERED: dict[str, str] = {}     # source hash -> FFI target name
_FAILED: dict[str, str] = {}         # source hash -> why the build failed
_WARNED = {"done": False}
CALLS = {"traced": 0}                # kernel calls traced (tests check it is used)


MODES = ("auto", "jax", "c")

#: the packed batch arrays (network.pack, delay_table) the kernel reads
INPUTS = ("base", "hw", "flag", "u", "arrive", "arrive_w", "src", "dst", "w", "deg")


#: agents per thread below which a sample's agents are not split between threads: the
#: graph sum of each stage reads the columns the other threads have just written, and on
#: the 2-core test machine one network ran slower on 2 threads than on 1 up to N = 5,000
#: (N = 1,000: 0.4x; 5,000: 1.0x; 10,000: 1.3x; 20,000: 1.7x; BENCHMARKS.md)
MIN_AGENTS = 4096

#: Agents per block of an RK4 stage (the generated ``stage``): a block's graph sums, its
#: agents' type and protocol loops and its delayed inputs run one after the other, so what
#: one pass writes and the next reads stays in L1. Against 128 (BENCHMARKS.md, "Blocks and
#: gathers"): 64 0.98x, 256 0.94x at N = 2,000.
BLK = 128


def cores() -> int:
    """CPU cores this process may run on (its affinity set where the OS tells it)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:           # not on Linux
        return os.cpu_count() or 1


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


def plan(S: int, N: int, threads: int) -> tuple[int, int]:
    """``(threads, team)`` for one call on S samples of N agents: teams of ``team`` threads
    take the samples in turn, a team's threads split a sample's agents (at least
    MIN_AGENTS each). One thread per sample where there are as many samples as threads."""
    if threads <= 1 or S < 1:
        return 1, 1
    if S >= threads:
        return threads, 1
    team = max(1, min(threads // S, N // MIN_AGENTS))
    return team * min(S, threads // team), team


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


def generate(params: dict) -> str:
    """The C++ source of the kernel for one closed loop (NumPy ``params`` of network.pack).

    Per RK4 stage and block of agents, two loops (structure of arrays, so the compiler
    vectorises them over agents) do everything local: per agent type k, the agent
    x' = A_k x + B_k w: the next stage's graph column y = C_k x from x_n and the stage
    inputs so far, and at stage 4 the step (``_type_stage``: no stage state is stored);
    for all types alike (``proto``), the protocol (`pscp-con`: xhat' = A xhat + B zh2 +
    F (zeta - C xhat), chi' = A chi + B w + xhat - zh1), its RK4 sum and next stage state,
    the history write of t_n (stage 1), the next stage's own input v = -K chi and chi
    columns. The graph sum sum_j a_ij (Z_i - Z_j) is the only loop across agents (rows of
    8 columns: one vector operation per edge), the delayed inputs a pass of their own.
    """
    A, B, C, F = (np.asarray(params[k], float) for k in ("A", "B", "C", "F"))
    q = np.shape(params["K"])[0]       # K itself is an input (the tuner changes it)
    n, py = A.shape[0], C.shape[0]
    nz = py + n + q
    nzp = -(-nz // 8) * 8 if nz > 4 else 4
    nt = len(params["Ak"])
    orders = [np.asarray(a).shape[0] for a in params["Ak"]]
    L = ['#include <algorithm>\n#include <atomic>\n#include <cmath>\n#include <cstdint>\n#include <cstring>\n#include <limits>\n#include <memory>\n#include <thread>\n#include <type_traits>\n#include <utility>\n#include <vector>\n'
         '#include "xla/ffi/api/ffi.h"\nnamespace ffi = xla::ffi;\n',
         f"constexpr int NP = {n}, NQ = {q}, NY = {py}, NZ = {nz}, NZP = {nzp}, NT = {nt};",
         f"constexpr int64_t BLK = {BLK};   // agents per block of a stage (see stage)",
         f"constexpr int ORD[{nt}] = {{{', '.join(map(str, orders))}}};", _HEAD]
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
        Akk, Bkk, Ckk = (np.asarray(params[m][k], float) for m in ("Ak", "Bk", "Ck"))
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
    L.append(_BODY)
    args = "".join("    .Arg<ffi::Buffer<DT>>()\n" for _ in range(nt))
    rets = "".join("    .Ret<ffi::Buffer<DT>>()\n" for _ in range(nt))
    for T, DT, name in (("double", "ffi::F64", "Regular64"), ("float", "ffi::F32", "Regular32")):
        xs_in = ", ".join(f"ffi::Buffer<{DT}> x{k}" for k in range(nt))
        xs_out = ", ".join(f"ffi::ResultBuffer<{DT}> ox{k}" for k in range(nt))
        L.append(f"static ffi::Error {name}Impl({xs_in}, ffi::Buffer<{DT}> xhat, "
                 f"ffi::Buffer<{DT}> chi, ffi::Buffer<{DT}> buf, ffi::Buffer<ffi::S32> n, "
                 f"ffi::Buffer<ffi::S32> base, ffi::Buffer<{DT}> hw, ffi::Buffer<ffi::S32> flag, "
                 f"ffi::Buffer<{DT}> u, ffi::Buffer<ffi::S32> arrive, ffi::Buffer<{DT}> aw, "
                 f"ffi::Buffer<ffi::S32> nsteps, ffi::Buffer<ffi::S32> src, ffi::Buffer<ffi::S32> dst, ffi::Buffer<{DT}> wgt, "
                 f"ffi::Buffer<{DT}> deg, ffi::Buffer<{DT}> kgain, ffi::Buffer<{DT}> thr, "
                 f"ffi::Buffer<ffi::S32> divin, ffi::Buffer<ffi::S32> valid, {xs_out}, "
                 f"ffi::ResultBuffer<{DT}> oxhat, ffi::ResultBuffer<{DT}> ochi, "
                 f"ffi::ResultBuffer<{DT}> obuf, ffi::ResultBuffer<{DT}> oe, "
                 f"ffi::ResultBuffer<{DT}> oy, ffi::ResultBuffer<ffi::S32> odiv, "
                 f"double h, int64_t threads, int64_t team) {{")
        L.append(f"  Arrays<{T}> a;")
        for k in range(nt):
            L.append(f"  a.x[{k}] = copy_in<{T}>(x{k}, ox{k}); a.slots[{k}] = "
                     f"x{k}.dimensions()[1];")
        L.append(f"""  a.xhat = copy_in<{T}>(xhat, oxhat); a.chi = copy_in<{T}>(chi, ochi);
  a.buf = copy_in<{T}>(buf, obuf);
  auto bd = buf.dimensions();
  a.S = bd[0]; a.N = bd[1]; a.L = bd[2]; a.E = src.dimensions()[1];
  a.base = base.typed_data(); a.hw = hw.typed_data(); a.flag = flag.typed_data();
  a.src = src.typed_data(); a.dst = dst.typed_data(); a.wgt = wgt.typed_data();
  a.deg = deg.typed_data(); a.u = u.typed_data(); a.arrive = arrive.typed_data();
  a.aw = aw.typed_data(); a.K = kgain.typed_data();
  a.thr = thr.typed_data(); a.divin = divin.typed_data(); a.valid = valid.typed_data();
  a.e = oe->typed_data(); a.y = oy->typed_data(); a.div = odiv->typed_data();
  auto ed = oe->dimensions();
  a.nout = ed[1]; a.record_y = oy->element_count() > 0;
  if (kgain.element_count() != NQ * NP)
    return ffi::Error::InvalidArgument("jaxsync kernel: K has the wrong shape");
  if (ed[0] != a.S || thr.element_count() != a.S || divin.element_count() != a.S
      || valid.element_count() != a.S * a.N
      || (a.record_y && oy->element_count() != a.S * a.nout * a.N * NY))
    return ffi::Error::InvalidArgument("jaxsync kernel: output or mask shapes mismatch");
  return run<{T}>(a, n.typed_data()[0], nsteps.typed_data()[0], ({T})h, threads, team);
}}""")
        L.append(f"XLA_FFI_DEFINE_HANDLER_SYMBOL({name}, {name}Impl, ffi::Ffi::Bind()\n{args}"
                 f"    .Arg<ffi::Buffer<DT>>().Arg<ffi::Buffer<DT>>().Arg<ffi::Buffer<DT>>()\n"
                 f"    .Arg<ffi::Buffer<ffi::S32>>().Arg<ffi::Buffer<ffi::S32>>()\n"
                 f"    .Arg<ffi::Buffer<DT>>().Arg<ffi::Buffer<ffi::S32>>()\n"
                 f"    .Arg<ffi::Buffer<DT>>().Arg<ffi::Buffer<ffi::S32>>().Arg<ffi::Buffer<DT>>()\n"
                 f"    .Arg<ffi::Buffer<ffi::S32>>()\n"
                 f"    .Arg<ffi::Buffer<ffi::S32>>().Arg<ffi::Buffer<ffi::S32>>()\n"
                 f"    .Arg<ffi::Buffer<DT>>().Arg<ffi::Buffer<DT>>().Arg<ffi::Buffer<DT>>()\n"
                 f"    .Arg<ffi::Buffer<DT>>().Arg<ffi::Buffer<ffi::S32>>().Arg<ffi::Buffer<ffi::S32>>()\n{rets}"
                 f"    .Ret<ffi::Buffer<DT>>().Ret<ffi::Buffer<DT>>().Ret<ffi::Buffer<DT>>()\n"
                 f"    .Ret<ffi::Buffer<DT>>().Ret<ffi::Buffer<DT>>().Ret<ffi::Buffer<ffi::S32>>()\n"
                 f"    .Attr<double>(\"h\").Attr<int64_t>(\"threads\").Attr<int64_t>(\"team\"));"
                 .replace("DT", DT))
    return "\n".join(L) + "\n"


_HEAD = r"""
// Per sample: the tables and scratch every stage loop reads (Ctx), and per agent type the
// state at t_n (x0) and the next one (xa), structure of arrays
// ([component][agent]); the protocol's xhat (h*) and chi (c*) likewise over all agents.
template <typename T> struct Ctx {
  int64_t N, L, n, nm;               // agents, buffer slots, step n and its slot n mod L
  T h;
  const T* K;                        // the protocol gain, v = -K chi (row-major q x n)
  const int32_t* base; const T* hw; const int32_t* flag;
  const T* u; const int32_t* arrive; const T* aw;
  T* buf; T* W; T* Z; const T* G;   // Z: the graph columns this stage writes
  T* S;                              // the agents' stage scratch (see _type_stage)
  const T* Zr;                       // those the previous stage wrote (its delayed inputs)
  const int32_t* from;               // stage 1 of steps >= from takes stage 4's input
  const int32_t* bq; const T* uq;  // base, u at c = 1/2, 1 (see Team)
};
static inline int64_t wrap(int64_t k, int64_t L) { int64_t r = k % L; return r < 0 ? r + L : r; }

template <typename T> struct Ptr {
  T* x0; T* xa; T* h0; T* hs; T* ha; T* c0; T* cs; T* ca;
};

// Delayed input of agent i at stage abscissa CI (0: c = 0, 1: c = 1/2, 2: c = 1) from the
// ring buffer buf[agent][slot] = (v, h v') (agent-major): the cubic Hermite of the interval
// [t_{n+base}, t_{n+base+1}] with weights hw[i][CI] (extrapolated for delays below one
// step); at CI = 0 with 0 < tau <= h ("birk", flag bit 1) the cubic through
// v(t_{n-2}), v(t_{n-1}), v'(t_{n-1}), v(t_n) (= vnow), weights of
// (v(t_{n-1}), h v'(t_{n-1}), v(t_n), v(t_{n-2})); tau = 0 (bit 0): vnow, the stage's own.
template <typename T, int CI>
static inline void delayed(const Ctx<T>& c, int64_t i, int64_t nm, const T* vnow, T* w) {
  const int32_t f = c.flag[i];
  const T* cw = c.hw + (i * 3 + CI) * 4;
  int64_t k0 = nm + c.base[i * 3 + CI];      // -L < base < 0 (checked on entry)
  k0 += k0 < 0 ? c.L : 0;
  const int64_t k1 = k0 + 1 == c.L ? 0 : k0 + 1;
  const T* g0 = c.buf + (i * c.L + k0) * 2 * NQ;
  const T* g1 = c.buf + (i * c.L + k1) * 2 * NQ;
  for (int j = 0; j < NQ; ++j) {
    T v = cw[0] * g0[j] + cw[1] * g0[NQ + j];
    if (CI == 0) {
      const int64_t km = k0 == 0 ? c.L - 1 : k0 - 1;
      const T* gm = c.buf + (i * c.L + km) * 2 * NQ;
      const T vb = v + cw[2] * vnow[j] + cw[3] * gm[j];
      v = (f & 2) ? vb : v + (cw[2] * g1[j] + cw[3] * g1[NQ + j]);   // as at CI = 2
    } else {
      v += cw[2] * g1[j] + cw[3] * g1[NQ + j];
    }
    w[j] = (f & 1) ? vnow[j] : v;
  }
}

// The delayed input of stage ST of step n for agent i (W holds its own v on entry), also
// into its graph columns: the Hermite value (delayed), 0 before the arrival (query
// t_n + c h - tau < 0; at c = 1 also = 0: the left limit), and in the arrival step
// (t_n < tau < t_{n+1}, n >= 1) the moment-matched stage inputs of
// network._arrival_weights from v, h v' at t_0 and t_1 (stage 1: 0, as before).
template <typename T, int ST>
static inline void delay_one(const Ctx<T>& c, int64_t n, int64_t nm, int64_t i) {
  constexpr int CI = ST == 0 ? 0 : (ST == 3 ? 2 : 1);
  T vv[NQ], ww[NQ];
  for (int j = 0; j < NQ; ++j) vv[j] = c.W[j * c.N + i];
  delayed<T, CI>(c, i, nm, vv, ww);
  const T tq = T(n + c.base[i * 3 + CI]) + c.u[i * 3 + CI];
  const bool before = CI == 2 ? tq <= T(0) : tq < T(0);
  if (before)
    for (int j = 0; j < NQ; ++j) ww[j] = T(0);
  if (ST > 0 && n == c.arrive[i]) {
    const T* cw = c.aw + (i * 3 + (ST - 1)) * 4;
    const T* s0 = c.buf + i * c.L * 2 * NQ; const T* s1 = s0 + 2 * NQ;
    for (int j = 0; j < NQ; ++j)
      ww[j] = cw[0] * s0[j] + cw[1] * s0[NQ + j] + cw[2] * s1[j] + cw[3] * s1[NQ + j];
  }
  for (int j = 0; j < NQ; ++j) { c.W[j * c.N + i] = ww[j]; c.Z[i * NZP + NY + NP + j] = ww[j]; }
}

// delayed() at CI = 1, 2 (no small-delay case there) and the before-arrival 0 of
// delay_one for agents i0 <= i < i1, component j (buf and zw offset by j): one loop of
// gathers from the ring buffer (its own function: the __restrict parameters tell GCC that
// the gathers do not alias the stores). Tables: base bq and u (Team); the Hermite weights
// are computed from u as network.delay_table computes hw (loading them was 2% slower).
template <typename T, int CI>
__attribute__((noinline)) static void lookup(
    const T* __restrict buf, const int32_t* __restrict bq, const T* __restrict uq,
    const int32_t* __restrict fl, T* __restrict w, T* __restrict zw,
    int64_t i0, int64_t i1, int64_t L, int64_t nm, int64_t n) {
  for (int64_t i = i0; i < i1; ++i) {
    int64_t k0 = nm + bq[i];
    k0 += k0 < 0 ? L : 0;
    const int64_t k1 = k0 + 1 == L ? 0 : k0 + 1;
    const int64_t a0 = (i * L + k0) * 2 * NQ, a1 = (i * L + k1) * 2 * NQ;
    const T u = uq[i], u2 = u * u, u3 = u * u * u;   // network.delay_table's hw
    const T v = (T(2) * u3 - T(3) * u2 + T(1)) * buf[a0] + (u3 - T(2) * u2 + u) * buf[a0 + NQ]
        + (T(-2) * u3 + T(3) * u2) * buf[a1] + (u3 - u2) * buf[a1 + NQ];
    const T tq = T(n + bq[i]) + u;
    const bool before = CI == 2 ? tq <= T(0) : tq < T(0);
    const T o = before ? T(0) : ((fl[i] & 1) ? w[i] : v);
    w[i] = o; zw[i * NZP] = o;
  }
}

// The delayed inputs of stage ST of step n for agents i0 <= i < i1 (delay_one), a pass
// of its own (per-agent buffer reads would keep the stage loops from vectorising).
// Without REUSE (the first stage of a call): a scalar loop. Stages 2 and 4: lookup, a
// vectorised loop of gathers, and delay_one for the arrival step. Two of a step's four
// passes take the previous pass's values (its graph columns, Zr) in a vectorised loop
// and recompute only the exceptions: stage 3 queries the point stage 2
// does (c = 1/2, the same history), so it takes stage 2's input but for tau = 0 (its own
// value) and the arrival step; stage 1 of step n + 1 queries t_{n+1} - tau as stage 4 of
// step n did and takes its input from step c.from[i] on (the look-ups agree entry for
// entry: same interval, u and weights, not a small delay; the query past 0, where stage
// 4 has its left limit 0) but in the step after the arrival (stage 4's was the arrival's).
template <typename T, int ST, bool REUSE>
static void delay_pass(const Ctx<T>& c, int64_t n, int64_t i0, int64_t i1) {
  const int64_t nm = wrap(n, c.L);
  const T* __restrict zr = c.Zr + NY + NP;
  T* __restrict zw = c.Z + NY + NP;
  const int32_t* __restrict fl = c.flag; const int32_t* __restrict ar = c.arrive;
  const int32_t* __restrict fr = c.from; const int32_t n32 = (int32_t)n;
  if (REUSE && ST == 2) {
    for (int j = 0; j < NQ; ++j) {
      T* __restrict w = c.W + j * c.N;
      for (int64_t i = i0; i < i1; ++i) {
        const T own = w[i], prev = zr[i * NZP + j];   // both loaded: the loop vectorises
        const T v = (fl[i] & 1) ? own : prev;
        w[i] = v; zw[i * NZP + j] = v;
      }
    }
    for (int64_t i = i0; i < i1; ++i)
      if (ar[i] == n) delay_one<T, ST>(c, n, nm, i);
  } else if (REUSE && ST == 0) {
    for (int j = 0; j < NQ; ++j) {
      T* __restrict w = c.W + j * c.N;
      for (int64_t i = i0; i < i1; ++i) {
        const bool take = (n32 >= fr[i]) & (n32 - 1 != ar[i]);   // no branch
        const T own = w[i], prev = zr[i * NZP + j];
        const T v = take ? prev : own;
        w[i] = v; zw[i * NZP + j] = v;
      }
    }
    for (int64_t i = i0; i < i1; ++i)
      if (n32 < fr[i] || n32 - 1 == ar[i]) delay_one<T, ST>(c, n, nm, i);
  } else if (REUSE) {        // stages 2, 4: delayed() at CI = 1, 2 as one gathering loop
    constexpr int CI = ST == 3 ? 2 : 1;
    const int64_t N = c.N;
    for (int j = 0; j < NQ; ++j)
      lookup<T, CI>(c.buf + j, c.bq + (CI - 1) * N, c.uq + (CI - 1) * N, fl, c.W + j * N,
                    zw + j, i0, i1, c.L, nm, n);
    for (int64_t i = i0; i < i1; ++i)
      if (ar[i] == n) delay_one<T, ST>(c, n, nm, i);
  } else {
    for (int64_t i = i0; i < i1; ++i) delay_one<T, ST>(c, n, nm, i);
  }
}
"""

# The model-independent driver: per sample, transpose in, run the steps, transpose out.
_BODY = r"""
template <typename T> struct Arrays {
  T* x[NT]; int64_t slots[NT];
  T* xhat; T* chi; T* buf;
  int64_t S, L, N, E;
  const int32_t* base; const T* hw; const int32_t* flag;
  const T* u; const int32_t* arrive; const T* aw;
  const int32_t* src; const int32_t* dst; const T* wgt; const T* deg; const T* K;
  const T* thr; const int32_t* divin; const int32_t* valid;   // per sample / agent
  T* e; T* y; int32_t* div; int64_t nout; bool record_y;       // per output
};

template <typename T, typename B, typename R>
static T* copy_in(B& in, R& out) {
  T* o = out->typed_data();
  const T* i = in.typed_data();
  if (o != i) std::memcpy(o, i, sizeof(T) * in.element_count());
  return o;
}


// G_i = deg_i Z_i - sum_{e in row i} a_e Z_{src_e} for rows i0 <= i < i1 (into G's rows
// i - i0: one block of a stage): rows of NZP columns (padding is 0)
template <typename T>
static void graph(int64_t i0, int64_t i1, const int64_t* rp, const int32_t* src, const T* wg,
                  const T* dg, const T* __restrict Z, T* __restrict G) {
  for (int64_t i = i0; i < i1; ++i) {
    T acc[NZP];
    for (int j = 0; j < NZP; ++j) acc[j] = dg[i] * Z[i * NZP + j];
    for (int64_t e = rp[i]; e < rp[i + 1]; ++e) {
      const T ae = wg[e]; const T* zj = Z + (int64_t)src[e] * NZP;
      for (int j = 0; j < NZP; ++j) acc[j] -= ae * zj[j];
    }
    for (int j = 0; j < NZP; ++j) G[(i - i0) * NZP + j] = acc[j];
  }
}

// Does any state entry of a sample leave [-thr, thr] (or is not finite)? batch.py's
// divergence test: max |entry| > GROWTH max(size(0), 1), or not finite.
template <typename T>
static int out_of(const T* __restrict v, int64_t m, T thr) {
  int bad = 0;                               // an int (not bool) flag: the loop vectorises
  for (int64_t r = 0; r < m; ++r) bad |= !(std::abs(v[r]) <= thr);
  return bad;
}
template <typename T>
static bool diverged(const Ptr<T>* p, const int64_t* M, int64_t N, T thr) {
  int bad = out_of<T>(p[0].h0, N * NP, thr) | out_of<T>(p[0].c0, N * NP, thr);
  for (int k = 0; k < NT; ++k) bad |= out_of<T>(p[k].x0, M[k] * ORD[k], thr);
  return bad != 0;
}

// The sync error of metrics.sync_error: max over output components of
// max_i y_i - min_i y_i over the sample's valid agents.
template <typename T>
static T sync_error(const T* Y, const int32_t* valid, int64_t N) {
  T hi[NY], lo[NY];
  for (int j = 0; j < NY; ++j) { hi[j] = -std::numeric_limits<T>::infinity();
                                 lo[j] = std::numeric_limits<T>::infinity(); }
  for (int64_t i = 0; i < N; ++i)
    if (valid[i])
      for (int j = 0; j < NY; ++j) { hi[j] = std::max(hi[j], Y[i * NY + j]);
                                     lo[j] = std::min(lo[j], Y[i * NY + j]); }
  T e = -std::numeric_limits<T>::infinity();
  for (int j = 0; j < NY; ++j) {
    const T d = hi[j] - lo[j];
    if (d != d) return d;                    // NaN propagates, as in jnp.max
    e = std::max(e, d);
  }
  return e;
}

// A reusable barrier for the threads of one team (spinning, then yielding).
struct Barrier {
  std::atomic<int> count{0}, gen{0};
  int n;
  explicit Barrier(int n_) : n(n_) {}
  void wait() {
    if (n == 1) return;
    const int g = gen.load(std::memory_order_acquire);
    if (count.fetch_add(1, std::memory_order_acq_rel) == n - 1) {
      count.store(0, std::memory_order_relaxed);
      gen.store(g + 1, std::memory_order_release);
    } else {
      for (int spin = 0; gen.load(std::memory_order_acquire) == g;)
        if (spin < 200000) ++spin; else std::this_thread::yield();
    }
  }
};

// What the threads of one team share while they run one sample: the scratch arrays
// (state and next state per type; state, stage state and RK4 sum for xhat, chi; the
// agents' stage scratch S (see _type_stage); delayed inputs W; two
// sets of graph columns Z, written by one stage and read by the next one's graph sum;
// outputs Y; the receiver-sorted edges' row starts; the per-agent look-up tables) and the
// flag. The graph sums are per thread and block (run_sample's gblk).
template <typename T> struct Team {
  std::vector<T> X, P, W, S, Z, Y;
  std::vector<int64_t> rp;
  std::vector<int32_t> from, bq;      // bq, uq: base, u at CI = 1, 2 as [CI - 1][agent]
  std::vector<T> uq;
  Barrier bar;
  std::atomic<int> dead{0};
  Team(int64_t nx, int64_t N, int n) : X(2 * nx), P(6 * N * NP), W(N * NQ),
      S(N * (2 * NY + 3 * NQ)),
      Z(2 * N * NZP, T(0)), Y(N * NY), rp(N + 1), from(N), bq(2 * N),
      uq(2 * N), bar(n) {}
};

// Thread `tid` of a team of `nth` runs sample s: per agent type its share of that type's
// agents r0[k] <= r < r1[k] (contiguous, so every loop stays one vectorised loop), one
// barrier after each RK4 stage (the next graph sum reads every agent's columns); thread 0
// does the per-output divergence test, y and sync error between two barriers.
template <typename T>
static void run_sample(Arrays<T>& a, int64_t s, int64_t n0, int64_t steps, T h, Team<T>& tm,
                       int tid, int nth, const int64_t* off, int64_t nx) {
  const int64_t N = a.N, E = a.E, L = a.L;
  int64_t r0[NT], r1[NT];
  for (int k = 0; k < NT; ++k) { r0[k] = a.slots[k] * tid / nth;
                                 r1[k] = a.slots[k] * (tid + 1) / nth; }
  tm.bar.wait();                             // the team's scratch is free
  Ptr<T> p[NT];
  int64_t xo = 0;
  for (int k = 0; k < NT; ++k) {
    const int64_t M = a.slots[k], o = ORD[k];
    p[k].x0 = tm.X.data() + xo; p[k].xa = tm.X.data() + nx + xo;
    T* P = tm.P.data();
    p[k].h0 = P; p[k].hs = P + N * NP; p[k].ha = P + 2 * N * NP;
    p[k].c0 = P + 3 * N * NP; p[k].cs = P + 4 * N * NP; p[k].ca = P + 5 * N * NP;
    const T* xk = a.x[k] + s * M * o;
    for (int64_t r = r0[k]; r < r1[k]; ++r)
      for (int64_t j = 0; j < o; ++j) p[k].x0[j * M + r] = xk[r * o + j];
    xo += M * o;
  }
  T* xh = a.xhat + s * N * NP; T* ch = a.chi + s * N * NP;
  for (int k = 0; k < NT; ++k)
    for (int64_t i = off[k] + r0[k]; i < off[k] + r1[k]; ++i)
      for (int j = 0; j < NP; ++j) { p[0].h0[j * N + i] = xh[i * NP + j];
                                     p[0].c0[j * N + i] = ch[i * NP + j]; }
  const int32_t* src = a.src + s * E; const int32_t* dst = a.dst + s * E;
  const T* wg = a.wgt + s * E; const T* dg = a.deg + s * N;
  if (tid == 0) {
    for (int64_t i = 0, e = 0; i <= N; ++i) { while (e < E && dst[e] < i) ++e; tm.rp[i] = e; }
    const int32_t* bs = a.base + s * N * 3; const T* us = a.u + s * N * 3;
    const T* hs = a.hw + s * N * 12; const int32_t* fs = a.flag + s * N;
    for (int64_t i = 0; i < N; ++i)              // contiguous, for delay_pass
      for (int ci = 1; ci < 3; ++ci) {
        tm.bq[(ci - 1) * N + i] = bs[i * 3 + ci]; tm.uq[(ci - 1) * N + i] = us[i * 3 + ci];
      }
    for (int64_t i = 0; i < N; ++i) {            // see delay_pass
      const int64_t b = bs[i * 3];
      const bool fuse = fs[i] == 0 && bs[i * 3 + 2] == b + 1 && us[i * 3 + 2] == us[i * 3]
          && std::equal(hs + i * 12, hs + i * 12 + 4, hs + i * 12 + 8);
      tm.from[i] = std::numeric_limits<int32_t>::max();
      const T ui = us[i * 3];
      if (!fuse || !(ui >= T(0) && ui < T(2))) continue;
      int64_t f = std::max<int64_t>(0, -b);    // the first step whose query is past 0
      for (int t = 0; t < 4 && f > 0 && T(f - 1 + b) + ui > T(0); ++t) --f;
      for (int t = 0; t < 4 && !(T(f + b) + ui > T(0)); ++t) ++f;
      if (T(f + b) + ui > T(0) && (f == 0 || !(T(f - 1 + b) + ui > T(0)))) tm.from[i] = (int32_t)f;
    }
    tm.dead = a.divin[s] != 0;
  }
  Ctx<T> c{};                                // Zr is set per stage (sweep)
  c.N = N; c.L = L; c.h = h; c.K = a.K; c.base = a.base + s * N * 3; c.hw = a.hw + s * N * 12;
  c.flag = a.flag + s * N; c.buf = a.buf + s * L * N * 2 * NQ; c.W = tm.W.data();
  c.S = tm.S.data();
  alignas(64) T gblk[BLK * NZP];            // the graph sums of one block (stage)
  c.G = gblk;
  c.u = a.u + s * N * 3; c.arrive = a.arrive + s * N; c.aw = a.aw + s * N * 12;
  c.from = tm.from.data(); c.bq = tm.bq.data(); c.uq = tm.uq.data();
  T* Zw = tm.Z.data(); T* Zr = tm.Z.data() + N * NZP;   // written / read by the graph sum
  const int64_t* rp = tm.rp.data();
  tm.bar.wait();
  bool dead = tm.dead;
  auto sweep = [&](auto st) {                // one stage: graph sum, stage loops, barrier
    constexpr int ST = decltype(st)::value;
    c.Z = Zw; c.Zr = Zr;
    stage<T, ST>(c, p, off, a.slots, r0, r1, [&](int64_t i0, int64_t i1) {
      graph<T>(i0, i1, rp, src, wg, dg, Zr, gblk); });
    std::swap(Zw, Zr);
    tm.bar.wait();
  };
  if (steps > 0 && a.nout > 0 && !dead) {
    c.n = n0; c.nm = wrap(n0, L); c.Z = Zw; prologue<T>(c, p, off, a.slots, r0, r1);
    std::swap(Zw, Zr);
    tm.bar.wait();
  }
  const T thr = a.thr[s];
  for (int64_t k_out = 0; k_out < a.nout; ++k_out) {
    const int64_t n1 = n0 + k_out * steps;
    for (int64_t step = 0; step < steps && !dead; ++step) {
      c.n = n1 + step; c.nm = wrap(c.n, L);
      sweep(std::integral_constant<int, 0>()); sweep(std::integral_constant<int, 1>());
      sweep(std::integral_constant<int, 2>()); sweep(std::integral_constant<int, 3>());
      for (int k = 0; k < NT; ++k) {            // the new state (types), RK4 sum (protocol)
        std::swap(p[k].x0, p[k].xa); std::swap(p[k].h0, p[k].ha); std::swap(p[k].c0, p[k].ca);
      }
    }
    if (tid == 0) {
      if (!dead && diverged<T>(p, a.slots, N, thr)) {      // frozen at zero from here
        dead = true;
        for (int k = 0; k < NT; ++k) std::fill(p[k].x0, p[k].x0 + a.slots[k] * ORD[k], T(0));
        std::fill(p[0].h0, p[0].h0 + N * NP, T(0)); std::fill(p[0].c0, p[0].c0 + N * NP, T(0));
        std::fill(c.buf, c.buf + L * N * 2 * NQ, T(0));
      }
      T* ys = a.record_y ? a.y + (s * a.nout + k_out) * N * NY : tm.Y.data();
      if (dead) {
        std::fill(ys, ys + N * NY, T(0));
        a.e[s * a.nout + k_out] = std::numeric_limits<T>::quiet_NaN();
      } else {
        output<T>(p, off, a.slots, ys);
        a.e[s * a.nout + k_out] = sync_error<T>(ys, a.valid + s * N, N);
      }
      tm.dead = dead;
    }
    if (nth > 1) { tm.bar.wait(); dead = tm.dead; }
  }
  if (tid == 0) a.div[s] = dead;
  for (int k = 0; k < NT; ++k) {
    const int64_t M = a.slots[k], o = ORD[k];
    T* xk = a.x[k] + s * M * o;
    for (int64_t r = r0[k]; r < r1[k]; ++r)
      for (int64_t j = 0; j < o; ++j) xk[r * o + j] = p[k].x0[j * M + r];
  }
  for (int k = 0; k < NT; ++k)
    for (int64_t i = off[k] + r0[k]; i < off[k] + r1[k]; ++i)
      for (int j = 0; j < NP; ++j) { xh[i * NP + j] = p[0].h0[j * N + i];
                                     ch[i * NP + j] = p[0].c0[j * N + i]; }
}

// Per sample: nout outputs of `steps` RK4 steps each from step n0 (>= 2 where steps > 0);
// after each, the divergence test (a diverged sample's state and history are set to 0
// and it is not stepped again: its zero state would stay zero), its y (if recorded) and
// its sync error (NaN once diverged), as batch._chunk does for the JAX step.
// `threads` threads in teams of `team`: the teams take the samples in turn, a team's
// threads split each sample's agents (team 1: one thread per sample).
template <typename T>
static ffi::Error run(Arrays<T>& a, int64_t n0, int64_t steps, T h, int64_t threads,
                      int64_t team) {
  const int64_t N = a.N, E = a.E, L = a.L;
  if (steps < 0 || (steps > 0 && a.nout > 0 && n0 < 2))
    return ffi::Error::InvalidArgument("jaxsync kernel: steps 0 and 1 belong to the JAX step");
  if (L < 2) return ffi::Error::InvalidArgument("jaxsync kernel: history buffer too short");
  if (threads < 1 || team < 1 || threads % team)
    return ffi::Error::InvalidArgument("jaxsync kernel: threads must be a multiple of team");
  int64_t off[NT + 1]; off[0] = 0;
  for (int k = 0; k < NT; ++k) off[k + 1] = off[k] + a.slots[k];
  if (off[NT] != N) return ffi::Error::InvalidArgument("jaxsync kernel: agent count mismatch");
  for (int64_t i = 0; i < a.S * N * 3; ++i)        // every history read stays in the buffer
    if (a.base[i] < 1 - L || a.base[i] > -1)
      return ffi::Error::InvalidArgument("jaxsync kernel: a delay exceeds the history buffer");
  for (int64_t s = 0; s < a.S; ++s)
    for (int64_t e = 0; e < E; ++e) {
      const int32_t sj = a.src[s * E + e], di = a.dst[s * E + e];
      if (sj < 0 || sj >= N || di < 0 || di >= N || (e && di < a.dst[s * E + e - 1]))
        return ffi::Error::InvalidArgument("jaxsync kernel: edges not sorted by receiver");
    }
  int64_t nx = 0; for (int k = 0; k < NT; ++k) nx += a.slots[k] * ORD[k];
  const int64_t teams = std::max<int64_t>(1, std::min<int64_t>(threads / team, a.S));
  std::vector<std::unique_ptr<Team<T>>> tms;
  for (int64_t t = 0; t < teams; ++t)
    tms.emplace_back(new Team<T>(nx, N, (int)team));
  auto work = [&](int64_t t, int tid) {
    for (int64_t s = t; s < a.S; s += teams)
      run_sample<T>(a, s, n0, steps, h, *tms[t], tid, (int)team, off, nx);
  };
  // start every thread before any works: if one cannot be started, the others are sent
  // home and the main thread runs every sample alone (no barrier waits for a missing one)
  std::atomic<int> go{0};                    // 0 wait, 1 work, 2 return
  std::vector<std::thread> pool;
  bool started = true;
  try {
    for (int64_t w = 1; w < teams * team; ++w)
      pool.emplace_back([&, w] {
        int g;
        while ((g = go.load(std::memory_order_acquire)) == 0) std::this_thread::yield();
        if (g == 1) work(w / team, (int)(w % team));
      });
  } catch (const std::exception&) {
    started = false;
  }
  go.store(started ? 1 : 2, std::memory_order_release);
  if (started) work(0, 0);
  for (auto& th : pool) th.join();
  if (!started) {
    Team<T> one(nx, N, 1);
    for (int64_t s = 0; s < a.S; ++s) run_sample<T>(a, s, n0, steps, h, one, 0, 1, off, nx);
  }
  return ffi::Error::Success();
}
"""


def _cache_dir() -> Path:
    from ..cache import folder
    return folder("kernels")


def _cpu_tag() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("flags"):
                return hashlib.sha256(line.encode()).hexdigest()[:8]
    except OSError:
        pass
    return platform.machine()


FLAGS = ["-O3", "-march=native", "-std=c++17", "-shared", "-fPIC", "-pthread",
         "-fno-math-errno", "-w"]


def build(params: dict, required: bool = False) -> str | None:
    """Compile (or find in the cache) and register the kernel of ``params``; its FFI
    target name, or None where it cannot be built (``required``: raise instead)."""
    import jax
    src = generate(params)
    cxx = os.environ.get("CXX", "g++")
    key = hashlib.sha256((src + " ".join(FLAGS) + cxx + _cpu_tag()
                          + jax.__version__).encode()).hexdigest()[:16]
    if key in _REGISTERED:
        return _REGISTERED[key]
    if key in _FAILED:
        if required:
            raise ScenarioError(f"the compiled CPU kernel did not build: {_FAILED[key]}")
        return None
    so = _cache_dir() / f"rk4_{key}.so"
    try:
        if not so.exists():
            if shutil.which(cxx) is None:
                raise RuntimeError(f"no C++ compiler '{cxx}' on PATH (set CXX)")
            so.parent.mkdir(parents=True, exist_ok=True)
            with tempfile.TemporaryDirectory() as tmp:
                cc = Path(tmp) / "kernel.cc"
                cc.write_text(src)
                out = Path(tmp) / "kernel.so"
                r = subprocess.run([cxx, *FLAGS, f"-I{jax.ffi.include_dir()}", str(cc),
                                    "-o", str(out)], capture_output=True, text=True)
                if r.returncode != 0:
                    errs = [ln for ln in r.stderr.splitlines() if "error" in ln] or [r.stderr.strip()]
                    raise RuntimeError(f"{cxx} failed: {' | '.join(errs)[:800]}")
                part = so.with_suffix(f".{os.getpid()}.part")
                shutil.copyfile(out, part)
                os.replace(part, so)          # atomic: a concurrent build never sees half
        lib = ctypes.cdll.LoadLibrary(str(so))
        name = f"jaxsync_rk4_{key}"
        for suffix, sym in (("64", lib.Regular64), ("32", lib.Regular32)):
            jax.ffi.register_ffi_target(name + "_" + suffix, jax.ffi.pycapsule(sym),
                                        platform="cpu")
    except Exception as e:   # noqa: BLE001 (reported, and the JAX step is used)
        _FAILED[key] = str(e)
        if required:
            raise ScenarioError(f"the compiled CPU kernel did not build: {e}")
        if not _WARNED["done"]:
            _WARNED["done"] = True
            warnings.warn(f"jaxsync: the compiled CPU kernel is not available ({e}); "
                          f"using the JAX step (slower)", RuntimeWarning, stacklevel=3)
        return None
    _REGISTERED[key] = name
    return name


def kernel_outputs(target: str, b: dict, state: dict, buf, n, n_out: int, steps, h: float,
                   K, thr, div, record_y: bool, p: int, plan: tuple[int, int] = (1, 1)):
    """``n_out`` (static) outputs of ``steps`` (traced, >= 0) RK4 steps each from step
    ``n >= 2`` (traced) of every sample (leading axis) by the compiled kernel, with
    batch._chunk's per-output work done in the kernel too: after each output a sample whose
    state leaves [-thr, thr] (per sample, ``GROWTH max(size(0), 1)``) or is not finite is
    set to zero, state and history, and flagged. Returns ``(state, buf, e, y, div)``:
    state and buf as integrate.rk4_step would give after as many calls (and the freezes),
    e (S, n_out) the sync error after each output (NaN once diverged), y (S, n_out, N, p)
    (S, 0, N, p) unless ``record_y``; p: the outputs per agent) and div (S,) bool.
    ``plan``: (threads, team) of :func:`plan` for this call's samples."""
    import jax
    import jax.numpy as jnp
    CALLS["traced"] += 1
    xs = tuple(state["x"])
    dt = buf.dtype
    S, N = buf.shape[:2]
    suffix = "64" if dt == jnp.float64 else "32"
    outs = tuple(jax.ShapeDtypeStruct(a.shape, a.dtype) for a in
                 (*xs, state["xhat"], state["chi"], buf))
    outs += (jax.ShapeDtypeStruct((S, n_out), dt),
             jax.ShapeDtypeStruct((S, n_out if record_y else 0, N, p), dt),
             jax.ShapeDtypeStruct((S,), jnp.int32))
    nt = len(xs)
    nth, team = plan
    aliases = {k: k for k in range(nt + 3)}
    call = jax.ffi.ffi_call(f"{target}_{suffix}", outs, input_output_aliases=aliases,
                            vmap_method="sequential")
    i32 = lambda v: jnp.asarray(v, jnp.int32).reshape(1)   # noqa: E731
    res = call(*xs, state["xhat"], state["chi"], buf, i32(n), b["base"], b["hw"].astype(dt),
               b["flag"], b["u"].astype(dt), b["arrive"], b["arrive_w"].astype(dt), i32(steps),
               b["src"], b["dst"], b["w"].astype(dt), b["deg"].astype(dt),
               jnp.asarray(K, dt), jnp.asarray(thr, dt), jnp.asarray(div, jnp.int32),
               jnp.asarray(b["valid"], jnp.int32), h=np.float64(h),
               threads=np.int64(nth), team=np.int64(team))
    state = {"x": tuple(res[:nt]), "xhat": res[nt], "chi": res[nt + 1]}
    return state, res[nt + 2], res[nt + 3], res[nt + 4], res[nt + 5] != 0
