"""Memory and work of a simulation request, estimated before anything is allocated or
stepped, and the refusal of one that does not fit or would not end (with the estimate and
what to change).

The estimate counts what grows with the request (bytes, ``f`` = 8 for float64, 4 for
float32, per sample of S, N agents of compensated orders n_i, target order n, p outputs,
E edges, a history ring of L slots, K + 1 output points):

* device state and the scan's carry, in and out: ``2 f (sum n_i + 2 n N)`` and the ring
  ``2 f N L w`` (w = 2p continuous: v and h v'; p discrete), plus the RK4 stage copies of
  the state ``4 f (sum n_i + 2 n N)``;
* the packed batch tables (delay look-up, Hermite and arrival weights, edge list):
  ``TABLE_BYTES_PER_AGENT N + 16 E`` and its device copy; where delays move or graphs
  switch (``moving``), the compiled kernel's per-step tables of one call, at most
  :data:`MOVING_TABLE_BYTES` whatever the batch (steps.MOVING_ENTRIES entries a call), and
  the history ring's third block (w = 3p: v' may jump on the grid);
* the recorded outputs y: the host array they are written into chunk by chunk, and at most
  as much again for the device chunk and its host copy: ``2 f (K + 1) N p``
  (``record_y``), the sync error ``3 8 (K + 1)``;
* the Python model of the network (per agent an initial-state array and its entries in
  the scenario): ``PY_BYTES_PER_AGENT N``;
* the interpreter with NumPy, SciPy, JAX and the compiled programs: ``BASE_BYTES``.

bench/memory_estimate.py measures the peak resident memory of ``jaxsync simulate`` against
this estimate (N = 10^4 and 10^5).

The work of a request is its agent-steps: ``sum over samples of N T / dt`` (a tune counts
each sample once per loss evaluation). Its duration is estimated at a conservative rate,
below the slowest stepping measured in BENCHMARKS.md on one loaded CPU core:
:data:`RATE_KERNEL` where the compiled kernel steps constant delays on a fixed graph
(continuous time), :data:`RATE_JAX` for the JAX step and for moving delays and switching
graphs (which the kernel steps at a lower rate, still far above it). :func:`check_work`
refuses a request whose steps overflow the simulator's int32 step counter (its
history-ring index wraps) or whose estimate exceeds :data:`WORK_LIMIT` seconds
(``JAXSYNC_WORK_LIMIT`` overrides it, for a faster machine), and :func:`long_work` names
the ETA of one that is legitimately long.
"""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass

from ..errors import JaxsyncError

#: agent-steps per second assumed for the compiled CPU kernel's steps (conservative)
RATE_KERNEL = 5e6
#: agent-steps per second assumed for the JAX step (time-varying delays, switching graphs,
#: discrete time, the tuner's gradients; conservative)
RATE_JAX = 5e5
#: the estimate, in seconds at those rates, beyond which a request is refused (30 days)
WORK_LIMIT = 30 * 86400.0
#: the estimate, in seconds, from which the ETA is announced before the first step
LONG_WORK = 60.0
#: the most steps of one run: the step counter is an int32 (scan.Carry.n)
MAX_STEPS = 2 ** 31 - 1

#: resident memory of the process before the request's own arrays: Python, NumPy, SciPy,
#: JAX/XLA and the compiled programs (bench/memory_estimate.py measured 535 MB at N = 100)
BASE_BYTES = 530e6
#: per agent, the packed delay tables (int32 bases, float64 u, ahead, Hermite weights hw
#: (3 x 4), arrival weights (3 x 4), flags) and the per-agent vectors: host and device
TABLE_BYTES_PER_AGENT = 2 * 360
#: the compiled kernel's per-step tables of one call where delays move or graphs switch:
#: steps.MOVING_ENTRIES (2^20) entries of the stage delays (3 floats), the breaks (int32)
#: and the graph index, with the law's intermediate values (as many again) while they
#: are made
MOVING_TABLE_BYTES = 2 * 2 ** 20 * (3 * 8 + 4 + 4)
#: per agent, the Python side: a NumPy initial-state array (object header + data), the
#: agent's type name, edge and delay as parsed from the scenario, and the model's lists
PY_BYTES_PER_AGENT = 900


@dataclass(frozen=True)
class MemoryEstimate:
    """Bytes of a request, by part (see the module docstring)."""

    state: float
    ring: float
    tables: float
    outputs: float
    python: float
    base: float = BASE_BYTES

    @property
    def total(self) -> float:
        return self.state + self.ring + self.tables + self.outputs + self.python + self.base

    def describe(self) -> str:
        parts = [("history ring", self.ring), ("recorded outputs", self.outputs),
                 ("state", self.state), ("delay tables", self.tables),
                 ("network model", self.python)]
        big = ", ".join(f"{name} {_gb(v)}" for name, v in sorted(parts, key=lambda x: -x[1])
                        if v >= 0.05 * self.total)
        return f"about {_gb(self.total)} ({big})" if big else f"about {_gb(self.total)}"


