"""Requests beyond reason refused at once with their estimate, long ones announced with an
ETA, the cheap structural refusals before the costly tests, and the one-line messages of
the study, design and command line (keys as arithmetic, shared histogram bins)."""

import subprocess
import sys
import time
import warnings
from importlib import resources
from pathlib import Path

import matplotlib.axes
import numpy as np
import pytest

import jaxsync
from jaxsync.cli import main
from jaxsync.errors import JaxsyncError, StructureError
from jaxsync.models import scenario_from_dict
from jaxsync.sim import memory
from jaxsync.study.keyspace import key_space
from jaxsync.study.sampling import all_keys, shard_keys

PAPER = resources.files("jaxsync").joinpath("scenarios")


def _text(name: str) -> str:
    return PAPER.joinpath(name).read_text()


def _file(tmp_path: Path, name: str, old: str, new: str) -> Path:
    text = _text(name)
    assert old in text
    f = tmp_path / f"{name.removesuffix('.toml')}_edited.toml"
    f.write_text(text.replace(old, new, 1))
    return f


def _cli(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "jaxsync", *args], capture_output=True,
                          text=True, timeout=timeout)


def _one_line_refusal(res: subprocess.CompletedProcess, *needles: str) -> str:
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), res.stderr
    for n in needles:
        assert n in lines[0], lines[0]
    return lines[0]


# ---------------------------------------------------------------- the work estimate

def test_work_is_samples_agents_and_steps_at_the_stated_rate():
    w = memory.work(10, 50, 80.0, 0.02, kernel=True)
    assert w.steps == pytest.approx(4000.0)
    assert w.agent_steps == pytest.approx(10 * 50 * 4000.0)
    assert w.seconds == pytest.approx(w.agent_steps / memory.RATE_KERNEL)
    j = memory.work(10, 50, 80.0, 0.02, kernel=False)
    assert j.seconds == pytest.approx(j.agent_steps / memory.RATE_JAX)
    s = memory.sizes_work(3, (5, 50), 10.0, 0.5, True, passes=2)
    assert s.agent_steps == pytest.approx(3 * 2 * (5 + 50) * 20.0)
    assert s.samples == 6


@pytest.mark.parametrize("seconds, words", [(40, "about 40 s"), (600, "about 10 min"),
                                            (5 * 3600, "about 5 h"),
                                            (40 * 86400, "about 40 days"),
                                            (3e4 * 365 * 86400, "about 3e4 years")])
def test_durations_in_words(seconds, words):
    assert memory.duration(seconds) == words


@pytest.mark.parametrize("samples", ["1000000000000", "123456789012345"])
def test_a_trillion_samples_are_refused_at_once_with_the_estimate(tmp_path, samples):
    f = _file(tmp_path, "paper_study.toml", "samples = 100", f"samples = {samples}")
    t0 = time.perf_counter()
    res = _cli("study", str(f), "--out", str(tmp_path / "o"))
    took = time.perf_counter() - t0
    line = _one_line_refusal(res, "agent-steps", "samples", "at a conservative rate",
                             "give fewer samples", "--shard")
    assert "years" in line
    assert took < 10.0           # a fresh interpreter's start-up included; the check: 2 s
    assert not (tmp_path / "o").exists()


def test_the_refusal_itself_takes_no_time_and_builds_no_keys(tmp_path):
    f = _file(tmp_path, "paper_study.toml", "samples = 100", "samples = 1000000000000")
    sc = jaxsync.load_scenario(f)
    t0 = time.perf_counter()
    with pytest.raises(JaxsyncError, match="agent-steps") as exc:
        jaxsync.run_study(sc, tmp_path / "o", progress=False)
    assert time.perf_counter() - t0 < 2.0
    assert "\n" not in str(exc.value)


@pytest.mark.parametrize("T", ["1e9", "3e7"])
def test_a_horizon_beyond_the_step_counter_is_refused(tmp_path, T):
    f = _file(tmp_path, "paper_case2.toml", "T = 100.0", f"T = {T}")
    t0 = time.perf_counter()
    res = _cli("simulate", str(f), "--out", str(tmp_path / "o"))
    assert time.perf_counter() - t0 < 10.0
    _one_line_refusal(res, "steps per run", "2,147,483,647", "shorter [simulation] T",
                      "larger dt")


def test_a_study_horizon_beyond_reason_is_refused(tmp_path):
    f = _file(tmp_path, "paper_study.toml", "T = 80.0", "T = 1e9")
    _one_line_refusal(_cli("study", str(f), "--out", str(tmp_path / "o")), "steps per run",
                      "shorter T")


