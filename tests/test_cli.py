"""``jaxsync design``: refusals exit 2 with one line on stderr; the JSON has the contract
keys. Run as a real subprocess (``python -m jaxsync``), as a user would."""

import json
import subprocess
import sys
from importlib import resources
from pathlib import Path

import pytest

HEAD = """
time = "{time}"
tau_bar = {tau_bar}
[target]
A = {At}
B = {Bt}
C = {Ct}
"""
PAPER_T = dict(At="[[0, 1, 0], [0, 0, 1], [0, -1, 0]]", Bt="[[0], [0], [1]]", Ct="[[1, 0, 0]]")
TAIL = """
[network]
agents = ["x", "x"]
edges = [[0, 1, 1.0]]
delays = [0.1, 0.2]
[simulation]
T = 10.0
"""


def scenario(tmp_path: Path, agent: str, time="continuous", tau_bar="0.6", **target) -> Path:
    t = dict(PAPER_T, **target)
    text = HEAD.format(time=time, tau_bar=tau_bar, **t) + "[agents.x]\n" + agent + TAIL
    if time == "discrete":
        text = (text.replace("delays = [0.1, 0.2]", "delays = [0, 1]")
                .replace("T = 10.0", "T = 10"))
    f = tmp_path / "s.toml"
    f.write_text(text)
    return f


@pytest.fixture(autouse=True)
def _own_cache(tmp_path_factory, monkeypatch):
    """The commands' caches (design, compiled programs) in a folder of the test session,
    never the user's."""
    monkeypatch.setenv("JAXSYNC_CACHE", str(tmp_path_factory.getbasetemp() / "jaxsync-cache"))


def run(*args):
    return subprocess.run([sys.executable, "-m", "jaxsync", *map(str, args)],
                          capture_output=True, text=True, timeout=120)


def assert_refused(res, *needles):
    assert res.returncode == 2, (res.returncode, res.stderr)
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), res.stderr
    assert "Traceback" not in res.stderr
    for n in needles:
        assert n in lines[0], lines[0]


REFUSALS = {
    # x1' = x1 + y, y' = u + x1: invariant zero at +1
    "rhp_zero": ("A = [[1, 1], [1, 0]]\nB = [[0], [1]]\nC = [[0, 1]]\n", {},
                 ["invariant zero", "[1]", "closed right half plane"]),
    # four integrators: infinite zero of order 4 > n_q = 3
    "rank": ("A = [[0,1,0,0],[0,0,1,0],[0,0,0,1],[0,0,0,0]]\nB = [[0],[0],[0],[1]]\n"
             "C = [[1,0,0,0]]\n", {}, ["needs rank 4", "n_q = 3"]),
    # x1' = x1 uncontrollable and unstable
    "stabilizable": ("A = [[1,0,0],[0,0,1],[0,0,0]]\nB = [[0],[0],[1]]\nC = [[1,1,0]]\n", {},
                     ["not stabilizable"]),
    # x1' = x1 + u invisible in y
    "detectable": ("A = [[1,0,0],[0,0,1],[0,0,0]]\nB = [[1],[0],[1]]\nC = [[0,1,0]]\n", {},
                   ["(C, A) is not detectable"]),
    "detectable_m": ("A = [[0,1,0],[0,0,1],[0,0,0]]\nB = [[0],[0],[1]]\nC = [[1,0,0]]\n"
                     "Cm = [[0,0,1]]\n", {}, ["(Cm, A) is not detectable"]),
    # two outputs from one input
    "right_invertible": ("A = [[0,1,0],[0,0,1],[0,0,0]]\nB = [[0],[0],[1]]\n"
                         "C = [[1,0,0],[0,1,0]]\n",
                         dict(At="[[0,1,0,0],[0,0,0,0],[0,0,0,1],[0,0,0,0]]",
                              Bt="[[0,0],[1,0],[0,0],[0,1]]", Ct="[[1,0,0,0],[0,0,1,0]]"),
                         ["not right-invertible", "normal rank 1 < p = 2"]),
}
GOOD_AGENT = "A = [[0,1,0],[0,0,1],[0,0,0]]\nB = [[0],[0],[1]]\nC = [[1,0,0]]\n"
TARGET_REFUSALS = {
    # two chains of lengths 2 and 1: C B = [[0, 0], [0, 1]] is nonzero but singular
    "uniform": (dict(At="[[0,1,0],[0,0,0],[0,0,0]]", Bt="[[0,0],[1,0],[0,1]]",
                     Ct="[[1,0,0],[0,0,1]]"), ["not of uniform rank"]),
    "zeros": (dict(At="[[0,1,0],[0,0,1],[0,0,0]]", Ct="[[1,1,0]]"),
              ["target has invariant zeros [-1]"]),
    "eigs": (dict(At="[[0,1,0],[0,0,1],[0,1,0]]"), ["target eigenvalues [1]",
                                                    "closed left half plane"]),
}


