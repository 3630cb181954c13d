"""The whole design of a scenario, once, in NumPy/SciPy: structure and precompensator per
agent type (docs/math.md sections 3-4), then the collaborative protocol and its delay
certificate (docs/math.md sections 5-6). This is what ``jaxsync design`` prints and writes.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from ..models import LinearSystem, Scenario, Target, check_scenario
from ..models.time import Time, check_time
from .blas import single_blas_thread
from .precompensator import CompensatedAgent, design_precompensator
from .structure import TargetStructure, analyse, check_target, precheck_agent


@dataclass(frozen=True, eq=False)
class Design:
    """Everything computed by :func:`design`."""

    time: Time
    tau_bar: float
    target: Target
    target_structure: TargetStructure
    agents: Mapping[str, CompensatedAgent]
    protocol: Any = None    # jaxsync.design.protocol.ProtocolDesign, or None if not asked
    #: jaxsync.design.time_varying.TimeVaryingCertificate of the protocol's loop (a
    #: sufficient condition for delays varying in time), None without a protocol
    time_varying: Any = None

    def to_control(self) -> "ControlSystems":
        """The compensated agents and the protocol as python-control ``StateSpace`` systems
        (``dt = 0`` in continuous time, ``True`` in discrete time)."""
        import control
        dt = check_time(self.time).dt
        agents = {name: control.ss(ca.A, ca.B, ca.C, np.zeros((ca.C.shape[0], ca.B.shape[1])),
                                   dt)
                  for name, ca in self.agents.items()}
        pr = None if self.protocol is None else protocol_statespace(
            self.target, np.asarray(self.protocol.F, float),
            np.asarray(self.protocol.K, float), self.time)
        return ControlSystems(agents=agents, protocol=pr)

    def to_json(self) -> dict:
        """The contract keys of ``jaxsync design --json`` (docs/formats.md)."""
        out: dict[str, Any] = {}
        if self.protocol is not None:
            out.update(self.protocol.to_json())
        if self.time_varying is not None:
            out.update(self.time_varying.to_json())
        out["time"] = self.time
        out["tau_bar"] = self.tau_bar
        out["n_q"] = self.target_structure.n_q
        out["agents"] = {name: agent_json(ca) for name, ca in self.agents.items()}
        return out


@dataclass(frozen=True)
class ControlSystems:
    """:meth:`Design.to_control`: ``agents[name]`` (input v, output y) and ``protocol``."""

    agents: Mapping[str, Any]
    protocol: Any


def protocol_statespace(target: Target, F: np.ndarray, K: np.ndarray, time):
    """Agent i's protocol (docs/math.md section 5, `pscp-con` / `pscp3`) as a python-control
    ``StateSpace`` with state (xhat_i, chi_i), inputs (zeta_i, zetahat_i1, zetahat_i2,
    v_i(t - tau_i)) and outputs (v_i, chi_i)::

        s xhat = (A - F C) xhat + F zeta + B zetahat2
        s chi  = A chi + B v_delayed + xhat - zetahat1          (continuous)
        chi+   = A chi + B v_delayed + A xhat - A zetahat1      (discrete)
        v      = -K chi
    """
    import control
    time = check_time(time)
    A, B, C = target.A, target.B, target.C
    n, p, m = A.shape[0], C.shape[0], B.shape[1]
    Z = np.zeros
    E = A if time.discrete else np.eye(n)
    Ap = np.block([[A - F @ C, Z((n, n))], [E, A]])
    Bp = np.block([[F, Z((n, n)), B, Z((n, m))], [Z((n, p)), -E, Z((n, m)), B]])
    Cp = np.block([[Z((m, n)), -K], [Z((n, n)), np.eye(n)]])
    Dp = Z((m + n, p + n + 2 * m))
    return control.ss(Ap, Bp, Cp, Dp, time.dt)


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


def design_agents(agents: Mapping[str, LinearSystem], target: Target, time: Time | str,
                  target_structure: TargetStructure | None = None, progress=None
                  ) -> dict[str, CompensatedAgent]:
    """Check every agent type and build its precompensator (raises on the first refusal;
    ``progress`` is told of a long structure test, structure.analyse)."""
    time = check_time(time)
    ts = target_structure or check_target(target, time)
    for name, sys_ in agents.items():        # the refusals that cost nothing, first
        precheck_agent(name, sys_, ts.n_q)
    return {name: design_precompensator(sys_, target, time, name=name, target_structure=ts,
                                        structure=analyse(sys_, time, name=name,
                                                          progress=progress))
            for name, sys_ in agents.items()}


@single_blas_thread
def design(scenario: Scenario, *, protocol: bool = True, progress=None) -> Design:
    """Design a scenario: precompensators for all agent types, then (by default) the
    protocol gains and the exact delay certificate for ``scenario.tau_bar``, on one BLAS
    thread (blas.py: the matrices are tiny). ``progress`` (a callable taking a one-line
    status) is passed to the protocol design."""
    check_scenario(scenario, "design")
    time = check_time(scenario.time)
    ts = check_target(scenario.target, time)
    agents = design_agents(scenario.agents, scenario.target, time, ts, progress)
    proto = tv = None
    if protocol:
        from .protocol import design_protocol
        from .time_varying import certify_time_varying
        t, o = scenario.target, scenario.design
        proto = design_protocol(t.A, t.B, t.C, time, scenario.tau_bar,
                                rho=o.rho, eps=o.eps, F=o.F, progress=progress)
        tv = certify_time_varying(t.A, t.B, proto.K, time, proto.tau_bar,
                                  delay_margin=proto.delay_margin)
    return Design(time=time, tau_bar=scenario.tau_bar, target=scenario.target,
                  target_structure=ts, agents=agents, protocol=proto, time_varying=tv)
