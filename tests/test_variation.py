"""Scenario and study keys for time-varying delays and switching graphs (docs/formats.md):
parsing into named values, the delay laws tau_at and delay_range, every refusal with its
message, and the one "not supported yet" refusal of simulate / study / tune."""

import copy
import math
import subprocess
import sys
import tomllib
import warnings
from importlib import resources

import numpy as np
import pytest

from jaxsync.errors import ScenarioError
from jaxsync.models import (
    CONSTANT,
    DelayVariation,
    GraphSchedule,
    check_simulable,
    delay_range,
    max_delay,
    scenario_from_dict,
    tau_at,
)


def _load(name):
    with resources.as_file(resources.files("jaxsync") / "scenarios" / name) as f:
        return tomllib.loads(f.read_text())


CASE2 = _load("paper_case2.toml")
STUDY = _load("paper_study.toml")
RING = CASE2["network"]["edges"]


def case2(**network):
    d = copy.deepcopy(CASE2)
    for k, v in network.items():
        if v is None:
            d["network"].pop(k, None)
        else:
            d["network"][k] = v
    return d


def discrete(**network):
    d = case2(**network)
    d["time"], d["tau_bar"] = "discrete", 3
    d["network"].setdefault("delays", [0, 1, 2, 3, 3])
    if d["network"].get("delays") == CASE2["network"]["delays"]:
        d["network"]["delays"] = [0, 1, 2, 3, 3]
    d["simulation"] = {"T": 100}
    d["target"]["A"] = [[1, 1, 0], [0, 1, 1], [0, 0, 1]]
    return d


def refused(data, *needles):
    with pytest.raises(ScenarioError) as exc:
        scenario_from_dict(data)
    msg = str(exc.value)
    assert "\n" not in msg
    for n in needles:
        assert n in msg, msg
    return msg


# ------------------------------------------------------------------------------ parsing

def test_sinusoid_parses_into_a_named_value_with_default_phases():
    sc = scenario_from_dict(case2(delay_variation={"kind": "sinusoid", "amplitude": 0.1,
                                                   "period": 4.0}))
    v = sc.network.variation
    assert v == DelayVariation("sinusoid", amplitude=0.1, period=4.0)
    assert v.rate_bound == pytest.approx(2 * math.pi * 0.1 / 4.0)
    d = sc.network.delays
    t = np.array([0.0, 0.7, 3.1])
    tau = tau_at(v, d, t)
    assert tau.shape == (3, 5)
    ph = 2 * math.pi * np.arange(5) / 5
    np.testing.assert_allclose(tau, d + 0.1 * np.sin(2 * math.pi * t[:, None] / 4.0 + ph),
                               rtol=0, atol=1e-15)
    assert max_delay(v, d) == pytest.approx(0.6)
    assert delay_range(v, d) == (pytest.approx(0.0), pytest.approx(0.6))
    # within a horizon shorter than a period, the exact extremes of the sines reached
    t_dense = np.linspace(0.0, 1.0, 100001)
    lo, hi = delay_range(v, d, horizon=1.0)
    assert lo == pytest.approx(tau_at(v, d, t_dense).min(), abs=1e-9)
    assert hi == pytest.approx(tau_at(v, d, t_dense).max(), abs=1e-9)
    # its model.json entry before the phases are written out (assemble writes them):
    # "phases": null, read back as the default phases
    entry = v.to_json()
    assert entry == {"kind": "sinusoid", "amplitude": 0.1, "period": 4.0, "phases": None}
    assert type(v).from_json(entry) == v


def test_sinusoid_phases_and_discrete_rounding():
    sc = scenario_from_dict(discrete(delay_variation={
        "kind": "sinusoid", "amplitude": 0.6, "period": 8, "phases": [0, 0, 0, 0, 1.0]},
        delays=[1, 1, 2, 3, 3]))
    v = sc.network.variation
    assert v.phases == (0.0, 0.0, 0.0, 0.0, 1.0)
    k = np.arange(16)
    tau = tau_at(v, sc.network.delays, k, discrete=True)
    raw = sc.network.delays + 0.6 * np.sin(2 * math.pi * k[:, None] / 8 + np.array(v.phases))
    np.testing.assert_array_equal(tau, np.floor(raw + 0.5))
    assert np.all(tau == np.round(tau)) and tau.min() >= 0
    assert delay_range(v, sc.network.delays, discrete=True, horizon=15) == \
        (tau.min(), tau.max())
    assert max_delay(v, sc.network.delays, discrete=True) == 4.0    # round(3 + 0.6)


