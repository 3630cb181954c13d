"""A compiled CPU kernel for the RK4 steps n >= 2 of integrate.rk4_step, called from the
JAX scan through XLA's FFI (``jax.ffi.ffi_call``): an accelerator of the JAX step, which
stays the definition of the step.

Why: XLA's CPU backend runs one step of a large network as some hundreds of small kernels
whose minor dimension is 1 to 8 (docs/performance-notes.md, "The JAX step"), while the
step itself is a few hundred floating-point operations per agent. The kernel computes the
*same* step in C++, generated for the closed loop at hand and compiled once.

What it computes (every sample of a batch, steps n, n+1, ... from n >= 2): classical RK4
on `pscp-con` and the compensated agents (docs/math.md sections 2, 5), the delayed inputs
from the ring buffer of (v, h v') as cubic Hermite interpolants (extrapolated for delays
below one step), stage 1 of 0 < tau <= h from the cubic through v(t_{n-2}), v(t_{n-1}),
v'(t_{n-1}), v(t_n), tau = 0 from the stage's own value, 0 before the arrival and the
moment-matched stage inputs of the arrival step (pack._arrival_weights): exactly
integrate.rk4_step for n >= 2, in another order of floating-point operations; two of a
step's four look-ups reuse the previous one's value where it is the same query (stage 3
that of stage 2; stage 1 of step n + 1 that of stage 4 of step n: ``delay_pass``). Steps 0
and 1 (the first-step treatments) stay in JAX. Where delays move or graphs switch, each call
reads per-step tables made by the JAX step's own functions (steps.moving_tables: each
stage's delays by the law's ``steps``, the breaks, the schedule's graph index), makes the
look-up from them as pack.stage_lookup does, and where v' may jump keeps both one-sided
derivatives in the ring and treats the steps crossing such a point as integrate._crossing
does. tests/test_kernel.py checks the two agree
to rounding (1e-12 of the outputs' scale), divergence included. A call runs on threads
(:func:`threads`, :func:`plan`): teams of threads take the samples in turn; with fewer
samples than threads a team splits each sample's agents (contiguous ranges per type; one
barrier per RK4 stage, the graph columns double-buffered), from policy.MIN_AGENTS agents
per thread (a setting read by policy.plan, so it is set there, not re-exported here).

The package, one concern per module:

* ``policy``: when the kernel runs and why not (:func:`mode`, :func:`threads`,
  :func:`plan`, :func:`supports`);
* ``ffi``: the FFI schema (:data:`FFI_ARGS`), what a call reads and returns, the kernel's
  history tables and the call (:func:`kernel_outputs`);
* ``codegen``: the closed loop's part of the C++ (sizes, precision, per-type model
  functions; the loops and RK4 stages that call them are csrc/rk4_stages.h);
* ``build``: the sources, their compilation, the cache and the registration
  (:func:`build`).
"""

from .build import (BINDING, BINDING_FLAGS, FLAGS, SHARED_H, STAGES_H, TEMPLATE,
                    KernelSources,
                    Sources, build, cpu_tag, sources, template, warn_unavailable)
from .build import _WARNED, _cache_dir, _key  # noqa: F401 (the tests read them)
from .codegen import BLK, WIDTH
from .ffi import (CALLS, FFI_ARGS, FfiArg, KernelCall, KernelInputs, KernelOut,
                  KernelTable, MovingTable, Target, kernel_outputs, tables)
from .policy import MODES, Plan, Request, Support, mode, plan, supports, threads

__all__ = ["BINDING", "BINDING_FLAGS", "BLK", "CALLS", "FFI_ARGS", "FLAGS", "MODES",
           "SHARED_H", "STAGES_H", "TEMPLATE", "WIDTH", "FfiArg", "KernelCall", "KernelInputs",
           "KernelOut", "KernelSources", "KernelTable", "MovingTable", "Plan", "Request",
           "Sources",
           "Support", "Target", "build", "cpu_tag", "kernel_outputs", "mode", "plan",
           "sources", "supports", "tables", "template", "threads", "warn_unavailable"]
