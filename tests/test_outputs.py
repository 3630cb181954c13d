"""Output paths are checked before any work (exit 2, one line, nothing left behind), files
are written under temporary names and renamed into place, and the study store refuses a
corrupt database or a second writer. The commands run in-process (``cli.main``)."""

import json
import os
import sqlite3
import subprocess
import sys
import warnings
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

import jaxsync
import jaxsync.io.plots
from jaxsync import ScenarioError, load_scenario
from jaxsync.cli import main
from jaxsync.io.results import outputs_figure, save_simulation
from jaxsync.study.store import SCHEMA
from jaxsync.study.runner import run_study

from designs import shared_design

#: run beside the modules sharing Case 1's design and compiled programs (conftest.py)
pytestmark = pytest.mark.shares("paper-case-1")

SCEN = resources.files("jaxsync") / "scenarios"


def listing(root: Path) -> set:
    return {str(p.relative_to(root)) for p in root.rglob("*")}


def refused(capsys, argv, *needles):
    rc = main([str(a) for a in argv])
    err = capsys.readouterr().err
    assert rc == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert "Traceback" not in err
    for n in needles:
        assert n in lines[0], lines[0]
    return lines[0]


@pytest.fixture
def short_case1(tmp_path):
    text = (SCEN / "paper_case1.toml").read_text().replace("T = 100.0", "T = 1.0\npoints = 11")
    f = tmp_path / "short.toml"
    f.write_text(text)
    return f


@pytest.mark.parametrize("command", ["simulate", "study", "tune", "reproduce"])
def test_unwritable_out_refused_before_any_work(tmp_path, capsys, monkeypatch, command):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "afile").write_text("keep")
    scen = {"simulate": SCEN / "paper_case1.toml", "study": SCEN / "paper_study.toml",
            "tune": SCEN / "paper_tune.toml", "reproduce": None}[command]
    head = [command] + ([scen] if scen else [])
    before = listing(tmp_path)
    refused(capsys, head + ["--out", "afile"], "is an existing file")
    refused(capsys, head + ["--out", "/proc/x"], "cannot write in /proc")
    refused(capsys, head + ["--out", "/dev/null/x"], "/dev/null is a file")
    refused(capsys, head + ["--out", ""], "--out is empty")
    assert listing(tmp_path) == before and (tmp_path / "afile").read_text() == "keep"


def test_result_file_that_is_a_folder_is_refused_before_simulating(tmp_path, capsys,
                                                                  short_case1):
    out = tmp_path / "out"
    (out / "model.json").mkdir(parents=True)
    refused(capsys, ["simulate", short_case1, "--out", out], "model.json is a folder")
    assert listing(out) == {"model.json"}


def test_design_json_checked_first(tmp_path, capsys):
    refused(capsys, ["design", SCEN / "paper_case1.toml", "--json", tmp_path],
            "is a folder; give a file name")
    refused(capsys,
            ["design", SCEN / "paper_case1.toml", "--json", tmp_path / "no" / "d.json"],
            "does not exist")
    assert listing(tmp_path) == set()