def test_piecewise_parses_and_cycles_through_its_rows():
    rows = [[0.1, 0.2, 0.3, 0.4, 0.5], [0.5, 0.4, 0.3, 0.2, 0.1], [0.0] * 5]
    sc = scenario_from_dict(case2(delays=None, delay_variation={
        "kind": "piecewise", "period": 2.0, "delays": rows}))
    v = sc.network.variation
    assert v.kind == "piecewise" and v.period == 2.0 and v.delays == tuple(map(tuple, rows))
    assert v.rate_bound == math.inf
    np.testing.assert_array_equal(sc.network.delays, rows[0])    # the delays at t = 0
    t = np.array([0.0, 1.99, 2.0, 4.0, 0.01 * 599, 0.01 * 600, 7.5])   # k dt, rounded
    np.testing.assert_array_equal(tau_at(v, sc.network.delays, t),
                                  np.array(rows)[[0, 0, 1, 2, 2, 0, 0]])
    assert delay_range(v, sc.network.delays) == (0.0, 0.5)
    assert delay_range(v, sc.network.delays, horizon=1.0) == (0.1, 0.5)
    # given delays must be the first row
    scenario_from_dict(case2(delays=rows[0], delay_variation={
        "kind": "piecewise", "period": 2.0, "delays": rows}))
    refused(case2(delays=rows[1], delay_variation={"kind": "piecewise", "period": 2.0,
                                                   "delays": rows}),
            "first row", "leave delays out")


def test_constant_kind_is_no_variation():
    sc = scenario_from_dict(case2(delay_variation={"kind": "constant"}))
    assert sc.network.variation is None
    check_simulable(sc, "simulate")                    # nothing to refuse
    np.testing.assert_array_equal(tau_at(None, sc.network.delays, [0.0, 5.0])[1],
                                  sc.network.delays)


def test_graphs_parse_into_a_schedule():
    g2 = [[0, 1, 2.0], [1, 2, 1.0], [2, 3, 1.0], [3, 4, 1.0]]
    sc = scenario_from_dict(case2(edges=None, graphs=[RING, g2], switch_period=5.0))
    s = sc.network.schedule
    assert isinstance(s, GraphSchedule) and s.switch_period == 5.0 and len(s.graphs) == 2
    np.testing.assert_array_equal(s.graphs[1], np.array(g2, dtype=float))
    np.testing.assert_array_equal(sc.network.edges, s.graphs[0])
    np.testing.assert_array_equal(s.index_at([0.0, 4.99, 5.0, 9.99, 10.0, 0.01 * 1500]),
                                  [0, 0, 1, 1, 0, 1])
    np.testing.assert_array_equal(s.edges_at(7.0), s.graphs[1])


def test_graph_without_spanning_tree_is_allowed_in_graphs_with_a_warning():
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        sc = scenario_from_dict(case2(edges=None, graphs=[RING, [[0, 1, 1.0]]],
                                      switch_period=5.0))
    msgs = [str(w.message) for w in rec]
    assert len(msgs) == 1 and "graphs[1]" in msgs[0] and "no directed spanning tree" in msgs[0]
    assert "outside the theory" in msgs[0]
    assert len(sc.network.schedule.graphs) == 2


def test_each_graph_is_validated_like_edges():
    refused(case2(edges=None, graphs=[RING, [[0, 0, 1.0]]], switch_period=5.0),
            "graphs[1][0]", "self loop")
    refused(case2(edges=None, graphs=[RING, [[0, 7, 1.0]]], switch_period=5.0),
            "graphs[1][0] index i = 7 is out of range")
    refused(case2(edges=None, graphs=[RING, [[0, 1, -1.0]]], switch_period=5.0),
            "graphs[1][0] has weight -1.0 <= 0")
    refused(case2(edges=None, graphs=[[[0, 1]]], switch_period=5.0),
            "graphs[0][0] = [0, 1] is not [j, i, a_ij]")
    refused(case2(edges=None, graphs=[], switch_period=5.0), "graphs must be a non-empty list")
    # the messages for edges are those of before
    refused(case2(edges=[[0, 0, 1.0]]), "edges[0] = [0, 0, 1.0] is a self loop")


# ------------------------------------------------------------------------------ refusals

