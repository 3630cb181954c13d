"""Result codes of a simulated sample: what became of each trajectory of a batch, one
integer per sample (BatchResult.status), so that one bad trajectory is reported by name.

They are decided from what the scan records (docs/math.md section 7): its divergence flag
(a state not finite, or beyond GROWTH times its initial size, at an output: the test of
scan.scan_outputs and of the compiled kernel), and t_sync, the first step time from
which the sync error stays below ``tol e(0)`` (checked after every step, scan.tracked,
whatever the output grid). A t_sync counts as confirmed when the error has stayed below
over at least the last output interval, t_sync <= t_{K-1}, the output time before the
last: the recorded sync error then shows it too, at two outputs and every step between.
A non-finite state and a growing one are one flag in the scan (the compiled kernel
reports only the flag), so they are one code, DIVERGED; the initial states are finite
(network.assemble refuses others).
"""

from __future__ import annotations

import enum

import numpy as np


class Status(enum.IntEnum):
    """What became of one sample."""

    #: synchronised: the sync error stays below tol e(0) from t_sync on, over at least the
    #: last output interval (t_sync <= t_{K-1}; or e(0) = 0)
    OK = 0
    #: below tol e(0) at the end, but only since after the output before the last: no
    #: whole output interval confirms it
    UNCONFIRMED = 1
    #: finite throughout, but the sync error is not below tol e(0) at the end
    NOT_SYNCHRONISED = 2
    #: the divergence test fired: the state was not finite or grew beyond GROWTH times its
    #: initial size (or 1); from then on its sync error and y are NaN
    DIVERGED = 3


def classify(diverged: np.ndarray, t_sync: np.ndarray, t_confirm: float) -> np.ndarray:
    """The :class:`Status` of every sample (int8, shape of ``diverged``) from its
    divergence flag, its t_sync (NaN: never) and ``t_confirm``, the output time before the
    last (a t_sync after it is UNCONFIRMED)."""
    diverged = np.asarray(diverged, bool)
    t_sync = np.asarray(t_sync, float)
    code = np.full(diverged.shape, Status.NOT_SYNCHRONISED, np.int8)
    synced = np.isfinite(t_sync)
    code[synced] = Status.OK
    code[synced & (t_sync > t_confirm)] = Status.UNCONFIRMED
    code[diverged] = Status.DIVERGED
    return code


def status_names(codes) -> list[str]:
    """The :class:`Status` names of result codes (e.g. ``["OK", "DIVERGED"]``)."""
    return [Status(int(c)).name for c in np.ravel(codes)]
