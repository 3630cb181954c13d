"""The value checks of scenario input, one refusal line each: the message's shape
(``source: where problem; fix``), known keys, numbers, integers, lists, whole steps.

Every model module (systems, delay laws, files) refuses bad input through these, so a
message reads the same wherever the value came from.
"""

from __future__ import annotations

import difflib
import math
from typing import Any, Mapping

import numpy as np

from ..errors import ScenarioError


def _fail(src: str, where: str, problem: str, fix: str) -> ScenarioError:
    return ScenarioError(f"{src}: {where} {problem}; {fix}")


def _check_keys(src: str, where: str, table: Mapping[str, Any], allowed: set[str]) -> None:
    for key in table:
        if key not in allowed:
            close = difflib.get_close_matches(key, sorted(allowed), n=1)
            hint = f"did you mean '{close[0]}'?" if close else \
                f"allowed keys are {', '.join(sorted(allowed))}"
            raise _fail(src, where, f"has unknown key '{key}'", hint)


def _number(src: str, where: str, key: str, value: Any, *, positive: bool = False,
            nonneg: bool = False, integer: bool = False) -> float:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer,
                                                                       np.floating)):
        raise _fail(src, where, f"{key} = {value!r} is not a number", "give a number")
    v = float(value)
    if not math.isfinite(v):
        raise _fail(src, where, f"{key} = {value!r} is not finite", "give a finite number")
    if positive and v <= 0:
        raise _fail(src, where, f"{key} = {value!r} must be positive", "give a value > 0")
    if nonneg and v < 0:
        raise _fail(src, where, f"{key} = {value!r} must not be negative", "give a value >= 0")
    if integer and v != round(v):
        raise _fail(src, where, f"{key} = {value!r} must be an integer in discrete time",
                    "give a whole number of steps")
    return v


def _int(src: str, where: str, key: str, value: Any, *, minimum: int | None = None) -> int:
    # NumPy integers (np.int64(3)) are integers too; the value comes back a Python int
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise _fail(src, where, f"{key} = {value!r} must be an integer", "give a whole number")
    value = int(value)
    if minimum is not None and value < minimum:
        raise _fail(src, where, f"{key} = {value} must be at least {minimum}",
                    f"give a whole number >= {minimum}")
    return value


def _list(src: str, where: str, key: str, value: Any) -> list:
    if isinstance(value, np.ndarray) and value.ndim >= 1:
        value = list(value)
    if not isinstance(value, (list, tuple)) or len(value) == 0:
        raise _fail(src, where, f"{key} must be a non-empty list", f"write {key} = [...]")
    return list(value)


def whole_steps(T: float, dt: float) -> int | None:
    """The number of steps ``T / dt`` when it is a whole number (to 1e-9 relative), else
    None: the simulator runs whole steps, so any other horizon would be cut short."""
    r = T / dt
    n = round(r)
    return int(n) if n >= 1 and abs(r - n) <= 1e-9 * max(1.0, r) else None


def check_whole_delays(delays: Any, N: int) -> None:
    """Refuse discrete-time delays that are not whole steps: ``delays`` (N,) or rows of N
    (a piecewise law's), the first offender named by its agent."""
    flat = np.ravel(np.asarray(delays, dtype=float))
    bad = np.flatnonzero(flat != np.round(flat))
    if len(bad):
        k = int(bad[0])
        raise ScenarioError(f"delays[{k % N}] = {flat[k]:g} is not a whole number of steps "
                            f"(discrete time); give integer delays")


def grid_steps(period: float, h: float, what: str) -> int:
    """``period`` as a whole number of steps h (:func:`whole_steps`), else the packer's
    refusal (switches fall on the step grid; ``what`` names the period)."""
    k = whole_steps(period, h)
    if k is None:
        raise ScenarioError(f"pack: {what} = {period:g} is not a whole number of steps of "
                            f"dt = {h:g}; switches must fall on the step grid")
    return k
