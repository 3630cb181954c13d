"""Edges of the input space: files that are not text, entries that are not numbers, horizons
that are not whole steps, repeated study entries, model scales the numerics cannot hold,
and a fuzz over scenario dictionaries (everything either loads or is a ScenarioError)."""

import copy
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from jaxsync import ScenarioError, as_system, load_scenario, scenario_from_dict

from paper import SMALL_SCENARIO

BASE = SMALL_SCENARIO
BASE_DICT = tomllib.loads(BASE)

STUDY = BASE[:BASE.index("[network]")] + """
[study]
families = ["ring", "star"]
sizes = [4, 6]
samples = 2
delay_scale = [1.0]
T = 1.0
dt = 0.05
"""


def refused(text: str, tmp_path: Path, *needles: str) -> str:
    f = tmp_path / "scen.toml"
    f.write_text(text)
    with pytest.raises(ScenarioError) as exc:
        load_scenario(f)
    msg = str(exc.value)
    assert "\n" not in msg and msg.startswith("scen.toml: "), msg
    for n in needles:
        assert n in msg, msg
    return msg


# ----------------------------------------------------------------------------- files

def test_binary_and_latin1_files_are_refused_in_one_line(tmp_path):
    f = tmp_path / "scen.toml"
    f.write_bytes(BASE.replace('name = "t"', 'name = "caf\xe9"').encode("latin-1"))
    with pytest.raises(ScenarioError, match=r"scen.toml: is not UTF-8 text.*0xe9"):
        load_scenario(f)
    f.write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR")
    with pytest.raises(ScenarioError, match="not UTF-8 text"):
        load_scenario(f)
    with pytest.raises(ScenarioError, match="is a folder"):
        load_scenario(tmp_path)


# ----------------------------------------------------------------------------- entries

@pytest.mark.parametrize("row", ['["1", "0", "0"]', "[true, false, false]"])
def test_strings_and_booleans_are_not_matrix_entries(tmp_path, row):
    text = BASE.replace("[target]\nA = [[0, 1, 0], [0, 0, 1], [0, -1, 0]]\nB = [[0], [0], "
                        "[1]]\nC = [[1, 0, 0]]",
                        f"[target]\nA = [[0, 1, 0], [0, 0, 1], [0, -1, 0]]\nB = [[0], [0], "
                        f"[1]]\nC = [{row}]")
    refused(text, tmp_path, "[target]", "C is not a numeric matrix")


def test_complex_and_boolean_arrays_refused_by_as_system():
    A = np.array([[0, 1], [0, 0]], complex)
    A[0, 0] = 1j
    with pytest.raises(ScenarioError, match="A has complex entries"):
        as_system((A, [[0], [1]], [[1, 0]]))
    # complex with zero imaginary part is a real model
    s = as_system((np.array([[0, 1], [0, 0]], complex), [[0], [1]], [[1, 0]]))
    assert s.A.dtype == float
    with pytest.raises(ScenarioError, match="not a numeric matrix"):
        as_system((np.eye(2, dtype=bool), [[0], [1]], [[1, 0]]))


def test_entries_beyond_the_numerics_scale_are_refused_with_that_reason(tmp_path):
    text = BASE.replace("[agents.a2]\nA = [[0, 1, 0], [0, 0, 1], [0, 0, 0]]",
                        "[agents.a2]\nA = [[0, 1e300, 0], [0, 0, 1], [0, 0, 0]]")
    msg = refused(text, tmp_path, "[agents.a2]", "magnitude 1e+300", "rescale the model")
    assert "right-invertible" not in msg
    from jaxsync.models import MAX_ENTRY
    # the bound itself: squares of entries at the bound still fit in double precision
    assert math.isfinite(MAX_ENTRY ** 2)


# ----------------------------------------------------------------------------- horizon

def test_horizon_that_is_not_whole_steps_is_refused(tmp_path):
    text = BASE.replace("T = 10.0", "T = 1\ndt = 0.08")
    refused(text, tmp_path, "[simulation]", "T = 1 is not a whole number of steps dt = 0.08",
            "give T = 0.96 or 1.04")
    # a horizon that is whole steps to rounding (0.3 / 0.1 = 2.9999999999999996) loads
    f = tmp_path / "ok.toml"
    f.write_text(BASE.replace("T = 10.0", "T = 0.3\ndt = 0.1"))
    assert load_scenario(f).simulation.T == 0.3
    study = STUDY.replace("T = 1.0\ndt = 0.05", "T = 1.0\ndt = 0.3")
    refused(study, tmp_path, "[study]", "not a whole number of steps")


