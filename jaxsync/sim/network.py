"""The closed loop as data: the exact network that is simulated (``model.json``), and its
packing into padded device arrays for a batch of samples.

:class:`NetworkModel` (NumPy) holds, per agent, the compensated agent
``x_i' = A_i x_i + B_i v_i(t - tau_i), y_i = C_i x_i`` (MATH.md section 2, paper eq.
`sys_homo-d-con` with the precompensator folded in), the protocol `pscp-con` / `pscp3`
(target A, B, C, observer gain F, gain K with ``v_i = -K chi_i``), the graph and the delays.
Anyone can re-simulate it from ``model.json`` with MATH.md section 5.

:func:`pack` lays a batch of such models out for the simulator: agents sorted by type,
each type block padded to the largest count in the batch (so local dynamics are dense
per-type matrix products), the graph as a padded edge list (padded edges have weight 0),
and per-agent, per-RK-stage history look-up tables for the delays.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from typing import Any, NamedTuple, Sequence

import numpy as np

from ..errors import ScenarioError
from ..models import DelayVariation, GraphSchedule, delay_range, variation_phases

# RK4 stage abscissae that need a delayed input: c = 0 (stage 1), 1/2 (stages 2, 3), 1.
STAGES = (0.0, 0.5, 1.0)


@dataclass(frozen=True, eq=False)
class NetworkModel:
    """The exact closed loop of one network (the content of ``model.json``)."""

    time: str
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
    #: models.DelayVariation with the phases written out (None: the constant ``delays``)
    variation: Any = None
    #: models.GraphSchedule (None: the fixed graph ``edges``; with one, edges = graphs[0])
    schedule: Any = None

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
        """``model.json`` of ARCHITECTURE.md section 2 (``agents[i]`` compensated)."""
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
        v = self.variation
        if v is not None and v.kind == "sinusoid":
            out["delay_variation"] = {"kind": "sinusoid", "amplitude": float(v.amplitude),
                                      "period": float(v.period),
                                      "phases": [float(x) for x in v.phases]}
        elif v is not None and v.kind == "piecewise":
            out["delay_variation"] = {"kind": "piecewise", "period": float(v.period),
                                      "delays": [[float(x) for x in r] for r in v.delays]}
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

    @staticmethod
    def from_json(d: dict) -> "NetworkModel":
        """Inverse of :meth:`to_json` (agent types are recovered from identical matrices)."""
        type_models: dict = {}
        types, x0 = [], []
        for k, a in enumerate(d["agents"]):
            name = a.get("type", f"agent{k}")
            type_models.setdefault(name, (np.array(a["A"], float), np.array(a["B"], float),
                                          np.array(a["C"], float)))
            types.append(name)
            x0.append(np.array(a["x0"], float))
        pr = d["protocol"]
        variation = schedule = None
        dv = d.get("delay_variation")
        if dv is not None and dv.get("kind") == "sinusoid":
            variation = DelayVariation("sinusoid", amplitude=float(dv["amplitude"]),
                                       period=float(dv["period"]),
                                       phases=tuple(float(x) for x in dv["phases"]))
        elif dv is not None and dv.get("kind") == "piecewise":
            variation = DelayVariation("piecewise", period=float(dv["period"]),
                                       delays=tuple(tuple(float(x) for x in r)
                                                    for r in dv["delays"]))
        if "graphs" in d:
            schedule = GraphSchedule(
                graphs=tuple(np.array(g, float).reshape(-1, 3) for g in d["graphs"]),
                switch_period=float(d["switch_period"]))
        return NetworkModel(time=d["time"], types=tuple(types), type_models=type_models,
                            x0=tuple(x0), A=np.array(pr["A"], float), B=np.array(pr["B"], float),
                            C=np.array(pr["C"], float), F=np.array(pr["F"], float),
                            K=np.array(pr["K"], float),
                            edges=np.array(d["edges"], float).reshape(-1, 3),
                            delays=np.array(d["delays"], float),
                            xhat0=np.array(d["protocol_x0"]["xhat"], float),
                            chi0=np.array(d["protocol_x0"]["chi"], float),
                            variation=variation, schedule=schedule)


def initial_states(type_orders: Sequence[int], seed: int) -> tuple[np.ndarray, ...]:
    """Agent and precompensator initial states U[-1, 1] from ``seed`` (ARCHITECTURE.md)."""
    rng = np.random.default_rng(seed)
    return tuple(rng.uniform(-1.0, 1.0, size=k) for k in type_orders)


def assemble(design: Any, types: Sequence[str], edges: np.ndarray, delays: np.ndarray,
             seed: int = 0, xhat0: np.ndarray | None = None,
             chi0: np.ndarray | None = None, variation: DelayVariation | None = None,
             schedule: GraphSchedule | None = None) -> NetworkModel:
    """Closed loop of a network from a :class:`~jaxsync.design.scenario_design.Design`.

    ``edges``: anything :func:`~jaxsync.graphs.as_edges` accepts (an edge array or a
    networkx digraph on ``len(types)`` agents), with a directed spanning tree; ``delays``:
    one per agent, finite and >= 0 (whole steps in discrete time). ``variation``: a
    :class:`~jaxsync.models.DelayVariation` of the delays (a sinusoid's phases default to
    2 pi i / N; a piecewise one's first row must be ``delays``); ``schedule``: a
    :class:`~jaxsync.models.GraphSchedule` of switching graphs (``edges`` must be its
    first graph; its graphs need no spanning tree: outside the theory, warned at load)."""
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
    if schedule is None:
        check_spanning_tree(edges, N, name="assemble: the graph")
    # a discrete sinusoid rounds its nominal delays per step: they need not be whole
    sine = isinstance(variation, DelayVariation) and variation.kind == "sinusoid"
    delays = _delays(delays, N, design.time, whole=not sine)
    variation = _variation(variation, delays, design.time)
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
        time=design.time, types=tuple(types), type_models=type_models, x0=x0,
        A=design.target.A, B=design.target.B, C=design.target.C,
        F=np.asarray(pr.F, float), K=np.asarray(pr.K, float),
        edges=np.asarray(edges, float).reshape(-1, 3), delays=np.asarray(delays, float),
        xhat0=np.zeros((N, n)) if xhat0 is None else np.asarray(xhat0, float),
        chi0=np.zeros((N, n)) if chi0 is None else np.asarray(chi0, float),
        variation=variation, schedule=schedule)


def _variation(v: Any, delays: np.ndarray, time: str) -> DelayVariation | None:
    """The variation with a sinusoid's phases written out (None for constant delays),
    checked: tau_i(t) >= 0 and t - tau_i(t) increasing (2 pi amplitude / period < 1),
    piecewise rows of N delays >= 0 whose first row is ``delays``."""
    if v is None or (isinstance(v, DelayVariation) and v.constant):
        return None
    if not isinstance(v, DelayVariation):
        raise ScenarioError(f"assemble: variation is a {type(v).__name__}; give a "
                            f"jaxsync.models.DelayVariation or None")
    N = len(delays)
    if v.kind == "sinusoid":
        ph = variation_phases(v, N)
        if ph.shape != (N,) or not np.all(np.isfinite(ph)):
            raise ScenarioError(f"assemble: the sinusoid has {ph.size} phases for {N} "
                                f"agents; give one per agent")
        if not (v.period > 0 and 0 <= v.amplitude and 2 * math.pi * v.amplitude < v.period):
            raise ScenarioError(f"assemble: a sinusoid with amplitude {v.amplitude:g} and "
                                f"period {v.period:g} needs 2 pi amplitude / period < 1 "
                                f"(t - tau(t) must increase)")
        v = v._replace(phases=tuple(float(x) for x in ph))
    elif v.kind == "piecewise":
        rows = np.asarray(v.delays, float)
        if rows.ndim != 2 or rows.shape[1] != N or not v.period > 0:
            raise ScenarioError(f"assemble: piecewise delays need rows of {N} delays and a "
                                f"period > 0")
        for r in rows:
            _delays(r, N, time)
        if not np.array_equal(rows[0], delays):
            raise ScenarioError("assemble: the piecewise variation's first row must equal "
                                "the delays (those at t = 0)")
    lo = delay_range(v, delays, discrete=time == "discrete")[0]
    if lo < 0:
        raise ScenarioError(f"assemble: the {v.kind} variation makes a delay {lo:g} < 0; "
                            f"input delays are non-negative")
    return v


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


def _delays(delays: Any, N: int, time: str, whole: bool = True) -> np.ndarray:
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
    if whole and time == "discrete" and np.any(d != np.round(d)):
        k = int(np.flatnonzero(d != np.round(d))[0])
        raise ScenarioError(f"delays[{k}] = {d[k]:g} is not a whole number of steps "
                            f"(discrete time); give integer delays")
    return d


def _positive(name: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) \
            or not math.isfinite(v) or v <= 0:
        raise ScenarioError(f"{name} = {v!r} is not a positive finite number; give one")
    return float(v)


# --------------------------------------------------------------------------- packing

@dataclass(frozen=True)
class Layout:
    """Static (hashable) shape information of a packed batch: one compiled program each."""

    time: str
    type_names: tuple[str, ...]
    type_orders: tuple[int, ...]     # state dimension per type
    type_slots: tuple[int, ...]      # padded agent count per type
    n_edges: int
    buffer_len: int                  # ring-buffer slots
    varying: bool = False            # some sample's delays vary (BatchArrays.variation)
    switching: bool = False          # some sample's graph switches (BatchArrays.schedule)

    @property
    def n_agents(self) -> int:
        return sum(self.type_slots)

    @property
    def offsets(self) -> tuple[int, ...]:
        return tuple(int(v) for v in np.concatenate([[0], np.cumsum(self.type_slots)[:-1]]))


class Params(NamedTuple):
    """The matrices a batch shares: the protocol `pscp-con` / `pscp3` (target A, B, C,
    observer gain F, gain K with v = -K chi) and, per agent type k, the compensated agent
    x' = Ak[k] x + Bk[k] w, y = Ck[k] x."""

    A: Any
    B: Any
    C: Any
    F: Any
    K: Any
    Ak: tuple
    Bk: tuple
    Ck: tuple


class Graph(NamedTuple):
    """The graph of each sample (leading axis) as a padded edge list sorted by receiver:
    edge e carries a_{dst_e src_e} = w_e (padded edges: weight 0); deg_i = sum_j a_ij."""

    src: Any
    dst: Any
    w: Any
    deg: Any


class DelayTable(NamedTuple):
    """Per agent, the history look-up of integrate.rk4_step (:func:`delay_table`)."""

    base: Any          # (..., N, 3) int32: interval [n+b, n+b+1] of each stage query
    u: Any             # (..., N, 3) local coordinate in [0, 2)
    exact: Any         # (..., N) tau = 0
    birk: Any          # (..., N) stage 1 of 0 < tau <= h
    ahead: Any         # (..., N, 3) offset past t_n of a query inside the step (step 0)
    arrive: Any        # (..., N) int32 arrival step (-1: none)
    arrive_w: Any      # (..., N, 3, 4) the arrival step's stage-input weights


class Variation(NamedTuple):
    """Each sample's delay law in steps (leading axis: sample): at step n and RK4 stage
    abscissa c, tau_i = rows[(n // piece_steps) % n_rows, i] + amp sin(2 pi (n + c) /
    period + phase_i), i.e. models.tau_at on the step grid (period in steps). Constant
    delays: one row, amp 0, ``varies`` False (the packed DelayTable is used as it is)."""

    rows: Any          # (..., R, N) nominal delays per piece, in steps
    n_rows: Any        # (...,) int32 pieces in use (1: not piecewise)
    piece_steps: Any   # (...,) int32 steps per piece
    amp: Any           # (...,) sinusoid amplitude in steps (0: none)
    period: Any        # (...,) sinusoid period in steps (1 where there is none)
    phase: Any         # (..., N) sinusoid phases
    varies: Any        # (...,) bool: this sample's delays vary


class Schedule(NamedTuple):
    """Each sample's switching graphs: graph (n // switch_steps) % n_graphs is active on
    step n (a whole step: switches fall on the grid). A fixed-graph sample: one graph."""

    graphs: Graph      # fields with axes (..., G, ...): the padded graphs
    n_graphs: Any      # (...,) int32 graphs in use
    switch_steps: Any  # (...,) int32 steps between switches


class BatchArrays(NamedTuple):
    """What varies between the samples of a batch (leading axis: sample): initial
    states (x0 per agent type), the real agents' mask, graph, delay tables, the delays in
    whole steps (discrete time) and the t_sync tolerance (set by batch.prepare); where
    the layout says so, the delay laws and graph schedules (None otherwise)."""

    x0: tuple
    xhat0: Any
    chi0: Any
    valid: Any
    graph: Graph
    delays: DelayTable
    tau_steps: Any
    tol: Any = None
    variation: Variation | None = None
    schedule: Schedule | None = None


@dataclass(frozen=True, eq=False)
class Packed:
    """A batch laid out for the simulator: ``params`` shared, ``batch`` with a leading
    sample axis, ``order`` maps back to each sample's own agent numbering."""

    layout: Layout
    params: Params
    batch: BatchArrays
    order: list = field(default_factory=list)     # per sample: slot of agent i
    n_agents: list = field(default_factory=list)  # per sample: N
    dt: float | None = None                       # the step the delay tables are for

    def with_gain(self, K) -> "Packed":
        """The same batch with the protocol gain K (the tuner changes only K)."""
        return dataclasses.replace(self, params=self.params._replace(K=np.asarray(K, float)))


def _arrival_weights(beta: np.ndarray) -> np.ndarray:
    """(..., 3, 4) weights of the arrival step's stage inputs (integrate.py).

    With the arrival at t_n + (1 - beta) h, the delayed input on the step is
    w(t_n + theta h) = P(theta - 1 + beta) for theta >= 1 - beta and 0 before, P the cubic
    Hermite of v on its first interval [0, h] in monomial form, coefficients
    c = T (v(0), h v'(0), v(h), h v'(h)). Its moments
    mu_k = int_0^1 (1 - theta)^k / k! w dtheta = sum_j c_j j! beta^(k+j+1) / (k+j+1)! (k = 0, 1, 2)
    fix the stage inputs (w_2, w_3, w_4) = G mu, w_1 = 0, so that RK4 integrates the
    input's first three moments exactly (for a linear system RK4's update depends on its
    stage inputs through q_0 = (w_1 + 2 w_2 + 2 w_3 + w_4) / 6, q_1 = (w_1 + w_2 + w_3) / 6,
    q_2 = (w_1 + w_2) / 12 and q_3 = w_1 / 24, multiplying h (hM)^k; q_3 stays 0).
    """
    T = np.array([[1., 0, 0, 0], [0, 1, 0, 0], [-3, -2, 3, -1], [2, 1, -2, 1]])
    G = np.array([[0., 0, 12], [0, 6, -12], [6, -12, 0]])
    fact = [math.factorial(k) for k in range(8)]
    b = np.asarray(beta, float)[..., None, None]
    k = np.arange(3)[:, None]
    j = np.arange(4)[None, :]
    Mb = np.array(fact)[j] * b ** (k + j + 1) / np.array(fact)[k + j + 1]   # (..., 3, 4)
    return G @ Mb @ T


def stage_lookup(xp, r):
    """The history look-up of each RK4 stage query for delays ``r`` (..., 3) in steps at
    the stage abscissae c in STAGES: the delays snapped to the grid where they are whole
    steps up to 1e-9 relative (so 0.3 / 0.01 gives exactly 30), the snap mask, ``base`` (the
    interval [n+b, n+b+1] holding t_n + c h - tau, b <= -1: never one the step has not
    written) and ``u`` (the local coordinate, in [0, 2): above 1 the last interval's Hermite
    cubic is extrapolated). ``xp`` is numpy (packing constant delays) or jax.numpy (a step of
    time-varying ones, schedules.step_delays): one definition for both."""
    snap = xp.abs(r - xp.round(r)) < 1e-9 * xp.maximum(1.0, r)
    r = xp.where(snap, xp.round(r), r)
    q = xp.asarray(STAGES, r.dtype) - r
    base = xp.minimum(xp.floor(q), -1.0)
    return r, snap, base, q - base


def delay_table(delays: np.ndarray, dt: float, valid: np.ndarray) -> DelayTable:
    """Per agent, the history look-up of integrate.rk4_step.

    For each RK4 stage abscissa c in (0, 1/2, 1): ``base`` (the interval [n+b, n+b+1] of
    the step grid holding t_n + c h - tau) and ``u`` (local coordinate in [0, 2)); flags
    ``exact`` (tau = 0) and ``birk`` (stage 1 with 0 < tau <= dt); ``ahead`` (..., N, 3):
    the query's offset past t_n in steps where it lies inside the current step, else 0
    (used by the first step); ``arrive``: the step n with t_n < tau < t_{n+1}, n >= 1 (-1
    where there is none: tau < dt, tau on the grid, or a padded agent) and ``arrive_w``
    (..., N, 3, 4) its stage-input weights (:func:`_arrival_weights`). Delays that are
    integer multiples of dt up to 1e-9 relative are snapped to the grid, so 0.3 / 0.01
    gives exactly 30 steps."""
    r3, snap3, base, u = stage_lookup(np, np.repeat((delays / dt)[..., None], 3, -1))
    r, snap = r3[..., 0], snap3[..., 0]
    # c = 1 queries t_{n+1} - tau, the point stage 1 of the next step queries: where it
    # is in the next interval (base one more), the same u (not (1 - r) - b, which rounds
    # differently), so the kernel can reuse stage 4's input for the next stage 1
    nxt = base[..., 2] == base[..., 0] + 1
    u[..., 2] = np.where(nxt, u[..., 0], u[..., 2])
    # a delay that snaps to 0 (below 1e-9 dt) is 0: the stage's own value
    exact = (r == 0) & valid
    birk = (base[..., 0] == -1) & ~exact
    ahead = np.where((base == -1) & (u > 1) & (r > 0)[..., None] & valid[..., None],
                     u - 1.0, 0.0)
    n_arr = np.ceil(r) - 1.0
    arrives = (r > 1) & ~snap & valid
    beta = np.where(arrives, 1.0 - (r - n_arr), 0.0)
    return DelayTable(base=base.astype(np.int32), u=u, exact=exact, birk=birk, ahead=ahead,
                      arrive=np.where(arrives, n_arr, -1).astype(np.int32),
                      arrive_w=_arrival_weights(beta))


#: the steps between switches of a sample that never switches (beyond any horizon)
_NEVER = 2 ** 30


def _graphs(m: NetworkModel) -> tuple:
    """The sample's graphs: its schedule's, or its one fixed graph."""
    return m.schedule.graphs if m.schedule is not None else (m.edges,)


def _whole_steps(period: float, h: float, what: str) -> int:
    """``period`` as a whole number of steps h (switches fall on the step grid)."""
    k = period / h
    if abs(k - round(k)) > 1e-9 * max(1.0, k) or round(k) < 1:
        raise ScenarioError(f"pack: {what} = {period:g} is not a whole number of steps of "
                            f"dt = {h:g}; switches must fall on the step grid")
    return int(round(k))


def pack(models: Sequence[NetworkModel], dt: float, tau_max: float | None = None,
         type_slots: Sequence[int] | None = None, n_edges: int | None = None,
         type_names: Sequence[str] | None = None) -> Packed:
    """Lay out a batch of networks (same agent types and protocol) for the simulator.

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
        _delays(m.delays, m.N, m.time, whole=m.variation is None
                or m.variation.kind != "sinusoid")
    m0 = models[0]
    time = m0.time
    dt = 1.0 if time == "discrete" else _positive("pack: dt", dt)
    names = tuple(dict.fromkeys(t for m in models for t in m.types)) if type_names is None \
        else tuple(type_names)
    tm = {}
    for m in models:
        for k, v in m.type_models.items():
            tm.setdefault(k, v)
    missing = [k for k in names if k not in tm]
    if missing:
        raise ScenarioError(f"pack: no model for agent types {missing}; give type_names of "
                            f"types present in the batch")
    orders = tuple(tm[k][0].shape[0] for k in names)
    counts = np.array([[sum(1 for t in m.types if t == k) for k in names] for m in models])
    slots = tuple(int(v) for v in (counts.max(0) if type_slots is None else type_slots))
    E = int(max(len(g) for m in models for g in _graphs(m))) if n_edges is None \
        else int(n_edges)
    E = max(E, 1)
    longest = max(delay_range(m.variation, m.delays, discrete=time == "discrete")[1]
                  for m in models)
    taus = longest if tau_max is None else float(tau_max)
    if taus < longest:
        raise ScenarioError(f"pack: tau_max = {taus:g} is below the longest delay "
                            f"{longest:g} of the batch; give tau_max >= every delay")
    h = 1.0 if time == "discrete" else dt
    buffer_len = int(math.ceil(taus / h - 1e-9)) + 3
    varying = any(m.variation is not None for m in models)
    switching = any(m.schedule is not None for m in models)
    layout = Layout(time=time, type_names=names, type_orders=orders, type_slots=slots,
                    n_edges=E, buffer_len=buffer_len, varying=varying, switching=switching)
    Ntot = layout.n_agents
    n, p = m0.n, m0.p
    offs = dict(zip(names, layout.offsets))
    B = len(models)
    x0 = [np.zeros((B, s, o)) for s, o in zip(slots, orders)]
    valid = np.zeros((B, Ntot), bool)
    tau = np.zeros((B, Ntot))
    G = max(len(_graphs(m)) for m in models)
    src = np.zeros((B, G, E), np.int32)
    # padded edges (weight 0) point at the last slot, so dst stays sorted
    dst = np.full((B, G, E), Ntot - 1, np.int32)
    wgt = np.zeros((B, G, E))
    deg = np.zeros((B, G, Ntot))
    n_graphs = np.ones(B, np.int32)
    switch_steps = np.full(B, _NEVER, np.int32)
    R = max(len(m.variation.delays) if m.variation is not None and
            m.variation.kind == "piecewise" else 1 for m in models)
    rows = np.zeros((B, R, Ntot))
    n_rows = np.ones(B, np.int32)
    piece_steps = np.full(B, _NEVER, np.int32)
    amp = np.zeros(B)
    period = np.ones(B)
    phase = np.zeros((B, Ntot))
    varies = np.zeros(B, bool)
    xhat0 = np.zeros((B, Ntot, n))
    chi0 = np.zeros((B, Ntot, n))
    order_all = []
    for b, m in enumerate(models):
        if m.time != time or m.n != n or m.p != p:
            raise ScenarioError("pack: all networks of a batch must share time and target")
        fill = dict.fromkeys(names, 0)
        slot = np.zeros(m.N, np.int64)
        for i, t in enumerate(m.types):
            k = names.index(t)
            if fill[t] >= slots[k]:
                raise ScenarioError(f"pack: sample {b} has more '{t}' agents than slots")
            slot[i] = offs[t] + fill[t]
            x0[k][b, fill[t]] = m.x0[i]
            fill[t] += 1
        valid[b, slot] = True
        tau[b, slot] = m.delays
        xhat0[b, slot] = m.xhat0
        chi0[b, slot] = m.chi0
        gs = _graphs(m)
        for g in range(G):          # graphs beyond the sample's own repeat its first
            e = gs[g] if g < len(gs) else gs[0]
            j, i, a = e[:, 0].astype(int), e[:, 1].astype(int), e[:, 2]
            d_in = np.bincount(i, weights=a, minlength=m.N)
            if time == "discrete":
                a = a / (1.0 + d_in[i])          # d_ij of `hodt-LDa`
                d_in = np.bincount(i, weights=a, minlength=m.N)
            srt = np.argsort(slot[i], kind="stable")
            src[b, g, :len(e)] = slot[j][srt]
            dst[b, g, :len(e)] = slot[i][srt]
            wgt[b, g, :len(e)] = a[srt]
            deg[b, g, slot] = d_in
        if m.schedule is not None:
            n_graphs[b] = len(gs)
            switch_steps[b] = _whole_steps(m.schedule.switch_period, h, "switch_period")
        v = m.variation
        rows[b, 0, slot] = m.delays / h
        if v is not None:
            varies[b] = True
            if v.kind == "piecewise":
                rows[b, :len(v.delays)][:, slot] = np.asarray(v.delays, float) / h
                n_rows[b] = len(v.delays)
                piece_steps[b] = _whole_steps(v.period, h, "the piecewise period")
            else:
                amp[b] = v.amplitude / h
                period[b] = v.period / h
                phase[b, slot] = v.phases
        order_all.append(slot)
    table = delay_table(tau, h, valid)
    disc_tau = np.round(tau).astype(np.int32)
    params = Params(A=m0.A, B=m0.B, C=m0.C, F=m0.F, K=m0.K,
                    Ak=tuple(tm[k][0] for k in names), Bk=tuple(tm[k][1] for k in names),
                    Ck=tuple(tm[k][2] for k in names))
    graphs = Graph(src=src, dst=dst, w=wgt, deg=deg)
    batch = BatchArrays(
        x0=tuple(x0), xhat0=xhat0, chi0=chi0, valid=valid,
        graph=Graph(src=src[:, 0], dst=dst[:, 0], w=wgt[:, 0], deg=deg[:, 0]), delays=table,
        tau_steps=disc_tau,
        variation=Variation(rows=rows, n_rows=n_rows, piece_steps=piece_steps, amp=amp,
                            period=period, phase=phase, varies=varies) if varying else None,
        schedule=Schedule(graphs=graphs, n_graphs=n_graphs,
                          switch_steps=switch_steps) if switching else None)
    return Packed(layout=layout, params=params, batch=batch, order=order_all,
                  n_agents=[m.N for m in models], dt=float(h))