def test_a_tune_beyond_reason_is_refused_before_its_design(tmp_path):
    f = _file(tmp_path, "paper_tune.toml", "samples = 3", "samples = 1000000")
    _one_line_refusal(_cli("tune", str(f), "--out", str(tmp_path / "o")), "tuning needs",
                      "agent-steps", "fewer samples")


def test_the_limit_can_be_raised_and_is_checked(monkeypatch):
    w = memory.work(1, 10, 1e6, 0.01, kernel=True)      # 1e9 agent-steps: 200 s
    monkeypatch.setenv("JAXSYNC_WORK_LIMIT", "100")
    with pytest.raises(JaxsyncError, match="beyond the limit of about 100 s"):
        memory.check_work(w, "x", "fix")
    monkeypatch.setenv("JAXSYNC_WORK_LIMIT", "1000")
    assert memory.check_work(w, "x", "fix") is w
    monkeypatch.setenv("JAXSYNC_WORK_LIMIT", "soon")
    with pytest.raises(JaxsyncError, match="JAXSYNC_WORK_LIMIT"):
        memory.check_work(w, "x", "fix")


@pytest.mark.slow
def test_a_long_simulation_starts_with_its_eta(monkeypatch):
    """The ETA line comes first, before the compile and the first chunk."""
    monkeypatch.setattr(memory, "LONG_WORK", 0.0)
    sc = jaxsync.load_scenario(PAPER.joinpath("paper_case1.toml"))
    lines = []
    jaxsync.simulate(sc, progress=lines.append, traces=False)
    assert lines[0].startswith("simulate: ETA about ") and "agent-steps" in lines[0]
    assert lines[1] == "simulate: compiling"
    with warnings.catch_warnings(record=True) as caught:      # no meter: a warning
        warnings.simplefilter("always")
        jaxsync.simulate(sc, traces=False)
    assert any("simulate: ETA" in str(w.message) for w in caught)


def test_long_work_names_the_samples_and_eta():
    w = memory.work(2000, 500, 80.0, 0.02, kernel=True)
    line = memory.long_work(w, "estimated")
    assert line.startswith("estimated: ETA about ") and "2,000 samples" in line
    assert memory.long_work(memory.work(1, 5, 1.0, 0.01, True), "x") is None


# ---------------------------------------------------------------- the keys as arithmetic

STUDY_AXES = [
    {},
    {"families": ("star", "erdos_renyi", "k_out"), "sizes": (4, 9, 7), "samples": 5,
     "delay_scale": (1.0, 0.5)},
    {"sizes": (3,), "samples": 1},
]


@pytest.mark.parametrize("axes", STUDY_AXES)
@pytest.mark.parametrize("shard", [None, (0, 1), (0, 4), (3, 4), (2, 7), (12, 13)])
def test_the_key_space_is_the_key_list(axes, shard):
    import dataclasses
    sc = jaxsync.load_scenario(PAPER.joinpath("paper_variation_study.toml"))
    st = dataclasses.replace(sc.study, **axes)
    keys = shard_keys(all_keys(st), shard)
    space = key_space(st, shard)
    assert len(space) == len(keys) and list(space) == keys
    assert [space[i] for i in range(-1, -len(keys) - 1, -1)] == keys[::-1]
    assert list(space[1::3]) == keys[1::3]
    # the runner's groups: (N, variation, switch period), in the order of first key
    combos = dict.fromkeys((k.N, k.variation, k.switch_period) for k in keys)
    want = [[k for k in keys if (k.N, k.variation, k.switch_period) == c] for c in combos]
    assert list(space.groups()) == [g for g in want if g]
    done = {(k.family, k.N, k.delay_scale, k.variation, k.switch_period, k.sample)
            for k in keys[::2]}
    left = [[k for k in g if (k.family, k.N, k.delay_scale, k.variation,
                              k.switch_period, k.sample) not in done] for g in want]
    assert list(space.groups(done)) == [g for g in left if g]
    assert all(c in space for c in done)
    others = key_space(st, None)
    assert sum(1 for k in others if k in space) == len(keys)


def test_a_trillion_keys_cost_nothing():
    import dataclasses
    sc = jaxsync.load_scenario(PAPER.joinpath("paper_study.toml"))
    st = dataclasses.replace(sc.study, samples=10 ** 12)
    space = key_space(st, (5, 1000))
    assert len(space) == 4 * 3 * 10 ** 12 // 1000
    k = space[-1]
    q = 5 + 1000 * (len(space) - 1)
    assert space.position((k.family, k.N, k.delay_scale, k.variation, k.switch_period,
                           k.sample)) == q
    assert space[0] in space and key_space(st, (6, 1000))[0] not in space


