"""Agent and target models, scenario and study files: loading and validation.

All NumPy input is normalised here, once, with named shape checks (the python-control
convention). Every problem raises :class:`~jaxsync.errors.ScenarioError` with one line that
names the source, the key and the fix, e.g.::

    paper.toml: [agents.a3] B has 4 rows but A is 5x5; give B one row per state

The file format is the contract of ARCHITECTURE.md section 2.
"""

from __future__ import annotations

import difflib
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, NamedTuple

import numpy as np

from ..errors import ScenarioError
from .time import Time, check_time

# Known keys per table: anything else is a typo worth refusing (a silently ignored
# `tau_bar` misspelling would certify the wrong thing).
_TOP_KEYS = {"name", "time", "tau_bar", "target", "design", "agents", "network",
             "simulation", "study"}
_SYSTEM_KEYS = {"A", "B", "C", "Cm"}
_TARGET_KEYS = {"A", "B", "C"}
_DESIGN_KEYS = {"rho", "eps", "F"}
_NETWORK_KEYS = {"agents", "edges", "delays", "delay_variation", "graphs", "switch_period"}
VARIATION_KINDS = ("constant", "sinusoid", "piecewise")
_VARIATION_KEYS = {"constant": {"kind"}, "sinusoid": {"kind", "amplitude", "period", "phases"},
                   "piecewise": {"kind", "period", "delays"}}
_SIMULATION_KEYS = {"T", "dt", "seed", "tol", "points", "dtype"}
_STUDY_KEYS = {"families", "sizes", "samples", "delay_scale", "agent_types", "weights",
               "seed", "T", "dt", "tol", "points", "dtype", "batch_size", "delay_variation",
               "switch_period"}


# --------------------------------------------------------------------------- models

@dataclass(frozen=True, eq=False)
class LinearSystem:
    """An agent model ``s x = A x + B u, y = C x, z = Cm x`` (paper eqs. `hete_sys`, `local`).

    ``s`` is d/dt in continuous time and the forward shift in discrete time; ``Cm``
    defaults to the identity (the full state is measured).
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    Cm: np.ndarray

    @property
    def n(self) -> int:
        return self.A.shape[0]

    @property
    def m(self) -> int:
        return self.B.shape[1]

    @property
    def p(self) -> int:
        return self.C.shape[0]

    @property
    def q(self) -> int:
        return self.Cm.shape[0]

    @property
    def full_state(self) -> bool:
        """True when ``Cm`` is the identity (no observer needed)."""
        return self.q == self.n and np.array_equal(self.Cm, np.eye(self.n))


@dataclass(frozen=True, eq=False)
class Target:
    """The common target model ``s xbar = A xbar + B v, y = C xbar`` (MATH.md section 3)."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray

    @property
    def n(self) -> int:
        return self.A.shape[0]

    @property
    def p(self) -> int:
        return self.C.shape[0]


@dataclass(frozen=True)
class DesignOverrides:
    """Values from ``[design]`` that override the automatic choice (None: automatic)."""

    rho: float | None = None
    eps: float | None = None
    F: np.ndarray | None = None


class DelayVariation(NamedTuple):
    """``[network] delay_variation`` (ARCHITECTURE.md section 2): how the delays vary in time.

    kind "constant": tau_i(t) = delays[i].
    kind "sinusoid": tau_i(t) = delays[i] + amplitude sin(2 pi t / period + phase_i), with
        phase_i = ``phases[i]``, or 2 pi i / N when ``phases`` is None; discrete time:
        tau_i(k) = round(delays[i] + amplitude sin(2 pi k / period + phase_i)), rounding
        half up (floor(x + 1/2)).
    kind "piecewise": the delay vector is ``delays[r]`` on [r period, (r + 1) period),
        cycling through the rows (``period`` a whole number of steps).
    See :func:`tau_at` and :func:`delay_range`.
    """

    kind: str
    amplitude: float = 0.0
    period: float = 0.0
    phases: tuple[float, ...] | None = None
    delays: tuple[tuple[float, ...], ...] | None = None

    @property
    def constant(self) -> bool:
        return self.kind == "constant"

    @property
    def rate_bound(self) -> float:
        """sup |d tau_i / dt| of the continuous-time law: 0 (constant), 2 pi amplitude /
        period (sinusoid, < 1 by validation), inf (piecewise: the delays jump)."""
        if self.kind == "sinusoid":
            return 2.0 * math.pi * self.amplitude / self.period
        return math.inf if self.kind == "piecewise" else 0.0


#: the variation of constant delays (a study's default axis)
CONSTANT = DelayVariation("constant")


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


def _round_half_up(x):
    return np.floor(np.asarray(x, dtype=float) + 0.5)


def variation_phases(variation: DelayVariation, N: int) -> np.ndarray:
    """The sinusoid's phases: ``phases`` when given, else 2 pi i / N, i = 0..N-1."""
    if variation.phases is not None:
        return np.asarray(variation.phases, dtype=float)
    return 2.0 * math.pi * np.arange(N) / N


def tau_at(variation: DelayVariation | None, delays, t, *, discrete: bool = False) -> np.ndarray:
    """The delays tau_i(t) of :class:`DelayVariation` (None: constant) for base delays
    ``delays`` (N,) at the time(s) ``t`` (steps in discrete time): shape ``np.shape(t) +
    (N,)``, vectorised. Discrete values are whole numbers (as floats)."""
    d = np.asarray(delays, dtype=float)
    t = np.asarray(t, dtype=float)
    if variation is None or variation.constant:
        return np.broadcast_to(d, t.shape + d.shape).copy()
    if variation.kind == "sinusoid":
        ph = variation_phases(variation, len(d))
        tau = d + variation.amplitude * np.sin(
            2.0 * math.pi * t[..., None] / variation.period + ph)
        return _round_half_up(tau) if discrete else tau
    rows = np.asarray(variation.delays, dtype=float)
    r = np.floor(t / variation.period + 1e-9).astype(np.int64) % len(rows)
    return rows[r]