@pytest.mark.parametrize("case", sorted(REFUSALS))
def test_agent_refusals(tmp_path, case):
    agent, target, needles = REFUSALS[case]
    assert_refused(run("design", scenario(tmp_path, agent, **target)), *needles)


@pytest.mark.parametrize("case", sorted(TARGET_REFUSALS))
def test_target_refusals(tmp_path, case):
    target, needles = TARGET_REFUSALS[case]
    agent = GOOD_AGENT if case != "uniform" else \
        "A = [[0,1,0],[0,0,0],[0,0,0]]\nB = [[0,0],[1,0],[0,1]]\nC = [[1,0,0],[0,0,1]]\n"
    assert_refused(run("design", scenario(tmp_path, agent, **target)), *needles)


def test_discrete_zero_on_unit_circle_refused(tmp_path):
    # the paper's agent 3 has its zero at -1: on the unit circle
    agent = ("A = [[-1,0,0,-1,0],[0,0,1,1,0],[0,1,-1,1,0],[0,0,0,1,1],[-1,1,0,1,1]]\n"
             "B = [[0,0],[0,0],[0,1],[0,0],[1,0]]\nC = [[0,0,0,1,0]]\n")
    f = scenario(tmp_path, agent, time="discrete", tau_bar="2",
                 At="[[0,1,0],[0,0,1],[1,0,0]]")
    assert_refused(run("design", f), "invariant zero", "[-1]", "outside the open unit disc")


def test_bad_file_refused(tmp_path):
    assert_refused(run("design", tmp_path / "missing.toml"), "file not found")
    f = tmp_path / "bad.toml"
    f.write_text("time = 'continuous'\n")
    assert_refused(run("design", f), "bad.toml", "tau_bar")


def test_design_json_contract(tmp_path):
    with resources.as_file(resources.files("jaxsync") / "scenarios" / "paper_case2.toml") as f:
        out = tmp_path / "design.json"
        res = run("design", f, "--json", out)
    assert res.returncode == 0, res.stderr
    d = json.loads(out.read_text())
    for key in ("rho", "eps", "F", "delay_margin", "decay_rate", "tau_bar", "omega_max",
                "certified", "agents"):
        assert key in d
    assert d["tau_bar"] == 0.6 and d["omega_max"] == pytest.approx(1.0)
    assert d["F"] == [[30.0], [30.0], [10.0]]
    ag = d["agents"]
    assert ag["a1"]["infinite_zero_orders"] == [1] and ag["a1"]["invariant_zeros"] == []
    assert ag["a2"]["infinite_zero_orders"] == [3] and ag["a2"]["required_rank"] == 3
    assert ag["a3"]["invariant_zeros"] == [[pytest.approx(-1.0),
                                            pytest.approx(0.0, abs=1e-12)]]
    assert all(a["precompensator_order"] == 3 for a in ag.values())
    assert d["certified"] is True and d["delay_margin"] > 0.6
    assert "certified: yes" in res.stdout and "a3" in res.stdout
    # the sufficient certificate for time-varying delays, and the rate bound it assumes
    assert 0.6 < d["time_varying_margin"] < d["delay_margin"]
    assert "time_varying_rate_bound" in d and d["time_varying_rate_bound"] is None
    assert "time-varying delays" in res.stdout and "no bound on |dtau/dt|" in res.stdout
    assert f"{d['time_varying_margin']:.6g}" in res.stdout


