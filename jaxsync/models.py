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
from typing import Any, Mapping

import numpy as np

from .errors import ScenarioError

TIMES = ("continuous", "discrete")

# Known keys per table: anything else is a typo worth refusing (a silently ignored
# `tau_bar` misspelling would certify the wrong thing).
_TOP_KEYS = {"name", "time", "tau_bar", "target", "design", "agents", "network",
             "simulation", "study"}
_SYSTEM_KEYS = {"A", "B", "C", "Cm"}
_TARGET_KEYS = {"A", "B", "C"}
_DESIGN_KEYS = {"rho", "eps", "F"}
_NETWORK_KEYS = {"agents", "edges", "delays"}
_SIMULATION_KEYS = {"T", "dt", "seed", "tol", "points", "dtype"}
_STUDY_KEYS = {"families", "sizes", "samples", "delay_scale", "agent_types", "weights",
               "seed", "T", "dt", "tol", "points", "dtype", "batch_size"}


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


@dataclass(frozen=True, eq=False)
class Network:
    """``[network]``: agent types per agent, edges ``(j, i, a_ij)`` (i hears j), delays."""

    agents: tuple[str, ...]
    edges: np.ndarray      # (E, 3) float: columns j, i, a_ij
    delays: np.ndarray     # (N,) float (integers in discrete time)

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
        return self.time == "discrete"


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


def check_time(time: Any) -> str:
    """``time`` as one of :data:`TIMES`, else a ScenarioError (with the closest name)."""
    if isinstance(time, str) and time in TIMES:
        return time
    close = difflib.get_close_matches(str(time), TIMES, n=1)
    hint = f"did you mean '{close[0]}'?" if close else "use 'continuous' or 'discrete'"
    raise ScenarioError(f"time = {time!r} is not known; {hint}")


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
            if is_discrete != (time == "discrete"):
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
    time = data["time"]
    if time not in TIMES:
        raise _fail(src, "top level", f"time = {time!r} is not known",
                    "use time = \"continuous\" or time = \"discrete\"")
    discrete = time == "discrete"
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
    elif "simulation" in data:
        raise _fail(src, "[simulation]", "is only meaningful with [network]",
                    "move T, dt, seed, tol into [study] or add [network]")
    study = _study(src, data["study"], agents, discrete) if has_study else None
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
    for k in ("agents", "edges", "delays"):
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
    raw_edges = tbl["edges"]
    if not isinstance(raw_edges, (list, tuple)):
        raise _fail(src, where, "edges is not a list", "write edges = [[j, i, a_ij], ...]")
    edges = np.zeros((len(raw_edges), 3))
    seen = set()
    for k, e in enumerate(raw_edges):
        if not isinstance(e, (list, tuple)) or len(e) != 3:
            raise _fail(src, where, f"edges[{k}] = {e!r} is not [j, i, a_ij]",
                        "give each edge as [sender j, receiver i, weight a_ij]")
        j, i, w = e
        for lbl, v in (("j", j), ("i", i)):
            if isinstance(v, bool) or not isinstance(v, int):
                raise _fail(src, where, f"edges[{k}] index {lbl} = {v!r} is not an integer",
                            "agents are numbered 0..N-1")
            if not 0 <= v < N:
                raise _fail(src, where, f"edges[{k}] index {lbl} = {v} is out of range for "
                            f"N = {N} agents", f"use indices 0..{N - 1} (0-based)")
        if i == j:
            raise _fail(src, where, f"edges[{k}] = {e!r} is a self loop",
                        "remove it (a_ii = 0 by definition)")
        w = _number(src, where, f"edges[{k}] weight", w)
        if w <= 0:
            raise _fail(src, where, f"edges[{k}] has weight {w} <= 0",
                        "weights a_ij must be positive (leave out absent edges)")
        if (j, i) in seen:
            raise _fail(src, where, f"edges[{k}] repeats the edge {j} -> {i}",
                        "give each edge once (add the weights)")
        seen.add((j, i))
        edges[k] = (j, i, w)
    delays_raw = _list(src, where, "delays", tbl["delays"])
    if len(delays_raw) != N:
        raise _fail(src, where, f"delays has {len(delays_raw)} entries for N = {N} agents",
                    "give one delay per agent")
    delays = np.array([_number(src, where, f"delays[{k}]", d, nonneg=True, integer=discrete)
                       for k, d in enumerate(delays_raw)])
    return Network(agents=tuple(types), edges=edges, delays=delays)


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
    for key, values in (("families", families), ("sizes", sizes),
                        ("delay_scale", delay_scale), ("agent_types", types)):
        repeated = sorted({v for v in values if values.count(v) > 1}, key=str)
        if repeated:
            raise _fail(src, where, f"{key} repeats {', '.join(map(repr, repeated))}",
                        f"give each {key} entry once")
    return StudySpec(families=families, sizes=sizes, samples=samples, delay_scale=delay_scale,
                     agent_types=types, weights=(lo, hi), seed=seed, T=T, dt=dt, tol=tol,
                     points=points, dtype=_dtype(src, where, tbl.get("dtype", "float64")),
                     batch_size=batch)