def _gb(b: float) -> str:
    return f"{b / 1e9:.3g} GB" if b >= 1e8 else f"{b / 1e6:.3g} MB"


def estimate(S: int, N: int, state_per_agent: float, n: int, p: int, ring_slots: int,
             n_edges: int, points: int, record_y: bool, dtype: str = "float64",
             discrete: bool = False, recorded: int | None = None,
             chunk: int = 200, moving: bool = False) -> MemoryEstimate:
    """Estimate of a batch of S samples of N agents each (``state_per_agent``: the mean
    compensated order; n: target order; ``points`` = K + 1 output points). ``recorded``:
    the agents whose y are recorded ([simulation] record; None: all N); a subset is
    taken from each chunk's outputs of all agents (``chunk`` outputs, as the compiled
    kernel writes them), counted once on the device and once on the host. ``moving``:
    delays that move or graphs that switch (the kernel's per-step tables, a wider ring)."""
    f = 8 if dtype == "float64" else 4
    if record_y and recorded is not None:
        kept = 2 * f * points * recorded * p + 2 * f * min(chunk, points) * N * p
        return dataclasses.replace(
            estimate(S, N, state_per_agent, n, p, ring_slots, n_edges, points, False,
                     dtype, discrete, moving=moving), outputs=kept * S + 3 * 8 * points * S)
    per_state = f * (state_per_agent + 2 * n)
    width = p if discrete else (3 * p if moving else 2 * p)
    return MemoryEstimate(
        state=S * N * 6 * per_state,
        ring=S * N * 2 * f * ring_slots * width,
        tables=S * (TABLE_BYTES_PER_AGENT * N + 2 * 16 * n_edges)
        + (MOVING_TABLE_BYTES if moving and not discrete else 0),
        outputs=(2 * f * points * N * p if record_y else 0) * S + 3 * 8 * points * S,
        python=S * PY_BYTES_PER_AGENT * N)


def available() -> float:
    """Bytes this process can still use: MemAvailable of /proc/meminfo, capped by a cgroup
    (v2 or v1) memory limit; inf where neither can be read."""
    avail = math.inf
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    avail = float(line.split()[1]) * 1024
                    break
    except OSError:
        pass
    for limit_f, usage_f in (("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory.current"),
                             ("/sys/fs/cgroup/memory/memory.limit_in_bytes",
                              "/sys/fs/cgroup/memory/memory.usage_in_bytes")):
        try:
            with open(limit_f) as fh:
                raw = fh.read().strip()
            if raw == "max":
                continue
            with open(usage_f) as fh:
                used = float(fh.read().strip())
            limit = float(raw)
            if limit < 1e18:
                avail = min(avail, limit - used)
        except (OSError, ValueError):
            continue
    env = os.environ.get("JAXSYNC_MEMORY_LIMIT")     # bytes, for tests and shared machines
    if env:
        try:
            avail = min(avail, float(env))
        except ValueError:
            raise JaxsyncError(f"JAXSYNC_MEMORY_LIMIT={env!r} is not a number of bytes; "
                               f"set it to bytes or unset it") from None
    return avail


def check_fits(est: MemoryEstimate, what: str, fixes: str) -> None:
    """Refuse (JaxsyncError, one line) a request whose estimate exceeds the available
    memory, naming the estimate, what is available and what to change."""
    have = available()
    if est.total > have:
        raise JaxsyncError(f"{what} needs {est.describe()} but {_gb(have)} is available; "
                           f"{fixes}")


@dataclass(frozen=True)
class WorkEstimate:
    """The agent-steps of a request (``samples`` networks of ``steps`` steps each, the
    largest per sample), and its duration in seconds at the rates of the module
    docstring."""

    agent_steps: float
    samples: float
    steps: float
    seconds: float

    def __add__(self, other: "WorkEstimate") -> "WorkEstimate":
        return WorkEstimate(self.agent_steps + other.agent_steps,
                            self.samples + other.samples, max(self.steps, other.steps),
                            self.seconds + other.seconds)

    def describe(self) -> str:
        many = f"{_count(self.samples)} samples x " if self.samples != 1 else ""
        return (f"about {_sci(self.agent_steps)} agent-steps ({many}up to "
                f"{_count(self.steps)} steps), {duration(self.seconds)} at a conservative "
                f"rate")


def _count(v: float) -> str:
    return f"{int(v):,}" if v < 1e7 else _sci(v)


def _sci(v: float) -> str:
    """``v`` to two digits, its exponent plain: 1.2e13, 450."""
    return f"{v:.2g}".replace("e+0", "e").replace("e+", "e")