def test_tune_needs_a_study_table():
    with resources.as_file(resources.files("jaxsync") / "scenarios" / "paper_case1.toml") as f:
        res = run("tune", f, "--out", "/nonexistent-never-written")
    assert_refused(res, "[study]")


def _devices(env_extra, code=None):
    import os
    env = {k: v for k, v in os.environ.items()
           if k not in ("XLA_FLAGS", "JAXSYNC_CPU_DEVICES")}
    env.update(env_extra)
    code = code or ("from jaxsync.cli import cpu_devices; assert cpu_devices() is None; "
                    "import jax; print(len(jax.devices('cpu')))")
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env=env, timeout=120)


@pytest.mark.slow
def test_cli_makes_one_cpu_device_per_core_unless_told():
    import os
    cores = (len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity")
             else os.cpu_count())
    assert _devices({}).stdout.strip() == str(cores)
    assert _devices({"JAXSYNC_CPU_DEVICES": "3"}).stdout.strip() == "3"
    assert _devices({"JAXSYNC_CPU_DEVICES": "1"}).stdout.strip() == "1"
    # an XLA_FLAGS count set by the user wins
    out = _devices({"JAXSYNC_CPU_DEVICES": "3",
                    "XLA_FLAGS": "--xla_force_host_platform_device_count=2"})
    assert out.stdout.strip() == "2"
    # a bad value: the command refuses with one line and exit status 2 (main() checks it)
    bad = _devices({"JAXSYNC_CPU_DEVICES": "many"},
                   code="import sys; from jaxsync.cli import main; sys.exit(main(['--help']))")
    assert bad.returncode == 2 and "JAXSYNC_CPU_DEVICES" in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1


NO_JAX = """
import sys
from jaxsync.cli import main
rc = main(sys.argv[1:])
assert not any(m == "jax" or m.startswith(("jax.", "jaxlib")) for m in sys.modules), \
    sorted(m for m in sys.modules if m.startswith("jax"))
for m in ("scipy.optimize", "scipy.linalg", "slycot", "jaxsync.sim.kernel"):
    print(m, "imported:", m in sys.modules)
sys.exit(rc)
"""


@pytest.mark.slow
def test_design_and_refusals_never_import_jax(tmp_path, monkeypatch):
    """``design`` and every command refusing its input finish without importing JAX or the
    kernel builder (a bad scenario, a study file to simulate, a scenario to study or tune,
    an unknown graph family, a folder to merge that holds no study, a network or a study
    batch too large for memory: refused before the simulator is loaded); a design read
    from the cache imports neither SciPy's linear algebra nor SLICOT."""
    monkeypatch.setenv("JAXSYNC_CACHE", str(tmp_path / "cache"))
    def run_no_jax(*args):
        return subprocess.run([sys.executable, "-c", NO_JAX, *map(str, args)],
                              capture_output=True, text=True, timeout=120)

    with resources.as_file(resources.files("jaxsync") / "scenarios" / "paper_case2.toml") as f:
        res = run_no_jax("design", f, "--no-cache")
        assert res.returncode == 0, res.stderr
        assert "scipy.optimize imported: False" in res.stdout   # its own minimisers
        assert "jaxsync.sim.kernel imported: False" in res.stdout   # nor the kernel builder
        res = run_no_jax("design", f)          # fills the design cache
        assert res.returncode == 0, res.stderr
        res = run_no_jax("design", f)          # reads it: no SciPy, no SLICOT
        assert res.returncode == 0 and "certified: yes" in res.stdout, res.stderr
        assert "scipy.linalg imported: False" in res.stdout
        assert "slycot imported: False" in res.stdout
    bad = tmp_path / "bad.toml"
    bad.write_text("time = 'continuous'\n")
    for cmd in ("simulate", "study", "tune"):
        assert_refused(run_no_jax(cmd, bad, "--out", tmp_path / "o"), "tau_bar")
    # a study of a graph family nobody draws; a tuning without a [study] table
    text = (resources.files("jaxsync") / "scenarios" / "paper_study.toml").read_text()
    typo = tmp_path / "typo.toml"
    typo.write_text(text.replace('families = ["', 'families = ["starr", "', 1))
    for cmd in ("study", "tune"):
        assert_refused(run_no_jax(cmd, typo, "--out", tmp_path / "o"), "['starr']")
    with resources.as_file(resources.files("jaxsync") / "scenarios" / "paper_case1.toml") as f:
        assert_refused(run_no_jax("tune", f, "--out", tmp_path / "o"), "no [study] table")
    # a study file to simulate; a merge of a folder that holds no study
    assert_refused(run_no_jax("simulate", typo, "--out", tmp_path / "o"),
                   "no [network]/[simulation]")
    (tmp_path / "empty").mkdir()
    assert_refused(run_no_jax("merge", tmp_path / "m", tmp_path / "empty"),
                   "is not a study folder")
    assert_refused(run_no_jax("simulate", tmp_path / "missing.toml", "--out", tmp_path / "o"),
                   "file not found")
    # a network and a study batch too large for memory: found after the design, which is
    # made (and the compilation cache turned on) first, still before JAX
    monkeypatch.setenv("JAXSYNC_MEMORY_LIMIT", "1e6")
    with resources.as_file(resources.files("jaxsync") / "scenarios" / "paper_case2.toml") as f:
        assert_refused(run_no_jax("simulate", f, "--out", tmp_path / "o"),
                       "N = 5 agents", "needs about")
    study = tmp_path / "study.toml"
    study.write_text(text)
    assert_refused(run_no_jax("study", study, "--out", tmp_path / "o"), "N = 5 agents",
                   "needs about")
    assert not (tmp_path / "o").exists()


