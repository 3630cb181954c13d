"""The text ``jaxsync design`` prints: the design's report, what a scenario's varying delays
or switching graphs mean against the certificates, and :func:`distinct`, the number
formatting that shows two close numbers apart (the certificate's reasons and the
simulator's warnings use it)."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..models import Scenario
from ..models.time import check_time

__all__ = ["distinct", "format_report", "variation_lines"]


def distinct(a: float, b: float, digits: int = 6) -> tuple[str, str]:
    """a and b printed with at least ``digits`` significant digits and as many more (up
    to 17) as it takes to show that they differ."""
    for d in range(digits, 18):
        sa, sb = f"{a:.{d}g}", f"{b:.{d}g}"
        if sa != sb or a == b:
            return sa, sb
    return repr(float(a)), repr(float(b))


def format_report(d) -> str:
    """The human-readable certificate printed by ``jaxsync design`` for the
    :class:`~jaxsync.design.scenario_design.Design` ``d``."""
    lines = [f"target: n = {d.target.n}, p = {d.target.p}, uniform rank n_q = "
             f"{d.target_structure.n_q}; {d.time} time, tau_bar = {d.tau_bar}"]
    lines.append("agents:")
    for name, ca in d.agents.items():
        st = ca.structure
        zs = ", ".join(_fmt(z) for z in st.invariant_zeros) or "none"
        lines.append(
            f"  {name}: n = {st.n}, m = {st.m}; infinite-zero orders "
            f"{list(st.infinite_zero_orders)}"
            f" (required rank {st.required_rank}); invariant zeros {zs}; right Kronecker "
            f"{list(st.right_kronecker) or 'none'}; precompensator order "
            f"{ca.precompensator.order}"
            f"{' (with observer)' if ca.precompensator.observer else ''}")
    if d.protocol is not None:
        lines.extend(d.protocol.report_lines() if hasattr(d.protocol, "report_lines")
                     else _protocol_lines(d.protocol))
    if d.time_varying is not None:
        lines.extend(d.time_varying.report_lines())
    return "\n".join(lines)


def variation_lines(scenario: Scenario, d) -> list[str]:
    """What ``jaxsync design`` adds for a scenario whose delays vary in time or whose graph
    switches: where its delays go over [0, T] against the time-varying certificate, and
    that switching graphs are outside every certificate here."""
    from ..models import delay_range
    net, tv = scenario.network, d.time_varying
    if net is None or (net.variation is None and net.schedule is None):
        return []
    lines = []
    if net.variation is not None:
        v = net.variation
        horizon = scenario.simulation.T if scenario.simulation is not None else None
        lo, hi = delay_range(v, net.delays, discrete=scenario.discrete, horizon=horizon)
        rate = ("jumps" if v.rate_bound == float("inf")
                else f"|dtau/dt| up to {v.rate_bound:.6g}")
        if tv is None or tv.margin is None:
            verdict = "no time-varying certificate"
        elif hi <= tv.margin:
            verdict = (f"inside the time-varying certificate (any variation in "
                       f"[0, {tv.margin:.6g}])")
        else:
            verdict = (f"OUTSIDE the time-varying certificate (any variation in "
                       f"[0, {tv.margin:.6g}])")
        lines.append(f"scenario: {v.kind} delays in [{lo:.6g}, {hi:.6g}] over [0, T] "
                     f"({rate}): {verdict}")
    if net.schedule is not None:
        n = len(net.schedule.graphs)
        lines.append(f"scenario: {n} graph{'s' if n != 1 else ''} switching every "
                     f"{net.schedule.switch_period:g}: outside the certificates, which hold "
                     f"for a fixed graph")
    return lines


def _protocol_lines(p: Any) -> list[str]:
    discrete = check_time(p.time).discrete
    unit = "steps" if discrete else ""
    rate = "spectral radius" if discrete else "rightmost real part"
    margin = "infinite" if p.delay_margin is None or not np.isfinite(p.delay_margin) \
        else f"{p.delay_margin:.6g} {unit}".strip()
    if getattr(p, "margin_is_lower_bound", False):
        margin = f"at least {margin} (stable at every delay tested, up to there)"
    lines = [
        "protocol:",
        f"  rho = {p.rho:.6g}, eps = {p.eps:.6g} ({'automatic' if p.auto else 'given'})",
        f"  F = {np.array2string(np.asarray(p.F).ravel(), precision=4)}",
        f"  omega_max = {p.omega_max:.6g}",
        f"  delay margin = {margin} against tau_bar = {p.tau_bar}",
        f"  worst-case decay rate over [0, tau_bar] ({rate}) = {p.decay_rate:.6g}",
        f"  certified: {'yes' if p.certified else 'NO'} (needs the worst-case rate "
        f"{'below 1 - ' if discrete else 'below -'}{p.rate_tolerance:.1e}, "
        f"the certificate's resolution)",
    ]
    for r in getattr(p, "reasons", ()):
        lines.append(f"    - {r}")
    if getattr(p, "search_note", ""):
        lines.append(f"  note: {p.search_note}")
    return lines


def _fmt(z: complex) -> str:
    return f"{z.real:.6g}" if abs(z.imag) < 1e-9 else f"{z.real:.6g}{z.imag:+.6g}j"
