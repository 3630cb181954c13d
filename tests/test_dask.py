"""Studies on a dask.distributed cluster (jaxsync study --dask): the rows equal the
in-process study's, a worker killed mid-study loses and duplicates nothing, an interrupted
study resumes, with --shard, and the one-line refusals (no scheduler, no package)."""

import os
import signal
import socket
import sys
import time

import pytest
import jaxsync
import jaxsync.study.dask_runner as dask_runner
from jaxsync.cli import main
from jaxsync.study.dask_runner import connect
from jaxsync.study.sampling import shard_keys
from jaxsync.study.sampling import all_keys
from jaxsync.study.runner import run_study
from designs import shared_design
from test_shards import rows

#: run beside the modules sharing the tiny study's design and whole run (conftest.py)
pytestmark = pytest.mark.shares("tiny-study")


@pytest.fixture(scope="module")
def reference(tiny_whole):
    """The tiny study (12 samples, N = 4 and 6) run in this process (conftest)."""
    return tiny_whole.file, rows(tiny_whole.out), tiny_whole.out


@pytest.fixture(scope="module")
def cluster():
    """The LocalCluster of two worker processes that ``--dask local:2`` starts, shared by
    the tests (some reach it by its scheduler address, as they would a cluster started by
    'dask scheduler'): its workers compile the simulation once."""
    with connect("local:2") as client:
        yield client


def stores_calling(monkeypatch, hook):
    """Call ``hook(n)`` before the n-th finished task is stored (n = 1, 2, ...)."""
    real, n = dask_runner._store, [0]

    def store(con, future, bar):
        n[0] += 1
        hook(n[0])
        real(con, future, bar)

    monkeypatch.setattr(dask_runner, "_store", store)


def one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: "), err
    return err[0]


@pytest.mark.slow
def test_local_cluster_study_equals_the_in_process_study(reference, cluster, tmp_path):
    f, want, ref_dir = reference
    out = tmp_path / "o"
    assert len(cluster.nthreads()) == 2
    sc = jaxsync.load_scenario(f)
    run_study(sc, out, progress=False, dask=cluster, design=shared_design(sc))
    assert rows(out) == want and len(want[0]) == 12
    assert (out / "summary.json").read_text() == (ref_dir / "summary.json").read_text()


def test_local_k_workers_are_closed_on_leaving():
    with connect("local:1") as client:
        pids = list(client.run(os.getpid).values())
        assert len(pids) == 1 and pids[0] != os.getpid()
    t0 = time.time()
    while _alive(pids[0]) and time.time() - t0 < 10:
        time.sleep(0.1)
    assert not _alive(pids[0])


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


@pytest.mark.slow
def test_dask_with_shard_runs_that_shard(reference, cluster, tmp_path):
    f, (want, want_t), _ = reference
    sc = jaxsync.load_scenario(f)
    out = tmp_path / "s1"
    assert main(["study", str(f), "--out", str(out), "--dask", cluster.scheduler.address,
                 "--shard", "1/2", "--quiet"]) == 0
    keys = {(k.family, k.N, k.delay_scale, k.sample)
            for k in shard_keys(all_keys(sc.study), (1, 2))}
    got, got_t = rows(out)
    assert len(got) == len(keys) == 6
    assert got == [r for r in want if (r[0], r[1], r[4], r[2]) in keys]
    assert got_t == [t for t in want_t if (t[0], t[1], t[3], t[2]) in keys]


def test_an_interrupted_dask_study_resumes(reference, cluster, tmp_path, monkeypatch,
                                           capsys):
    f, want, _ = reference
    out = tmp_path / "o"

    def interrupt(n):
        if n == 3:
            raise KeyboardInterrupt

    stores_calling(monkeypatch, interrupt)
    args = ["study", str(f), "--out", str(out), "--dask", cluster.scheduler.address,
            "--quiet"]
    assert main(args) == 130
    assert "rerun the same command to resume" in one_error_line(capsys)
    partial = rows(out)[0]
    assert 0 < len(partial) < 12 and set(partial) <= set(want[0])
    monkeypatch.undo()
    assert main(args) == 0
    assert rows(out) == want


