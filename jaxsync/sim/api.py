"""Simulate one scenario: design (NumPy, once), assemble, run the JAX scan, collect.

This is what ``jaxsync simulate`` calls; the files it writes are those of
docs/formats.md (``result.json``, ``trajectories.npz``, ``model.json``,
``outputs.png``).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np

from ..design.cache import cached_design
from ..design.report import distinct
from ..design.scenario_design import Design
from ..errors import ScenarioError
from ..models import Scenario, check_network, check_scenario, max_delay
from ..models.checks import check_design_matches
from .network import NetworkModel, assemble, pack
from .pack import ring_slots
from .status import Status


class UncertifiedWarning(UserWarning):
    """The simulated network is outside the certificate (it may still converge)."""


@dataclass(frozen=True, eq=False)
class SimulationResult:
    """One simulated network."""

    model: NetworkModel
    design: Design
    t: np.ndarray              # (K,)
    y: np.ndarray | None       # (K, N, p), NaN from the first output after a divergence;
                               # None when simulated without traces
    sync_error: np.ndarray     # (K,)
    t_sync: float              # NaN when never
    diverged: bool
    T: float
    dt: float
    tol: float
    wall: float
    #: the sample's result code (status.classify of diverged, t_sync and the last output
    #: time): what :attr:`outcome` says in words
    status: Status
    t_diverged: float = math.nan   # first output time after the divergence (NaN: none)
    name: str = "scenario"
    #: the agents whose outputs ``y`` holds, in its order ([simulation] record); None: all
    recorded: tuple | None = None

    @property
    def converged(self) -> bool:
        return bool(np.isfinite(self.t_sync)) and not self.diverged

    @property
    def outcome(self) -> str:
        """One phrase for the command line and the plot, the words of :attr:`status`:
        diverged, not converged, below tol only since after the output before the last
        (then no whole output interval confirms that the error stays there), or
        converged."""
        if self.status == Status.DIVERGED:
            return "DIVERGED"
        if self.status == Status.NOT_SYNCHRONISED:
            return "not converged within T"
        if self.status == Status.UNCONFIRMED:
            return (f"below tol only since t = {self.t_sync:g}, after the output before "
                    f"the last (not confirmed over an output interval; simulate longer)")
        return "converged"

    def result_json(self) -> dict:
        e0, e1 = float(self.sync_error[0]), float(self.sync_error[-1])
        return {"sync_error_initial": e0,
                "sync_error_final": e1 if math.isfinite(e1) else None,
                "t_sync": float(self.t_sync) if self.converged else None,
                # t_sync is checked after every step: it is exact to one step
                "t_sync_resolution": self.dt,
                "converged": self.converged, "diverged": bool(self.diverged),
                "t_diverged": (float(self.t_diverged) if math.isfinite(self.t_diverged)
                               else None),
                "N": self.model.N, "T": self.T, "dt": self.dt, "tol": self.tol,
                "certified": bool(self.design.protocol.certified),
                "delay_margin": self.design.protocol.to_json()["delay_margin"],
                "max_delay": max_delay(self.model.variation, self.model.delays,
                                       discrete=self.model.time.discrete,
                                       horizon=self.T),
                "tau_bar": self.design.tau_bar}


def certificate_warnings(d: Design, delays: np.ndarray, uncertified: bool = True) -> list[str]:
    """Why a simulation request is outside the certificate (empty if inside);
    ``uncertified=False`` leaves out the design's own lack of a certificate (for a design
    made in the same call, which has already warned about it)."""
    msgs = []
    pr = d.protocol
    if not pr.certified and uncertified:
        msgs.append("the design is not certified: " + "; ".join(pr.reasons))
    if np.max(delays) > d.tau_bar:
        big, bound = distinct(float(np.max(delays)), float(d.tau_bar))
        msgs.append(f"delays up to {big} exceed tau_bar = {bound}: outside the certificate")
    elif pr.certified and pr.delay_margin is not None and (
            np.max(delays) > pr.delay_margin if d.time.discrete   # integer margin:
            else np.max(delays) >= pr.delay_margin):     # 0..margin stable
        big, margin = distinct(float(np.max(delays)), float(pr.delay_margin))
        msgs.append(f"delays up to {big} reach the delay margin {margin}")
    return msgs


#: RK4's stability interval on the negative real axis is about [-2.785, 0]
RK4_LIMIT = 2.5


def fastest_mode(d: Design, model: NetworkModel) -> float:
    """A bound on |lambda| of the fastest closed-loop mode (docs/math.md section 7): the
    observer A - F C, the compensated agents, and the copy errors A - lambda(L) with
    |lambda(L)| <= 2 max in-degree (Gershgorin), over every graph of a schedule."""
    pr = d.protocol
    A, C = d.target.A, d.target.C
    lam = [np.max(np.abs(np.linalg.eigvals(A - pr.F @ C)))]
    lam += [np.max(np.abs(np.linalg.eigvals(ca.A))) for ca in d.agents.values()]
    if model.time.discrete:
        return float(max(lam))
    graphs = model.schedule.graphs if model.schedule is not None else (model.edges,)
    for e in graphs:
        if len(e):
            din = np.bincount(e[:, 1].astype(int), weights=e[:, 2], minlength=model.N)
            lam.append(2 * din.max() + np.linalg.norm(A, 2))
    return float(max(lam))


def _product(v: float) -> str:
    """dt |lambda| to two decimals, or to three digits where that would be a long number
    (a graph weight of 1e300)."""
    return f"{v:.2f}" if v < 1e6 else f"{v:.3g}"


def step_warning(d: Design, model: NetworkModel, dt: float) -> str | None:
    """A warning when dt is too large for RK4 on the fastest mode (continuous time)."""
    if model.time.discrete:
        return None
    lam = fastest_mode(d, model)
    if dt * lam > RK4_LIMIT:
        return (f"dt = {dt:g} is too large for the fastest closed-loop mode (|lambda| up to "
                f"{lam:.3g}, dt |lambda| = {_product(dt * lam)} > {RK4_LIMIT}): RK4 may blow "
                f"up; "
                f"choose dt <= {RK4_LIMIT / lam:.3g}")
    return None


def memory_estimate(scenario: Scenario, d: Design, dt: float, points: int, dtype: str,
                    traces: bool = True):
    """:class:`~jaxsync.sim.memory.MemoryEstimate` of simulating ``scenario``'s network."""
    from .memory import estimate
    net = scenario.network
    orders = [d.agents[t].order for t in net.agents]
    largest = max_delay(net.variation, net.delays, discrete=scenario.discrete)
    slots = ring_slots(largest, dt)
    rec = record_of(scenario, traces)
    return estimate(1, net.N, sum(orders) / len(orders), d.target.n, d.target.p, slots,
                    len(net.edges), points, record_y=bool(rec), dtype=dtype,
                    discrete=scenario.discrete,
                    recorded=len(rec) if isinstance(rec, tuple) else None,
                    chunk=record_chunk(rec, net.N, d.target.p),
                    moving=net.variation is not None or net.schedule is not None)