# ----------------------------------------------------------------------------- study

@pytest.mark.parametrize("old,new,needle", [
    ('families = ["ring", "star"]', 'families = ["ring", "star", "ring"]',
     "families repeats 'ring'"),
    ("sizes = [4, 6]", "sizes = [4, 6, 4]", "sizes repeats 4"),
    ("delay_scale = [1.0]", "delay_scale = [1.0, 1.0]", "delay_scale repeats 1.0"),
])
def test_repeated_study_entries_are_refused(tmp_path, old, new, needle):
    assert old in STUDY
    refused(STUDY.replace(old, new), tmp_path, "[study]", needle)


# ----------------------------------------------------------------------------- fuzz

_SCALARS = st.one_of(st.none(), st.booleans(), st.integers(-10, 10 ** 7),
                     st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=4),
                     st.just([]), st.just({}))
_MATRICES = st.one_of(
    _SCALARS,
    st.lists(_SCALARS, max_size=3),
    st.lists(st.lists(st.one_of(st.integers(-3, 3), st.floats(-1e300, 1e300), _SCALARS),
                      max_size=4), max_size=4))
# (path into the dict, strategy for the new value)
_PATHS = [("time",), ("tau_bar",), ("name",), ("target", "A"), ("target", "B"),
          ("target", "C"), ("agents", "a2", "A"), ("agents", "a2", "B"),
          ("agents", "a2", "C"), ("agents", "a2", "Cm"), ("network", "agents"),
          ("network", "edges"), ("network", "delays"), ("simulation", "T"),
          ("simulation", "dt"), ("simulation", "seed"), ("simulation", "tol"),
          ("simulation", "points"), ("simulation", "dtype"), ("design", "rho"),
          ("design", "F"), ("target",), ("agents",), ("network",), ("simulation",)]


@st.composite
def _mutated(draw):
    d = copy.deepcopy(BASE_DICT)
    for _ in range(draw(st.integers(1, 3))):
        path = draw(st.sampled_from(_PATHS))
        value = draw(_MATRICES if path[-1] in ("A", "B", "C", "Cm", "F", "edges", "delays",
                                                 "agents") else _SCALARS)
        node = d
        for key in path[:-1]:
            node = node.setdefault(key, {}) if isinstance(node, dict) else {}
        if isinstance(node, dict):
            if draw(st.booleans()) and path[-1] in node and len(path) > 1:
                del node[path[-1]]
            else:
                node[path[-1]] = value
    return d


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_mutated())
def test_fuzz_scenario_dicts_load_or_raise_scenario_error(d):
    try:
        s = scenario_from_dict(d, source="fuzz.toml")
    except ScenarioError as exc:
        msg = str(exc)
        assert msg.startswith("fuzz.toml: ") and "\n" not in msg, msg
        return
    assert s.network is not None and s.network.N >= 2
    # what loads was given as real numbers (not strings or booleans coerced by NumPy)
    for tbl in [d["target"], *d["agents"].values()]:
        for key in ("A", "B", "C", "Cm"):
            if tbl.get(key) is not None:      # Cm = None is the default (identity)
                flat = np.array(tbl[key], dtype=object).ravel()
                assert all(isinstance(v, (int, float)) and not isinstance(v, bool)
                           for v in flat), tbl[key]


def test_agent_type_that_is_not_a_name_is_refused(tmp_path):
    """A list where an agent type's name belongs (agents = [[...]]) is one ScenarioError,
    not a TypeError from looking up an unhashable name."""
    from importlib import resources
    text = resources.files("jaxsync").joinpath("scenarios/paper_case2.toml").read_text()
    data = tomllib.loads(text)
    data["network"]["agents"][1] = ["a1"]
    with pytest.raises(ScenarioError, match=r"agents\[1\].*not an agent type name"):
        scenario_from_dict(data, source="x.toml")
