"""Scenario loading and validation: every problem is one line naming file, key and fix."""

import tomllib
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

from jaxsync import ScenarioError, as_system, load_scenario, scenario_from_dict

from paper import AGENTS, AT, BT, CT, SMALL_SCENARIO

BASE = SMALL_SCENARIO


def load(text: str, tmp_path: Path):
    f = tmp_path / "scen.toml"
    f.write_text(text)
    return load_scenario(f)


def refused(text: str, tmp_path: Path) -> str:
    with pytest.raises(ScenarioError) as exc:
        load(text, tmp_path)
    msg = str(exc.value)
    assert "\n" not in msg and msg.startswith("scen.toml: ")
    return msg


def test_base_loads(tmp_path):
    s = load(BASE, tmp_path)
    assert s.network.N == 3 and s.simulation.dt == 0.01 and s.simulation.tol == 1e-3
    np.testing.assert_array_equal(s.network.edges, [[0, 1, 1.0], [1, 2, 1.0]])
    assert s.agents["a2"].full_state


@pytest.mark.parametrize("old,new,needles", [
    ('B = [[0], [0], [1]]\nC = [[1, 0, 0]]\n[network]',
     'B = [[0], [1]]\nC = [[1, 0, 0]]\n[network]',
     ["[agents.a2]", "B has 2 rows but A is 3x3"]),
    ('A = [[0, 1, 0], [0, 0, 1], [0, 0, 0]]', 'A = [[0, 1, 0], [0, 0, 1], [0, nan, 0]]',
     ["[agents.a2]", "non-finite"]),
    ('agents = ["a2", "a2", "a2"]', 'agents = ["a2", "a9", "a2"]',
     ["[network]", "agents[1] = 'a9' is not a defined agent type", "use one of a2"]),
    ('[[0, 1, 1.0], [1, 2, 1.0]]', '[[0, 1, 1.0], [1, 3, 1.0]]',
     ["[network]", "index i = 3 is out of range for N = 3", "0..2"]),
    ('[[0, 1, 1.0], [1, 2, 1.0]]', '[[0, 1, 1.0], [2, 2, 1.0]]', ["self loop"]),
    ('[[0, 1, 1.0], [1, 2, 1.0]]', '[[0, 1, 1.0], [1, 2, 0.0]]',
     ["weight 0.0 <= 0", "positive"]),
    ('[[0, 1, 1.0], [1, 2, 1.0]]', '[[0, 1, 1.0], [1, 2, -2]]', ["weight -2.0 <= 0"]),
    ('delays = [0.1, 0.2, 0.3]', 'delays = [0.1, -0.2, 0.3]',
     ["delays[1]", "must not be negative"]),
    ('delays = [0.1, 0.2, 0.3]', 'delays = [0.1, 0.2]', ["delays has 2 entries for N = 3"]),
    ('tau_bar = 0.6', 'tau_bar = -1', ["tau_bar", "must not be negative"]),
    ('tau_bar = 0.6', 'tau_bar_ = 0.6', ["unknown key 'tau_bar_'", "did you mean 'tau_bar'"]),
    ('[simulation]\nT = 10.0', '', ["has [network] but no [simulation]"]),
    ('time = "continuous"', 'time = "hybrid"', ["time = 'hybrid' is not known"]),
    ('C = [[1, 0, 0]]\n[agents.a2]', 'C = [[1, 0, 0], [0, 1, 0]]\n[agents.a2]',
     ["[agents.a2]", "has 1 outputs but the target has 2"]),
])
def test_bad_scenarios_refused(tmp_path, old, new, needles):
    assert old in BASE
    msg = refused(BASE.replace(old, new, 1), tmp_path)
    for n in needles:
        assert n in msg, msg


def test_missing_tables(tmp_path):
    assert "missing the table 'target'" in refused(
        BASE.split("[target]")[0] + "[agents.a2]" + BASE.split("[agents.a2]")[1], tmp_path)
    no_net = BASE.split("[network]")[0]
    assert "has neither [network] nor [study]" in refused(no_net, tmp_path)
    assert "missing the table 'agents'" in refused(
        BASE.split("[agents.a2]")[0] + "[network]" + BASE.split("[network]")[1], tmp_path)


