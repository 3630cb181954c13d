"""When the compiled kernel runs, and why not: the kernel mode, the threads of a call and
their teams, and what the kernel supports (:func:`supports`).

The kernel runs forward runs (it has no derivative: the tuner's ``advance`` is the JAX
step) of continuous-time closed loops on CPU devices, the linear agents, graphs (fixed or
switching) and delays (constant or moving) of network.pack. ``run_batch`` uses it for
those and the JAX step for everything else, and says which and why (BatchResult.backend,
backend_reason).
``JAXSYNC_KERNEL=jax`` (or ``kernel_mode='jax'``) turns it off, ``=c`` makes a failed build
an error instead of a one-time warning and the JAX step.
"""

from __future__ import annotations

import os
from typing import NamedTuple

from ...cpus import cores
from ...errors import ScenarioError
from ...models.time import Time, check_time

MODES = ("auto", "jax", "c")

#: agents per thread below which a sample's agents are not split between threads: the
#: graph sum of each stage reads the columns the other threads have just written, so a
#: split pays only for large networks (docs/performance-notes.md)
MIN_AGENTS = 4096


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
    """What a run asks of the step: its time domain (``layout.time``: a Time or its
    value), the JAX platform it runs on, the kernel mode (:func:`mode`) and whether it is
    a forward run (not differentiated)."""

    time: Time | str
    platform: str
    mode: str
    forward: bool = True


class Support(NamedTuple):
    """Whether the kernel runs a request (:func:`supports`), and why or why not."""

    ok: bool
    reason: str


def supports(layout, params, req: Request) -> Support:
    """Can the kernel run the steps n >= 2 of this model and request? A :class:`Support`:
    ``(True, what)`` or ``(False, why not)``. The kernel implements integrate.rk4_step for
    the closed loops of network.pack with linear agents, constant or time-varying delays
    (any law: its look-ups per step come from the JAX step's own, steps.moving_tables) and
    fixed or switching graphs, in continuous time, forward only (it has no derivative;
    the tuner's tangents are a network of their own), on CPU devices. Missing: discrete
    time (the recursion `pscp3` is the JAX step's only)."""
    if req.mode == "jax":
        return Support(False, "the compiled kernel is off (kernel_mode or JAXSYNC_KERNEL = "
                              "'jax')")
    if not req.forward:
        return Support(False, "a differentiated run: the compiled kernel has no derivative")
    time = check_time(req.time)
    if not time.continuous:
        return Support(False, f"{time} time: the compiled kernel implements the "
                              f"continuous-time RK4 step only")
    if req.platform != "cpu":
        return Support(False, f"the compiled kernel runs on CPU devices only (JAX runs on "
                              f"{req.platform})")
    if len(params.Ak) != len(layout.type_orders):
        return Support(False, "the parameters do not match the layout's agent types")
    return Support(True, f"continuous time on CPU: steps n >= 2 by the compiled kernel "
                         f"({len(params.Ak)} agent types)")