@pytest.mark.slow
def test_a_worker_killed_mid_study_loses_and_duplicates_nothing(reference, cluster,
                                                                tmp_path, monkeypatch):
    f, want, _ = reference
    pids = cluster.run(os.getpid)
    killed = []

    def kill_a_busy_worker(n):
        if n == 1:
            busy = {w: k for w, k in cluster.processing().items() if k}
            assert busy, "no worker was running a task"
            w = max(busy, key=lambda w: len(busy[w]))
            os.kill(pids[w], signal.SIGKILL)
            killed.append((w, busy[w]))

    stores_calling(monkeypatch, kill_a_busy_worker)
    # one sample per task, each made 0.3 s longer: 12 tasks, so both workers are running
    # one when the first result comes back
    cluster.run(_slow_batches, 0.3)
    try:
        sc = jaxsync.load_scenario(f)
        run_study(sc, tmp_path / "o", progress=False, batch_size=1, dask=cluster,
                  design=shared_design(sc))
    finally:
        cluster.run(_slow_batches, 0.0)
    assert killed and killed[0][1]
    got = rows(tmp_path / "o")
    assert got == want          # the store's primary key refuses a duplicate row
    t0 = time.time()            # the nanny starts a new worker in place of the killed one
    while len(cluster.nthreads()) < 2 and time.time() - t0 < 30:
        time.sleep(0.2)
    assert pids[killed[0][0]] not in cluster.run(os.getpid).values()


def _slow_batches(seconds: float) -> None:
    """In a worker: sleep ``seconds`` before simulating each batch (0: not slowed)."""
    import jaxsync.study.batches as batches
    real = getattr(batches.simulate_chunk, "real", batches.simulate_chunk)

    def slow(*args, **kwargs):
        time.sleep(seconds)
        return real(*args, **kwargs)

    slow.real = real
    batches.simulate_chunk = slow if seconds else real


def test_unreachable_scheduler_is_one_line_within_the_timeout(reference, tmp_path, capsys,
                                                               monkeypatch):
    """(with a timeout of 1 s instead of CONNECT_TIMEOUT's, which the message names)"""
    f = reference[0]
    monkeypatch.setattr(dask_runner, "CONNECT_TIMEOUT", 1.0)
    with socket.socket() as s:      # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    t0 = time.time()
    assert main(["study", str(f), "--out", str(tmp_path / "o"), "--dask",
                 f"tcp://127.0.0.1:{port}", "--quiet"]) == 2
    assert time.time() - t0 < 1.0 + 10
    err = one_error_line(capsys)
    assert "no dask scheduler answered" in err and "within 1 s" in err and "local:K" in err
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("bad", ["local:0", "local:x", "two words", "nohost",
                                 "http://127.0.0.1:8787", "https://host:8787", "udp://h:1"])
def test_bad_dask_address_is_refused(bad, reference, tmp_path, capsys):
    assert main(["study", str(reference[0]), "--out", str(tmp_path / "o"), "--dask", bad,
                 "--quiet"]) == 2
    err = one_error_line(capsys)
    assert "--dask" in err and "Traceback" not in err
    if "://" in bad:    # an unknown scheme names the accepted forms
        assert "tcp://HOST:PORT" in err and "local:K" in err
    assert not (tmp_path / "o").exists()


def test_missing_distributed_says_how_to_install_it(reference, tmp_path, monkeypatch,
                                                    capsys):
    monkeypatch.setitem(sys.modules, "distributed", None)     # import fails
    assert main(["study", str(reference[0]), "--out", str(tmp_path / "o"), "--dask",
                 "local:2", "--quiet"]) == 2
    assert "pip install 'jaxsync[dask]'" in one_error_line(capsys)
    assert not (tmp_path / "o").exists()