# ---------------------------------------------------------------- the structure

def _agent(A, B, C):
    return jaxsync.make_system(np.asarray(A, float), np.asarray(B, float),
                               np.asarray(C, float))


@pytest.mark.parametrize("n", [400, 1200])
def test_a_large_chain_of_integrators_is_refused_before_its_structure(n):
    """Relative degree n > n_q = 3: refused from C A^k B = 0 in milliseconds (AB08ND and n
    PBH tests of an n x (n + 1) matrix would come first otherwise)."""
    from jaxsync.design.structure import precheck_agent
    A = np.eye(n, k=1)
    B = np.zeros((n, 1))
    B[-1] = 1
    C = np.zeros((1, n))
    C[0, 0] = 1
    t0 = time.perf_counter()
    with pytest.raises(StructureError, match="needs rank above 3"):
        precheck_agent("big", _agent(A, B, C), 3)
    assert time.perf_counter() - t0 < 2.0
    # the full check gives the same verdict (with its exact order) on a small chain
    small = _agent(np.eye(5, k=1), np.eye(5)[:, -1:], np.eye(5)[:1])
    with pytest.raises(StructureError, match="needs rank 5"):
        jaxsync.design_precompensator(small, jaxsync.make_target(
            np.eye(3, k=1), np.eye(3)[:, -1:], np.eye(3)[:1]), "continuous", name="c")


def test_fewer_inputs_than_outputs_is_refused_before_the_structure():
    from jaxsync.design.structure import precheck_agent
    n = 800
    agent = _agent(-np.eye(n), np.eye(n)[:, :1], np.eye(n)[:2])
    with pytest.raises(StructureError, match="not right-invertible.*m = 1 inputs < p = 2"):
        precheck_agent("fat", agent, 1)


def test_a_relative_degree_within_n_q_passes_the_precheck():
    from jaxsync.design.structure import precheck_agent
    precheck_agent("a2", _agent(np.eye(3, k=1), np.eye(3)[:, -1:], np.eye(3)[:1]), 3)


def test_the_rank_refusal_comes_before_the_pbh_tests(monkeypatch):
    """An agent that is neither stabilizable nor of a low enough rank: the rank (read off
    AB08ND) is named, and no PBH test runs."""
    from jaxsync.design import structure
    calls = []
    monkeypatch.setattr(structure, "pbh_stabilizable", lambda *a: calls.append(a) or False)
    A = np.zeros((4, 4))
    A[0, 1] = A[1, 2] = 1.0
    A[3, 3] = 1.0                        # an unstable mode no input reaches
    agent = _agent(A, np.eye(4)[:, 2:3], np.eye(4)[:1])   # relative degree 3
    st = structure.analyse(agent)
    with pytest.raises(StructureError, match="needs rank 3"):
        structure.check_agent("x", st, 2, "continuous")
    # the unreachable mode is an input-decoupling zero at s = 1: named for what it is, from
    # a PBH test at that mode alone, not the full test over every unstable eigenvalue
    with pytest.raises(StructureError, match=r"\(A, B\) is not stabilizable"):
        structure.check_agent("x", st, 3, "continuous")
    assert calls == []


def test_the_pbh_test_tests_each_distinct_eigenvalue_once(monkeypatch):
    from jaxsync.design import structure
    n = 60
    A = np.zeros((n, n))                 # every eigenvalue exactly 0
    B = np.eye(n)[:, :1]
    sizes = []
    real = structure.svdvals
    monkeypatch.setattr(structure, "svdvals", lambda M: sizes.append(M.shape) or real(M))
    assert not structure.pbh_stabilizable(A, B, "continuous")
    assert sizes == [(n, n + 1)]
    assert structure.pbh_stabilizable(np.eye(n, k=1), np.eye(n)[:, -1:], "continuous")


def test_a_long_pbh_test_is_announced_with_what_runs(monkeypatch):
    from jaxsync.design import structure
    monkeypatch.setattr(structure, "_FLOPS", 10.0)
    lines = []
    agent = _agent(np.eye(6, k=1), np.eye(6)[:, -1:], np.eye(6)[:1])
    st = structure.analyse(agent, name="chain", progress=lines.append)
    assert st.stabilizable and st.detectable and st.detectable_measurement
    assert lines[0].startswith("design: agent 'chain' (n = 6 states): zeros")
    assert any("PBH test (A, B) stabilizable, 1 SVD of 6 x 7, about " in x for x in lines)
    assert any("PBH test (C, A) detectable, 1 SVD of 6 x 7" in x for x in lines)
    # the meter is not pickled with the structure (design cache, Dask workers)
    import pickle
    back = pickle.loads(pickle.dumps(st))
    assert back.progress is None and back.stabilizable