def _sin_range(phi: np.ndarray, length: float) -> tuple[np.ndarray, np.ndarray]:
    """(min, max) of sin over [phi, phi + length] per entry of phi (length >= 0)."""
    if length >= 2.0 * math.pi:
        return -np.ones_like(phi), np.ones_like(phi)
    ends = np.stack([np.sin(phi), np.sin(phi + length)])
    lo, hi = ends.min(axis=0), ends.max(axis=0)
    two = 2.0 * math.pi
    peak = np.ceil((phi - math.pi / 2) / two) * two + math.pi / 2     # first peak >= phi
    trough = np.ceil((phi + math.pi / 2) / two) * two - math.pi / 2
    hi = np.where(peak <= phi + length, 1.0, hi)
    lo = np.where(trough <= phi + length, -1.0, lo)
    return lo, hi


def delay_range(variation: DelayVariation | None, delays, *, discrete: bool = False,
                horizon: float | None = None) -> tuple[float, float]:
    """(smallest, largest) delay over all agents and all times t in [0, horizon] (every
    t >= 0 when ``horizon`` is None), for the same arguments as :func:`tau_at`.

    Exact, except a discrete sinusoid without a horizon: then the bounds round(delays[i] -+
    amplitude) (what rounding can reach; the steps need not hit the sine's extremes). The
    simulator's certificate check uses the largest (the warning "outside the certificate"
    when it exceeds tau_bar); a negative smallest one is refused at load.
    """
    d = np.asarray(delays, dtype=float)
    if variation is None or variation.constant:
        return float(d.min()), float(d.max())
    if variation.kind == "piecewise":
        rows = np.asarray(variation.delays, dtype=float)
        if horizon is not None:
            rows = rows[:min(len(rows), int(math.floor(horizon / variation.period + 1e-9)) + 1)]
        return float(rows.min()), float(rows.max())
    A, ph = variation.amplitude, variation_phases(variation, len(d))
    if discrete:
        if horizon is None:
            return float(_round_half_up(d - A).min()), float(_round_half_up(d + A).max())
        tau = tau_at(variation, d, np.arange(int(horizon) + 1), discrete=True)
        return float(tau.min()), float(tau.max())
    length = math.inf if horizon is None else 2.0 * math.pi * float(horizon) / variation.period
    lo, hi = _sin_range(ph, length)
    return float((d + A * lo).min()), float((d + A * hi).max())


def max_delay(variation: DelayVariation | None, delays, *, discrete: bool = False,
              horizon: float | None = None) -> float:
    """The largest delay of any agent at any time in [0, horizon]: :func:`delay_range`'s
    upper end (what ``certificate_warnings`` compares with tau_bar and the margins)."""
    return delay_range(variation, delays, discrete=discrete, horizon=horizon)[1]


@dataclass(frozen=True, eq=False)
class Network:
    """``[network]``: agent types per agent, edges ``(j, i, a_ij)`` (i hears j), delays."""

    agents: tuple[str, ...]
    edges: np.ndarray      # (E, 3) float: columns j, i, a_ij (with graphs: the first graph)
    delays: np.ndarray     # (N,) float (integers in discrete time); the delays at t = 0
    #: time-varying delays (``delay_variation``), None when constant
    variation: DelayVariation | None = None
    #: switching graphs (``graphs`` and ``switch_period``), None for the fixed ``edges``
    schedule: GraphSchedule | None = None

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


@dataclass(frozen=True)
class StudySpec:
    """``[study]``: the Monte-Carlo design of ARCHITECTURE.md section 2."""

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
    #: the delay-variation axis (``constant`` only by default). A sinusoid adds to the
    #: sampled delays, which can lie below its amplitude: how a study keeps the delays
    #: non-negative is for the simulator to define when it supports the axis.
    delay_variation: tuple["DelayVariation", ...] = (CONSTANT,)
    #: the switch-period axis (0: a fixed graph, the default)
    switch_period: tuple[float, ...] = (0.0,)


@dataclass(frozen=True, eq=False)
class Scenario:
    """A loaded, validated scenario or study file."""

    name: str
    time: str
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


# --------------------------------------------------------------------------- helpers

def _fail(src: str, where: str, problem: str, fix: str) -> ScenarioError:
    return ScenarioError(f"{src}: {where} {problem}; {fix}")


def _check_keys(src: str, where: str, table: Mapping[str, Any], allowed: set[str]) -> None:
    for key in table:
        if key not in allowed:
            close = difflib.get_close_matches(key, sorted(allowed), n=1)
            hint = f"did you mean '{close[0]}'?" if close else \
                f"allowed keys are {', '.join(sorted(allowed))}"
            raise _fail(src, where, f"has unknown key '{key}'", hint)


#: largest entry magnitude of a model: the design forms Markov parameters C A^k B and
#: Riccati/Gramian products (squares of these), which overflow double precision (1.8e308)
#: for entries much beyond the square root of it
MAX_ENTRY = 1e150


def _entries_numeric(value: Any) -> bool:
    """True when ``value`` is a (nested) sequence or array of real numbers only: strings,
    booleans, None and complex numbers are not matrix entries (NumPy would coerce them)."""
    if isinstance(value, np.ndarray):
        return value.dtype.kind in "iuf"
    if isinstance(value, (list, tuple)):
        return all(_entries_numeric(v) for v in value)
    if isinstance(value, (bool, np.bool_)):
        return False
    return isinstance(value, (int, float, np.integer, np.floating))


