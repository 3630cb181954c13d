"""The CPU cores this process may run on.

A module of its own, with nothing but ``os``, so that the CLI can size the XLA CPU devices
before JAX starts without importing the kernel builder (:mod:`jaxsync.sim.kernel`).
"""

from __future__ import annotations

import os


def cores() -> int:
    """CPU cores this process may run on (its affinity set where the OS tells it)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:           # not on Linux
        return os.cpu_count() or 1
