"""Scenario and study files: TOML (or a parsed dict) to a validated :class:`Scenario`.

Every problem raises :class:`~jaxsync.errors.ScenarioError` with one line that names the
source, the key and the fix, e.g.::

    paper.toml: [agents.a3] B has 4 rows but A is 5x5; give B one row per state

The file format is the contract of docs/formats.md. A delay law's table is parsed by the law
registered for its ``kind`` (:mod:`.delays`).
"""

from __future__ import annotations

import difflib
import itertools
import math
import operator
import tomllib
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ..errors import ScenarioError
from ..graphs import FAMILIES, family_hint
from ..graphs.edges import _is_graph_object, as_edges, edge_problem
from .delays import DelayLaw, LawError, law_class, law_kinds
from .draw import SampleKey, draw_sample, sample_seed
from .netfiles import agent_types, delay_array, edge_array, is_file_value
from .network import DesignOverrides, GraphSchedule, Network, Scenario, Simulation, StudySpec
from .systems import _SYSTEM_KEYS, LinearSystem, Target, _matrix, make_system, make_target
from .time import Time
from .values import _check_keys, _fail, _int, _list, _number, whole_steps

# Known keys per table: anything else is a typo worth refusing (a silently ignored
# `tau_bar` misspelling would certify the wrong thing).
_TOP_KEYS = {"name", "time", "tau_bar", "target", "design", "agents", "network",
             "simulation", "study"}