def duration(seconds: float) -> str:
    """``seconds`` in words: 40 s, 12 min, 3.5 h, 12 days, 3e+04 years."""
    if not math.isfinite(seconds):
        return "forever"
    for unit, size in (("years", 365 * 86400.0), ("days", 86400.0), ("h", 3600.0),
                       ("min", 60.0)):
        if seconds >= 2 * size:
            v = seconds / size
            return f"about {v:.2g} {unit}" if v < 100 else (
                f"about {v:.0f} {unit}" if v < 1e4 else f"about {_sci(v)} {unit}")
    return f"about {seconds:.0f} s"


def work(samples: float, agents: float, T: float, dt: float, kernel: bool) -> WorkEstimate:
    """``samples`` networks of ``agents`` agents each (a mean) over ``T / dt`` steps; at
    :data:`RATE_KERNEL` where ``kernel`` (the compiled kernel can step them), else
    :data:`RATE_JAX`."""
    steps = float(T) / float(dt)
    a = float(samples) * float(agents) * steps
    return WorkEstimate(a, float(samples), steps, a / (RATE_KERNEL if kernel else RATE_JAX))


def sizes_work(per_size: float, sizes, T: float, dt: float, kernel: bool,
               passes: float = 1.0) -> WorkEstimate:
    """``per_size`` samples of each N in ``sizes``, each simulated ``passes`` times over
    ``T / dt`` steps (:func:`work`)."""
    est = WorkEstimate(0.0, 0.0, 0.0, 0.0)
    for N in sizes:
        w = work(per_size * passes, N, T, dt, kernel)
        est = est + WorkEstimate(w.agent_steps, per_size, w.steps, w.seconds)
    return est


def check_tune_work(source: str, per_size: float, sizes, T: float, dt: float, steps: int,
                    discrete: bool) -> WorkEstimate:
    """Refuse, before the design, a tune beyond reason: its ``per_size`` training and
    validation samples of each N, simulated on the JAX step about three times per
    optimiser step (forward-mode value and gradient) and once per point of the comparison
    grid and per validation (:data:`TUNE_PASSES` beyond that)."""
    est = sizes_work(per_size, sizes, T, dt, False, passes=3 * steps + TUNE_PASSES)
    now = f"T = {T:g}" + ("" if discrete else f", dt = {dt:g}")
    return check_work(est, f"{source}: tuning", "give [study] a shorter T"
                      + ("" if discrete else " or a larger dt") + f" (now {now})",
                      f"give fewer samples (n_train, n_val), sizes, families or delay "
                      f"scales, fewer steps, or a shorter T (now {now})")


#: simulations of each tuning sample beyond the optimiser's steps: the comparison grid
#: (7 x 9 points by default) and the validation of the iterates
TUNE_PASSES = 64


def work_limit() -> float:
    """Seconds of estimated work beyond which a request is refused: :data:`WORK_LIMIT`, or
    ``JAXSYNC_WORK_LIMIT`` (seconds)."""
    env = os.environ.get("JAXSYNC_WORK_LIMIT")
    if not env:
        return WORK_LIMIT
    try:
        v = float(env)
    except ValueError:
        v = math.nan
    if not v > 0:
        raise JaxsyncError(f"JAXSYNC_WORK_LIMIT={env!r} is not a positive number of seconds; "
                           f"set it to seconds or unset it")
    return v


def check_work(est: WorkEstimate, what: str, steps_fix: str, more: str = "") -> WorkEstimate:
    """Refuse (JaxsyncError, one line) a request of more than :data:`MAX_STEPS` steps per
    run (``steps_fix``: how to take fewer), or whose estimate exceeds :func:`work_limit`
    (``steps_fix`` or ``more``), naming the estimate and what to change; else return
    ``est``."""
    if est.steps > MAX_STEPS:
        raise JaxsyncError(f"{what} needs {_count(est.steps)} steps per run, more than the "
                           f"{MAX_STEPS:,} the simulator counts; {steps_fix}")
    limit = work_limit()
    if est.seconds > limit:
        raise JaxsyncError(f"{what} needs {est.describe()}, beyond the limit of "
                           f"{duration(limit)} (JAXSYNC_WORK_LIMIT=seconds raises it); "
                           f"{more or steps_fix}")
    return est


def long_work(est: WorkEstimate, what: str) -> str | None:
    """The line that announces a legitimately long request (its estimate at least
    :data:`LONG_WORK` seconds), else None."""
    if est.seconds < LONG_WORK:
        return None
    many = f"{_count(est.samples)} samples, " if est.samples != 1 else ""
    return (f"{what}: ETA {duration(est.seconds)} ({many}{_sci(est.agent_steps)} "
            f"agent-steps at a conservative rate)")
