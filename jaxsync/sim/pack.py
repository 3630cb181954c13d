"""The packing of a batch of closed loops (:class:`~.network.NetworkModel`) into padded
device arrays for the simulator.

:func:`pack_batch` lays a batch out: agents sorted by type, each type block padded to the
largest count in the batch (so local dynamics are dense per-type matrix products), the graph
as a padded edge list (padded edges have weight 0), and per-agent, per-RK-stage history
look-up tables for the delays (:func:`delay_table`). The models arrive validated
(network.pack checks them first); what is checked here is the layout request itself.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, NamedTuple, Sequence

import numpy as np

from ..errors import ScenarioError
from ..models import Time, delay_range
from ..models.delays import NEVER, law_class
from ..models.values import grid_steps

# RK4 stage abscissae that need a delayed input: c = 0 (stage 1), 1/2 (stages 2, 3), 1.
STAGES = (0.0, 0.5, 1.0)


def _positive(name: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) \
            or not math.isfinite(v) or v <= 0:
        raise ScenarioError(f"{name} = {v!r} is not a positive finite number; give one")
    return float(v)


@dataclass(frozen=True)
class Layout:
    """Static (hashable) shape information of a packed batch: one compiled program each."""

    time: Time
    type_names: tuple[str, ...]
    type_orders: tuple[int, ...]     # state dimension per type
    type_slots: tuple[int, ...]      # padded agent count per type
    n_edges: int
    buffer_len: int                  # ring-buffer slots
    varying: bool = False            # some sample's delays vary (BatchArrays.variation)
    #: the kinds of the delay laws of the varying samples (Variation.packed, in order)
    laws: tuple[str, ...] = ()
    switching: bool = False          # some sample's graph switches (BatchArrays.schedule)
    #: some sample's v' may jump on the step grid (switching graphs, delays that jump):
    #: the continuous history then keeps both one-sided derivatives (integrate.py)
    jumps: bool = False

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
    """Each sample's delay law (leading axis: sample): ``law`` its position in
    ``Layout.laws``, ``packed`` per law of the layout that law's arrays (``DelayLaw.pack``,
    read by its ``steps``: the law's tau_i on the step grid, in steps). A sample whose
    delays are constant has ``varies`` False (the packed DelayTable is used as it is)."""

    law: Any           # (...,) int32 index into Layout.laws (0 where varies is False)
    packed: tuple      # per law of Layout.laws: its packed arrays
    varies: Any        # (...,) bool: this sample's delays vary
    #: (...,) bool: this sample's delays may jump (an infinite rate bound): only those
    #: give breaks (schedules.step_breaks), so a smooth law's never hang on rounding
    jumps: Any = None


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
    #: (..., N) bool, set per step where the layout ``jumps`` (schedules.at_step): v_i'
    #: may jump at t_n (a switch, or a jump of tau_i); None otherwise
    breaks: Any = None
    #: (...,) bool where the layout ``jumps``: this sample's own v' may jump (it switches
    #: graphs or its delays jump), so its arrivals get the breakpoint treatment too
    #: (integrate._crossing); None otherwise
    kinks: Any = None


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
    mu_k = int_0^1 (1 - theta)^k / k! w dtheta = sum_j c_j j! beta^(k+j+1) / (k+j+1)!
    (k = 0, 1, 2)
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


def ring_slots(tau_max: float, dt: float) -> int:
    """Slots of the history ring for delays up to ``tau_max`` with step ``dt``:
    ceil(tau_max / dt - 1e-9) + 3 (the delay's whole steps, the interval it falls in and
    the Hermite interval's two ends; the 1e-9 keeps a delay on the grid from a slot more)."""
    return int(math.ceil(tau_max / dt - 1e-9)) + 3


def _graphs(m: Any) -> tuple:
    """The sample's graphs: its schedule's, or its one fixed graph."""
    return m.schedule.graphs if m.schedule is not None else (m.edges,)


def pack_batch(models: Sequence[Any], dt: float, tau_max: float | None = None,
               type_slots: Sequence[int] | None = None, n_edges: int | None = None,
               type_names: Sequence[str] | None = None) -> Packed:
    """Lay out a batch of validated networks (``network.NetworkModel``, same agent types
    and protocol) for the simulator.

    ``type_names``, ``type_slots``, ``n_edges`` and ``tau_max`` fix the layout (and so the
    compiled program) independently of the batch's content; by default they are the
    smallest that fit.
    """
    m0 = models[0]
    time = m0.time
    dt = 1.0 if time.discrete else _positive("pack: dt", dt)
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
    longest = max(delay_range(m.variation, m.delays, discrete=time.discrete)[1]
                  for m in models)
    taus = longest if tau_max is None else float(tau_max)
    if taus < longest:
        raise ScenarioError(f"pack: tau_max = {taus:g} is below the longest delay "
                            f"{longest:g} of the batch; give tau_max >= every delay")
    h = 1.0 if time.discrete else dt
    buffer_len = ring_slots(taus, h)
    varying = any(m.variation is not None for m in models)
    laws = tuple(dict.fromkeys(m.variation.kind for m in models if m.variation is not None))
    switching = any(m.schedule is not None for m in models)
    kinks = np.array([(m.schedule is not None and len(m.schedule.graphs) > 1)
                      or (m.variation is not None and math.isinf(m.variation.rate_bound))
                      for m in models])
    jumps = not time.discrete and (switching or bool(kinks.any()))
    layout = Layout(time=time, type_names=names, type_orders=orders, type_slots=slots,
                    n_edges=E, buffer_len=buffer_len, varying=varying, switching=switching,
                    laws=laws, jumps=jumps)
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
    switch_steps = np.full(B, NEVER, np.int32)
    law_index = np.zeros(B, np.int32)
    varies = np.zeros(B, bool)
    by_law: dict = {k: [] for k in laws}    # per law: (b, law, slot, delays) of its samples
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
            if time.discrete:
                a = a / (1.0 + d_in[i])          # d_ij of `hodt-LDa`
                d_in = np.bincount(i, weights=a, minlength=m.N)
            srt = np.argsort(slot[i], kind="stable")
            src[b, g, :len(e)] = slot[j][srt]
            dst[b, g, :len(e)] = slot[i][srt]
            wgt[b, g, :len(e)] = a[srt]
            deg[b, g, slot] = d_in
        if m.schedule is not None:
            n_graphs[b] = len(gs)
            switch_steps[b] = grid_steps(m.schedule.switch_period, h, "switch_period")
        if m.variation is not None:
            varies[b] = True
            law_index[b] = laws.index(m.variation.kind)
            by_law[m.variation.kind].append((b, m.variation, slot, m.delays))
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
        variation=Variation(law=law_index, varies=varies, packed=tuple(
            law_class(k).pack(by_law[k], B, Ntot, h) for k in laws),
            jumps=np.array([m.variation is not None and math.isinf(m.variation.rate_bound)
                            for m in models]))
        if varying else None,
        schedule=Schedule(graphs=graphs, n_graphs=n_graphs,
                          switch_steps=switch_steps) if switching else None,
        kinks=kinks if jumps else None)
    return Packed(layout=layout, params=params, batch=batch, order=order_all,
                  n_agents=[m.N for m in models], dt=float(h))