_TARGET_KEYS = {"A", "B", "C"}
_DESIGN_KEYS = {"rho", "eps", "F"}
_LISTED_KEYS = {"agents", "edges", "delays", "delay_variation", "graphs", "switch_period"}
#: a network drawn as one study sample (models/draw.py) instead of listed
_DRAWN_KEYS = {"family", "N", "seed", "sample", "agent_types", "weights", "delay_scale"}
_NETWORK_KEYS = _LISTED_KEYS | _DRAWN_KEYS
#: the most agents of a drawn network: the packed graph's indices are int32
MAX_DRAWN_AGENTS = 2 ** 31 - 1
_SIMULATION_KEYS = {"T", "dt", "seed", "tol", "points", "dtype", "record"}
#: ``[simulation] record`` left out: every agent's y up to this many agents, none above
RECORD_ALL_UP_TO = 10_000
_STUDY_KEYS = {"families", "sizes", "samples", "delay_scale", "agent_types", "weights",
               "seed", "T", "dt", "tol", "points", "dtype", "batch_size", "delay_variation",
               "switch_period"}


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario or study TOML file (docs/formats.md)."""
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
        raise ScenarioError(f"{path}: cannot be read ({exc.strerror}); "
                            f"check permissions") from None
    try:
        # a byte-order mark (which some editors write) is not part of the TOML text
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ScenarioError(f"{src}: is not UTF-8 text (byte {exc.start} is 0x"
                            f"{raw[exc.start]:02x}); give a TOML text file saved as "
                            f"UTF-8") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{src}: is not valid TOML ({exc}); fix the syntax") from None
    return scenario_from_dict(data, source=src, folder=path.parent)


def scenario_from_dict(data: Mapping[str, Any], *, source: str = "<scenario>",
                       folder: str | Path | None = None) -> Scenario:
    """Validate a parsed scenario (the same checks as :func:`load_scenario`).

    ``folder``: where the files that ``[network]`` names are (a scenario file's folder;
    default: the working directory). Besides TOML's values, the Python API takes NumPy
    arrays and numbers, a networkx graph as ``[network] edges`` and python-control
    ``StateSpace`` models as ``[target]`` and ``[agents.NAME]`` (docs/formats.md)."""
    src = source
    folder = None if folder is None else Path(folder)
    if not isinstance(data, Mapping):
        raise ScenarioError(f"{src}: the scenario is a {type(data).__name__}, not a table; "
                            f"give a dict (e.g. tomllib.load of a scenario file)")
    _check_keys(src, "top level", data, _TOP_KEYS)
    for key in ("time", "tau_bar", "target", "agents"):
        if key not in data:
            what = "table" if key in ("target", "agents") else "key"
            raise _fail(src, "top level", f"is missing the {what} '{key}'",
                        f"add {'[' + key + ']' if what == 'table' else key + ' = ...'}"
                        " (see docs/formats.md)")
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

    tgt = _system_table(data["target"])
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
        raise _fail(src, "[agents]", "defines no agent types",
                    "add at least one [agents.NAME]")
    agents: dict[str, LinearSystem] = {}
    for name, tbl in agents_tbl.items():
        where = f"[agents.{name}]"
        tbl = _system_table(tbl)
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
    network = _network(src, data["network"], agents, discrete, tau_bar, folder) \
        if has_net else None
    simulation = None
    if has_net:
        if "simulation" not in data:
            raise _fail(src, "top level", "has [network] but no [simulation]",
                        "add [simulation] with at least T")
        simulation = _simulation(src, data["simulation"], discrete, network.N)
        if network.x0_seed is not None and isinstance(data["simulation"], Mapping) \
                and "seed" in data["simulation"]:
            raise _fail(src, "[simulation]", "seed is given but the network is drawn (its "
                        "initial states come from [network] seed, as in the study)",
                        "remove [simulation] seed")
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


def _system_table(model: Any) -> Any:
    """A python-control ``StateSpace`` (or ``TransferFunction``) of ``[target]`` or
    ``[agents.NAME]`` as the table of its matrices (D must be zero); anything else as it
    is. The time domain is checked against the scenario's by the caller's design."""
    if isinstance(model, Mapping) or type(model).__module__.split(".")[0] != "control":
        return model
    from .systems import as_system
    sys_ = as_system(model)
    return {"A": sys_.A, "B": sys_.B, "C": sys_.C}


def _network(src: str, tbl: Any, agents: Mapping[str, LinearSystem], discrete: bool,
             tau_bar: float, folder: Path | None = None) -> Network:
    where = "[network]"
    if not isinstance(tbl, Mapping):
        raise _fail(src, where, "is not a table", "write [network] with agents, edges, delays")
    _check_keys(src, where, tbl, _NETWORK_KEYS)
    if set(tbl) & _DRAWN_KEYS:
        return _drawn_network(src, tbl, agents, discrete, tau_bar)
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
    law = law_class(variation_tbl.get("kind")) if isinstance(variation_tbl, Mapping) else None
    gives_delays = law is not None and law.gives_delays
    for k in ("agents", graph_key) + (() if gives_delays else ("delays",)):
        if k not in tbl:
            raise _fail(src, where, f"is missing {k}", f"add {k} = [...]")
    types = _agent_list(src, where, tbl["agents"], agents, folder)
    N = len(types)
    if N < 2:
        raise _fail(src, where, f"has {N} agent", "synchronisation needs at least 2 agents")
    schedule = None
    if graph_key == "edges":
        edges = _edges(src, where, tbl["edges"], N, folder)
    else:
        schedule = _graph_schedule(src, where, tbl["graphs"], tbl["switch_period"], N,
                                   discrete)
        edges = schedule.graphs[0]
    variation = None
    if variation_tbl is not None:
        variation = _variation(src, f"{where} delay_variation", variation_tbl, discrete, N)
    if gives_delays and "delays" not in tbl:
        delays = variation.initial_delays()
    else:
        delays = _delay_list(src, where, tbl["delays"], N, discrete, folder)
    if variation is not None:
        variation.check_delays(src, where, delays, discrete)
    if variation is not None and variation.constant:
        variation = None
    return Network(agents=types, edges=edges, delays=delays, variation=variation,
                   schedule=schedule)


def _drawn_network(src: str, tbl: Mapping[str, Any], agents: Mapping[str, LinearSystem],
                   discrete: bool, tau_bar: float) -> Network:
    """``[network] family = ...``: the network that the study with these values (one
    family, one size, one delay scale, the seed, agent types and weights) draws for the
    sample ``sample`` (models/draw.py, the study's own code)."""
    where = "[network]"
    listed = sorted(set(tbl) & _LISTED_KEYS)
    if "family" not in tbl:
        raise _fail(src, where, f"has {', '.join(k for k in tbl if k in _DRAWN_KEYS)} "
                    f"but no family", "add family = \"...\" to draw the network as a study "
                    "sample, or list it with agents, edges and delays")
    if listed:
        raise _fail(src, where, f"mixes a drawn network (family) with the listed key "
                    f"{listed[0]}", "give either family, N, seed, ... (a drawn network) or "
                    "agents, edges, delays (a listed one), not both")
    family = tbl["family"]
    if not isinstance(family, str) or family not in FAMILIES:
        raise _fail(src, where, f"family = {family!r} is not a known graph family",
                    family_hint(family))
    if "N" not in tbl:
        raise _fail(src, where, "has family but no N", "add N = the number of agents")
    N = _int(src, where, "N", tbl["N"], minimum=2)
    seed = _int(src, where, "seed", tbl.get("seed", 0), minimum=0)
    sample = _int(src, where, "sample", tbl.get("sample", 0), minimum=0)
    types = _agent_types(src, where, tbl, agents)
    if len(set(types)) != len(types):
        raise _fail(src, where, f"agent_types = {list(types)} repeats a type",
                    "give each agent type once")
    lo, hi = _weights(src, where, tbl)
    scale = _number(src, where, "delay_scale", tbl.get("delay_scale", 1.0), nonneg=True)
    st = StudySpec(families=(family,), sizes=(N,), samples=sample + 1, delay_scale=(scale,),
                   agent_types=types, weights=(lo, hi), seed=seed)
    if N > MAX_DRAWN_AGENTS:
        raise _fail(src, where, f"N = {N} is more agents than the simulator indexes "
                    f"({MAX_DRAWN_AGENTS})", "draw fewer agents")
    key = SampleKey(family, N, scale, sample)
    try:
        net = draw_sample(st, tau_bar, discrete, key, sample_seed(st, key))
    except MemoryError:
        raise _fail(src, where, f"drawing N = {N} agents ({family}) needs more memory "
                    f"than this machine has", "draw fewer agents") from None
    return Network(agents=tuple(net.types), edges=net.edges, delays=net.delays,
                   x0_seed=net.x0_seed)


def _agent_types(src: str, where: str, tbl: Mapping[str, Any],
                 agents: Mapping[str, LinearSystem]) -> tuple[str, ...]:
    """``agent_types`` of a study or a drawn network: defined type names (default: all)."""
    types = tuple(_list(src, where, "agent_types", tbl.get("agent_types", list(agents))))
    for t in types:
        if not isinstance(t, str) or t not in agents:
            raise _fail(src, where, f"agent_types entry {t!r} is not a defined agent type",
                        f"define [agents.{t}] or use one of {', '.join(agents)}")
    return types


def _weights(src: str, where: str, tbl: Mapping[str, Any]) -> tuple[float, float]:
    """``weights = [lo, hi]`` of a study or a drawn network: the edge-weight range, both
    positive, lo <= hi (default [1, 1])."""
    weights = tbl.get("weights", [1.0, 1.0])
    if not isinstance(weights, (list, tuple)) or len(weights) != 2:
        raise _fail(src, where, f"weights = {weights!r} is not [lo, hi]",
                    "give the edge-weight range as [lo, hi]")
    lo = _number(src, where, "weights lo", weights[0], positive=True)
    hi = _number(src, where, "weights hi", weights[1], positive=True)
    if hi < lo:
        raise _fail(src, where, f"weights = {list(weights)!r} has hi < lo",
                    "give [lo, hi] with lo <= hi")
    return lo, hi


def _agent_list(src: str, where: str, raw: Any, agents: Mapping[str, LinearSystem],
                folder: Path | None) -> tuple[str, ...]:
    """``agents``: a file or an array (netfiles.agent_types), or an inline list of type
    names, each checked."""
    if is_file_value(raw) or isinstance(raw, np.ndarray):
        return tuple(agent_types(src, raw, agents, folder).tolist())
    types = _list(src, where, "agents", raw)
    # the common case in one pass over the list (C iteration); any problem is then named
    # by the per-entry checks below
    if set(map(type, types)) == {str} and set(types) <= set(agents):
        return tuple(types)
    for k, t in enumerate(types):
        if not isinstance(t, str):
            raise _fail(src, where, f"agents[{k}] = {t!r} is not an agent type name",
                        f"write the names of agent types in quotes, one of "
                        f"{', '.join(agents)}")
        if t not in agents:
            close = difflib.get_close_matches(str(t), list(agents), n=1)
            hint = f"did you mean '{close[0]}'?" if close else \
                f"define [agents.{t}] or use one of {', '.join(agents)}"
            raise _fail(src, where, f"agents[{k}] = {t!r} is not a defined agent type", hint)
    return tuple(types)


def _edges(src: str, where: str, raw: Any, N: int, folder: Path | None) -> np.ndarray:
    """``edges``: a file or an array (netfiles.edge_array), a networkx-like graph
    (graphs.as_edges), or an inline list (:func:`_edge_list`)."""
    if is_file_value(raw) or isinstance(raw, np.ndarray):
        return edge_array(src, raw, N, folder)
    if _is_graph_object(raw):
        try:
            return as_edges(raw, N)[0]
        except ScenarioError as exc:      # its one line, named as this key's
            raise ScenarioError(f"{src}: {where} edges (a graph object): {exc}") from None
    return _edge_list(src, where, "edges", raw, N)


def _delay_list(src: str, where: str, raw: Any, N: int, discrete: bool,
                folder: Path | None) -> np.ndarray:
    """``delays``: a file or an array (netfiles.delay_array), or an inline list."""
    if is_file_value(raw) or isinstance(raw, np.ndarray):
        return delay_array(src, raw, N, discrete, folder)
    delays_raw = _list(src, where, "delays", raw)
    if len(delays_raw) != N:
        raise _fail(src, where, f"delays has {len(delays_raw)} entries for N = {N} agents",
                    "give one delay per agent")
    if set(map(type, delays_raw)) <= {int, float}:      # the common case, checked whole
        d = np.array(delays_raw, dtype=float)
        if np.isfinite(d).all() and (d >= 0).all() and not (discrete and
                                                            (d != np.round(d)).any()):
            return d
    return np.array([_number(src, where, f"delays[{k}]", d, nonneg=True, integer=discrete)
                     for k, d in enumerate(delays_raw)])


def _fast_edges(raw: list, N: int) -> np.ndarray | None:
    """An inline edge list that breaks no rule, as its (E, 3) array; None when any entry
    needs the per-edge checks (which then name it). Whole-list passes only: row types and
    lengths, the index entries' types, then edge_problem on the arrays."""
    if not raw or set(map(type, raw)) - {list, tuple} or set(map(len, raw)) != {3}:
        return None
    if set(map(type, itertools.chain.from_iterable(map(operator.itemgetter(0, 1), raw)))) \
            != {int} or set(map(type, map(operator.itemgetter(2), raw))) - {int, float}:
        return None
    a = np.array(raw, dtype=float)
    return a if edge_problem(a[:, 0], a[:, 1], a[:, 2], N) is None else None


def _edge_list(src: str, where: str, key: str, raw_edges: Any, N: int) -> np.ndarray:
    """``[[j, i, a_ij], ...]`` as an (E, 3) float array: integer indices in 0..N-1, no
    self loops, positive weights, each edge once (``key`` names the list in messages);
    an empty list is refused (no graph reaches every agent without an edge)."""
    if not isinstance(raw_edges, (list, tuple)):
        raise _fail(src, where, f"{key} is not a list", f"write {key} = [[j, i, a_ij], ...]")
    if len(raw_edges) == 0:
        raise _fail(src, where, f"{key} is empty", f"give the graph's edges, {key} = "
                    f"[[j, i, a_ij], ...]")
    fast = _fast_edges(list(raw_edges), N)
    if fast is not None:
        return fast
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


def _variation(src: str, where: str, tbl: Any, discrete: bool, N: int | None) -> DelayLaw:
    """One ``delay_variation`` table, parsed by the law registered for its ``kind`` (``N``
    None: in a study, where N varies, so no per-agent parameters can be given)."""
    if not isinstance(tbl, Mapping):
        raise _fail(src, where, f"= {tbl!r} is not a table",
                    "write { kind = \"sinusoid\", amplitude = ..., period = ... } or "
                    "{ kind = \"piecewise\", period = ..., delays = [[...], ...] }")
    kind = tbl.get("kind")
    law = law_class(kind)
    if law is None:
        kinds = law_kinds()
        close = difflib.get_close_matches(str(kind), kinds, n=1)
        hint = f"did you mean '{close[0]}'?" if close else \
            f"use kind = one of {', '.join(kinds)}"
        raise _fail(src, where, f"has kind = {kind!r}, which is not known", hint)
    _check_keys(src, where, tbl, law.keys | {"kind"})
    for k in sorted(law.keys - law.optional):
        if k not in tbl:
            raise _fail(src, where, f"({kind}) is missing {k}", f"add {k} = ...")
    try:
        return law.from_table(src, where, tbl, discrete, N)
    except LawError as exc:       # the law's constructor refused it: name the table
        raise _fail(src, where, exc.problem, exc.fix) from None


def _check_on_grid(src: str, where: str, key: str, value: float, dt: float) -> None:
    """A switch time (piecewise period, switch_period) that is a whole number of steps."""
    if whole_steps(value, dt) is None:
        n = max(1, math.floor(value / dt + 1e-9))
        raise _fail(src, where, f"{key} = {value:g} is not a whole number of steps dt = "
                    f"{dt:g} (switches must fall on the step grid)",
                    f"give {key} = {n * dt:.10g} or {(n + 1) * dt:.10g}")


def _network_on_grid(src: str, net: Network, dt: float) -> None:
    """Piecewise periods and switch periods on the step grid of [simulation] dt."""
    for key, value in (net.variation.on_grid() if net.variation is not None else ()):
        _check_on_grid(src, "[network] delay_variation", key, value, dt)
    if net.schedule is not None:
        _check_on_grid(src, "[network]", "switch_period", net.schedule.switch_period, dt)


def _simulation(src: str, tbl: Any, discrete: bool, N: int) -> Simulation:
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
        _check_whole_steps(src, where, T, dt)
    seed = _int(src, where, "seed", tbl.get("seed", 0), minimum=0)
    tol = _number(src, where, "tol", tbl.get("tol", 1e-3), positive=True)
    points = _int(src, where, "points", tbl["points"], minimum=2) if "points" in tbl else None
    dtype = _dtype(src, where, tbl.get("dtype", "float64"))
    record = _record(src, where, tbl.get("record", "auto"), N)
    return Simulation(T=T, dt=dt, seed=seed, tol=tol, points=points, dtype=dtype,
                      record=record)


def _record(src: str, where: str, value: Any, N: int) -> str | tuple[int, ...]:
    """``record``: "all", "none", or the indices of the agents whose y are recorded (a
    tuple of ints, each once, in 0..N-1, in the order given); left out ("auto"): "all"
    up to RECORD_ALL_UP_TO agents, "none" above."""
    if isinstance(value, str):
        if value == "auto":
            return "all" if N <= RECORD_ALL_UP_TO else "none"
        if value in ("all", "none"):
            return value
        raise _fail(src, where, f"record = {value!r} is not known",
                    "give record = \"all\", \"none\" or a list of agent indices")
    try:
        idx = np.asarray(value)
    except ValueError:
        idx = np.asarray(value, dtype=object)
    if idx.ndim != 1 or idx.size == 0 or idx.dtype.kind not in "iu":
        raise _fail(src, where, f"record = {value!r} is not a list of agent indices",
                    "give record = [i, ...] (integers 0..N-1), \"all\" or \"none\"")
    bad = np.flatnonzero((idx < 0) | (idx >= N))
    if len(bad):
        raise _fail(src, where, f"record[{int(bad[0])}] = {int(idx[bad[0]])} is out of "
                    f"range for N = {N} agents", f"use indices 0..{N - 1} (0-based)")
    uniq, first = np.unique(idx, return_index=True)
    if len(uniq) != len(idx):
        dup = int(np.setdiff1d(np.arange(len(idx)), first)[0])
        raise _fail(src, where, f"record[{dup}] = {int(idx[dup])} repeats an agent",
                    "give each agent once")
    return tuple(idx.tolist())



def _check_whole_steps(src: str, where: str, T: float, dt: float) -> None:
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
    """Each delay law of a study against its smallest delay scale (a sinusoid needs
    scale tau_bar >= 2 amplitude: :meth:`~.delays.Sinusoid.check_in_study`)."""
    for k, v in enumerate(st.delay_variation):
        v.check_in_study(src, f"[study] delay_variation[{k}]", min(st.delay_scale), tau_bar)


def _study(src: str, tbl: Any, agents: Mapping[str, LinearSystem],
           discrete: bool) -> StudySpec:
    where = "[study]"
    if not isinstance(tbl, Mapping):
        raise _fail(src, where, "is not a table", "write [study] (see docs/formats.md)")
    _check_keys(src, where, tbl, _STUDY_KEYS)
    for k in ("families", "sizes", "samples", "delay_scale"):
        if k not in tbl:
            raise _fail(src, where, f"is missing {k}", f"add {k} = ...")
    families = tuple(_list(src, where, "families", tbl["families"]))
    for f in families:
        if not isinstance(f, str):
            raise _fail(src, where, f"families entry {f!r} is not a name",
                        "quote family names")
    sizes = tuple(_int(src, where, "sizes entry", s, minimum=2)
                  for s in _list(src, where, "sizes", tbl["sizes"]))
    samples = _int(src, where, "samples", tbl["samples"], minimum=1)
    scales = tbl["delay_scale"]
    scales = scales if isinstance(scales, (list, tuple)) else [scales]
    delay_scale = tuple(_number(src, where, "delay_scale entry", s, nonneg=True)
                        for s in _list(src, where, "delay_scale", scales))
    types = _agent_types(src, where, tbl, agents)
    lo, hi = _weights(src, where, tbl)
    T = _number(src, where, "T", tbl.get("T", 80.0), positive=True, integer=discrete)
    if discrete and "dt" in tbl:
        raise _fail(src, where, "dt is given but time is discrete", "remove dt")
    dt = 1.0 if discrete else _number(src, where, "dt", tbl.get("dt", 0.01), positive=True)
    if not discrete:
        if dt > T:
            raise _fail(src, where, f"dt = {dt} exceeds T = {T}", "choose dt < T")
        _check_whole_steps(src, where, T, dt)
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
            shown = (v.label() if isinstance(v, DelayLaw) else repr(v) for v in repeated)
            raise _fail(src, where, f"{key} repeats {', '.join(shown)}",
                        f"give each {key} entry once")
    return StudySpec(families=families, sizes=sizes, samples=samples, delay_scale=delay_scale,
                     agent_types=types, weights=(lo, hi), seed=seed, T=T, dt=dt, tol=tol,
                     points=points, dtype=_dtype(src, where, tbl.get("dtype", "float64")),
                     batch_size=batch, delay_variation=variations, switch_period=switch)
