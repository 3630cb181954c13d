"""Memory of a simulation request, estimated before anything is allocated, and the refusal
of one that does not fit (with the estimate and what to change).

The estimate counts what grows with the request (bytes, ``f`` = 8 for float64, 4 for
float32, per sample of S, N agents of compensated orders n_i, target order n, p outputs,
E edges, a history ring of L slots, K + 1 output points):

* device state and the scan's carry, in and out: ``2 f (sum n_i + 2 n N)`` and the ring
  ``2 f N L w`` (w = 2p continuous: v and h v'; p discrete), plus the RK4 stage copies of
  the state ``4 f (sum n_i + 2 n N)``;
* the packed batch tables (delay look-up, Hermite and arrival weights, edge list):
  ``TABLE_BYTES_PER_AGENT N + 16 E`` and its device copy;
* the recorded outputs y: the host array they are written into chunk by chunk, and at most
  as much again for the device chunk and its host copy: ``2 f (K + 1) N p``
  (``record_y``), the sync error ``3 8 (K + 1)``;
* the Python model of the network (per agent an initial-state array and its entries in
  the scenario): ``PY_BYTES_PER_AGENT N``;
* the interpreter with NumPy, SciPy, JAX and the compiled programs: ``BASE_BYTES``.

bench/memory_estimate.py measures the peak resident memory of ``jaxsync simulate`` against
this estimate (N = 10^4 and 10^5).
"""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass

from ..errors import JaxsyncError

#: resident memory of the process before the request's own arrays: Python, NumPy, SciPy,
#: JAX/XLA and the compiled programs (bench/memory_estimate.py measured 535 MB at N = 100)
BASE_BYTES = 530e6
#: per agent, the packed delay tables (int32 bases, float64 u, ahead, Hermite weights hw
#: (3 x 4), arrival weights (3 x 4), flags) and the per-agent vectors: host and device
TABLE_BYTES_PER_AGENT = 2 * 360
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
             chunk: int = 200) -> MemoryEstimate:
    """Estimate of a batch of S samples of N agents each (``state_per_agent``: the mean
    compensated order; n: target order; ``points`` = K + 1 output points). ``recorded``:
    the agents whose y are recorded ([simulation] record; None: all N); a subset is
    taken from each chunk's outputs of all agents (``chunk`` outputs, as the compiled
    kernel writes them), counted once on the device and once on the host."""
    f = 8 if dtype == "float64" else 4
    if record_y and recorded is not None:
        kept = 2 * f * points * recorded * p + 2 * f * min(chunk, points) * N * p
        return dataclasses.replace(
            estimate(S, N, state_per_agent, n, p, ring_slots, n_edges, points, False,
                     dtype, discrete), outputs=kept * S + 3 * 8 * points * S)
    per_state = f * (state_per_agent + 2 * n)
    width = p if discrete else 2 * p
    return MemoryEstimate(
        state=S * N * 6 * per_state,
        ring=S * N * 2 * f * ring_slots * width,
        tables=S * (TABLE_BYTES_PER_AGENT * N + 2 * 16 * n_edges),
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