def record_of(scenario: Scenario, traces: bool = True) -> bool | tuple:
    """Whose outputs y a simulation records: True (all agents), False (none: traces off,
    or [simulation] record = "none") or the tuple of agent indices of [simulation]
    record."""
    rec = scenario.simulation.record
    if not traces or rec == "none":
        return False
    return True if rec == "all" else tuple(rec)


def _check_memory(scenario: Scenario, d: Design, dt: float, points: int, dtype: str,
                  traces: bool) -> None:
    """Refuse, before anything is allocated, a simulation that does not fit in memory."""
    from .memory import check_fits
    net = scenario.network
    est = memory_estimate(scenario, d, dt, points, dtype, traces)
    no_traces = "skip the outputs' traces (--no-traces), " if traces else ""
    check_fits(est, f"{scenario.source}: simulating N = {net.N} agents with {points} output "
               f"points", f"record fewer output points ([simulation] points), {no_traces}"
               "simulate fewer agents, or use dtype = \"float32\"")


def _check_work(scenario: Scenario) -> str | None:
    """Refuse, before the design, a simulation beyond reason (memory.check_work); the ETA
    line of a legitimately long one, else None."""
    from .memory import check_work, long_work, work
    net, sim = scenario.network, scenario.simulation
    dt = 1.0 if scenario.discrete else sim.dt
    kernel = not scenario.discrete and net.variation is None and net.schedule is None
    est = check_work(work(1, net.N, sim.T, dt, kernel),
                     f"{scenario.source}: simulating N = {net.N} agents to T = {sim.T:g}",
                     "give a shorter [simulation] T" + ("" if scenario.discrete else
                                                       f" or a larger dt (now {sim.dt:g})"),
                     f"simulate fewer agents (now {net.N:,}) or give a shorter "
                     f"[simulation] T" + ("" if scenario.discrete else
                                          f" or a larger dt (now {sim.dt:g})"))
    return long_work(est, "simulate")


