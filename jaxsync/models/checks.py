"""Command gating: what each command needs of a loaded scenario, refused in one line
before anything heavy (JAX, the design) is imported."""

from __future__ import annotations

from typing import Any

from ..errors import ScenarioError
from .network import Scenario, StudySpec


def check_scenario(scenario: Any, who: str) -> "Scenario":
    """``scenario`` if it is a loaded :class:`Scenario`, else a ScenarioError naming
    ``who``."""
    if not isinstance(scenario, Scenario):
        raise ScenarioError(f"{who}: got {type(scenario).__name__}, not a Scenario; load one "
                            f"with load_scenario(path) or scenario_from_dict(dict)")
    return scenario


def check_network(scenario: "Scenario", command: str) -> None:
    """One ScenarioError line where ``scenario`` has no ``[network]`` and ``[simulation]``
    to simulate (``command``: simulate), checked before JAX is imported."""
    if scenario.network is None or scenario.simulation is None:
        raise ScenarioError(f"{scenario.source}: has no [network]/[simulation]; {command} "
                            f"needs a scenario file (a [study] file goes to 'jaxsync study')")


def check_study(scenario: "Scenario", command: str) -> "StudySpec":
    """The ``[study]`` table that ``jaxsync study`` and ``tune`` (``command``: study,
    run_study, tune, run_tuning) sample from, or one ScenarioError line: the file has none,
    or it names graph families that are not registered in :mod:`jaxsync.graphs` (the
    closest registered name suggested). Checked by the command line before it imports
    JAX, and by run_study and run_tuning."""
    from ..graphs import FAMILIES, family_hint
    st = scenario.study
    if st is None:
        cmd = command.removeprefix("run_").replace("tuning", "tune")
        raise ScenarioError(f"{scenario.source}: has no [study] table; 'jaxsync {cmd}' needs "
                            "a study file (families, sizes, samples, delay_scale)")
    bad = [f for f in st.families if f not in FAMILIES]
    if bad:
        raise ScenarioError(f"{scenario.source}: [study] families {bad} are not known; "
                            f"{family_hint(bad[0])}")
    return st


def check_simulable(scenario: "Scenario", command: str) -> None:
    """Refuse, with one ScenarioError line, ``jaxsync tune`` (``command`` tune or
    run_tuning) of a scenario or study with time-varying delays or switching graphs
    (``[network] delay_variation``, ``graphs``/``switch_period``; ``[study]``
    delay_variation other than constant, a switch_period other than 0): the tuner's loss
    is built for constant delays on fixed graphs. ``simulate`` and ``study`` run them.
    The one place that refusal lives: every command calls it before it simulates."""
    if command not in ("tune", "run_tuning"):
        return
    used = []
    net, st = scenario.network, scenario.study
    if net is not None and net.variation is not None:
        used.append(f"[network] delay_variation (kind = \"{net.variation.kind}\")")
    if net is not None and net.schedule is not None:
        used.append("[network] graphs with switch_period")
    if st is not None and any(not v.constant for v in st.delay_variation):
        used.append("[study] delay_variation")
    if st is not None and any(p > 0 for p in st.switch_period):
        used.append("[study] switch_period")
    if used:
        raise ScenarioError(
            f"{scenario.source}: {' and '.join(used)} is not supported by {command} yet "
            f"(the tuner trains on constant delays and fixed graphs; jaxsync simulate and "
            f"study run them); remove it to {command} with constant delays and a fixed graph")



def check_design_matches(scenario: "Scenario", design: Any, who: str) -> None:
    """Refuse, with one ScenarioError line, a design (``jaxsync.design``'s Design, given
    to ``who``: simulate, run_study) that is not one of ``scenario``: another time domain,
    another target, or agent types the scenario's network or study uses that it lacks or
    has of other sizes (n states, m inputs, p outputs)."""
    fix = f"design this scenario (jaxsync.design(scenario)) or leave design out of {who}"
    if design.time != scenario.time:
        raise ScenarioError(f"{who}: the design is for {design.time} time but "
                            f"{scenario.source} is {scenario.time}; {fix}")
    t, dt = scenario.target, design.target
    if any(a.shape != b.shape or not (a == b).all()
           for a, b in ((t.A, dt.A), (t.B, dt.B), (t.C, dt.C))):
        raise ScenarioError(f"{who}: the design has another target than {scenario.source} "
                            f"(its [target] A, B, C differ); {fix}")
    used = (scenario.network.agents if scenario.network is not None
            else scenario.study.agent_types if scenario.study is not None else ())
    names = list(dict.fromkeys(used))
    missing = [n for n in names if n not in design.agents]
    if missing:
        lack = ", ".join(map(repr, missing))
        raise ScenarioError(f"{who}: the design has no agent type {lack}"
                            f" (it has {', '.join(map(repr, design.agents)) or 'none'}) that "
                            f"{scenario.source} uses; {fix}")
    for n in names:
        a, st = scenario.agents[n], design.agents[n].structure
        if (a.n, a.m, a.p) != (st.n, st.m, st.p):
            raise ScenarioError(f"{who}: the design's agent type '{n}' has (n, m, p) = "
                                f"{(st.n, st.m, st.p)} but {scenario.source}'s has "
                                f"{(a.n, a.m, a.p)}; {fix}")