# ---------------------------------------------------------------- the API's refusals

def _case2(edit=None) -> dict:
    import tomllib
    data = tomllib.loads(_text("paper_case2.toml"))
    if edit is not None:
        edit(data)
    return data


def _rename(data):
    data["agents"] = {k.replace("a", "z"): v for k, v in data["agents"].items()}
    data["network"]["agents"] = [a.replace("a", "z") for a in data["network"]["agents"]]


def _bigger(data):
    first = sorted(data["agents"])[0]
    ag = data["agents"][first]
    n = len(ag["A"])
    ag["A"] = [row + [0] for row in ag["A"]] + [[0] * n + [-1]]
    ag["B"] = ag["B"] + [[0] * len(ag["B"][0])]
    ag["C"] = [row + [0] for row in ag["C"]]


def _slower_target(data):
    data["target"]["A"] = [[0, 1, 0], [0, 0, 1], [0, -4, 0]]


@pytest.mark.parametrize("edit, needle", [(_rename, "has no agent type"),
                                          (_bigger, "(n, m, p)"),
                                          (_slower_target, "another target")])
def test_a_design_of_another_scenario_is_refused_in_one_line(edit, needle):
    other = jaxsync.design(scenario_from_dict(_case2(edit)))
    sc = scenario_from_dict(_case2())
    with pytest.raises(JaxsyncError, match="simulate: the design") as exc:
        jaxsync.simulate(sc, design=other)
    msg = str(exc.value)
    assert needle in msg and "\n" not in msg and "leave design out" in msg, msg


def test_run_study_refuses_a_missing_folder_and_a_foreign_design(tmp_path):
    sc = jaxsync.load_scenario(PAPER.joinpath("paper_study.toml"))
    with pytest.raises(JaxsyncError, match="out = None is not a folder name"):
        jaxsync.run_study(sc, None)
    with pytest.raises(JaxsyncError, match="design is a str"):
        jaxsync.run_study(sc, tmp_path / "o", design="paper")


@pytest.mark.parametrize("kw, needle", [({"kernel_mode": "gpu"}, "kernel_mode='gpu'"),
                                        ({"kernel_mode": 3}, "kernel_mode=3"),
                                        ({"kernel_threads": 0}, "kernel_threads=0"),
                                        ({"kernel_threads": -2}, "kernel_threads=-2"),
                                        ({"kernel_threads": 1.5}, "kernel_threads=1.5"),
                                        ({"kernel_threads": True}, "kernel_threads=True")])
def test_run_batch_refuses_bad_kernel_arguments(kw, needle):
    from jaxsync.errors import ArgumentError
    from jaxsync.sim.batch import run_batch
    with pytest.raises(ArgumentError, match=needle.replace("(", r"\(")):
        run_batch(None, 1.0, **kw)


# ---------------------------------------------------------------- messages and figures