def test_refusals_one_line_each():
    sin = {"kind": "sinusoid", "amplitude": 0.2, "period": 4.0}
    refused(case2(delay_variation=sin), "agent 0's delay negative", "give amplitude <= 0.1")
    refused(discrete(delay_variation={"kind": "sinusoid", "amplitude": 0.6, "period": 8},
                     delays=[0, 1, 1, 1, 1]),
            "agent 0's delay negative", "rounds to -1", "give amplitude < 0.5")
    refused(case2(delay_variation={"kind": "sinusoid", "amplitude": 0.05, "period": 0.3}),
            "2 pi amplitude / period = 1.0472 >= 1", "t - tau(t)",
            "give amplitude < period / (2 pi)")
    refused(case2(graphs=[RING], switch_period=5.0), "has both edges and graphs")
    refused(case2(edges=None, graphs=[RING]), "has graphs but no switch_period")
    refused(case2(switch_period=5.0), "has switch_period but no graphs")
    refused(case2(delays=None, delay_variation={"kind": "piecewise", "period": 0.015,
                                                "delays": [[0.1] * 5]}),
            "period = 0.015 is not a whole number of steps dt = 0.01", "step grid")
    refused(case2(edges=None, graphs=[RING], switch_period=0.125),
            "switch_period = 0.125 is not a whole number of steps dt = 0.01")
    refused(discrete(edges=None, graphs=[RING], switch_period=2.5),
            "switch_period = 2.5 must be an integer in discrete time")
    refused(case2(delays=None, delay_variation={"kind": "piecewise", "period": 2.0,
                                                "delays": [[0.1] * 5, [0.1] * 4]}),
            "delays[1] has 4 entries for N = 5 agents", "one delay per agent")
    refused(case2(delays=None, delay_variation={"kind": "piecewise", "period": 2.0,
                                                "delays": [[0.1] * 4 + [-0.1]]}),
            "delays[0][4] = -0.1 must not be negative")
    refused(case2(delay_variation={"kind": "sinusoid", "amplitude": 0.05, "period": 4.0,
                                   "phases": [0.0, 1.0]}),
            "phases has 2 entries for N = 5 agents")
    refused(case2(delay_variation={"kind": "wobble"}), "kind = 'wobble', which is not known")
    refused(case2(delay_variation={"kind": "sinusoid", "period": 4.0}),
            "is missing amplitude")
    refused(case2(delay_variation={"kind": "sinusoid", "amplitude": 0.05, "period": 4.0,
                                   "delays": [[0.1] * 5]}),
            "unknown key 'delays'")
    refused(case2(delay_variation=3.0), "delay_variation = 3.0 is not a table")


# ------------------------------------------------------------------------------ study axes

def study(**axes):
    d = copy.deepcopy(STUDY)
    d["study"].update(axes)
    return d


def test_study_axes_parse_into_named_values():
    sc = scenario_from_dict(STUDY)
    assert sc.study.delay_variation == (CONSTANT,) and sc.study.switch_period == (0.0,)
    check_simulable(sc, "study")
    dt = sc.study.dt
    sc = scenario_from_dict(study(
        delay_variation=[{"kind": "constant"},
                         {"kind": "sinusoid", "amplitude": 0.1, "period": 2.0}],
        switch_period=[0.0, 500 * dt, 100 * dt]))
    assert sc.study.delay_variation == (
        CONSTANT, DelayVariation("sinusoid", amplitude=0.1, period=2.0))
    assert sc.study.switch_period == (0.0, 500 * dt, 100 * dt)
    sc = scenario_from_dict(study(switch_period=1.0,
                                  delay_variation={"kind": "sinusoid", "amplitude": 0.1,
                                                   "period": 2.0}))
    assert sc.study.switch_period == (1.0,) and len(sc.study.delay_variation) == 1


def test_study_axis_refusals():
    sin = {"kind": "sinusoid", "amplitude": 0.1, "period": 2.0}
    refused(study(delay_variation=[sin, sin]), "delay_variation repeats")
    refused(study(switch_period=[0.0, 0.0]), "switch_period repeats")
    refused(study(switch_period=[-1.0]), "switch_period entry = -1.0 must not be negative")
    refused(study(switch_period=[0.015]), "switch_period entry = 0.015 is not a whole number")
    refused(study(delay_variation=[{"kind": "sinusoid", "amplitude": 0.5, "period": 2.0}]),
            "delay_variation[0]", ">= 1")
    refused(study(delay_variation=[dict(sin, phases=[0.0, 1.0])]), "a study's N varies")
    refused(study(delay_variation=[{"kind": "piecewise", "period": 1.0, "delays": [[0.1]]}]),
            "a study's N varies", "sinusoid")


# ------------------------------------------------------------------------------ not yet