def _matrix(src: str, where: str, key: str, value: Any) -> np.ndarray:
    """A finite 2-D float matrix of real numbers (no strings, booleans or complex
    entries); scalars and flat lists are refused (shapes matter)."""
    if isinstance(value, np.ndarray) and value.dtype.kind == "c":
        if np.any(np.imag(value) != 0):
            raise _fail(src, where, f"{key} has complex entries",
                        "give a real matrix (jaxsync models are real)")
        value = np.real(value)
    if isinstance(value, np.ndarray) and value.dtype == object:
        value = value.tolist()
    if not _entries_numeric(value):
        raise _fail(src, where, f"{key} is not a numeric matrix (it has entries that are "
                    f"not real numbers: strings, booleans or complex)",
                    "write it as a list of equally long rows of numbers")
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise _fail(src, where, f"{key} is not a numeric matrix",
                    "write it as a list of equally long rows of numbers") from None
    if arr.ndim != 2 or arr.size == 0:
        raise _fail(src, where, f"{key} must be a non-empty 2-D matrix (got shape {arr.shape})",
                    "write it as a list of rows, e.g. [[0], [1]] for a column")
    if not np.all(np.isfinite(arr)):
        raise _fail(src, where, f"{key} has non-finite entries (nan or inf)",
                    "replace them with finite numbers")
    big = float(np.max(np.abs(arr)))
    if big > MAX_ENTRY:
        raise _fail(src, where, f"{key} has an entry of magnitude {big:.3g}, beyond the "
                    f"{MAX_ENTRY:.0e} that the design's products of matrices can hold in "
                    f"double precision", "rescale the model (units of time, states or "
                    "outputs) so its entries are smaller")
    return arr


