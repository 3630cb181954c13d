"""The closed loop as data: the exact network that is simulated (``model.json``), checked.

:class:`NetworkModel` (NumPy) holds, per agent, the compensated agent
``x_i' = A_i x_i + B_i v_i(t - tau_i), y_i = C_i x_i`` (docs/math.md section 2, paper eq.
`sys_homo-d-con` with the precompensator folded in), the protocol `pscp-con` / `pscp3`
(target A, B, C, observer gain F, gain K with ``v_i = -K chi_i``), the graph and the delays.
Anyone can re-simulate it from ``model.json`` with docs/math.md section 5.

:func:`assemble` builds and checks one; :func:`pack` checks a batch of them and lays it out
for the simulator (:func:`~.pack.pack_batch`; the packing's types live in :mod:`.pack`).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ..errors import ScenarioError
from ..models import DelayLaw, GraphSchedule, Time, check_time, law_class, law_kinds
from ..models.values import check_whole_delays
from . import modelfile
# Packed is re-exported for users (README: ``from jaxsync.sim.network import assemble, pack``
# returns one); the package's own modules import the packing's names from .pack
from .pack import Packed, pack_batch

__all__ = ["NetworkModel", "Packed", "assemble", "initial_states", "pack"]

@dataclass(frozen=True, eq=False)
class NetworkModel:
    """The exact closed loop of one network (the content of ``model.json``)."""

    time: Time                                   # check_time'd in __post_init__
    types: tuple[str, ...]                       # agent type name per agent
    type_models: dict                            # name -> (A_c, B_c, C_c) compensated agent
    x0: tuple[np.ndarray, ...]                   # per agent, compensated initial state
    A: np.ndarray                                # protocol / target model
    B: np.ndarray
    C: np.ndarray
    F: np.ndarray
    K: np.ndarray                                # v_i = -K chi_i
    edges: np.ndarray                            # (E, 3): j, i, a_ij
    delays: np.ndarray                           # (N,)
    xhat0: np.ndarray                            # (N, n)
    chi0: np.ndarray                             # (N, n)
    #: the models.DelayLaw, its per-agent parameters written out (None: the constant
    #: ``delays``)
    variation: Any = None
    #: models.GraphSchedule (None: the fixed graph ``edges``; with one, edges = graphs[0])
    schedule: Any = None

    def __post_init__(self):
        object.__setattr__(self, "time", check_time(self.time))

    @property
    def N(self) -> int:
        return len(self.types)

    @property
    def p(self) -> int:
        return self.C.shape[0]

    @property
    def n(self) -> int:
        return self.A.shape[0]

    def to_json(self) -> dict:
        """``model.json`` of docs/formats.md (``agents[i]`` compensated)."""
        agents = []
        for name, x0 in zip(self.types, self.x0):
            Ac, Bc, Cc = self.type_models[name]
            agents.append({"type": name, "A": Ac.tolist(), "B": Bc.tolist(), "C": Cc.tolist(),
                           "x0": x0.tolist()})
        return {"time": self.time, "agents": agents,
                "protocol": {"A": self.A.tolist(), "B": self.B.tolist(), "C": self.C.tolist(),
                             "F": self.F.tolist(), "K": self.K.tolist()},
                "edges": [[int(j), int(i), float(a)] for j, i, a in self.edges],
                "delays": [float(d) for d in self.delays],
                "protocol_x0": {"xhat": self.xhat0.tolist(), "chi": self.chi0.tolist()},
                **self._schedule_json()}

    def _schedule_json(self) -> dict:
        """The keys of a time-varying model: ``delay_variation`` (sinusoid: amplitude,
        period, phases; piecewise: period, delays rows) and ``graphs`` with
        ``switch_period``; none for constant delays on a fixed graph."""
        out: dict = {}
        law = None if self.variation is None else self.variation.to_json()
        if law is not None:
            out["delay_variation"] = law
        if self.schedule is not None:
            out["graphs"] = [[[int(j), int(i), float(a)] for j, i, a in g]
                             for g in self.schedule.graphs]
            out["switch_period"] = float(self.schedule.switch_period)
        return out

    def write_json(self, fh) -> None:
        """Write :meth:`to_json` to the text file ``fh`` as ``json.dumps`` would, one agent,
        edge and initial state at a time (a million agents never exist as one string)."""
        def lst(items):
            fh.write("[")
            for k, item in enumerate(items):
                fh.write((", " if k else "") + json.dumps(item))
            fh.write("]")

        # an agent's entry as json.dumps writes the dict {type, A, B, C, x0}; the part
        # before x0 is the same for every agent of a type, so it is encoded once per type
        head = {name: '{"type": ' + json.dumps(name) + "".join(
                    f', "{k}": ' + json.dumps(M.tolist()) for k, M in zip("ABC", mats))
                for name, mats in self.type_models.items()}
        fh.write('{"time": ' + json.dumps(self.time) + ', "agents": [')
        for k, (name, x0) in enumerate(zip(self.types, self.x0)):
            fh.write((", " if k else "") + head[name] + ', "x0": ' + json.dumps(x0.tolist())
                     + "}")
        fh.write("]")
        fh.write(', "protocol": ' + json.dumps(
            {"A": self.A.tolist(), "B": self.B.tolist(), "C": self.C.tolist(),
             "F": self.F.tolist(), "K": self.K.tolist()}) + ', "edges": ')
        lst([int(j), int(i), float(a)] for j, i, a in self.edges)
        fh.write(', "delays": ')
        lst(float(d) for d in self.delays)
        fh.write(', "protocol_x0": {"xhat": ')
        lst(r.tolist() for r in self.xhat0)
        fh.write(', "chi": ')
        lst(r.tolist() for r in self.chi0)
        fh.write("}")
        for key, value in self._schedule_json().items():
            fh.write(f", {json.dumps(key)}: {json.dumps(value)}")
        fh.write("}\n")

    def write_files(self, json_fh, npz_fh) -> None:
        """model.json (each compensated agent type once) into the text file ``json_fh``
        and the per-agent arrays, model.npz, into the binary file ``npz_fh``
        (:mod:`.modelfile`): what ``jaxsync simulate`` writes, for a network of any size."""
        modelfile.write(self, json_fh, npz_fh)

    @staticmethod
    def read(path) -> "NetworkModel":
        """The model of ``path``: a model.json (or the folder holding it), in either form
        (its model.npz beside it where it names one)."""
        path = Path(path)
        path = path / "model.json" if path.is_dir() else path
        try:
            d = json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            raise ScenarioError(f"{path}: cannot be read as model.json ({exc}); give the "
                                f"model.json that jaxsync simulate wrote") from None
        return NetworkModel.from_json(d, path.parent if "arrays" in d else None)

    @staticmethod
    def from_json(d: dict, arrays=None) -> "NetworkModel":
        """Inverse of :meth:`to_json` (agent types are recovered from identical matrices)
        and of :meth:`write_files`: a model.json with ``types`` and ``arrays`` reads its
        per-agent data from ``arrays`` (model.npz's path or folder, or numpy.load of it)."""
        if "arrays" in d:
            fields = modelfile.per_agent(d, modelfile.load_arrays(d, arrays))
        else:
            fields = _per_agent_form(d)
        pr = d["protocol"]
        variation = schedule = None
        dv = d.get("delay_variation")
        law = law_class(dv.get("kind")) if dv is not None else None
        if dv is not None and law is None:
            raise ScenarioError(
                f"model.json: delay_variation kind {dv.get('kind')!r} is not a known delay "
                f"law (known: {', '.join(law_kinds())}); register it with "
                f"jaxsync.models.delays.register_law before reading the model")
        if law is not None and not law.constant:
            variation = law.from_json(dv)
        if "graphs" in d:
            schedule = GraphSchedule(
                graphs=tuple(np.array(g, float).reshape(-1, 3) for g in d["graphs"]),
                switch_period=float(d["switch_period"]))
        return NetworkModel(time=d["time"], A=np.array(pr["A"], float),
                            B=np.array(pr["B"], float),
                            C=np.array(pr["C"], float), F=np.array(pr["F"], float),
                            K=np.array(pr["K"], float),
                            variation=variation, schedule=schedule, **fields)


def _per_agent_form(d: dict) -> dict:
    """The per-agent fields of a model.json whose ``agents`` list every agent."""
    type_models: dict = {}
    types, x0 = [], []
    for k, a in enumerate(d["agents"]):
        name = a.get("type", f"agent{k}")
        type_models.setdefault(name, (np.array(a["A"], float), np.array(a["B"], float),
                                      np.array(a["C"], float)))
        types.append(name)
        x0.append(np.array(a["x0"], float))
    return {"types": tuple(types), "type_models": type_models, "x0": tuple(x0),
            "edges": np.array(d["edges"], float).reshape(-1, 3),
            "delays": np.array(d["delays"], float),
            "xhat0": np.array(d["protocol_x0"]["xhat"], float),
            "chi0": np.array(d["protocol_x0"]["chi"], float)}


def initial_states(type_orders: Sequence[int], seed: int) -> tuple[np.ndarray, ...]:
    """Agent and precompensator initial states U[-1, 1] from ``seed`` (docs/formats.md)."""
    rng = np.random.default_rng(seed)
    return tuple(rng.uniform(-1.0, 1.0, size=k) for k in type_orders)


def assemble(design: Any, types: Sequence[str], edges: np.ndarray, delays: np.ndarray,
             seed: int = 0, xhat0: np.ndarray | None = None,
             chi0: np.ndarray | None = None, variation: DelayLaw | None = None,
             schedule: GraphSchedule | None = None, *, graph_checked: bool = False
             ) -> NetworkModel:
    """Closed loop of a network from a :class:`~jaxsync.design.scenario_design.Design`.

    ``edges``: anything :func:`~jaxsync.graphs.as_edges` accepts (an edge array or a
    networkx digraph on ``len(types)`` agents), with a directed spanning tree; ``delays``:
    one per agent, finite and >= 0 (whole steps in discrete time). ``variation``: a
    :class:`~jaxsync.models.DelayLaw` of the delays (a sinusoid's phases default to
    2 pi i / N; a piecewise one's first row must be ``delays``); ``schedule``: a
    :class:`~jaxsync.models.GraphSchedule` of switching graphs (``edges`` must be its
    first graph; its graphs need no spanning tree: outside the theory, warned at load).
    ``graph_checked``: the caller has already run ``check_spanning_tree`` on ``edges``
    (``simulate`` does, before the design, to refuse early), so it is not run again."""
    from ..design.scenario_design import Design
    from ..graphs import as_edges, check_spanning_tree
    if not isinstance(design, Design):
        raise ScenarioError(f"assemble: got {type(design).__name__} for the design; give "
                            f"jaxsync.design(scenario)")
    pr = design.protocol
    if pr is None:
        raise ScenarioError("the design has no protocol; call design(scenario) with "
                            "protocol=True")
    if isinstance(types, str) or not isinstance(types, Sequence):
        raise ScenarioError("assemble: types must be a list of agent type names, one per "
                            "agent")
    types = list(types)
    for k, t in enumerate(types):
        if t not in design.agents:
            raise ScenarioError(f"assemble: types[{k}] = {t!r} is not a designed agent type; "
                                f"use one of {', '.join(design.agents)}")
    N = len(types)
    if N < 2:
        raise ScenarioError(f"assemble: {N} agent; synchronisation needs at least 2 agents")
    edges, _ = as_edges(edges, N)
    if schedule is None and not graph_checked:
        check_spanning_tree(edges, N, name="assemble: the graph")
    # a law may take nominal delays that are not whole steps (a discrete sinusoid rounds
    # them per step)
    time = check_time(design.time)
    delays = _delays(delays, N, time,
                     whole=not isinstance(variation, DelayLaw) or variation.whole_delays)
    variation = _variation(variation, delays, time)
    schedule = _schedule(schedule, edges, N)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ScenarioError(f"assemble: seed = {seed!r} is not an integer >= 0")
    n = design.target.n
    for label, v in (("xhat0", xhat0), ("chi0", chi0)):
        if v is not None and (np.shape(v) != (N, n) or not np.all(np.isfinite(v))):
            raise ScenarioError(f"assemble: {label} has shape {np.shape(v)}; give a finite "
                                f"({N}, {n}) array (one target state per agent)")
    # every designed type (not only those present), so batches share one layout
    type_models = {name: (ca.A, ca.B, ca.C) for name, ca in design.agents.items()}
    x0 = initial_states([design.agents[t].order for t in types], seed)
    N, n = len(types), design.target.n
    return NetworkModel(
        time=time, types=tuple(types), type_models=type_models, x0=x0,
        A=design.target.A, B=design.target.B, C=design.target.C,
        F=np.asarray(pr.F, float), K=np.asarray(pr.K, float),
        edges=np.asarray(edges, float).reshape(-1, 3), delays=np.asarray(delays, float),
        xhat0=np.zeros((N, n)) if xhat0 is None else np.asarray(xhat0, float),
        chi0=np.zeros((N, n)) if chi0 is None else np.asarray(chi0, float),
        variation=variation, schedule=schedule)


def _variation(v: Any, delays: np.ndarray, time: Time) -> DelayLaw | None:
    """The law of this network (None for constant delays), its per-agent parameters
    written out and checked against ``delays`` by the law itself (``for_network``:
    tau_i(t) >= 0, a sinusoid's phases, piecewise rows of N delays whose first row is
    ``delays``); its own parameters were checked when it was made."""
    if v is None or (isinstance(v, DelayLaw) and v.constant):
        return None
    if not isinstance(v, DelayLaw):
        raise ScenarioError(f"assemble: variation is a {type(v).__name__}; give a "
                            f"jaxsync.models delay law (Sinusoid, Piecewise, ...) or None")
    return v.for_network(delays, time.discrete)


def _schedule(sch: Any, edges: np.ndarray, N: int) -> GraphSchedule | None:
    """The graph schedule with its graphs as edge arrays; ``edges`` must be the first."""
    if sch is None:
        return None
    from ..graphs import as_edges
    if not isinstance(sch, GraphSchedule) or not sch.graphs or not sch.switch_period > 0:
        raise ScenarioError("assemble: schedule must be a jaxsync.models.GraphSchedule with "
                            "graphs and a switch_period > 0")
    graphs = tuple(np.asarray(as_edges(g, N)[0], float).reshape(-1, 3) for g in sch.graphs)
    if not np.array_equal(graphs[0], np.asarray(edges, float).reshape(-1, 3)):
        raise ScenarioError("assemble: edges must be the schedule's first graph")
    return GraphSchedule(graphs=graphs, switch_period=float(sch.switch_period))


def _delays(delays: Any, N: int, time: Time, whole: bool = True) -> np.ndarray:
    """One finite delay >= 0 per agent (whole steps in discrete time unless ``whole`` is
    False), else ScenarioError."""
    try:
        d = np.asarray(delays, dtype=float)
    except (TypeError, ValueError):
        raise ScenarioError("delays are not numbers; give one delay >= 0 per agent") from None
    if d.shape != (N,):
        raise ScenarioError(f"delays have shape {d.shape} for N = {N} agents; give one "
                            f"delay per agent")
    bad = np.flatnonzero(~np.isfinite(d) | (d < 0))
    if len(bad):
        k = int(bad[0])
        raise ScenarioError(f"delays[{k}] = {d[k]:g} is not a finite delay >= 0; input delays "
                            f"are non-negative")
    if whole and time.discrete:
        check_whole_delays(d, N)
    return d


def pack(models: Sequence[NetworkModel], dt: float, tau_max: float | None = None,
         type_slots: Sequence[int] | None = None, n_edges: int | None = None,
         type_names: Sequence[str] | None = None) -> Packed:
    """Lay out a batch of networks (same agent types and protocol) for the simulator:
    the models checked here, then laid out by :func:`~.pack.pack_batch`.

    ``type_names``, ``type_slots``, ``n_edges`` and ``tau_max`` fix the layout (and so the
    compiled program) independently of the batch's content; by default they are the
    smallest that fit.
    """
    if isinstance(models, NetworkModel) or not isinstance(models, Sequence) or not models:
        raise ScenarioError("pack: give a non-empty list of NetworkModels (from assemble)")
    for k, m in enumerate(models):
        if not isinstance(m, NetworkModel):
            raise ScenarioError(f"pack: models[{k}] is a {type(m).__name__}, not a "
                                f"NetworkModel; build it with assemble(design, ...)")
        _delays(m.delays, m.N, m.time, whole=m.variation is None or m.variation.whole_delays)
    return pack_batch(models, dt, tau_max=tau_max, type_slots=type_slots, n_edges=n_edges,
                      type_names=type_names)