@pytest.mark.parametrize("data,needle", [
    (case2(delay_variation={"kind": "sinusoid", "amplitude": 0.1, "period": 4.0}),
     '[network] delay_variation (kind = "sinusoid")'),
    (case2(edges=None, graphs=[RING], switch_period=5.0), "[network] graphs"),
    (study(delay_variation=[{"kind": "sinusoid", "amplitude": 0.1, "period": 2.0}]),
     "[study] delay_variation"),
    (study(switch_period=[0.0, 5.0]), "[study] switch_period"),
])
def test_the_tuner_refuses_them_and_simulate_and_study_run_them(data, needle):
    sc = scenario_from_dict(data)
    for cmd in ("tune", "run_tuning"):
        with pytest.raises(ScenarioError) as exc:
            check_simulable(sc, cmd)
        msg = str(exc.value)
        assert needle in msg and f"not supported by {cmd} yet" in msg and "\n" not in msg
    for cmd in ("simulate", "study", "run_study"):
        check_simulable(sc, cmd)


def test_the_tuning_api_refuses_before_it_simulates(tmp_path):
    """run_tuning refuses a study with these axes as the CLI does, before any output."""
    from jaxsync.tune import run_tuning
    sw = scenario_from_dict(study(switch_period=[0.0, 5.0]))
    with pytest.raises(ScenarioError, match="not supported by run_tuning yet"):
        run_tuning(sw, tmp_path / "t")
    assert not (tmp_path / "t").exists()


def _toml(data) -> str:
    """A minimal TOML writer for these scenarios (tables of scalars, lists, inline tables)."""
    def val(v):
        if isinstance(v, dict):
            return "{ " + ", ".join(f"{k} = {val(x)}" for k, x in v.items()) + " }"
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(val(x) for x in v) + "]"
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return f'"{v}"'
        return repr(v)

    lines = [f"{k} = {val(v)}" for k, v in data.items() if not isinstance(v, dict)]
    for k, v in data.items():
        if isinstance(v, dict):
            subs = {kk: vv for kk, vv in v.items() if isinstance(vv, dict)
                    and all(isinstance(x, dict) for x in vv.values())}
            if k == "agents":
                for name, tbl in v.items():
                    lines.append(f"[agents.{name}]")
                    lines += [f"{kk} = {val(vv)}" for kk, vv in tbl.items()]
                continue
            lines.append(f"[{k}]")
            lines += [f"{kk} = {val(vv)}" for kk, vv in v.items() if kk not in subs]
    return "\n".join(lines) + "\n"


NO_JAX = """
import sys
from jaxsync.cli import main
rc = main(sys.argv[1:])
assert not any(m == "jax" or m.startswith(("jax.", "jaxlib")) for m in sys.modules)
sys.exit(rc)
"""


@pytest.mark.parametrize("cmd,data", [
    ("tune", study(switch_period=[0.0, 5.0])),
    ("tune", study(delay_variation={"kind": "sinusoid", "amplitude": 0.1, "period": 2.0})),
])
def test_cli_refusal(tmp_path, cmd, data):
    f = tmp_path / "s.toml"
    f.write_text(_toml(data))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")      # a graph without a spanning tree warns
        assert scenario_from_dict(tomllib.loads(f.read_text())) is not None
    res = subprocess.run([sys.executable, "-c", NO_JAX, cmd, str(f), "--out",
                          str(tmp_path / "o")], capture_output=True, text=True, timeout=120)
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert (len(lines) == 1 and lines[0].startswith("error: ")
            and "not supported by" in lines[0])
    assert not (tmp_path / "o").exists()


def test_design_report_places_the_scenario_against_the_time_varying_certificate():
    from jaxsync.design.report import variation_lines
    from jaxsync.design.scenario_design import design
    sc = scenario_from_dict(case2(delay_variation={"kind": "sinusoid", "amplitude": 0.1,
                                                   "period": 4.0}))
    d = design(sc)
    lines = variation_lines(sc, d)
    assert len(lines) == 1 and "sinusoid delays in [0, 0.6]" in lines[0]
    assert "inside the time-varying certificate" in lines[0] and "0.743613" in lines[0]
    far = scenario_from_dict(case2(delays=[0.3, 0.3, 0.4, 0.5, 0.5], edges=None,
                                   graphs=[RING], switch_period=5.0,
                                   delay_variation={"kind": "sinusoid", "amplitude": 0.3,
                                                    "period": 4.0}))
    lines = variation_lines(far, d)
    assert "[0, 0.8]" in lines[0] and "OUTSIDE the time-varying certificate" in lines[0]
    assert "1 graph switching every 5" in lines[1] and "outside the certificates" in lines[1]
    assert variation_lines(scenario_from_dict(CASE2), d) == []
