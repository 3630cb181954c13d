"""The time domain of a model, carried as a type (python-control's ``dt`` / ``isdtime``).

Continuous time: x' = A x + B u, delays in seconds; discrete time: x(t+1) = A x(t) + B u(t),
delays in whole steps. A :class:`Time` is a ``str`` (its value is the scenario file's
``time`` key, so it is written to JSON and hashed as that string), and code that differs
between the domains asks the member (``time.discrete``) or dispatches on it; it never
compares strings.
"""

from __future__ import annotations

import difflib
import enum
from typing import Any

from ..errors import ScenarioError


class Time(enum.StrEnum):
    """The two time domains; ``Time("discrete")`` parses the file's value."""

    CONTINUOUS = "continuous"
    DISCRETE = "discrete"

    @property
    def discrete(self) -> bool:
        """True in discrete time (python-control's ``isdtime``)."""
        return self is Time.DISCRETE

    @property
    def continuous(self) -> bool:
        """True in continuous time (python-control's ``isctime``)."""
        return self is Time.CONTINUOUS

    @property
    def dt(self) -> float | bool:
        """python-control's ``dt``: 0 in continuous time, True (a step of one unit) in
        discrete time."""
        return True if self.discrete else 0


#: the values of the scenario file's ``time`` key
TIMES = tuple(t.value for t in Time)


def check_time(time: Any) -> Time:
    """``time`` (a :class:`Time` or its value) as a :class:`Time`, else a ScenarioError
    naming the closest value."""
    if isinstance(time, Time):
        return time
    if isinstance(time, str):
        try:
            return Time(time)
        except ValueError:
            pass
    close = difflib.get_close_matches(str(time), TIMES, n=1)
    hint = f"did you mean '{close[0]}'?" if close else "use 'continuous' or 'discrete'"
    raise ScenarioError(f"time = {time!r} is not known; {hint}")