DISCRETE = BASE.replace('time = "continuous"', 'time = "discrete"').replace(
    "tau_bar = 0.6", "tau_bar = 2").replace("delays = [0.1, 0.2, 0.3]", "delays = [0, 1, 2]") \
    .replace("T = 10.0", "T = 50")


def test_discrete_integers(tmp_path):
    s = load(DISCRETE, tmp_path)
    assert s.tau_bar == 2 and s.simulation.dt == 1.0
    assert "must be an integer in discrete time" in refused(
        DISCRETE.replace("tau_bar = 2", "tau_bar = 2.5"), tmp_path)
    assert "delays[1] = 1.5 must be an integer" in refused(
        DISCRETE.replace("delays = [0, 1, 2]", "delays = [0, 1.5, 2]"), tmp_path)
    assert "dt is given but time is discrete" in refused(
        DISCRETE.replace("T = 50", "T = 50\ndt = 0.1"), tmp_path)


def test_not_toml_and_missing_file(tmp_path):
    assert "is not valid TOML" in refused("time = = 3", tmp_path)
    with pytest.raises(ScenarioError, match="file not found"):
        load_scenario(tmp_path / "nope.toml")


def test_shipped_paper_scenarios_match_the_paper():
    files = resources.files("jaxsync") / "scenarios"
    for case, N, types in (("paper_case1.toml", 3, ["a1", "a2", "a3"]),
                           ("paper_case2.toml", 5, ["a1", "a2", "a3", "a2", "a3"])):
        with resources.as_file(files / case) as f:
            s = load_scenario(f)
        assert list(s.network.agents) == types and s.network.N == N
        np.testing.assert_allclose(s.network.delays, 0.1 * np.arange(1, N + 1))
        for k, (A, B, C) in AGENTS.items():
            np.testing.assert_array_equal(s.agents[k].A, A)
            np.testing.assert_array_equal(s.agents[k].B, B)
            np.testing.assert_array_equal(s.agents[k].C, C)
        np.testing.assert_array_equal(s.target.A, AT)
        np.testing.assert_array_equal(s.design.F, [[30], [30], [10]])
    with resources.as_file(files / "paper_case2.toml") as f:
        s = load_scenario(f)
    # ring a15 = a21 = a32 = a43 = a54 = 1 (1-based, i hears j) as 0-based [j, i, a]
    assert {(int(j), int(i)) for j, i, _ in s.network.edges} == {(4, 0), (0, 1), (1, 2),
                                                                 (2, 3), (3, 4)}


def test_as_system_forms():
    A, B, C = AGENTS["a2"]
    for model in ((A, B, C), {"A": A, "B": B, "C": C}, list((A, B, C))):
        s = as_system(model)
        np.testing.assert_array_equal(s.A, A)
        np.testing.assert_array_equal(s.Cm, np.eye(3))

    class FakeStateSpace:  # duck-typed like control.StateSpace
        def __init__(self, dt=0, D=0.0):
            self.A, self.B, self.C, self.D, self.dt = A, B, C, np.array([[D]]), dt

    np.testing.assert_array_equal(as_system(FakeStateSpace(), time="continuous").B, B)
    with pytest.raises(ScenarioError, match="nonzero feedthrough"):
        as_system(FakeStateSpace(D=1.0))
    with pytest.raises(ScenarioError, match="discrete-time StateSpace but the scenario is "
                                            "continuous"):
        as_system(FakeStateSpace(dt=0.1), time="continuous")
    with pytest.raises(ScenarioError, match="B has 2 rows but A is 3x3"):
        as_system((A, B[:2], C))


def test_scenario_from_dict_roundtrip(tmp_path):
    data = tomllib.loads(BASE)
    s = scenario_from_dict(data, source="mem")
    assert s.source == "mem" and s.tau_bar == 0.6
    np.testing.assert_array_equal(load(BASE, tmp_path).target.B, BT)
    np.testing.assert_array_equal(s.target.C, CT)
