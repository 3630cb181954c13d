"""Monte-Carlo studies: determinism, safe storage, resume after a kill, summary facts."""

import dataclasses
import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from importlib import resources
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pytest

import jaxsync
from jaxsync.study.sampling import all_keys, draw_network, sample_seed
from jaxsync.io.export import export_csv
from jaxsync.study.runner import run_study

from designs import shared_design

#: run beside the modules sharing the tiny study's design and whole run (conftest.py)
pytestmark = pytest.mark.shares("tiny-study")

SMALL = """
[study]
families = ["erdos_renyi", "star", "k_out"]
sizes = [4, 9]
samples = 6
delay_scale = [1.0, 2.5]
agent_types = ["a1", "a2", "a3"]
weights = [0.5, 1.5]
seed = 7
T = 60.0
dt = 0.02
tol = 1e-2
points = 31
batch_size = 4
"""


def small_study(tmp_path: Path) -> Path:
    text = resources.files("jaxsync").joinpath("scenarios/paper_study.toml").read_text()
    text = text[:text.index("[study]")] + SMALL
    f = tmp_path / "small.toml"
    f.write_text(text)
    return f


def table(db: Path):
    con = sqlite3.connect(db)
    rows = con.execute("SELECT * FROM samples ORDER BY family, N, delay_scale, "
                       "sample").fetchall()
    n_tr = con.execute("SELECT COUNT(*) FROM traces").fetchone()[0]
    con.close()
    return rows, n_tr


def test_sampling_is_deterministic_and_independent_of_order(tmp_path):
    s = jaxsync.load_scenario(small_study(tmp_path))
    keys = all_keys(s.study)
    assert len(keys) == 3 * 2 * 2 * 6
    a = [draw_network(s, k, sample_seed(s.study, k)) for k in keys]
    b = [draw_network(s, k, sample_seed(s.study, k)) for k in reversed(keys)][::-1]
    for n1, n2 in zip(a, b):
        assert n1.types == n2.types and n1.x0_seed == n2.x0_seed
        np.testing.assert_array_equal(n1.edges, n2.edges)
        np.testing.assert_array_equal(n1.delays, n2.delays)
        assert n1.variation is None and n1.schedule is None
    # delays lie in [0, scale * tau_bar]
    for k, net in zip(keys, a):
        assert net.delays.min() >= 0 and net.delays.max() <= k.delay_scale * s.tau_bar
    seeds = {sample_seed(s.study, k) for k in keys}
    assert len(seeds) == len(keys)


class SmallRun(NamedTuple):
    """The small study run uninterrupted by run_study in this process: its scenario,
    folder, summary and the status lines its progress meter was given."""

    scenario: jaxsync.Scenario
    out: Path
    summary: dict
    status: list


@pytest.fixture(scope="module")
def small_run(tmp_path_factory) -> SmallRun:
    tmp = tmp_path_factory.mktemp("small")
    s = jaxsync.load_scenario(small_study(tmp))
    status: list = []
    return SmallRun(s, tmp / "o", run_study(s, tmp / "o", progress=status.append), status)


def test_the_study_counts_its_samples_on_the_progress_meter(small_run):
    """One status line per stored batch: the samples done so far of all 72, rising by a
    batch (at most batch_size = 4 samples) each time, ending at 72."""
    lines = small_run.status
    assert lines and all(line.startswith("study: ") and "/72 samples, " in line
                         and " samples/s, ETA " in line for line in lines)
    done = [int(line.split()[1].split("/")[0]) for line in lines]
    steps = np.diff([0] + done)
    assert done[-1] == 72 and all(1 <= k <= 4 for k in steps)
    assert lines[-1].endswith("ETA 0 s")


def test_the_meter_shows_the_last_count_in_a_log():
    """In a log (no terminal) the study's meter is throttled, but the final count shows."""
    import io
    from jaxsync.progress import Progress
    from jaxsync.study.runner import _SampleCount
    log = io.StringIO()
    bar = _SampleCount(10, 2, Progress(every_log=3600.0, stream=log))
    for _ in range(8):
        bar.update(1)
    bar.close()
    shown = log.getvalue().splitlines()
    assert len(shown) == 2 and shown[0].startswith("study: 3/10 samples, ")
    assert shown[1].startswith("study: 10/10 samples, ") and shown[1].endswith("ETA 0 s")


