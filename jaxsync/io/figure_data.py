"""What a figure shows, as plain data: built where the results are (jaxsync/io/results.py),
drawn by jaxsync/io/plots.py, in this process or in the plotter's (jaxsync/io/plotter.py),
so it imports neither matplotlib nor JAX."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..models.time import Time

__all__ = ["OutputsFigure"]


class OutputsFigure(NamedTuple):
    """What :func:`jaxsync.io.plots.plot_outputs` draws of one simulation: its output grid
    ``t`` (K,), the outputs ``y`` (K, N, p), the sync error (K,), t_sync (NaN: never), and
    the title's facts (scenario name, N, time domain (a Time or its value), largest delay,
    agent type names, outcome phrase)."""

    name: str
    N: int
    time: Time
    max_delay: float
    types: tuple
    outcome: str
    t_sync: float
    t: np.ndarray
    y: np.ndarray
    sync_error: np.ndarray