def simulate(scenario: Scenario, *, design: Design | None = None, dtype: str | None = None,
             points: int | None = None, progress=False,
             traces: bool = True, design_cache: bool = False) -> SimulationResult:
    """Design (unless given; from the design cache, design/cache.py, with
    ``design_cache``) and simulate ``scenario``'s [network] over [simulation];
    ``traces=False`` records only the sync error, not the outputs y (``y`` is then None)."""
    check_scenario(scenario, "simulate")
    check_network(scenario, "simulate")
    if design is not None and not isinstance(design, Design):
        raise ScenarioError(f"simulate: design is a {type(design).__name__}; give "
                            f"jaxsync.design(scenario) or leave it out")
    if points is not None and (isinstance(points, bool) or not isinstance(points, int)
                               or points < 2):
        raise ScenarioError(f"simulate: points = {points!r} is not an integer >= 2; give "
                            f"the number of output points or leave it out")
    net, sim = scenario.network, scenario.simulation
    if design is not None:
        check_design_matches(scenario, design, "simulate")
    eta = _check_work(scenario)
    from ..graphs import check_spanning_tree
    if net.schedule is None:        # switching graphs need none (warned at load)
        check_spanning_tree(net.edges, net.N, name=f"{scenario.source}: [network]")
    d = design or cached_design(scenario, use_cache=design_cache)
    largest = max_delay(net.variation, net.delays, discrete=scenario.discrete,
                        horizon=float(sim.T))
    for msg in certificate_warnings(d, np.array([largest]), uncertified=design is not None):
        warnings.warn(msg, UncertifiedWarning, stacklevel=2)
    if net.schedule is not None:
        warnings.warn("switching graphs are outside the certificate (the paper's theorem "
                      "is for a fixed graph)", UncertifiedWarning, stacklevel=2)
    dt = 1.0 if scenario.discrete else sim.dt
    n_points = points or sim.points or 1001
    _check_memory(scenario, d, dt, n_points, dtype or sim.dtype, traces)
    # a drawn network's initial states come from its own seed, as in the study
    seed = sim.seed if net.x0_seed is None else net.x0_seed
    model = assemble(d, net.agents, net.edges, net.delays, seed=seed,
                     variation=net.variation, schedule=net.schedule, graph_checked=True)
    msg = step_warning(d, model, dt)
    if msg:
        warnings.warn(msg, UserWarning, stacklevel=2)
    # JAX is imported here, once the request has passed every check above (a refused
    # request, from the command line, never imports it)
    from .batch import run_batch
    if eta is not None:             # a long run says so before its first chunk ends
        from ..progress import as_progress
        progress = as_progress(progress)
        if progress.enabled:
            progress(eta, force=True)
        else:
            warnings.warn(eta, UserWarning, stacklevel=2)
    rec = record_of(scenario, traces)
    res = run_batch(pack([model], dt), sim.T, dt, tol=sim.tol, points=n_points,
                    record_y=rec, dtype=dtype or sim.dtype, progress=progress,
                    chunk_outputs=record_chunk(rec, net.N, d.target.p))
    return SimulationResult(model=model, design=d, t=res.t,
                            y=res.y[0] if rec else None,
                            sync_error=res.sync_error[0], t_sync=float(res.t_sync[0]),
                            diverged=bool(res.diverged[0]), T=float(sim.T), dt=float(dt),
                            tol=sim.tol, wall=res.wall, status=Status(int(res.status[0])),
                            t_diverged=float(res.t_diverged[0]), name=scenario.name,
                            recorded=rec if isinstance(rec, tuple) else None)


#: the outputs of every agent that one chunk may hold while a subset is recorded (the
#: compiled kernel writes all of a chunk's outputs before the subset is taken)
CHUNK_OUTPUT_VALUES = 8_000_000


def record_chunk(rec: bool | tuple, N: int, p: int) -> int:
    """Outputs per chunk: run_batch's 200, fewer where a subset of a large network is
    recorded, so that a chunk's outputs of all agents stay below CHUNK_OUTPUT_VALUES."""
    if not isinstance(rec, tuple):
        return 200
    return max(1, min(200, CHUNK_OUTPUT_VALUES // (N * p)))
