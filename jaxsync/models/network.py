"""What a scenario is: its network (agents, graph or graph schedule, delays and their law),
simulation horizon, study design, design overrides, and the scenario that holds them.

These are values, validated where they are made (:mod:`.files` for scenario files); the
delay laws are in :mod:`.delays`, the agent models in :mod:`.systems`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping, NamedTuple

import numpy as np

from .delays import CONSTANT, DelayLaw
from .systems import LinearSystem, Target
from .time import Time


@dataclass(frozen=True)
class DesignOverrides:
    """Values from ``[design]`` that override the automatic choice (None: automatic)."""

    rho: float | None = None
    eps: float | None = None
    F: np.ndarray | None = None


class GraphSchedule(NamedTuple):
    """``[network] graphs`` with ``switch_period``: graph k = floor(t / switch_period) mod
    len(graphs) is active on [k P, (k + 1) P) (P a whole number of steps). Each graph is an
    (E_k, 3) float edge array like :attr:`Network.edges`."""

    graphs: tuple[np.ndarray, ...]
    switch_period: float

    def index_at(self, t) -> np.ndarray:
        """Index of the active graph at time(s) ``t`` (steps in discrete time), vectorised;
        a t within 1e-9 periods of a switch counts as after it (so t = k dt computed in
        floating point lands on the grid)."""
        return (np.floor(np.asarray(t, dtype=float) / self.switch_period + 1e-9)
                .astype(np.int64) % len(self.graphs))

    def edges_at(self, t: float) -> np.ndarray:
        """The edge array of the graph active at the time ``t``."""
        return self.graphs[int(self.index_at(t))]


@dataclass(frozen=True, eq=False)
class Network:
    """``[network]``: agent types per agent, edges ``(j, i, a_ij)`` (i hears j), delays."""

    agents: tuple[str, ...]
    edges: np.ndarray      # (E, 3) float: columns j, i, a_ij (with graphs: the first graph)
    delays: np.ndarray     # (N,) float (integers in discrete time); the delays at t = 0
    #: time-varying delays (``delay_variation``), None when constant
    variation: DelayLaw | None = None
    #: switching graphs (``graphs`` and ``switch_period``), None for the fixed ``edges``
    schedule: GraphSchedule | None = None
    #: a network drawn as a study sample (``family = ...``): the seed of its initial
    #: states, as the study draws it (None: ``[simulation] seed``)
    x0_seed: int | None = None

    @property
    def N(self) -> int:
        return len(self.agents)


@dataclass(frozen=True)
class Simulation:
    """``[simulation]``: horizon, step, seed of the initial agent states, t_sync tolerance."""

    T: float
    dt: float = 0.01
    seed: int = 0
    tol: float = 1e-3
    points: int | None = None
    dtype: str = "float64"
    #: whose outputs y are recorded: "all", "none", or a tuple of agent indices
    #: (the sync error over all agents is recorded always)
    record: Any = "all"


@dataclass(frozen=True)
class StudySpec:
    """``[study]``: the Monte-Carlo design of docs/formats.md."""

    families: tuple[str, ...]
    sizes: tuple[int, ...]
    samples: int
    delay_scale: tuple[float, ...]
    agent_types: tuple[str, ...]
    weights: tuple[float, float] = (1.0, 1.0)
    seed: int = 0
    T: float = 80.0
    dt: float = 0.01
    tol: float = 1e-3
    points: int | None = None
    dtype: str = "float64"
    batch_size: int | None = None
    #: the delay-variation axis (``constant`` only by default); each law draws a sample's
    #: nominal delays and its own parameters (DelayLaw.draw) and refuses the delay_scale
    #: it cannot use (DelayLaw.check_in_study)
    delay_variation: tuple[DelayLaw, ...] = (CONSTANT,)
    #: the switch-period axis (0: a fixed graph, the default)
    switch_period: tuple[float, ...] = (0.0,)


@dataclass(frozen=True, eq=False)
class Scenario:
    """A loaded, validated scenario or study file."""

    name: str
    time: Time
    tau_bar: float
    target: Target
    agents: Mapping[str, LinearSystem]
    design: DesignOverrides = field(default_factory=DesignOverrides)
    network: Network | None = None
    simulation: Simulation | None = None
    study: StudySpec | None = None
    source: str = "<scenario>"
    #: the parsed file it was validated from (what a study store records for a merge)
    data: Mapping[str, Any] | None = field(default=None, repr=False, compare=False)

    @property
    def discrete(self) -> bool:
        return self.time.discrete