@pytest.mark.parametrize("shard", ["-1/2", "-3/-4", "-x"])
def test_a_negative_shard_reaches_the_shard_refusal(tmp_path, shard, capsys):
    f = PAPER.joinpath("paper_study.toml")
    assert main(["study", str(f), "--out", str(tmp_path / "o"), "--shard", shard]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: --shard ") and shard in err and "\n" not in err, err
    assert "expected one argument" not in err


def test_summary_numbers_are_formatted():
    from jaxsync.cli import _number
    assert _number(1.3471150038355137, "x") == "1.347"
    assert _number(None, "not measured") == "not measured"
    assert _number(2.5e-7, "x") == "2.5e-07"


def test_the_dt_warning_writes_a_huge_product_in_three_digits():
    from jaxsync.sim.api import _product
    assert _product(2.7412) == "2.74"
    assert _product(1e300 * 0.02) == "2e+298"


@pytest.mark.parametrize("entry, label", [
    ('{ kind = "constant" }', "repeats constant;"),
    ('{ kind = "sinusoid", amplitude = 0.05, period = 4.0 }', "sinusoid(amplitude=0.05")])
def test_a_repeated_delay_variation_is_named_by_its_label(tmp_path, entry, label):
    f = _file(tmp_path, "paper_variation_study.toml", 'delay_variation = [',
              f"delay_variation = [{entry}, ")
    with pytest.raises(JaxsyncError, match="delay_variation repeats") as exc:
        jaxsync.load_scenario(f)
    msg = str(exc.value)
    assert label in msg and "DelayVariation(" not in msg and "kind=" not in msg, msg


def _summary(groups, **extra):
    return {"groups": groups, "tau_bar": 0.6, "delay_margin": 0.7,
            "certified_delay_scale": 1.2, **extra}


def _group(fam, N, s, rate, ts=1.0):
    return {"family": fam, "N": N, "delay_scale": s, "samples": 10, "success_rate": rate,
            "t_sync_median": ts, "t_sync_q25": ts, "t_sync_q75": ts}


def test_the_histogram_shares_its_bins_over_families(tmp_path, monkeypatch):
    from jaxsync.io import plots
    seen = []
    real = matplotlib.axes.Axes.hist

    def hist(ax, x, bins=None, **kw):
        seen.append(np.asarray(bins, float))
        return real(ax, x, bins=bins, **kw)

    monkeypatch.setattr(matplotlib.axes.Axes, "hist", hist)
    t_sync = {"star": list(np.linspace(1, 2, 50)), "k_out": list(np.linspace(0, 40, 50))}
    plots.plot_study(_summary([_group("star", 5, 1.0, 1.0), _group("k_out", 5, 1.0, 1.0)]),
                     None, {}, t_sync, tmp_path)
    assert len(seen) == 2 and np.array_equal(seen[0], seen[1])
    assert seen[0][0] == 0.0 and seen[0][-1] == 40.0


def test_one_delay_scale_gives_each_family_its_own_marker_and_no_empty_legend(tmp_path):
    from jaxsync.io import plots
    groups = [_group(f, 5, 1.0, 1.0) for f in ("star", "k_out", "erdos_renyi")]
    drawn = []
    real = matplotlib.axes.Axes.plot

    def plot(ax, *a, **kw):
        drawn.append(kw)
        return real(ax, *a, **kw)

    with warnings.catch_warnings():
        warnings.simplefilter("error")      # "No artists with labels" would raise
        import unittest.mock as um
        with um.patch.object(matplotlib.axes.Axes, "plot", plot):
            plots.plot_study(_summary(groups), None, {}, {}, tmp_path)
        # no t_sync at all: the histogram and t_sync axes have nothing labelled
        plots.plot_study(_summary([dict(_group("star", 5, 1.0, 0.0), t_sync_median=None)],
                                  certified_delay_scale=None), None, {}, {}, tmp_path)
    marks = [kw.get("marker") for kw in drawn if kw.get("label") in ("star", "k_out",
                                                                     "erdos_renyi")]
    sizes = [kw.get("ms") for kw in drawn if kw.get("label") in ("star", "k_out",
                                                                 "erdos_renyi")]
    assert len(set(marks)) == 3 and len(set(sizes)) == 3


def test_dask_local_too_many_workers_for_memory_is_refused_at_once(monkeypatch):
    pytest.importorskip("distributed")
    from jaxsync.study import dask_runner
    monkeypatch.setenv("JAXSYNC_MEMORY_LIMIT", str(4 * memory.BASE_BYTES))
    with pytest.raises(JaxsyncError, match=r"local:64: 64 worker processes need .* K <= 4"):
        dask_runner.check_address("local:64")
    assert dask_runner.check_address("local:2") == 2
    line = dask_runner._starting(64)
    assert line.startswith("dask: starting 64 local worker processes on ")
    assert "more workers than cores" in line


def test_progress_lines_in_a_log_are_one_per_update():
    import io
    from jaxsync.progress import Progress
    buf = io.StringIO()
    p = Progress(stream=buf)
    for k in range(3):
        p(f"step {k}")
    p.close()
    assert buf.getvalue() == "step 0\nstep 1\nstep 2\n"


@pytest.mark.slow
def test_a_long_study_starts_with_its_eta_and_resumes_with_what_is_left(tmp_path,
                                                                        monkeypatch):
    from test_shards import tiny_study
    monkeypatch.setattr(memory, "LONG_WORK", 0.0)
    sc = jaxsync.load_scenario(tiny_study(tmp_path))
    lines = []
    jaxsync.run_study(sc, tmp_path / "o", progress=lines.append, shard=(0, 2))
    assert lines[0].startswith("study: 0/6 samples done: ETA about ")
    assert "6 samples, " in lines[0] and lines[-1].startswith("study: 6/6 samples")
    again = []                          # all done: nothing to announce
    jaxsync.run_study(sc, tmp_path / "o", progress=again.append, shard=(0, 2))
    assert not any("ETA about" in x and "done:" in x for x in again)
