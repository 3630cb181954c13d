"""The whole design of a scenario, once, in NumPy/SciPy: structure and precompensator per
agent type (MATH.md 3-4), then the collaborative protocol and its delay certificate
(MATH.md 5-6). This is what ``jaxsync design`` prints and writes.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from ..models import LinearSystem, Scenario, Target
from .blas import single_blas_thread
from .precompensator import CompensatedAgent, design_precompensator
from .structure import TargetStructure, analyse, check_target


@dataclass(frozen=True, eq=False)
class Design:
    """Everything computed by :func:`design`."""

    time: str
    tau_bar: float
    target: Target
    target_structure: TargetStructure
    agents: Mapping[str, CompensatedAgent]
    protocol: Any = None    # jaxsync.design.protocol.ProtocolDesign, or None if not asked

    def to_json(self) -> dict:
        """The contract keys of ``jaxsync design --json`` (ARCHITECTURE.md section 2)."""
        out: dict[str, Any] = {}
        if self.protocol is not None:
            out.update(self.protocol.to_json())
        out["time"] = self.time
        out["tau_bar"] = self.tau_bar
        out["n_q"] = self.target_structure.n_q
        out["agents"] = {name: agent_json(ca) for name, ca in self.agents.items()}
        return out


def agent_json(ca: CompensatedAgent) -> dict:
    """Per-type structure report (contract keys first, then extras)."""
    st = ca.structure
    return {
        "infinite_zero_orders": list(st.infinite_zero_orders),
        "invariant_zeros": [[float(z.real), float(z.imag)] for z in st.invariant_zeros],
        "required_rank": st.required_rank,
        "precompensator_order": ca.precompensator.order,
        "right_kronecker_indices": list(st.right_kronecker),
        "observer": ca.precompensator.observer,
        "compensated_order": ca.order,
        "n": st.n, "m": st.m, "p": st.p,
    }


def design_agents(agents: Mapping[str, LinearSystem], target: Target, time: str,
                  target_structure: TargetStructure | None = None) -> dict[str, CompensatedAgent]:
    """Check every agent type and build its precompensator (raises on the first refusal)."""
    ts = target_structure or check_target(target, time)
    return {name: design_precompensator(sys_, target, time, name=name, target_structure=ts,
                                        structure=analyse(sys_, time))
            for name, sys_ in agents.items()}


@single_blas_thread
def design(scenario: Scenario, *, protocol: bool = True) -> Design:
    """Design a scenario: precompensators for all agent types, then (by default) the
    protocol gains and the exact delay certificate for ``scenario.tau_bar``, on one BLAS
    thread (blas.py: the matrices are tiny)."""
    ts = check_target(scenario.target, scenario.time)
    agents = design_agents(scenario.agents, scenario.target, scenario.time, ts)
    proto = None
    if protocol:
        from .protocol import design_protocol
        t, o = scenario.target, scenario.design
        proto = design_protocol(t.A, t.B, t.C, scenario.time, scenario.tau_bar,
                                rho=o.rho, eps=o.eps, F=o.F)
    return Design(time=scenario.time, tau_bar=scenario.tau_bar, target=scenario.target,
                  target_structure=ts, agents=agents, protocol=proto)


def format_report(d: Design) -> str:
    """The human-readable certificate printed by ``jaxsync design``."""
    lines = [f"target: n = {d.target.n}, p = {d.target.p}, uniform rank n_q = "
             f"{d.target_structure.n_q}; {d.time} time, tau_bar = {d.tau_bar}"]
    lines.append("agents:")
    for name, ca in d.agents.items():
        st = ca.structure
        zs = ", ".join(_fmt(z) for z in st.invariant_zeros) or "none"
        lines.append(
            f"  {name}: n = {st.n}, m = {st.m}; infinite-zero orders {list(st.infinite_zero_orders)}"
            f" (required rank {st.required_rank}); invariant zeros {zs}; right Kronecker "
            f"{list(st.right_kronecker) or 'none'}; precompensator order "
            f"{ca.precompensator.order}{' (with observer)' if ca.precompensator.observer else ''}")
    if d.protocol is not None:
        lines.extend(d.protocol.report_lines() if hasattr(d.protocol, "report_lines")
                     else _protocol_lines(d.protocol))
    return "\n".join(lines)


def _protocol_lines(p: Any) -> list[str]:
    unit = "steps" if p.time == "discrete" else ""
    rate = "spectral radius" if p.time == "discrete" else "rightmost real part"
    margin = "infinite" if p.delay_margin is None or not np.isfinite(p.delay_margin) \
        else f"{p.delay_margin:.6g} {unit}".strip()
    lines = [
        "protocol:",
        f"  rho = {p.rho:.6g}, eps = {p.eps:.6g} ({'automatic' if p.auto else 'given'})",
        f"  F = {np.array2string(np.asarray(p.F).ravel(), precision=4)}",
        f"  omega_max = {p.omega_max:.6g}",
        f"  delay margin = {margin} against tau_bar = {p.tau_bar}",
        f"  worst-case decay rate over [0, tau_bar] ({rate}) = {p.decay_rate:.6g}",
        f"  certified: {'yes' if p.certified else 'NO'}",
    ]
    for r in getattr(p, "reasons", ()):
        lines.append(f"    - {r}")
    return lines


def _fmt(z: complex) -> str:
    return f"{z.real:.6g}" if abs(z.imag) < 1e-9 else f"{z.real:.6g}{z.imag:+.6g}j"
