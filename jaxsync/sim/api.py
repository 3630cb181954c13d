"""Simulate one scenario: design (NumPy, once), assemble, run the JAX scan, collect.

This is what ``jaxsync simulate`` calls; the files it writes are those of
ARCHITECTURE.md section 2 (``result.json``, ``trajectories.npz``, ``model.json``,
``outputs.png``).
"""

from __future__ import annotations

import json
import math
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..design.cache import cached_design
from ..design.scenario_design import Design
from ..errors import ScenarioError
from ..models import Scenario
from .batch import BatchResult, run_batch
from .network import NetworkModel, assemble, pack


class UncertifiedWarning(UserWarning):
    """The simulated network is outside the certificate (it may still converge)."""


@dataclass(frozen=True, eq=False)
class SimulationResult:
    """One simulated network."""

    model: NetworkModel
    design: Design
    t: np.ndarray              # (K,)
    y: np.ndarray              # (K, N, p)
    sync_error: np.ndarray     # (K,)
    t_sync: float              # NaN when never
    diverged: bool
    T: float
    dt: float
    tol: float
    wall: float

    @property
    def converged(self) -> bool:
        return bool(np.isfinite(self.t_sync)) and not self.diverged

    def result_json(self) -> dict:
        e0, e1 = float(self.sync_error[0]), float(self.sync_error[-1])
        return {"sync_error_initial": e0,
                "sync_error_final": e1 if math.isfinite(e1) else None,
                "t_sync": float(self.t_sync) if self.converged else None,
                "converged": self.converged, "diverged": bool(self.diverged),
                "N": self.model.N, "T": self.T, "dt": self.dt, "tol": self.tol,
                "certified": bool(self.design.protocol.certified),
                "delay_margin": self.design.protocol.to_json()["delay_margin"],
                "max_delay": float(np.max(self.model.delays)),
                "tau_bar": self.design.tau_bar}

    def save(self, out: str | Path, plot: bool = True) -> list[Path]:
        """Write the four contract files into ``out`` (created if needed)."""
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        files = [out / "result.json", out / "trajectories.npz", out / "model.json"]
        files[0].write_text(json.dumps(self.result_json(), indent=2, allow_nan=False) + "\n")
        np.savez_compressed(files[1], t=self.t, y=self.y, sync_error=self.sync_error)
        files[2].write_text(json.dumps(self.model.to_json()) + "\n")
        if plot:
            from ..plots import plot_outputs
            files.append(plot_outputs(self, out / "outputs.png"))
        return files


def certificate_warnings(d: Design, delays: np.ndarray) -> list[str]:
    """Why a simulation request is outside the certificate (empty if inside)."""
    msgs = []
    pr = d.protocol
    if not pr.certified:
        msgs.append("the design is not certified: " + "; ".join(pr.reasons))
    if np.max(delays) > d.tau_bar:
        msgs.append(f"delays up to {np.max(delays):g} exceed tau_bar = {d.tau_bar:g}: "
                    f"outside the certificate")
    elif pr.certified and pr.delay_margin is not None and (
            np.max(delays) > pr.delay_margin if d.time == "discrete"     # integer margin:
            else np.max(delays) >= pr.delay_margin):                    # 0..margin stable
        msgs.append(f"delays up to {np.max(delays):g} reach the delay margin "
                    f"{pr.delay_margin:g}")
    return msgs


#: RK4's stability interval on the negative real axis is about [-2.785, 0]
RK4_LIMIT = 2.5


def fastest_mode(d: Design, model: NetworkModel) -> float:
    """A bound on |lambda| of the fastest closed-loop mode (MATH.md section 7): the
    observer A - F C, the compensated agents, and the copy errors A - lambda(L) with
    |lambda(L)| <= 2 max in-degree (Gershgorin)."""
    pr = d.protocol
    A, C = d.target.A, d.target.C
    lam = [np.max(np.abs(np.linalg.eigvals(A - pr.F @ C)))]
    lam += [np.max(np.abs(np.linalg.eigvals(ca.A))) for ca in d.agents.values()]
    e = model.edges
    if len(e):
        din = np.bincount(e[:, 1].astype(int), weights=e[:, 2], minlength=model.N)
        if model.time == "discrete":
            return float(max(lam))
        lam.append(2 * din.max() + np.linalg.norm(A, 2))
    return float(max(lam))


def step_warning(d: Design, model: NetworkModel, dt: float) -> str | None:
    """A warning when dt is too large for RK4 on the fastest mode (continuous time)."""
    if model.time == "discrete":
        return None
    lam = fastest_mode(d, model)
    if dt * lam > RK4_LIMIT:
        return (f"dt = {dt:g} is too large for the fastest closed-loop mode (|lambda| up to "
                f"{lam:.3g}, dt |lambda| = {dt * lam:.2f} > {RK4_LIMIT}): RK4 may blow up; "
                f"choose dt <= {RK4_LIMIT / lam:.3g}")
    return None


def simulate(scenario: Scenario, *, design: Design | None = None, dtype: str | None = None,
             points: int | None = None, progress: bool = False,
             design_cache: bool = False) -> SimulationResult:
    """Design (unless given; from the design cache, design/cache.py, with
    ``design_cache``) and simulate ``scenario``'s [network] over [simulation]."""
    if scenario.network is None or scenario.simulation is None:
        raise ScenarioError(f"{scenario.source}: has no [network]/[simulation]; simulate "
                            f"needs a scenario file (a [study] file goes to 'jaxsync study')")
    net, sim = scenario.network, scenario.simulation
    from ..graphs import check_spanning_tree
    check_spanning_tree(net.edges, net.N, name=f"{scenario.source}: [network]")
    d = design or cached_design(scenario, use_cache=design_cache)
    for msg in certificate_warnings(d, net.delays):
        warnings.warn(msg, UncertifiedWarning, stacklevel=2)
    model = assemble(d, net.agents, net.edges, net.delays, seed=sim.seed)
    dt = 1.0 if scenario.discrete else sim.dt
    msg = step_warning(d, model, dt)
    if msg:
        warnings.warn(msg, UserWarning, stacklevel=2)
    res: BatchResult = run_batch(pack([model], dt), sim.T, dt, tol=sim.tol,
                                 points=points or sim.points or 1001,
                                 dtype=dtype or sim.dtype, progress=progress)
    return SimulationResult(model=model, design=d, t=res.t, y=res.y[0],
                            sync_error=res.sync_error[0], t_sync=float(res.t_sync[0]),
                            diverged=bool(res.diverged[0]), T=float(sim.T), dt=float(dt),
                            tol=sim.tol, wall=res.wall)