@pytest.mark.slow
def test_resume_after_kill_equals_uninterrupted(small_run, tmp_path):
    """A study killed mid-way (SIGKILL after the first committed batches) and rerun by the
    command line gives the same table as the uninterrupted run: rows kept, none
    duplicated. (The command line on one CPU device, as this process: the same programs,
    the same bits; on two its rows differ from this process's in the last digits.)"""
    f = small_study(tmp_path)
    env = dict(os.environ, JAXSYNC_CPU_DEVICES="1")
    want, n_tr = table(small_run.out / "results.sqlite")
    assert len(want) == 72 and n_tr == 72
    part = tmp_path / "part"
    proc = subprocess.Popen([sys.executable, "-m", "jaxsync", "study", str(f), "--out",
                             str(part), "--quiet"], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, env=env)
    db = part / "results.sqlite"
    t0 = time.time()
    while time.time() - t0 < 300:
        if db.exists():
            try:
                n = sqlite3.connect(db).execute("SELECT COUNT(*) FROM samples").fetchone()[0]
            except sqlite3.OperationalError:
                n = 0
            if n >= 8:
                break
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    got_partial, _ = table(db)
    assert 8 <= len(got_partial) < 72, len(got_partial)
    r = subprocess.run([sys.executable, "-m", "jaxsync", "study", str(f), "--out", str(part),
                        "--quiet"], capture_output=True, text=True, timeout=600, env=env)
    assert r.returncode == 0, r.stderr
    got, n_tr = table(db)
    assert n_tr == 72
    assert got == want
    # a changed study file is refused rather than mixed into old results
    f.write_text(f.read_text().replace("seed = 7", "seed = 8"))
    r = subprocess.run([sys.executable, "-m", "jaxsync", "study", str(f), "--out", str(part),
                        "--quiet"], capture_output=True, text=True, timeout=600)
    assert r.returncode == 2 and "different study" in r.stderr


@pytest.mark.slow
def test_summary_and_plots(small_run, tmp_path):
    s, out, summary, _ = small_run
    rows, _ = table(out / "results.sqlite")
    groups = {(g["family"], g["N"], g["delay_scale"]): g for g in summary["groups"]}
    assert len(groups) == 12
    # success rate and median recomputed from the rows
    for (fam, N, sc), g in groups.items():
        mine = [r for r in rows if r[0] == fam and r[1] == N and r[4] == sc]
        assert g["samples"] == len(mine) == 6
        assert g["success_rate"] == pytest.approx(np.mean([r[9] for r in mine]))
        ts = [r[8] for r in mine if r[8] is not None]
        if ts:
            assert g["t_sync_median"] == pytest.approx(float(np.median(ts)))
    # at delay scale 1 (inside the certificate) every sample synchronises
    assert all(g["success_rate"] == 1.0 for g in summary["groups"] if g["delay_scale"] == 1.0)
    margin = s.tau_bar * summary["certified_delay_scale"]
    assert margin == pytest.approx(summary["delay_margin"])
    for name in ("summary.json", "sync_error.png", "t_sync_vs_N.png", "success_vs_delay.png",
                 "t_sync_hist.png"):
        assert (out / name).stat().st_size > 1000
    json.loads((out / "summary.json").read_text())
    csvp = export_csv(out)
    assert len(csvp.read_text().strip().splitlines()) == 73
    # the command line's plotter process draws the very same figures
    import sqlite3
    from jaxsync.io.plotter import Plotter
    from jaxsync.study.runner import write_summary
    (tmp_path / "o2").mkdir()
    con = sqlite3.connect(out / "results.sqlite")
    p = Plotter.start()
    answers, draw = [], p.draw
    p.draw = lambda *a: answers.append(draw(*a)) or answers[-1]
    try:
        write_summary(con, s, tmp_path / "o2", plotter=p)
    finally:
        con.close()
    assert answers == [True]          # drawn there, not here
    for name in ("summary.json", "sync_error.png", "t_sync_vs_N.png", "success_vs_delay.png",
                 "t_sync_hist.png"):
        assert (tmp_path / "o2" / name).read_bytes() == (out / name).read_bytes(), name


