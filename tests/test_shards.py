"""Studies in shards (job arrays) and their merge, and the study's results as a pandas
DataFrame, a Parquet file and an xarray Dataset."""

import json
import sqlite3
from importlib import resources
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pytest

import jaxsync
from jaxsync.cli import main
from jaxsync.errors import JaxsyncError
from jaxsync.io.export import export_parquet, samples_frame, traces_dataset
from jaxsync.study.sampling import parse_shard, shard_keys
from jaxsync.study.shards import merge_studies
from jaxsync.study.sampling import all_keys
from jaxsync.study.runner import run_study
from jaxsync.study.store import store_shards

from designs import shared_design

#: run beside the modules sharing the tiny study's design and whole run (conftest.py)
pytestmark = pytest.mark.shares("tiny-study")

TINY = """
[study]
families = ["ring", "erdos_renyi"]
sizes = [4, 6]
samples = 3
delay_scale = [1.0]
agent_types = ["a1", "a2", "a3"]
weights = [0.5, 1.5]
seed = {seed}
T = 20.0
dt = 0.05
tol = 1e-2
points = 11
batch_size = 4
"""


def tiny_study(tmp_path: Path, seed: int = 3, name: str = "tiny.toml") -> Path:
    text = resources.files("jaxsync").joinpath("scenarios/paper_study.toml").read_text()
    f = tmp_path / name
    f.write_text(text[:text.index("[study]")] + TINY.format(seed=seed))
    return f


def rows(out: Path):
    con = sqlite3.connect(out / "results.sqlite")
    s = con.execute("SELECT * FROM samples ORDER BY family, N, delay_scale, sample").fetchall()
    t = con.execute("SELECT * FROM traces ORDER BY family, N, delay_scale, sample").fetchall()
    con.close()
    return s, t


class Studies(NamedTuple):
    """The tiny study whole (conftest.tiny_whole), its scenario and its three shards'
    folders."""

    whole: Path
    scenario: jaxsync.Scenario
    shards: list[Path]


@pytest.fixture(scope="module")
def studies(tiny_whole, tmp_path_factory) -> Studies:
    """The tiny study whole, and as three shards."""
    tmp = tmp_path_factory.mktemp("shards")
    sc = tiny_whole.scenario
    d = shared_design(sc)       # the design run_study would compute, once for all
    shards = [tmp / f"s{i}" for i in range(3)]
    for i, out in enumerate(shards):
        run_study(sc, out, progress=False, shard=(i, 3), design=d)
    return Studies(tiny_whole.out, sc, shards)


def test_shards_partition_the_keys():
    keys = list(range(23))
    parts = [shard_keys(keys, (i, 4)) for i in range(4)]
    assert sorted(sum(parts, [])) == keys
    assert [len(p) for p in parts] == [6, 6, 6, 5]
    assert shard_keys(keys, None) == keys


@pytest.mark.slow
def test_merged_shards_equal_the_whole_study(studies, tmp_path):
    whole, sc, (s0, s1, s2) = studies
    whole_s, whole_t = rows(whole)
    assert len(whole_s) == len(all_keys(sc.study)) == 12
    shard_rows = [rows(s)[0] for s in (s0, s1, s2)]
    assert sorted(len(r) for r in shard_rows) == [4, 4, 4]
    summary = merge_studies(tmp_path / "m", [s0, s1, s2])
    merged_s, merged_t = rows(tmp_path / "m")
    assert merged_s == whole_s and merged_t == whole_t
    assert (json.loads((tmp_path / "m" / "summary.json").read_text())
            == json.loads((whole / "summary.json").read_text()) == summary)
    assert main(["merge", str(tmp_path / "m2"), str(s2), str(s0), str(s1),
                 "--export", "parquet"]) == 0
    assert rows(tmp_path / "m2")[0] == whole_s
    # each shard's store records its (i, n); the same shard given twice is refused
    for i, s in enumerate((s0, s1, s2)):
        con = sqlite3.connect(s / "results.sqlite")
        assert store_shards(con) == ((i, 3),)
        con.close()
    with pytest.raises(JaxsyncError, match="is given twice; give each folder once"):
        merge_studies(tmp_path / "m3", [s0, s1, s2, s1])
    assert not (tmp_path / "m3").exists()