def test_design_cache_gives_the_same_report_and_no_cache_skips_it(tmp_path, monkeypatch):
    cache = tmp_path / "cache"
    monkeypatch.setenv("JAXSYNC_CACHE", str(cache))
    with resources.as_file(resources.files("jaxsync") / "scenarios" / "paper_case2.toml") as f:
        fresh = run("design", f, "--no-cache", "--json", tmp_path / "a.json")
        assert fresh.returncode == 0, fresh.stderr
        assert not (cache / "design").exists()
        filled = run("design", f)
        assert len(list((cache / "design").glob("*.pkl"))) == 1
        hit = run("design", f, "--json", tmp_path / "b.json")
    assert fresh.stdout.splitlines()[:-1] == filled.stdout.splitlines() == \
        hit.stdout.splitlines()[:-1]       # the last line: "wrote ..."
    assert json.loads((tmp_path / "a.json").read_text()) == \
        json.loads((tmp_path / "b.json").read_text())


def test_export_choices_are_the_registry(capsys):
    """``--export`` of study and merge offers exactly the registered formats
    (jaxsync.io.export.EXPORTS); another name is refused by argparse (exit 2)."""
    from jaxsync.cli import build_parser
    from jaxsync.io.export import EXPORTS
    parser = build_parser()
    for cmd in (["study", "f.toml", "--out", "o"], ["merge", "o", "d"]):
        for name in EXPORTS:
            assert parser.parse_args(cmd + ["--export", name]).export == name
        with pytest.raises(SystemExit) as exc:
            parser.parse_args(cmd + ["--export", "xlsx"])
        assert exc.value.code == 2
        assert "invalid choice: 'xlsx'" in capsys.readouterr().err
    assert sorted(EXPORTS) == ["csv", "parquet"]
    assert {f.file for f in EXPORTS.values()} == {"samples.csv", "samples.parquet"}


@pytest.mark.parametrize("args", [["design", "GOOD", "--no-cache"],
                                  ["simulate", "GOOD", "--out", "OUT", "--no-plot"]])
def test_a_closed_stdout_pipe_ends_quietly(tmp_path, args):
    """``jaxsync ... | head -1``: the reader closes standard output before the command
    writes; the command ends with status 1 and no BrokenPipeError traceback."""
    f = scenario(tmp_path, GOOD_AGENT)
    args = [{"GOOD": str(f), "OUT": str(tmp_path / "o")}.get(a, a) for a in args]
    proc = subprocess.Popen([sys.executable, "-m", "jaxsync", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.close()         # before the child's first write: it starts in > 0.1 s
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=120) == 1, err
    assert "Traceback" not in err and "BrokenPipe" not in err, err
