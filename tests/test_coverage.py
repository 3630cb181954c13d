"""Which sets of study folders ``jaxsync merge`` accepts, what ``--partial`` writes, and
``jaxsync status``'s account of a study's shards.

The shards are carved from the tiny study run whole (conftest.tiny_whole, 12 samples):
each holds the whole study's rows at its shard's positions (i, i + n, ...), written
through the study store as a run of that shard writes them. test_shards checks that real
shard runs hold exactly these rows; here the merge's checks are tested on every shape of
set without running more studies.
"""

from __future__ import annotations

import json
import shutil
import sqlite3
from pathlib import Path

import pytest

from jaxsync.cli import main
from jaxsync.errors import JaxsyncError
from jaxsync.io.schema import SAMPLE_COLUMNS, TRACE_COLUMNS
from jaxsync.study.keyspace import key_space
from jaxsync.study.shards import merge_studies
from jaxsync.study.store import META_SHARDS, open_store, store_chunk, store_shards

pytestmark = pytest.mark.shares("tiny-study")


def _sample_key(row) -> tuple:      # (family, N, delay_scale, variation, switch, sample)
    return (row[0], int(row[1]), float(row[4]), row[11], float(row[12]), int(row[2]))


def _trace_key(row) -> tuple:
    return (row[0], int(row[1]), float(row[3]), row[5], float(row[6]), int(row[2]))


def carve(whole: Path, out: Path, shard, *, drop: int = 0, record: bool = True) -> Path:
    """A study folder holding the whole study's rows of ``shard`` ((i, n), None: all) but
    the last ``drop`` (an unfinished run), with the meta of a run of that shard; without
    ``record`` its store records no shards (as an older jaxsync's)."""
    src = sqlite3.connect(whole / "results.sqlite")
    meta = dict(src.execute("SELECT key, value FROM meta").fetchall())
    from jaxsync.models import scenario_from_dict
    st = scenario_from_dict(json.loads(meta["scenario"])).study
    want = [(k.family, int(k.N), float(k.delay_scale), k.variation, float(k.switch_period),
             int(k.sample)) for k in key_space(st, shard)]
    want = want[:len(want) - drop]
    rows = {_sample_key(r): r for r in src.execute(f"SELECT {SAMPLE_COLUMNS} FROM samples")}
    traces = {_trace_key(r): r for r in src.execute(f"SELECT {TRACE_COLUMNS} FROM traces")}
    src.close()
    out.mkdir(parents=True)
    con = open_store(out / "results.sqlite", meta["fingerprint"], shard)
    with con:
        con.executemany("INSERT OR REPLACE INTO meta VALUES (?, ?)",
                        [(k, meta[k]) for k in ("scenario", "version")])
    if want:
        store_chunk(con, [rows[k] for k in want], [traces[k] for k in want],
                    json.loads(meta["t_grid"]))
    if not record:
        with con:
            con.execute("DELETE FROM meta WHERE key = ?", (META_SHARDS,))
    con.close()
    return out


def sample_rows(out: Path) -> list:
    con = sqlite3.connect(out / "results.sqlite")
    r = con.execute("SELECT * FROM samples ORDER BY family, N, delay_scale, sample").fetchall()
    con.close()
    return r


@pytest.fixture(scope="module")
def folders(tiny_whole, tmp_path_factory) -> dict:
    """The tiny study whole and carved into the shards of 2 and of 3; 'u0/2', 'u1/2': the
    shards of 2 in stores that record no shards; 'short1/2': shard 1/2 missing its last
    sample."""
    tmp = tmp_path_factory.mktemp("carved")
    out = {"whole": tiny_whole.out}
    for n in (2, 3):
        for i in range(n):
            out[f"{i}/{n}"] = carve(tiny_whole.out, tmp / f"s{i}_{n}", (i, n))
    for i in range(2):
        out[f"u{i}/2"] = carve(tiny_whole.out, tmp / f"u{i}_2", (i, 2), record=False)
    out["short1/2"] = carve(tiny_whole.out, tmp / "short1_2", (1, 2), drop=1)
    out["copy1/2"] = tmp / "copy1_2"
    shutil.copytree(out["1/2"], out["copy1/2"])
    return out