def test_merge_refuses_shards_of_different_studies(studies, tmp_path, capsys):
    s0 = studies.shards[0]
    other = jaxsync.load_scenario(tiny_study(tmp_path, seed=4, name="other.toml"))
    run_study(other, tmp_path / "o0", progress=False, shard=(0, 3),
              design=shared_design(other))
    with pytest.raises(JaxsyncError, match="different study"):
        merge_studies(tmp_path / "m", [s0, tmp_path / "o0"])
    assert main(["merge", str(tmp_path / "m"), str(s0), str(tmp_path / "o0")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: merge:") and "different study" in err[0]
    assert not (tmp_path / "m" / "results.sqlite").exists()


def test_merge_refuses_a_file_as_out(studies, tmp_path, capsys):
    out = tmp_path / "taken"
    out.write_text("not a folder\n")
    with pytest.raises(JaxsyncError, match="is a file; give a folder"):
        merge_studies(out, [studies.shards[0]])
    assert main(["merge", str(out), str(studies.shards[0])]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: merge:"), err
    assert "is a file; give a folder" in err[0]
    assert out.read_text() == "not a folder\n"


def test_merge_refuses_a_folder_that_is_not_a_study(studies, tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    assert main(["merge", str(tmp_path / "m"), str(studies.shards[0]),
                 str(tmp_path / "empty")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "is not a study folder" in err[0]


@pytest.mark.slow
def test_an_empty_shard_is_a_valid_result_and_merges(studies, tmp_path, capsys):
    """Shard 12 of 13 of the 12-sample study holds no sample: the command writes an empty
    store and summary (no figures, which would be blank) and exits 0, and the merge of all
    13 shards gives the unsharded study's rows and summary."""
    whole, sc, _ = studies
    f = tiny_study(tmp_path)
    empty = tmp_path / "s12"
    assert main(["study", str(f), "--out", str(empty), "--shard", "12/13", "--quiet"]) == 0
    assert "Traceback" not in capsys.readouterr().err
    assert rows(empty) == ([], [])
    summary = json.loads((empty / "summary.json").read_text())
    assert summary["groups"] == []
    assert not list(empty.glob("*.png"))
    d = shared_design(sc)
    shards = [tmp_path / f"s{i}" for i in range(12)]
    for i, out in enumerate(shards):
        run_study(sc, out, progress=False, shard=(i, 13), design=d)
    merged = merge_studies(tmp_path / "m", shards + [empty])
    assert rows(tmp_path / "m") == rows(whole)
    assert merged == json.loads((whole / "summary.json").read_text())


@pytest.mark.parametrize("bad", [(3, 2), (2, 2), (-1, 2), (0, 0), (1.0, 2), ("0", "2"),
                                 (True, 2), (0, 1, 2), 3, "0/2"])
def test_run_study_refuses_a_bad_shard(studies, bad, tmp_path):
    with pytest.raises(JaxsyncError, match="shard") as exc:
        run_study(studies.scenario, tmp_path / "o", progress=False, shard=bad,
                  design=shared_design(studies.scenario))
    assert "\n" not in str(exc.value)
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("bad", ["3/3", "x", "1/0", "-1/2", "1/2/3"])
def test_bad_shard_is_refused(bad, tmp_path, capsys):
    with pytest.raises(JaxsyncError):
        parse_shard(bad)
    f = tiny_study(tmp_path)
    assert main(["study", str(f), "--out", str(tmp_path / "o"), f"--shard={bad}",
                 "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: --shard")
    assert not (tmp_path / "o").exists()


def test_every_registered_export_writes_its_file(studies, tmp_path):
    """Each format of the registry writes its file from the store; CSV holds the samples
    table's rows in key order."""
    import csv
    import shutil
    from jaxsync.io.export import EXPORTS, export
    out = tmp_path / "copy"
    out.mkdir()
    shutil.copy(studies.whole / "results.sqlite", out / "results.sqlite")
    for name, fmt in EXPORTS.items():
        assert export(name, out) == out / fmt.file and (out / fmt.file).stat().st_size > 0
    s, _ = rows(out)
    with open(out / "samples.csv", newline="") as fh:
        got = list(csv.reader(fh))
    assert got[0][:4] == ["family", "N", "sample", "seed"] and len(got) == len(s) + 1
    assert [tuple(r[:4]) for r in got[1:]] == [(r[0], str(r[1]), str(r[2]), str(r[3]))
                                                for r in s]
    with pytest.raises(JaxsyncError, match="not known"):
        export("xlsx", out)


def test_a_missing_optional_package_is_one_error(studies, monkeypatch):
    """Without pandas (or pyarrow, xarray) an export says which extra installs it."""
    import sys
    from jaxsync.errors import MissingDependencyError
    for name in ("pandas", "pyarrow", "xarray"):
        monkeypatch.setitem(sys.modules, name, None)      # import now fails
    for fn in (samples_frame, export_parquet, traces_dataset):
        with pytest.raises(MissingDependencyError, match=r"jaxsync\[formats\]"):
            fn(studies.whole)


def test_dataframe_parquet_and_xarray(studies):
    import pandas as pd
    out, sc, _ = studies
    df = samples_frame(out)
    s, t = rows(out)
    assert len(df) == len(s) == 12
    assert list(df.columns) == ["family", "N", "sample", "seed", "delay_scale", "max_delay",
                                "sync_error_initial", "sync_error_final", "t_sync",
                                "converged", "diverged", "variation", "switch_period"]
    assert set(df["variation"]) == {"constant"} and set(df["switch_period"]) == {0.0}
    assert df["converged"].dtype == bool
    # the DataFrame holds the table's values
    for row, rec in zip(s, df.itertuples(index=False)):
        assert (rec.family, rec.N, rec.sample, rec.seed) == row[:4]
        assert rec.sync_error_initial == row[6]
        assert bool(rec.converged) == bool(row[9])
    path = export_parquet(out)
    back = pd.read_parquet(path)
    pd.testing.assert_frame_equal(back, df)
    ds = traces_dataset(out)
    assert ds["sync_error"].dims == ("sample", "t")
    assert ds["sync_error"].shape == (12, sc.study.points)
    np.testing.assert_allclose(ds["t"].values, np.linspace(0.0, sc.study.T, sc.study.points))
    first = np.frombuffer(t[0][4], np.float32)
    np.testing.assert_array_equal(ds["sync_error"].values[0], first)
    assert list(ds["family"].values[:1]) == [t[0][0]]
