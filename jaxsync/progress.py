"""Progress of long work: one meter, shared by the design search, the simulator, studies
and the tuner (in the spirit of diffrax's ``AbstractProgressMeter``).

A :class:`Progress` is called with a one-line status message. On a terminal the latest
message replaces the previous one in place; elsewhere (a log file, a pipe) each shown
message is a line of its own. ``quiet_for`` keeps short work silent, ``every`` /
``every_log`` limit how often a message is shown on a terminal / in a log. A disabled
meter (:data:`SILENT`, or ``Progress(enabled=False)``) shows nothing, so callers never
test a flag.
"""

from __future__ import annotations

import sys
import time
from typing import Any, TextIO


class Progress:
    """A status line on ``stream`` (default: standard error)."""

    def __init__(self, enabled: bool = True, *, quiet_for: float = 0.0, every: float = 0.0,
                 every_log: float = 0.0, stream: TextIO | None = None, elapsed: bool = False):
        self.enabled = enabled
        self.quiet_for, self.every, self.every_log = quiet_for, every, every_log
        self.elapsed = elapsed
        self._stream = stream
        self.t0 = time.monotonic()
        self.last = -float("inf")
        self.shown = False

    @property
    def stream(self) -> TextIO:
        return self._stream if self._stream is not None else sys.stderr

    @property
    def tty(self) -> bool:
        isatty = getattr(self.stream, "isatty", None)
        return bool(isatty and isatty())

    def __call__(self, msg: str, *, force: bool = False) -> None:
        """Show ``msg`` (unless disabled, inside ``quiet_for``, or sooner than ``every`` /
        ``every_log`` after the last one; ``force`` shows it regardless of the timers)."""
        if not self.enabled:
            return
        now = time.monotonic()
        wait = self.every if self.tty else self.every_log
        if not force and (now - self.t0 < self.quiet_for or now - self.last < wait):
            return
        line = f"{msg} ({now - self.t0:.0f} s)" if self.elapsed else msg
        if self.tty:
            print(f"\r{line}\033[K", end="", file=self.stream, flush=True)
        else:
            print(line, file=self.stream, flush=True)
        self.last, self.shown = now, True

    def close(self) -> None:
        """End the status line (a terminal's line is left as it stands)."""
        if self.enabled and self.shown and self.tty:
            print(file=self.stream, flush=True)
        self.shown = False


#: a meter that shows nothing
SILENT = Progress(enabled=False)


def as_progress(progress: Any) -> Progress:
    """``progress`` as a :class:`Progress`: a meter as it is, ``True`` a meter on standard
    error, ``False`` / ``None`` :data:`SILENT`, a callable of one string wrapped."""
    if isinstance(progress, Progress):
        return progress
    if progress is None or progress is False:
        return SILENT
    if progress is True:
        return Progress()
    if callable(progress):
        return _Callback(progress)
    from .errors import ArgumentError
    raise ArgumentError(f"progress must be a bool, a Progress or a callable of one line, "
                        f"not {type(progress).__name__}")


class _Callback(Progress):
    """A meter that hands every message to a function of one string."""

    def __init__(self, fn):
        super().__init__()
        self.fn = fn

    def __call__(self, msg: str, *, force: bool = False) -> None:
        self.fn(msg)

    def close(self) -> None:
        close = getattr(self.fn, "close", None)
        if close is not None:
            close()