def _merge_error(capsys, out: Path, dirs: list) -> str:
    assert main(["merge", str(out), *map(str, dirs)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: merge: "), err
    assert not out.exists()
    return err[0]


def test_a_run_records_its_shard(folders):
    con = sqlite3.connect(folders["1/3"] / "results.sqlite")
    assert store_shards(con) == ((1, 3),)
    con.close()
    con = sqlite3.connect(folders["u1/2"] / "results.sqlite")
    assert store_shards(con) is None
    con.close()


@pytest.mark.parametrize("split", [("0/2", "1/2"), ("2/3", "0/3", "1/3"), ("u0/2", "u1/2"),
                                   ("whole",)])
def test_a_complete_split_merges_into_the_whole_study(folders, split, tmp_path):
    merge_studies(tmp_path / "m", [folders[s] for s in split], plots=False)
    assert sample_rows(tmp_path / "m") == sample_rows(folders["whole"])
    summary = json.loads((tmp_path / "m" / "summary.json").read_text())
    assert summary == json.loads((folders["whole"] / "summary.json").read_text())
    assert "complete" not in summary
    con = sqlite3.connect(tmp_path / "m" / "results.sqlite")
    assert store_shards(con) == (None,)       # the merge is the whole study
    con.close()


@pytest.mark.parametrize("given, named", [
    (("0/2", "1/3"), ["0/2 and", "shard 1/3: shards of two different splits",
                      "all i/2, or all i/3"]),
    (("0/2",), ["hold 6 of the study's 12 samples: shard 1/2 is missing", "--partial"]),
    (("0/3",), ["hold 4 of the study's 12 samples: shards 1/3, 2/3 are missing"]),
    (("0/2", "1/2", "1/2"), ["s1_2 is given twice; give each folder once"]),
    (("0/2", "1/2", "copy1/2"), ["shard 1/2 is in both", "s1_2", "copy1_2",
                                 "give each shard once"]),
    (("whole", "0/2"), ["holds the whole study", "give the shards of one split"]),
    (("0/2", "short1/2"), ["hold 11 of the study's 12 samples",
                           "short1_2 (shard 1/2) holds 5 of its 6 samples",
                           "--shard i/n' command"]),
    (("u0/2",), ["hold 6 of the study's 12 samples: missing ", " and 2 more"]),
    (("u0/2", "u0/2"), ["given twice"]),
    (("u0/2", "0/2"), ["hold the same samples"]),
])
def test_merge_refuses_a_set_that_is_not_one_whole_split(folders, given, named, tmp_path,
                                                         capsys):
    line = _merge_error(capsys, tmp_path / "m", [folders[g] for g in given])
    for text in named:
        assert text in line, (text, line)


def test_the_missing_samples_are_named(folders, tiny_whole, tmp_path):
    """An older store (no shards recorded) of shard 0/2: the merge names the first samples
    of shard 1/2, the positions 1, 3, 5, 7 of the study's key order."""
    st = key_space(tiny_whole.scenario.study)
    with pytest.raises(JaxsyncError) as exc:
        merge_studies(tmp_path / "m", [folders["u0/2"]])
    for q in (1, 3, 5, 7):
        k = st.key_at(q)
        assert f"{k.family} N = {k.N} delay scale 1 sample {k.sample}" in str(exc.value)
    assert "\n" not in str(exc.value)


@pytest.mark.parametrize("structural", [("0/2", "1/3"), ("0/2", "0/2"), ("whole", "1/2")])
def test_partial_does_not_merge_a_set_that_is_not_one_split(folders, structural, tmp_path):
    with pytest.raises(JaxsyncError, match="split|twice"):
        merge_studies(tmp_path / "m", [folders[s] for s in structural], partial=True)
    assert not (tmp_path / "m").exists()


def test_partial_merge_says_it_is_incomplete(folders, tmp_path, capsys):
    """Shards 0/3 and 2/3 with --partial: 8 of 12 samples, the summary marked incomplete
    with what it lacks; its groups count the rows of those shards. Merged later with 1/3,
    the result is the whole study."""
    out = tmp_path / "p"
    assert main(["merge", str(out), str(folders["0/3"]), str(folders["2/3"]),
                 "--partial"]) == 0
    line = capsys.readouterr().out.splitlines()[0]
    assert line == ("merged 2 shards: 8 of the study's 12 samples, INCOMPLETE (--partial: 4 "
                    "missing, shards 1/3 not given; summary.json says complete: false)")
    summary = json.loads((out / "summary.json").read_text())
    assert summary["complete"] is False
    assert (summary["expected_samples"], summary["missing_samples"]) == (12, 4)
    assert summary["shards_present"] == ["0/3", "2/3"]
    assert summary["shards_missing"] == ["1/3"]
    counts: dict = {}
    for s in ("0/3", "2/3"):
        for r in sample_rows(folders[s]):
            counts[(r[0], r[1])] = counts.get((r[0], r[1]), 0) + 1
    assert {(g["family"], g["N"]): g["samples"] for g in summary["groups"]} == counts
    assert sorted(sample_rows(out)) == sorted(sample_rows(folders["0/3"])
                                              + sample_rows(folders["2/3"]))
    # the partial merge records its shards: with the missing one it completes the study
    merge_studies(tmp_path / "m", [out, folders["1/3"]], plots=False)
    assert sample_rows(tmp_path / "m") == sample_rows(folders["whole"])
    assert (json.loads((tmp_path / "m" / "summary.json").read_text())
            == json.loads((folders["whole"] / "summary.json").read_text()))
    # a partial merge of a set that turns out complete is a plain merge
    assert "complete" not in merge_studies(tmp_path / "c", [folders["0/2"], folders["1/2"]],
                                           partial=True, plots=False)
    assert "complete" not in json.loads((tmp_path / "c" / "summary.json").read_text())


def _status(capsys, dirs: list) -> list[str]:
    assert main(["status", *map(str, dirs)]) == 0
    cap = capsys.readouterr()
    assert cap.err == ""
    return cap.out.splitlines()


def test_status_of_a_complete_split(folders, capsys):
    lines = _status(capsys, [folders[s] for s in ("0/3", "1/3", "2/3")])
    assert lines[0].startswith("study paper-study (fingerprint ")
    assert lines[0].endswith("): 12 samples")
    assert lines[1:4] == [f"  {folders[f'{i}/3']}: shard {i}/3, 4 of 4 samples, finished"
                          for i in range(3)]
    assert lines[4].startswith("  complete: 12 of 12 samples; 'jaxsync merge OUT ")
    assert len(lines) == 5


def test_status_names_missing_and_unfinished_shards(folders, capsys):
    lines = _status(capsys, [folders["0/3"], folders["2/3"]])
    assert lines[-2:] == ["  missing shards: 1/3", "  incomplete: 8 of 12 samples (4 missing)"]
    lines = _status(capsys, [folders["0/2"], folders["short1/2"]])
    assert lines[2] == f"  {folders['short1/2']}: shard 1/2, 5 of 6 samples, unfinished"
    assert lines[-1] == "  incomplete: 11 of 12 samples (1 missing)"
    lines = _status(capsys, [folders["u0/2"]])
    assert lines[1] == f"  {folders['u0/2']}: shards not recorded (an older store), 6 samples"
    lines = _status(capsys, [folders["0/2"], folders["1/3"]])
    assert lines[3].startswith("  not one split: ") and "two different splits" in lines[3]
    assert lines[-1] == "  incomplete: 8 of 12 samples (4 missing)"   # 4 and 10 twice
    lines = _status(capsys, [folders["whole"]])
    assert lines[1:] == [f"  {folders['whole']}: the whole study, 12 of 12 samples, finished",
                         "  complete: 12 of 12 samples"]


def test_status_refuses_a_folder_that_is_not_a_study(folders, tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    assert main(["status", str(folders["0/2"]), str(tmp_path / "empty")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "is not a study folder" in err[0]