def _number(src: str, where: str, key: str, value: Any, *, positive: bool = False,
            nonneg: bool = False, integer: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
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
    if isinstance(value, bool) or not isinstance(value, int):
        raise _fail(src, where, f"{key} = {value!r} must be an integer", "give a whole number")
    if minimum is not None and value < minimum:
        raise _fail(src, where, f"{key} = {value} must be at least {minimum}",
                    f"give a whole number >= {minimum}")
    return value


def _list(src: str, where: str, key: str, value: Any) -> list:
    if not isinstance(value, (list, tuple)) or len(value) == 0:
        raise _fail(src, where, f"{key} must be a non-empty list", f"write {key} = [...]")
    return list(value)


# --------------------------------------------------------------------------- systems

def make_system(A: Any, B: Any, C: Any, Cm: Any = None, *, src: str = "<model>",
                where: str = "agent") -> LinearSystem:
    """Normalise and shape-check an agent model given as arrays."""
    A = _matrix(src, where, "A", A)
    n = A.shape[0]
    if A.shape != (n, n):
        raise _fail(src, where, f"A must be square (got {A.shape[0]}x{A.shape[1]})",
                    "give an n x n matrix")
    B = _matrix(src, where, "B", B)
    if B.shape[0] != n:
        raise _fail(src, where, f"B has {B.shape[0]} rows but A is {n}x{n}",
                    "give B one row per state")
    C = _matrix(src, where, "C", C)
    if C.shape[1] != n:
        raise _fail(src, where, f"C has {C.shape[1]} columns but A is {n}x{n}",
                    "give C one column per state")
    if Cm is None:
        Cm = np.eye(n)
    else:
        Cm = _matrix(src, where, "Cm", Cm)
        if Cm.shape[1] != n:
            raise _fail(src, where, f"Cm has {Cm.shape[1]} columns but A is {n}x{n}",
                        "give Cm one column per state")
    return LinearSystem(A, B, C, Cm)


def check_scenario(scenario: Any, who: str) -> "Scenario":
    """``scenario`` if it is a loaded :class:`Scenario`, else a ScenarioError naming ``who``."""
    if not isinstance(scenario, Scenario):
        raise ScenarioError(f"{who}: got {type(scenario).__name__}, not a Scenario; load one "
                            f"with load_scenario(path) or scenario_from_dict(dict)")
    return scenario


def check_network(scenario: "Scenario", command: str) -> None:
    """One ScenarioError line where ``scenario`` has no ``[network]`` and ``[simulation]``
    to simulate (``command``: simulate), checked before JAX is imported."""
    if scenario.network is None or scenario.simulation is None:
        raise ScenarioError(f"{scenario.source}: has no [network]/[simulation]; {command} "
                            f"needs a scenario file (a [study] file goes to 'jaxsync study')")


def check_study(scenario: "Scenario", command: str) -> "StudySpec":
    """The ``[study]`` table that ``jaxsync study`` and ``tune`` (``command``: study,
    run_study, tune, run_tuning) sample from, or one ScenarioError line: the file has none,
    or it names graph families that :mod:`jaxsync.graphs` does not draw. Checked by the
    command line before it imports JAX, and by run_study and run_tuning."""
    from ..graphs import FAMILIES
    st = scenario.study
    if st is None:
        cmd = command.removeprefix("run_").replace("tuning", "tune")
        raise ScenarioError(f"{scenario.source}: has no [study] table; 'jaxsync {cmd}' needs "
                            "a study file (families, sizes, samples, delay_scale)")
    bad = [f for f in st.families if f not in FAMILIES]
    if bad:
        raise ScenarioError(f"{scenario.source}: [study] families {bad} are not known; use "
                            f"some of {', '.join(FAMILIES)}")
    return st


def check_simulable(scenario: "Scenario", command: str) -> None:
    """Refuse, with one ScenarioError line, ``jaxsync tune`` (``command`` tune or
    run_tuning) of a scenario or study with time-varying delays or switching graphs
    (``[network] delay_variation``, ``graphs``/``switch_period``; ``[study]``
    delay_variation other than constant, a switch_period other than 0): the tuner's loss
    is built for constant delays on fixed graphs. ``simulate`` and ``study`` run them.
    The one place that refusal lives: every command calls it before it simulates."""
    if command not in ("tune", "run_tuning"):
        return
    used = []
    net, st = scenario.network, scenario.study
    if net is not None and net.variation is not None:
        used.append(f"[network] delay_variation (kind = \"{net.variation.kind}\")")
    if net is not None and net.schedule is not None:
        used.append("[network] graphs with switch_period")
    if st is not None and any(not v.constant for v in st.delay_variation):
        used.append("[study] delay_variation")
    if st is not None and any(p > 0 for p in st.switch_period):
        used.append("[study] switch_period")
    if used:
        raise ScenarioError(
            f"{scenario.source}: {' and '.join(used)} is not supported by {command} yet "
            f"(the tuner trains on constant delays and fixed graphs; jaxsync simulate and "
            f"study run them); remove it to {command} with constant delays and a fixed graph")


def _is_transfer_function(model: Any) -> bool:
    return (hasattr(model, "num") and hasattr(model, "den") and not hasattr(model, "A")
            and type(model).__module__.split(".")[0] == "control")


def _from_transfer_function(model: Any, where: str) -> Any:
    """A python-control ``TransferFunction`` as a minimal ``StateSpace`` (control.tf2ss:
    a realization of the same transfer matrix), or a ScenarioError when it is improper."""
    import control
    try:
        return control.tf2ss(model)
    except Exception as exc:   # control raises ValueError / slycot errors for improper TFs
        raise _fail("<model>", where, f"is a TransferFunction that has no state-space "
                    f"realization ({type(exc).__name__}: {str(exc).splitlines()[0]})",
                    "give a proper transfer function or a StateSpace") from None


def as_system(model: Any, *, name: str = "agent", time: str | None = None) -> LinearSystem:
    """Accept an agent model as a :class:`LinearSystem`, a tuple ``(A, B, C[, Cm])``, a dict
    with keys A, B, C[, Cm], a python-control ``StateSpace`` (D must be zero) or
    ``TransferFunction`` (realised by ``control.tf2ss``; strictly proper).
    """
    where = f"agent '{name}'"
    if time is not None:
        time = check_time(time)
    if isinstance(model, LinearSystem):
        return model
    if isinstance(model, Target):
        return make_system(model.A, model.B, model.C, where=where)
    if _is_transfer_function(model):
        model = _from_transfer_function(model, where)
    if isinstance(model, Mapping):
        _check_keys("<model>", where, model, _SYSTEM_KEYS)
        for k in ("A", "B", "C"):
            if k not in model:
                raise _fail("<model>", where, f"is missing {k}", f"give {k}")
        return make_system(model["A"], model["B"], model["C"], model.get("Cm"), where=where)
    if isinstance(model, (tuple, list)) and len(model) in (3, 4):
        return make_system(*model, where=where)
    if all(hasattr(model, k) for k in ("A", "B", "C", "D")):  # python-control StateSpace
        D = np.asarray(model.D, dtype=float)
        if D.size and np.any(D != 0):
            raise _fail("<model>", where, "has a nonzero feedthrough D",
                        "jaxsync handles strictly proper agents (D = 0) only")
        dt = getattr(model, "dt", 0)
        if time is not None:
            is_discrete = dt not in (0, None)
            if is_discrete != check_time(time).discrete:
                raise _fail("<model>", where, f"is a {'discrete' if is_discrete else 'continuous'}"
                            f"-time StateSpace but the scenario is {time}",
                            "convert it (e.g. control.c2d) or change 'time'")
        return make_system(model.A, model.B, model.C, where=where)
    raise _fail("<model>", where, f"has unsupported type {type(model).__name__}",
                "give arrays (A, B, C[, Cm]), a dict, a LinearSystem or a control.StateSpace")


def make_target(A: Any, B: Any, C: Any, *, src: str = "<model>",
                where: str = "[target]") -> Target:
    """Normalise and shape-check the target model."""
    s = make_system(A, B, C, None, src=src, where=where)
    return Target(s.A, s.B, s.C)


def as_target(model: Any, *, time: str | None = None) -> Target:
    """The target model from a :class:`Target` or anything :func:`as_system` accepts
    (a ``Cm`` other than the identity is refused: the target has no measurement)."""
    if isinstance(model, Target):
        return model
    s = as_system(model, name="target", time=time)
    if not s.full_state:
        raise ScenarioError("target: has a measurement matrix Cm; the target model is "
                            "(A, B, C) only, leave Cm out")
    return Target(s.A, s.B, s.C)


# --------------------------------------------------------------------------- files

def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario or study TOML file (ARCHITECTURE.md section 2)."""
    if not isinstance(path, (str, Path)) or str(path) == "":
        raise ScenarioError(f"load_scenario: {path!r} is not a file path; give the path of "
                            f"a scenario .toml file")
    path = Path(path)
    src = path.name
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise ScenarioError(f"{path}: file not found; check the path") from None
    except IsADirectoryError:
        raise ScenarioError(f"{path}: is a folder, not a file; give the scenario's "
                            f".toml file") from None
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot be read ({exc.strerror}); check permissions") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ScenarioError(f"{src}: is not UTF-8 text (byte {exc.start} is 0x"
                            f"{raw[exc.start]:02x}); give a TOML text file saved as "
                            f"UTF-8") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{src}: is not valid TOML ({exc}); fix the syntax") from None
    return scenario_from_dict(data, source=src)


def scenario_from_dict(data: Mapping[str, Any], *, source: str = "<scenario>") -> Scenario:
    """Validate a parsed scenario (the same checks as :func:`load_scenario`)."""
    src = source
    if not isinstance(data, Mapping):
        raise ScenarioError(f"{src}: the scenario is a {type(data).__name__}, not a table; "
                            f"give a dict (e.g. tomllib.load of a scenario file)")
    _check_keys(src, "top level", data, _TOP_KEYS)
    for key in ("time", "tau_bar", "target", "agents"):
        if key not in data:
            what = "table" if key in ("target", "agents") else "key"
            raise _fail(src, "top level", f"is missing the {what} '{key}'",
                        f"add {'[' + key + ']' if what == 'table' else key + ' = ...'}"
                        " (see ARCHITECTURE.md section 2)")
    try:
        time = Time(data["time"]) if isinstance(data["time"], str) else None
    except ValueError:
        time = None
    if time is None:
        raise _fail(src, "top level", f"time = {data['time']!r} is not known",
                    "use time = \"continuous\" or time = \"discrete\"")
    discrete = time.discrete
    tau_bar = _number(src, "top level", "tau_bar", data["tau_bar"], nonneg=True,
                      integer=discrete)
    if discrete:
        tau_bar = int(tau_bar)

    tgt = data["target"]
    if not isinstance(tgt, Mapping):
        raise _fail(src, "[target]", "is not a table", "write [target] with A, B, C")
    _check_keys(src, "[target]", tgt, _TARGET_KEYS)
    for k in ("A", "B", "C"):
        if k not in tgt:
            raise _fail(src, "[target]", f"is missing {k}", f"add {k} = [[...]]")
    target = make_target(tgt["A"], tgt["B"], tgt["C"], src=src)

    design = _design(src, data.get("design", {}), target)

    agents_tbl = data["agents"]
    if not isinstance(agents_tbl, Mapping) or not agents_tbl:
        raise _fail(src, "[agents]", "defines no agent types", "add at least one [agents.NAME]")
    agents: dict[str, LinearSystem] = {}
    for name, tbl in agents_tbl.items():
        where = f"[agents.{name}]"
        if not isinstance(tbl, Mapping):
            raise _fail(src, where, "is not a table", "write [agents.NAME] with A, B, C")
        _check_keys(src, where, tbl, _SYSTEM_KEYS)
        for k in ("A", "B", "C"):
            if k not in tbl:
                raise _fail(src, where, f"is missing {k}", f"add {k} = [[...]]")
        sys_ = make_system(tbl["A"], tbl["B"], tbl["C"], tbl.get("Cm"), src=src, where=where)
        if sys_.p != target.p:
            raise _fail(src, where, f"has {sys_.p} outputs but the target has {target.p}",
                        "every agent needs as many outputs as the target (rows of C)")
        agents[name] = sys_

    has_net, has_study = "network" in data, "study" in data
    if not has_net and not has_study:
        raise _fail(src, "top level", "has neither [network] nor [study]",
                    "add [network] and [simulation] (a scenario) or [study] (a study file)")
    network = _network(src, data["network"], agents, discrete, tau_bar) if has_net else None
    simulation = None
    if has_net:
        if "simulation" not in data:
            raise _fail(src, "top level", "has [network] but no [simulation]",
                        "add [simulation] with at least T")
        simulation = _simulation(src, data["simulation"], discrete)
        if not discrete:
            _network_on_grid(src, network, simulation.dt)
    elif "simulation" in data:
        raise _fail(src, "[simulation]", "is only meaningful with [network]",
                    "move T, dt, seed, tol into [study] or add [network]")
    study = _study(src, data["study"], agents, discrete) if has_study else None
    if study is not None:
        _check_study_variations(src, study, tau_bar)
    name = data.get("name", Path(src).stem if src != "<scenario>" else "scenario")
    if not isinstance(name, str):
        raise _fail(src, "top level", f"name = {name!r} is not a string", "quote the name")
    return Scenario(name=name, time=time, tau_bar=tau_bar, target=target, agents=agents,
                    design=design, network=network, simulation=simulation, study=study,
                    source=src, data=data)


def _design(src: str, tbl: Any, target: Target) -> DesignOverrides:
    where = "[design]"
    if not isinstance(tbl, Mapping):
        raise _fail(src, where, "is not a table", "write [design] with rho, eps or F")
    _check_keys(src, where, tbl, _DESIGN_KEYS)
    rho = _number(src, where, "rho", tbl["rho"], positive=True) if "rho" in tbl else None
    eps = _number(src, where, "eps", tbl["eps"], positive=True) if "eps" in tbl else None
    F = None
    if "F" in tbl:
        F = _matrix(src, where, "F", tbl["F"])
        if F.shape != (target.n, target.p):
            raise _fail(src, where, f"F has shape {F.shape[0]}x{F.shape[1]} but the target "
                        f"needs {target.n}x{target.p}", "give one row per target state and "
                        "one column per output")
    return DesignOverrides(rho=rho, eps=eps, F=F)


def _network(src: str, tbl: Any, agents: Mapping[str, LinearSystem], discrete: bool,
             tau_bar: float) -> Network:
    where = "[network]"
    if not isinstance(tbl, Mapping):
        raise _fail(src, where, "is not a table", "write [network] with agents, edges, delays")
    _check_keys(src, where, tbl, _NETWORK_KEYS)
    if "edges" in tbl and "graphs" in tbl:
        raise _fail(src, where, "has both edges and graphs",
                    "give edges (a fixed graph) or graphs with switch_period (switching "
                    "graphs), not both")
    graph_key = "graphs" if "graphs" in tbl else "edges"
    if ("graphs" in tbl) != ("switch_period" in tbl):
        have, need = ("graphs", "switch_period") if "graphs" in tbl else \
            ("switch_period", "graphs")
        raise _fail(src, where, f"has {have} but no {need}",
                    "switching graphs need both graphs = [[[j, i, a_ij], ...], ...] and "
                    "switch_period = P (or give edges for a fixed graph)")
    variation_tbl = tbl.get("delay_variation")
    piecewise = isinstance(variation_tbl, Mapping) and variation_tbl.get("kind") == "piecewise"
    for k in ("agents", graph_key) + (() if piecewise else ("delays",)):
        if k not in tbl:
            raise _fail(src, where, f"is missing {k}", f"add {k} = [...]")
    types = _list(src, where, "agents", tbl["agents"])
    for k, t in enumerate(types):
        if not isinstance(t, str):
            raise _fail(src, where, f"agents[{k}] = {t!r} is not an agent type name",
                        f"write the names of agent types in quotes, one of {', '.join(agents)}")
        if t not in agents:
            close = difflib.get_close_matches(str(t), list(agents), n=1)
            hint = f"did you mean '{close[0]}'?" if close else \
                f"define [agents.{t}] or use one of {', '.join(agents)}"
            raise _fail(src, where, f"agents[{k}] = {t!r} is not a defined agent type", hint)
    N = len(types)
    if N < 2:
        raise _fail(src, where, f"has {N} agent", "synchronisation needs at least 2 agents")
    schedule = None
    if graph_key == "edges":
        edges = _edge_list(src, where, "edges", tbl["edges"], N)
    else:
        schedule = _graph_schedule(src, where, tbl["graphs"], tbl["switch_period"], N,
                                   discrete)
        edges = schedule.graphs[0]
    variation = None
    if variation_tbl is not None:
        variation = _variation(src, f"{where} delay_variation", variation_tbl, discrete, N)
    if piecewise and "delays" not in tbl:
        delays = np.asarray(variation.delays[0], dtype=float)
    else:
        delays_raw = _list(src, where, "delays", tbl["delays"])
        if len(delays_raw) != N:
            raise _fail(src, where, f"delays has {len(delays_raw)} entries for N = {N} agents",
                        "give one delay per agent")
        delays = np.array([_number(src, where, f"delays[{k}]", d, nonneg=True,
                                   integer=discrete)
                           for k, d in enumerate(delays_raw)])
    if variation is not None and variation.kind == "piecewise" and \
            not np.array_equal(delays, np.asarray(variation.delays[0], dtype=float)):
        raise _fail(src, where, "delays differs from the first row of the piecewise "
                    "delay_variation (the delays at t = 0)",
                    "leave delays out (the rows give the delays) or make it the first row")
    if variation is not None and variation.kind == "sinusoid":
        low = delay_range(variation, delays, discrete=discrete)[0]
        if low < 0:
            i = int(np.argmin(delays))
            raise _fail(src, f"{where} delay_variation", f"makes agent {i}'s delay "
                        f"negative (delays[{i}] = {delays[i]:g} minus amplitude "
                        f"{variation.amplitude:g}{' rounds to' if discrete else ' is'} "
                        f"{low:g})", (f"give amplitude < {float(delays.min()) + 0.5:g} (the "
                        f"smallest delay + 1/2)" if discrete else f"give amplitude <= "
                        f"{float(delays.min()):g} (the smallest delay)") + " or larger delays")
    if variation is not None and variation.constant:
        variation = None
    return Network(agents=tuple(types), edges=edges, delays=delays, variation=variation,
                   schedule=schedule)


def _edge_list(src: str, where: str, key: str, raw_edges: Any, N: int) -> np.ndarray:
    """``[[j, i, a_ij], ...]`` as an (E, 3) float array: integer indices in 0..N-1, no
    self loops, positive weights, each edge once (``key`` names the list in messages)."""
    if not isinstance(raw_edges, (list, tuple)):
        raise _fail(src, where, f"{key} is not a list", f"write {key} = [[j, i, a_ij], ...]")
    edges = np.zeros((len(raw_edges), 3))
    seen = set()
    for k, e in enumerate(raw_edges):
        if not isinstance(e, (list, tuple)) or len(e) != 3:
            raise _fail(src, where, f"{key}[{k}] = {e!r} is not [j, i, a_ij]",
                        "give each edge as [sender j, receiver i, weight a_ij]")
        j, i, w = e
        for lbl, v in (("j", j), ("i", i)):
            if isinstance(v, bool) or not isinstance(v, int):
                raise _fail(src, where, f"{key}[{k}] index {lbl} = {v!r} is not an integer",
                            "agents are numbered 0..N-1")
            if not 0 <= v < N:
                raise _fail(src, where, f"{key}[{k}] index {lbl} = {v} is out of range for "
                            f"N = {N} agents", f"use indices 0..{N - 1} (0-based)")
        if i == j:
            raise _fail(src, where, f"{key}[{k}] = {e!r} is a self loop",
                        "remove it (a_ii = 0 by definition)")
        w = _number(src, where, f"{key}[{k}] weight", w)
        if w <= 0:
            raise _fail(src, where, f"{key}[{k}] has weight {w} <= 0",
                        "weights a_ij must be positive (leave out absent edges)")
        if (j, i) in seen:
            raise _fail(src, where, f"{key}[{k}] repeats the edge {j} -> {i}",
                        "give each edge once (add the weights)")
        seen.add((j, i))
        edges[k] = (j, i, w)
    return edges


def _graph_schedule(src: str, where: str, raw: Any, period: Any, N: int,
                    discrete: bool) -> GraphSchedule:
    """``graphs`` and ``switch_period``: each graph validated like ``edges``; one without
    a directed spanning tree is allowed, with a warning (outside the theory)."""
    import warnings

    from ..graphs import unreached
    raw = _list(src, where, "graphs", raw)
    graphs = tuple(_edge_list(src, where, f"graphs[{g}]", e, N) for g, e in enumerate(raw))
    for g, e in enumerate(graphs):
        u = unreached(e, N)
        if len(u):
            shown = ", ".join(map(str, u[:10].tolist())) + (" ..." if len(u) > 10 else "")
            who = f"agents {shown} are" if len(u) > 1 else f"agent {shown} is"
            warnings.warn(f"{src}: {where} graphs[{g}] has no directed spanning tree ({who} "
                          f"not reached): allowed in a switching schedule, but "
                          f"outside the theory, which needs one", UserWarning, stacklevel=4)
    P = _number(src, where, "switch_period", period, positive=True, integer=discrete)
    return GraphSchedule(graphs=graphs, switch_period=P)


def _variation(src: str, where: str, tbl: Any, discrete: bool, N: int | None) -> DelayVariation:
    """One ``delay_variation`` table (``N`` None: in a study, where N varies, so neither
    per-agent phases nor piecewise rows can be given)."""
    if not isinstance(tbl, Mapping):
        raise _fail(src, where, f"= {tbl!r} is not a table",
                    "write { kind = \"sinusoid\", amplitude = ..., period = ... } or "
                    "{ kind = \"piecewise\", period = ..., delays = [[...], ...] }")
    kind = tbl.get("kind")
    if kind not in VARIATION_KINDS:
        close = difflib.get_close_matches(str(kind), VARIATION_KINDS, n=1)
        hint = f"did you mean '{close[0]}'?" if close else \
            f"use kind = one of {', '.join(VARIATION_KINDS)}"
        raise _fail(src, where, f"has kind = {kind!r}, which is not known", hint)
    _check_keys(src, where, tbl, _VARIATION_KEYS[kind])
    if kind == "constant":
        return CONSTANT
    for k in sorted(_VARIATION_KEYS[kind] - {"kind", "phases"}):
        if k not in tbl:
            raise _fail(src, where, f"({kind}) is missing {k}", f"add {k} = ...")
    if kind == "sinusoid":
        A = _number(src, where, "amplitude", tbl["amplitude"], nonneg=True)
        P = _number(src, where, "period", tbl["period"], positive=True)
        if 2.0 * math.pi * A / P >= 1.0:
            raise _fail(src, where, f"has 2 pi amplitude / period = "
                        f"{2.0 * math.pi * A / P:.6g} >= 1, so t - tau(t) does not always "
                        f"increase (a delayed input would run backwards)",
                        f"give amplitude < period / (2 pi) = {P / (2.0 * math.pi):.6g} or a "
                        f"longer period")
        phases = None
        if "phases" in tbl:
            if N is None:
                raise _fail(src, where, "gives phases, but a study's N varies",
                            "leave phases out (phase_i = 2 pi i / N)")
            raw = _list(src, where, "phases", tbl["phases"])
            if len(raw) != N:
                raise _fail(src, where, f"phases has {len(raw)} entries for N = {N} agents",
                            "give one phase (radians) per agent")
            phases = tuple(_number(src, where, f"phases[{k}]", v) for k, v in enumerate(raw))
        return DelayVariation("sinusoid", amplitude=A, period=P, phases=phases)
    if N is None:
        raise _fail(src, where, "is piecewise, whose rows give one delay per agent, but a "
                    "study's N varies", "use kind = \"sinusoid\" or \"constant\" in a study")
    P = _number(src, where, "period", tbl["period"], positive=True, integer=discrete)
    rows_raw = _list(src, where, "delays", tbl["delays"])
    rows = []
    for r, row in enumerate(rows_raw):
        if not isinstance(row, (list, tuple)) or len(row) != N:
            got = f"{len(row)} entries" if isinstance(row, (list, tuple)) else repr(row)
            raise _fail(src, where, f"delays[{r}] has {got} for N = {N} agents",
                        "give each row one delay per agent")
        rows.append(tuple(_number(src, where, f"delays[{r}][{i}]", v, nonneg=True,
                                  integer=discrete) for i, v in enumerate(row)))
    return DelayVariation("piecewise", period=P, delays=tuple(rows))


def _check_on_grid(src: str, where: str, key: str, value: float, dt: float) -> None:
    """A switch time (piecewise period, switch_period) that is a whole number of steps."""
    if whole_steps(value, dt) is None:
        n = max(1, math.floor(value / dt + 1e-9))
        raise _fail(src, where, f"{key} = {value:g} is not a whole number of steps dt = "
                    f"{dt:g} (switches must fall on the step grid)",
                    f"give {key} = {n * dt:.10g} or {(n + 1) * dt:.10g}")


def _network_on_grid(src: str, net: Network, dt: float) -> None:
    """Piecewise periods and switch periods on the step grid of [simulation] dt."""
    if net.variation is not None and net.variation.kind == "piecewise":
        _check_on_grid(src, "[network] delay_variation", "period", net.variation.period, dt)
    if net.schedule is not None:
        _check_on_grid(src, "[network]", "switch_period", net.schedule.switch_period, dt)


def _simulation(src: str, tbl: Any, discrete: bool) -> Simulation:
    where = "[simulation]"
    if not isinstance(tbl, Mapping):
        raise _fail(src, where, "is not a table", "write [simulation] with T")
    _check_keys(src, where, tbl, _SIMULATION_KEYS)
    if "T" not in tbl:
        raise _fail(src, where, "is missing T", "add the horizon T = ...")
    T = _number(src, where, "T", tbl["T"], positive=True, integer=discrete)
    dt = 1.0
    if discrete:
        if "dt" in tbl:
            raise _fail(src, where, "dt is given but time is discrete",
                        "remove dt (a discrete step is 1)")
    else:
        dt = _number(src, where, "dt", tbl.get("dt", 0.01), positive=True)
        if dt > T:
            raise _fail(src, where, f"dt = {dt} exceeds T = {T}", "choose dt < T")
        _whole_steps(src, where, T, dt)
    seed = _int(src, where, "seed", tbl.get("seed", 0), minimum=0)
    tol = _number(src, where, "tol", tbl.get("tol", 1e-3), positive=True)
    points = _int(src, where, "points", tbl["points"], minimum=2) if "points" in tbl else None
    dtype = _dtype(src, where, tbl.get("dtype", "float64"))
    return Simulation(T=T, dt=dt, seed=seed, tol=tol, points=points, dtype=dtype)


def whole_steps(T: float, dt: float) -> int | None:
    """The number of steps ``T / dt`` when it is a whole number (to 1e-9 relative), else
    None: the simulator runs whole steps, so any other horizon would be cut short."""
    r = T / dt
    n = round(r)
    return int(n) if n >= 1 and abs(r - n) <= 1e-9 * max(1.0, r) else None


def _whole_steps(src: str, where: str, T: float, dt: float) -> None:
    if whole_steps(T, dt) is None:
        n = max(1, math.floor(T / dt + 1e-9))
        raise _fail(src, where, f"T = {T:g} is not a whole number of steps dt = {dt:g} "
                    f"(T / dt = {T / dt:.6g})", f"give T = {n * dt:.10g} or "
                    f"{(n + 1) * dt:.10g}, or a dt that divides T")


def _dtype(src: str, where: str, value: Any) -> str:
    if value not in ("float64", "float32"):
        raise _fail(src, where, f"dtype = {value!r} is not supported",
                    "use \"float64\" (default) or \"float32\"")
    return value


def _check_study_variations(src: str, st: StudySpec, tau_bar: float) -> None:
    """A study's sinusoid draws its nominal delays from U[amplitude, scale tau_bar -
    amplitude] (so tau_i(t) stays in [0, scale tau_bar]): every scale needs
    scale tau_bar >= 2 amplitude."""
    for k, v in enumerate(st.delay_variation):
        if v.kind != "sinusoid":
            continue
        low = min(st.delay_scale) * tau_bar
        if low < 2.0 * v.amplitude:
            raise _fail(src, f"[study] delay_variation[{k}]",
                        f"amplitude = {v.amplitude:g} needs nominal delays in [amplitude, "
                        f"scale * tau_bar - amplitude], empty for delay_scale "
                        f"{min(st.delay_scale):g} (scale * tau_bar = {low:g})",
                        f"give an amplitude of at most {low / 2:g} or larger delay_scale")


def _study(src: str, tbl: Any, agents: Mapping[str, LinearSystem], discrete: bool) -> StudySpec:
    where = "[study]"
    if not isinstance(tbl, Mapping):
        raise _fail(src, where, "is not a table", "write [study] (see ARCHITECTURE.md)")
    _check_keys(src, where, tbl, _STUDY_KEYS)
    for k in ("families", "sizes", "samples", "delay_scale"):
        if k not in tbl:
            raise _fail(src, where, f"is missing {k}", f"add {k} = ...")
    families = tuple(_list(src, where, "families", tbl["families"]))
    for f in families:
        if not isinstance(f, str):
            raise _fail(src, where, f"families entry {f!r} is not a name", "quote family names")
    sizes = tuple(_int(src, where, "sizes entry", s, minimum=2)
                  for s in _list(src, where, "sizes", tbl["sizes"]))
    samples = _int(src, where, "samples", tbl["samples"], minimum=1)
    scales = tbl["delay_scale"]
    scales = scales if isinstance(scales, (list, tuple)) else [scales]
    delay_scale = tuple(_number(src, where, "delay_scale entry", s, nonneg=True)
                        for s in _list(src, where, "delay_scale", scales))
    types = tuple(_list(src, where, "agent_types", tbl.get("agent_types", list(agents))))
    for t in types:
        if not isinstance(t, str) or t not in agents:
            raise _fail(src, where, f"agent_types entry {t!r} is not a defined agent type",
                        f"define [agents.{t}] or use one of {', '.join(agents)}")
    weights = tbl.get("weights", [1.0, 1.0])
    if not isinstance(weights, (list, tuple)) or len(weights) != 2:
        raise _fail(src, where, f"weights = {weights!r} is not [lo, hi]",
                    "give the edge-weight range as [lo, hi]")
    lo = _number(src, where, "weights lo", weights[0], positive=True)
    hi = _number(src, where, "weights hi", weights[1], positive=True)
    if hi < lo:
        raise _fail(src, where, f"weights = {weights!r} has hi < lo", "give [lo, hi] with lo <= hi")
    T = _number(src, where, "T", tbl.get("T", 80.0), positive=True, integer=discrete)
    if discrete and "dt" in tbl:
        raise _fail(src, where, "dt is given but time is discrete", "remove dt")
    dt = 1.0 if discrete else _number(src, where, "dt", tbl.get("dt", 0.01), positive=True)
    if not discrete:
        if dt > T:
            raise _fail(src, where, f"dt = {dt} exceeds T = {T}", "choose dt < T")
        _whole_steps(src, where, T, dt)
    seed = _int(src, where, "seed", tbl.get("seed", 0), minimum=0)
    tol = _number(src, where, "tol", tbl.get("tol", 1e-3), positive=True)
    points = _int(src, where, "points", tbl["points"], minimum=2) if "points" in tbl else None
    batch = _int(src, where, "batch_size", tbl["batch_size"], minimum=1) \
        if "batch_size" in tbl else None
    raw = tbl.get("delay_variation", [{"kind": "constant"}])
    raw = list(raw) if isinstance(raw, (list, tuple)) else [raw]
    variations = tuple(_variation(src, f"{where} delay_variation[{k}]", v, discrete, None)
                       for k, v in enumerate(_list(src, where, "delay_variation", raw)))
    raw = tbl.get("switch_period", [0.0])
    raw = raw if isinstance(raw, (list, tuple)) else [raw]
    switch = tuple(_number(src, where, "switch_period entry", v, nonneg=True,
                           integer=discrete)
                   for v in _list(src, where, "switch_period", raw))
    for v in switch:
        if v > 0 and not discrete:
            _check_on_grid(src, where, "switch_period entry", v, dt)
    for key, values in (("families", families), ("sizes", sizes),
                        ("delay_scale", delay_scale), ("agent_types", types),
                        ("delay_variation", variations), ("switch_period", switch)):
        repeated = sorted({v for v in values if values.count(v) > 1}, key=str)
        if repeated:
            raise _fail(src, where, f"{key} repeats {', '.join(map(repr, repeated))}",
                        f"give each {key} entry once")
    return StudySpec(families=families, sizes=sizes, samples=samples, delay_scale=delay_scale,
                     agent_types=types, weights=(lo, hi), seed=seed, T=T, dt=dt, tol=tol,
                     points=points, dtype=_dtype(src, where, tbl.get("dtype", "float64")),
                     batch_size=batch, delay_variation=variations, switch_period=switch)