def test_unknown_family_refused(tmp_path):
    f = small_study(tmp_path)
    f.write_text(f.read_text().replace('"star"', '"starr"'))
    r = subprocess.run([sys.executable, "-m", "jaxsync", "study", str(f), "--out",
                        str(tmp_path / "x"), "--quiet"], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 2 and "starr" in r.stderr and "\n" not in r.stderr.strip()


def test_batch_plan_splits_evenly():
    from jaxsync.study.batches import batch_plan
    assert batch_plan(400, 500, None) == (4, 100)
    assert batch_plan(400, 5, None) == (1, 400)
    assert batch_plan(36, 9, 4) == (9, 4)
    assert batch_plan(37, 9, 4) == (10, 4)
    assert batch_plan(10, 9, 4) == (3, 4)          # 4 + 4 + 2, the last padded to 4
    for n, N, bs in ((1200, 50, None), (7, 3, 5), (1, 100, None)):
        b, size = batch_plan(n, N, bs)
        assert b * size >= n > (b - 1) * size and size <= (bs or 400)


@pytest.mark.slow
def test_every_batch_of_a_size_is_one_compiled_program_and_batching_changes_nothing(
        tmp_path, monkeypatch):
    """All batches of one N share a padded layout and sample count: after a size's first
    batch nothing is traced again; and the rows do not depend on how the samples were
    batched (36 samples per size: 9 x 4, and 6 x 6 where 7 were allowed, not 5 x 7 + 1)."""
    from jaxsync.sim import batch as sim_batch
    f = small_study(tmp_path)
    s = jaxsync.load_scenario(f)
    calls = []
    real = sim_batch.run_batch

    def counting(pk, *a, **kw):
        before = sim_batch.TRACE_COUNT["chunk"]
        r = real(pk, *a, **kw)
        calls.append((max(pk.n_agents), sim_batch.TRACE_COUNT["chunk"] - before))
        return r

    monkeypatch.setattr(sim_batch, "run_batch", counting)   # batches imports it per batch
    for bs in (4, 7):
        calls.clear()
        run_study(s, tmp_path / f"by{bs}", progress=False, batch_size=bs,
                  design=shared_design(s))
        assert len(calls) == 2 * (9 if bs == 4 else 6)
        for N in s.study.sizes:
            traced = [t for n, t in calls if n == N]
            assert sum(traced[1:]) == 0, (bs, N, traced)
    a, _ = table(tmp_path / "by4" / "results.sqlite")
    b, _ = table(tmp_path / "by7" / "results.sqlite")
    assert a == b and len(a) == 72


def test_a_study_without_the_new_axes_keeps_its_fingerprint():
    """The paper study's fingerprint is the one its stores carry since jaxsync 0.1.0
    (42e093806166bb8c), so those stores resume; a switch-period axis changes it."""
    from jaxsync.study.runner import study_fingerprint
    path = resources.files("jaxsync").joinpath("scenarios/paper_study.toml")
    with resources.as_file(path) as f:
        sc = jaxsync.load_scenario(f)
    assert study_fingerprint(sc) == "42e093806166bb8c"
    sw = dataclasses.replace(sc, study=dataclasses.replace(sc.study, switch_period=(0.0, 5.0)))
    assert study_fingerprint(sw) != "42e093806166bb8c"


def test_variation_and_switch_axes_sample_within_their_bounds(tmp_path):
    """A sinusoid's nominal delays lie in [a, scale tau_bar - a] (so tau_i(t) stays in
    [0, scale tau_bar]), its phases in [0, 2 pi); a switch period P draws ceil(T / P)
    graphs of the family, the first the fixed graph; the axes share the constant group's
    first graph, types and initial states (common random numbers)."""
    from jaxsync.models import tau_at
    from jaxsync.study.sampling import keys_from
    f = small_study(tmp_path)
    text = f.read_text().replace(
        "batch_size = 4\n", 'batch_size = 4\ndelay_variation = [{ kind = "constant" }, '
        '{ kind = "sinusoid", amplitude = 0.1, period = 2.0 }]\nswitch_period = [0.0, 7.5]\n')
    f.write_text(text)
    s = jaxsync.load_scenario(f)
    keys = keys_from(s.study, 0, 2)
    assert len(keys) == 3 * 2 * 2 * 2 * 2 * 2
    by = {}
    for k in keys:
        net = draw_network(s, k, sample_seed(s.study, k))
        by[(k.family, k.N, k.delay_scale, k.sample, k.variation, k.switch_period)] = net
        hi = k.delay_scale * s.tau_bar
        if k.variation.startswith("sinusoid"):
            assert net.variation.amplitude == 0.1 and len(net.variation.phases) == k.N
            assert np.all(net.delays >= 0.1) and np.all(net.delays <= hi - 0.1)
            tau = tau_at(net.variation, net.delays, np.linspace(0, 4, 401))
            assert tau.min() >= 0 and tau.max() <= hi + 1e-12
            assert all(0 <= p < 2 * np.pi for p in net.variation.phases)
        else:
            assert net.variation is None
        if k.switch_period:
            assert len(net.schedule.graphs) == 8            # ceil(60 / 7.5)
            np.testing.assert_array_equal(net.schedule.graphs[0], net.edges)
            assert not all(np.array_equal(g, net.edges) for g in net.schedule.graphs[1:])
        else:
            assert net.schedule is None
    for (fam, N, sc, k, v, sw), net in by.items():
        base = by[(fam, N, sc, k, "constant", 0.0)]
        assert net.types == base.types and net.x0_seed == base.x0_seed
        np.testing.assert_array_equal(net.edges, base.edges)


def test_a_store_without_the_axis_columns_is_extended_and_resumed(tmp_path):
    """A results.sqlite of the layout without the variation and switch_period columns
    gains them (with their defaults) when opened, and its rows count as done."""
    from jaxsync.study.store import done_keys, open_store
    db = tmp_path / "old.sqlite"
    con = sqlite3.connect(db)
    con.executescript("""
CREATE TABLE samples (family TEXT NOT NULL, N INTEGER NOT NULL, sample INTEGER NOT NULL,
    seed INTEGER NOT NULL, delay_scale REAL NOT NULL, max_delay REAL NOT NULL,
    sync_error_initial REAL, sync_error_final REAL, t_sync REAL,
    converged INTEGER NOT NULL, diverged INTEGER NOT NULL,
    PRIMARY KEY (family, N, delay_scale, sample));
CREATE TABLE traces (family TEXT NOT NULL, N INTEGER NOT NULL, sample INTEGER NOT NULL,
    delay_scale REAL NOT NULL, trace BLOB NOT NULL,
    PRIMARY KEY (family, N, delay_scale, sample));
CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
INSERT INTO meta VALUES ('fingerprint', 'f');
INSERT INTO samples VALUES ('ring', 4, 3, 11, 1.0, 0.5, 1.0, 1e-5, 7.0, 1, 0);
INSERT INTO traces VALUES ('ring', 4, 3, 1.0, x'0000803f');
""")
    con.commit()
    con.close()
    con = open_store(db, "f")
    assert done_keys(con) == {("ring", 4, 1.0, "constant", 0.0, 3)}
    cols = [r[1] for r in con.execute("PRAGMA table_info(traces)")]
    assert cols[-2:] == ["variation", "switch_period"]
    con.close()


@pytest.mark.parametrize("name, moving", [("paper_study.toml", False),
                                          ("paper_variation_study.toml", True),
                                          ("paper_switch_study.toml", True)])
def test_the_study_memory_check_counts_moving_tables(monkeypatch, name, moving):
    """A study with moving delays or switching graphs is estimated with the kernel's
    per-call delay tables and wider history ring (memory.estimate's ``moving``)."""
    from types import SimpleNamespace

    from jaxsync.sim import memory
    from jaxsync.study import runner
    seen = []

    class Stop(Exception):
        pass

    def spy(*a, **kw):
        seen.append(kw["moving"])
        raise Stop                       # before check_fits: the argument is the test

    monkeypatch.setattr(memory, "estimate", spy)
    sc = jaxsync.load_scenario(resources.files("jaxsync") / "scenarios" / name)
    d = SimpleNamespace(agents={t: SimpleNamespace(order=6) for t in sc.study.agent_types},
                        target=SimpleNamespace(n=3, p=1))
    with pytest.raises(Stop):
        runner._check_memory(sc, d, 10, 1, 1.0)
    assert seen == [moving]