@pytest.mark.slow
def test_failed_save_leaves_the_previous_files(tmp_path, capsys, short_case1, monkeypatch):
    out = tmp_path / "out"
    assert main(["simulate", str(short_case1), "--out", str(out), "--quiet"]) == 0
    assert "t_sync" in capsys.readouterr().out
    before = {p: (out / p).read_bytes() for p in listing(out)}
    assert set(before) == {"result.json", "trajectories.npz", "model.json", "model.npz",
                           "outputs.png"}
    # the last file fails: none of the new ones replaces an old one, no temporary is left

    def boom(res, path):
        Path(path).write_bytes(b"half")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(jaxsync.io.plots, "plot_outputs", boom)
    s = load_scenario(short_case1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = jaxsync.simulate(s, points=5)
    with pytest.raises(OSError):
        save_simulation(res, out)
    assert {p: (out / p).read_bytes() for p in listing(out)} == before
    # a new folder that a failed save created is removed again
    with pytest.raises(OSError):
        save_simulation(res, tmp_path / "new" / "deeper")
    assert not (tmp_path / "new").exists()


def test_streamed_model_json_is_json_dumps(short_case1):
    import io
    import json
    s = load_scenario(short_case1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        d = shared_design(s)
    from jaxsync.sim.network import assemble
    m = assemble(d, s.network.agents, s.network.edges, s.network.delays, seed=2,
                 xhat0=np.full((3, 3), 0.25))
    fh = io.StringIO()
    m.write_json(fh)
    assert fh.getvalue() == json.dumps(m.to_json()) + "\n"


# ----------------------------------------------------------------------------- study store

SMALL = """
[study]
families = ["ring"]
sizes = [4]
samples = 2
delay_scale = [1.0]
agent_types = ["a2"]
T = 2.0
dt = 0.02
points = 5
"""


@pytest.fixture
def small_study(tmp_path):
    text = (SCEN / "paper_study.toml").read_text()
    f = tmp_path / "small.toml"
    f.write_text(text[:text.index("[study]")] + SMALL)
    return f


def test_corrupt_or_truncated_store_is_refused(tmp_path, capsys, small_study):
    out = tmp_path / "out"
    out.mkdir()
    (out / "results.sqlite").write_bytes(b"this is not a database" * 100)
    refused(capsys, ["study", small_study, "--out", out, "--quiet"],
            "results.sqlite is not an intact jaxsync results database")
    # a real database cut in half
    db = tmp_path / "cut.sqlite"
    con = sqlite3.connect(db)
    con.executescript(SCHEMA)
    con.executemany("INSERT INTO traces (family, N, sample, delay_scale, trace) VALUES "
                    "(?,?,?,?,?)", [("ring", 4, k, 1.0, os.urandom(2000)) for k in range(200)])
    con.commit()
    con.close()
    raw = db.read_bytes()
    db.write_bytes(raw[:len(raw) // 2])
    from jaxsync.study.store import open_store
    with pytest.raises(ScenarioError, match="not an intact jaxsync results database"):
        open_store(db, "f")


def test_second_writer_is_refused_while_the_lock_is_held(tmp_path, capsys, small_study):
    out = tmp_path / "out"
    out.mkdir()
    s = load_scenario(small_study)
    from jaxsync.study.store import lock_store
    held = lock_store(out / "results.sqlite")      # as a first `jaxsync study` holds it
    try:
        refused(capsys, ["study", small_study, "--out", out, "--quiet"],
                "another jaxsync study process holds its lock")
        with pytest.raises(ScenarioError,
                           match="another jaxsync study process holds its lock"):
            run_study(s, out, progress=False)
    finally:
        held.close()
    assert listing(out) == {"results.sqlite"} and (out / "results.sqlite").stat().st_size == 0
    with pytest.raises(ScenarioError, match="batch size -3 is not a whole number >= 1"):
        run_study(s, tmp_path / "other", batch_size=-3, progress=False)
    assert not (tmp_path / "other").exists()


def test_bad_batch_size_refused_by_the_command(tmp_path, capsys, small_study):
    for bs in ("-3", "0"):
        refused(capsys, ["study", small_study, "--out", tmp_path / "o", "--batch-size", bs],
                f"--batch-size {bs}")
    assert not (tmp_path / "o").exists()


# ----------------------------------------------------------------------------- messages

def test_version(capsys):
    import tomllib
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    root = Path(__file__).resolve().parents[1]
    version = tomllib.loads((root / "pyproject.toml").read_text())["project"]["version"]
    assert capsys.readouterr().out.strip() == f"jaxsync {version}"


def test_uncertified_design_is_warned_about_once(tmp_path, capsys):
    text = (SCEN / "paper_case1.toml").read_text().replace(
        "F = [[30], [30], [10]]", "F = [[30], [30], [10]]\nrho = 50.0\neps = 0.5").replace(
        "T = 100.0", "T = 1.0\npoints = 5")
    f = tmp_path / "unc.toml"
    f.write_text(text)
    assert main(["simulate", str(f), "--out", str(tmp_path / "o"), "--quiet",
                 "--no-plot"]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert sum("certified" in line.lower() for line in err) == 1, err


def test_t_sync_at_the_last_output_point_is_not_confirmed(tmp_path, capsys):
    base = (SCEN / "paper_case1.toml").read_text().replace("T = 100.0",
                                                           "T = 20.0\npoints = 11")
    s = load_scenario(_write(tmp_path / "a.toml", base))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = jaxsync.simulate(s)
    ratio = r.sync_error / r.sync_error[0]
    assert ratio[-1] < ratio[:-1].min()       # the last point is the lowest so far
    tol = float(np.sqrt(ratio[-1] * ratio[:-1].min()))   # crossed only at the last point
    f = _write(tmp_path / "b.toml", base.replace("points = 11", f"points = 11\ntol = {tol!r}"))
    assert main(["simulate", str(f), "--out", str(tmp_path / "o"), "--quiet",
                 "--no-plot"]) == 0
    line = capsys.readouterr().out.splitlines()[0]
    # t_sync is on the step grid: after the output before the last (18), at most T
    printed = line.split("t_sync = ")[1].split(",")[0]
    t_sync = float(printed)
    assert 18.0 < t_sync <= 20.0 and "not confirmed" in line, line
    # the line shows result.json's t_sync to six digits, without the float's last-bit noise
    exact = json.loads((tmp_path / "o" / "result.json").read_text())["t_sync"]
    assert printed == f"{exact:.6g}" and abs(t_sync - exact) <= 1e-5 * exact
    # a tolerance crossed earlier is confirmed by the later points
    f = _write(tmp_path / "c.toml", base.replace("points = 11", "points = 11\ntol = 0.5"))
    assert main(["simulate", str(f), "--out", str(tmp_path / "o2"), "--quiet",
                 "--no-plot"]) == 0
    line = capsys.readouterr().out.splitlines()[0]
    assert line.endswith(", converged"), line


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def test_outputs_plot_is_titled_and_has_one_time_label(tmp_path, short_case1, monkeypatch):
    figs = []
    monkeypatch.setattr(jaxsync.io.plots, "save_figure",
                        lambda fig, path, dpi: figs.append(fig))
    s = load_scenario(short_case1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = jaxsync.simulate(s)
    jaxsync.io.plots.plot_outputs(outputs_figure(res), tmp_path / "x.png")
    top, bottom = figs[0].axes[:2]
    title = top.get_title()
    assert title.startswith("paper-case-1: N = 3, continuous time, delays up to 0.3"), title
    assert top.get_xlabel() == "" and bottom.get_xlabel() == "t"


# ----------------------------------------------------------------------------- memory

def test_simulation_that_does_not_fit_is_refused_before_work(tmp_path, capsys, short_case1,
                                                             monkeypatch):
    import jaxsync.sim.api as api
    from jaxsync.sim.memory import BASE_BYTES
    calls = []
    monkeypatch.setattr(api, "assemble", lambda *a, **k: calls.append(1))
    monkeypatch.setenv("JAXSYNC_MEMORY_LIMIT", str(BASE_BYTES / 2))
    refused(capsys, ["simulate", short_case1, "--out", tmp_path / "o"], "needs about",
            "is available", "record fewer output points", "--no-traces")
    assert not calls and not (tmp_path / "o").exists()


def test_study_size_that_does_not_fit_is_refused_at_once(tmp_path, capsys, small_study,
                                                         monkeypatch):
    f = tmp_path / "huge.toml"
    f.write_text(small_study.read_text().replace("sizes = [4]", "sizes = [10000000]"))
    monkeypatch.setenv("JAXSYNC_MEMORY_LIMIT", "16e9")
    msg = refused(capsys, ["study", f, "--out", tmp_path / "o"], "N = 10000000 agents",
                  "history ring")
    assert not (tmp_path / "o").exists(), msg
    # the estimate grows with the batch: a batch of 40 samples of N = 500 is refused under
    # a limit that one sample fits in
    from jaxsync.sim.memory import BASE_BYTES
    f.write_text(small_study.read_text().replace("sizes = [4]", "sizes = [500]")
                 .replace("samples = 2", "samples = 40"))
    monkeypatch.setenv("JAXSYNC_MEMORY_LIMIT", str(BASE_BYTES + 20e6))
    refused(capsys, ["study", f, "--out", tmp_path / "o", "--batch-size", "40"],
            "a smaller --batch-size (now 40)")
    assert not (tmp_path / "o").exists()


def test_export_of_a_corrupt_store_is_refused(tmp_path):
    (tmp_path / "results.sqlite").write_bytes(b"garbage" * 100)
    with pytest.raises(ScenarioError, match="not an intact jaxsync results database"):
        jaxsync.export_csv(tmp_path)
    assert listing(tmp_path) == {"results.sqlite"}


def test_no_traces_records_the_sync_error_only(tmp_path, capsys, short_case1):
    a, b = tmp_path / "a", tmp_path / "b"
    assert main(["simulate", str(short_case1), "--out", str(a), "--quiet", "--no-plot"]) == 0
    assert main(["simulate", str(short_case1), "--out", str(b), "--quiet", "--no-traces"]) == 0
    capsys.readouterr()
    with np.load(a / "trajectories.npz") as full, np.load(b / "trajectories.npz") as short:
        assert set(full.files) == {"t", "y", "sync_error"}
        assert set(short.files) == {"t", "sync_error"}
        np.testing.assert_allclose(short["sync_error"], full["sync_error"], rtol=1e-12)
    assert listing(b) == {"result.json", "trajectories.npz", "model.json", "model.npz"}


# ----------------------------------------------------------------------------- plotter

def _figure(N=4, K=301):
    from jaxsync.io.figure_data import OutputsFigure
    t = np.linspace(0.0, 30.0, K)
    y = (np.sin(t[:, None, None] + np.arange(N)[None, :, None])
         * np.exp(-0.05 * t)[:, None, None])
    return OutputsFigure(name="fig", N=N, time="continuous", max_delay=0.5,
                         types=tuple("ab"[i % 2] for i in range(N)), outcome="converged",
                         t_sync=12.5, t=t, y=y, sync_error=np.exp(-0.3 * t))


def test_plotter_draws_the_same_file_as_this_process(tmp_path):
    from jaxsync.io.plotter import Plotter
    f = _figure()
    jaxsync.io.plots.plot_outputs(f, tmp_path / "here.png")
    p = Plotter.start()
    assert p is not None
    assert p.draw("plot_outputs", f, tmp_path / "there.png")
    assert (tmp_path / "there.png").read_bytes() == (tmp_path / "here.png").read_bytes()
    p.close()


def test_plotter_that_cannot_draw_says_so(tmp_path):
    """A plotter that cannot draw (its process gone) answers False, so that the caller
    draws the figure itself (results.save_simulation); a closed plotter's process ends;
    an unknown function is refused."""
    from jaxsync.io.plotter import Plotter
    p = Plotter.start()
    p.proc.kill()
    p.proc.wait()
    assert p.draw("plot_outputs", _figure(), tmp_path / "x.png") is False
    assert not (tmp_path / "x.png").exists()
    q = Plotter.start()
    q.close()
    assert q.proc.poll() is not None
    r = Plotter.start()
    with pytest.raises(ValueError, match="plot_outputs"):
        r.draw("plot_tuning", None)
    r.close()


def test_figures_leave_pyplot_alone():
    """Writing figures neither switches the caller's matplotlib backend nor leaves pyplot
    figures open (a notebook that runs a study still shows its own figures)."""
    code = (
        "import matplotlib, numpy as np\n"
        "from jaxsync.io import plots\n"
        "import matplotlib.pyplot as plt\n"
        "plots.warm_up()\n"
        "print(matplotlib.get_backend(), len(plt.get_fignums()))\n")
    env = dict(os.environ, MPLBACKEND="svg")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                         text=True, check=True).stdout.split()
    assert out == ["svg", "0"]
