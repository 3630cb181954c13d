"""Figures drawn by a second Python process, so that a command's plotting costs no wait.

Importing matplotlib and drawing a process's first figure take about as long as
``import jax`` (BENCHMARKS.md). ``jaxsync simulate`` and ``study`` therefore start
:class:`Plotter` first: its process (``python -m jaxsync.io.plotter``) imports
:mod:`jaxsync.io.plots` and draws a warm-up figure on another core while the command
designs, imports JAX and simulates;
then :meth:`Plotter.draw` sends it a plot function's name and its arguments (pickled
over a pipe) and waits for the file. Where the process cannot be started, or fails, the
caller draws in its own process instead (:func:`jaxsync.io.results.save_simulation`), so a
figure's own errors (a full disk) surface there as usual. The process ends after one
figure, or when its pipe closes (the command ended or was interrupted).
"""

from __future__ import annotations

import pickle
import subprocess
import sys

__all__ = ["Plotter"]

#: the plot functions a plotter may be asked to call (names in jaxsync.io.plots)
DRAWABLE = ("plot_outputs", "plot_study")


class Plotter:
    """A started plotter process; :meth:`start` returns None where none can be started."""

    def __init__(self, proc: subprocess.Popen):
        self.proc = proc

    @classmethod
    def start(cls) -> "Plotter | None":
        try:
            proc = subprocess.Popen([sys.executable, "-m", "jaxsync.io.plotter"],
                                    stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                    stderr=subprocess.DEVNULL)
        except OSError:
            return None
        return cls(proc)

    def draw(self, fn: str, *args) -> bool:
        """Have the process call ``jaxsync.io.plots.<fn>(*args)``; whether it succeeded (the
        process then ends). False where it did not: the caller draws it itself."""
        if fn not in DRAWABLE:
            raise ValueError(f"the plotter draws {', '.join(DRAWABLE)}, not {fn!r}")
        try:
            pickle.dump((fn, args), self.proc.stdin, protocol=pickle.HIGHEST_PROTOCOL)
            self.proc.stdin.close()
            # "ok" once the file is written; the process then exits by itself (its
            # interpreter's teardown is not waited for)
            ok = self.proc.stdout.readline() == b"ok\n"
        except (OSError, ValueError):
            ok = False
        if ok:
            self._close_pipes()
        else:
            self.close()
        return ok

    def close(self) -> None:
        """End the process (a no-op once it has ended or has answered)."""
        if self.proc.poll() is None and not self.proc.stdout.closed:
            self.proc.kill()
            self.proc.wait()
        self._close_pipes()

    def _close_pipes(self) -> None:
        for f in (self.proc.stdin, self.proc.stdout):
            try:
                f.close()
            except OSError:
                pass


def _serve() -> int:
    from . import plots
    plots.warm_up()
    try:
        fn, args = pickle.load(sys.stdin.buffer)
    except EOFError:          # the command ended without a figure to draw
        return 0
    if fn not in DRAWABLE:
        return 2
    getattr(plots, fn)(*args)
    sys.stdout.write("ok\n")
    sys.stdout.flush()
    return 0


if __name__ == "__main__":
    sys.exit(_serve())
