"""No RuntimeWarning escapes a design or a simulation: the numerics that
overflow or divide on purpose (the discrete certificate's Newton steps and samples far
inside the unit circle) handle those values where they arise, so a user is shown nothing
to interpret.

Every scenario shipped in jaxsync/scenarios/ and bench/*.toml, the tests' discrete problem
(tests/paper.py) and a long discrete delay are designed with RuntimeWarning turned into an
error, as ``jaxsync design`` does it (the design, its report and its JSON); the paper's
Case 2 and the discrete problem are simulated the same way over a short horizon."""

import dataclasses
import math
import tomllib
import warnings
from pathlib import Path

import pytest

import jaxsync
from jaxsync.design.report import format_report, variation_lines
from jaxsync.design.scenario_design import design

from paper import DISCRETE_HEAD, DISCRETE_NETWORK, SMALL_SCENARIO

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = sorted(ROOT.glob("jaxsync/scenarios/*.toml")) + sorted(ROOT.glob("bench/*.toml"))

#: the tests' discrete problem on a network (as tests/test_sim.py simulates it)
DISCRETE = DISCRETE_HEAD + DISCRETE_NETWORK

#: a long discrete delay: a target rotating 0.004 rad a step, tau_bar = 300; its
#: certificate's Newton steps and margin tests go far inside the unit circle
_W = 0.004
ROTATION = f"""
time = "discrete"
tau_bar = 300
[target]
A = [[{math.cos(_W)!r}, {-math.sin(_W)!r}], [{math.sin(_W)!r}, {math.cos(_W)!r}]]
B = [[0], [1]]
C = [[1, 0]]
[agents.same]
A = [[{math.cos(_W)!r}, {-math.sin(_W)!r}], [{math.sin(_W)!r}, {math.cos(_W)!r}]]
B = [[0], [1]]
C = [[1, 0]]
[agents.double]
A = [[1, 1], [0, 1]]
B = [[0], [1]]
C = [[1, 0]]
[network]
agents = ["same", "double", "double"]
edges = [[2, 0, 1.0], [0, 1, 1.0], [1, 2, 1.0]]
delays = [0, 150, 300]
[simulation]
T = 1000
"""


def _scenario(name: str):
    if name == "tests:discrete":
        return jaxsync.scenario_from_dict(tomllib.loads(DISCRETE))
    if name == "tests:rotation":
        return jaxsync.scenario_from_dict(tomllib.loads(ROTATION))
    if name == "tests:small":
        return jaxsync.scenario_from_dict(tomllib.loads(SMALL_SCENARIO))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # a switching graph without a tree
        return jaxsync.load_scenario(ROOT / name)


NAMES = [str(p.relative_to(ROOT)) for p in SHIPPED] + ["tests:discrete", "tests:small",
                                                       "tests:rotation"]


def test_the_shipped_scenarios_are_all_here():
    """The list covers the package's scenarios and the benchmarks' (a file added there is
    checked too)."""
    names = {Path(n).name for n in NAMES}
    assert {"paper_case1.toml", "paper_case2.toml", "discrete_long.toml"} <= names
    assert len(SHIPPED) >= 10


@pytest.mark.slow
@pytest.mark.parametrize("name", NAMES)
def test_no_runtime_warning_escapes_a_design(name):
    s = _scenario(name)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        d = design(s)
        assert format_report(d)
        variation_lines(s, d)
        d.to_json()


@pytest.mark.slow
@pytest.mark.parametrize("name", ["jaxsync/scenarios/paper_case2.toml", "tests:discrete"])
def test_no_runtime_warning_escapes_a_simulation(name):
    s = _scenario(name)
    short = dataclasses.replace(s.simulation, T=60 if s.discrete else 20.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        res = jaxsync.simulate(dataclasses.replace(s, simulation=short))
    assert not res.diverged
