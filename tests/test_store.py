"""Damaged and foreign ``results.sqlite`` files: a resume (``study``), a merge and a status
refuse them in one line naming the file and the fix, without changing the file, or (a
resume, where the lost rows can be computed again) repair them with a warning; nothing
crashes and nothing is half used.

The stores are shard 0/3 of the tiny study (4 samples), carved from the study run whole
(test_coverage.carve); a repaired resume must give back the whole study's rows.
"""

from __future__ import annotations

import shutil
import sqlite3
from pathlib import Path

import pytest

from jaxsync.cli import main
from jaxsync.errors import JaxsyncError
from jaxsync.study.coverage import status_lines
from jaxsync.study.runner import run_study
from jaxsync.study.shards import merge_studies
from jaxsync.study.store import open_read_only, open_store

from designs import shared_design
from test_coverage import carve, sample_rows

pytestmark = pytest.mark.shares("tiny-study")

SHARD = (0, 3)


@pytest.fixture(scope="module")
def shard0(tiny_whole, tmp_path_factory) -> Path:
    return carve(tiny_whole.out, tmp_path_factory.mktemp("store") / "s0", SHARD)


def damaged(shard0: Path, tmp_path: Path, *sql: str) -> Path:
    out = tmp_path / "d"
    shutil.copytree(shard0, out)
    con = sqlite3.connect(out / "results.sqlite")
    for s in sql:
        con.execute(s)
    con.commit()
    con.close()
    return out


#: damage that no resume can undo: (SQL, the words the refusal must hold)
REFUSED = {
    "foreign samples table": (("DROP TABLE samples", "CREATE TABLE samples (a, b)",
                               "INSERT INTO samples VALUES (1, 2)"),
                              "is not a jaxsync study store: it has a table samples with "
                              "columns (a, b)"),
    "foreign database": (("DROP TABLE samples", "DROP TABLE traces", "DROP TABLE meta",
                          "CREATE TABLE users (id INTEGER, name TEXT)"),
                         "is not a jaxsync study store: it holds tables (users)"),
    "text in N": (("UPDATE samples SET N = 'abc' WHERE rowid = 1",),
                  "is damaged: it has 1 row in table samples with a value jaxsync never "
                  "writes (e.g. N = 'abc')"),
    "text in an error": (("UPDATE samples SET sync_error_final = 'x'",),
                         "has 4 rows in table samples with a value jaxsync never writes "
                         "(e.g. sync_error_final = 'x')"),
    "short trace": (("UPDATE traces SET trace = x'0000' WHERE rowid = 2",),
                    "has 1 trace whose length is not that of its 11-point output grid"),
    "broken grid": (("UPDATE meta SET value = '[0.0, 1' WHERE key = 't_grid'",),
                    "has a meta entry t_grid that is not JSON"),
    "broken shards": (("UPDATE meta SET value = '{\"i\": 0}' WHERE key = 'shards'",),
                      "has a meta entry shards that is not a list of [i, n] pairs"),
    "a shard out of range": (("UPDATE meta SET value = '[[3, 2]]' WHERE key = 'shards'",),
                             "has a meta entry shards that is not a list of [i, n] pairs"),
    "a view for a table": (("DROP TABLE samples",
                            "CREATE VIEW samples AS SELECT * FROM traces"),
                           "it has a view named samples, where a jaxsync study store has "
                           "its table"),
    "no fingerprint": (("DELETE FROM meta WHERE key = 'fingerprint'",),
                       "holds results but no study fingerprint"),
}


@pytest.mark.parametrize("case", sorted(REFUSED))
def test_a_store_no_resume_can_repair_is_refused_and_left_alone(case, shard0, tiny_whole,
                                                                tmp_path):
    sql, words = REFUSED[case]
    d = damaged(shard0, tmp_path, *sql)
    before = (d / "results.sqlite").read_bytes()
    sc = tiny_whole.scenario
    for call in (lambda: run_study(sc, d, progress=False, shard=SHARD,
                                   design=shared_design(sc)),
                 lambda: merge_studies(tmp_path / "m", [d]),
                 lambda: status_lines([d])):
        with pytest.raises(JaxsyncError) as exc:
            call()
        msg = str(exc.value)
        assert "\n" not in msg and msg.startswith(f"{d / 'results.sqlite'} ")
        assert words in msg, msg
        assert any(fix in msg for fix in ("use another --out folder", "give the --out folders",
                                          "delete those rows with sqlite3",
                                          "rerun that study or shard into a new folder"))
    assert (d / "results.sqlite").read_bytes() == before
    assert not (tmp_path / "m").exists()


def test_the_commands_refuse_a_damaged_store_in_one_line(shard0, tiny_whole, tmp_path,
                                                         capsys):
    d = damaged(shard0, tmp_path, "UPDATE samples SET N = 'abc' WHERE rowid = 1")
    for argv in (["study", str(tiny_whole.file), "--out", str(d), "--shard", "0/3",
                  "--quiet"], ["merge", str(tmp_path / "m"), str(d)], ["status", str(d)]):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith(f"error: {d / 'results.sqlite'} is "
                                                   f"damaged"), err
    assert not (tmp_path / "m").exists()


def test_a_sample_the_study_does_not_have_is_refused(shard0, tiny_whole, tmp_path, capsys):
    """A row pair (sample and trace) moved to a family the study does not have: the resume
    refuses it before touching the file, the merge and the status name the folder."""
    d = damaged(shard0, tmp_path, "UPDATE samples SET family = 'nosuch' WHERE rowid = 1",
                "UPDATE traces SET family = 'nosuch' WHERE rowid = 1")
    before = (d / "results.sqlite").read_bytes()
    sc = tiny_whole.scenario
    with pytest.raises(JaxsyncError) as exc:
        run_study(sc, d, progress=False, shard=SHARD, design=shared_design(sc))
    assert str(exc.value).startswith(f"{d / 'results.sqlite'} is damaged: it has 1 sample "
                                     f"row that the study does not have (e.g. family "
                                     f"'nosuch', N = ")
    with pytest.raises(JaxsyncError, match="holds samples the study does not have"):
        merge_studies(tmp_path / "m", [d])
    assert any("holds samples the study does not have" in line
               for line in status_lines([d]))
    assert (d / "results.sqlite").read_bytes() == before
    assert not (tmp_path / "m").exists()


#: damage a resume repairs: (SQL, what the warning says was wrong)
REPAIRED = {
    "samples dropped": (("DROP TABLE samples",),
                        "table samples was missing; 4 traces without their sample deleted"),
    "traces dropped": (("DROP TABLE traces",),
                       "table traces was missing; 4 sample rows without their trace deleted"),
    "a sample row deleted": (("DELETE FROM samples WHERE rowid = 3",),
                             "1 trace without its sample deleted"),
    "a sample moved out of the study": (("UPDATE samples SET N = -4 WHERE rowid = 2",),
                                        "1 sample row without its trace and 1 trace "
                                        "without its sample deleted"),
}


@pytest.mark.slow
@pytest.mark.parametrize("case", sorted(REPAIRED))
def test_a_resume_repairs_what_it_can_compute_again(case, shard0, tiny_whole, tmp_path):
    """The merge and the status refuse the damaged store naming the resume; the resume
    warns, deletes the unpaired rows and computes them again: the whole study's rows."""
    sql, words = REPAIRED[case]
    d = damaged(shard0, tmp_path, *sql)
    for call in (lambda: merge_studies(tmp_path / "m", [d]), lambda: status_lines([d])):
        with pytest.raises(JaxsyncError, match="resume it with 'jaxsync study FILE --out"):
            call()
    sc = tiny_whole.scenario
    with pytest.warns(UserWarning, match="was damaged") as rec:
        run_study(sc, d, progress=False, shard=SHARD, design=shared_design(sc))
    assert words in str(rec[0].message)
    assert sample_rows(d) == sample_rows(shard0)
    con = open_read_only(d / "results.sqlite")      # intact again
    assert con.execute("SELECT count(*) FROM traces").fetchone()[0] == 4
    con.close()


def test_a_store_of_the_layout_before_the_axes_is_read_after_a_resume(tmp_path):
    """A store whose tables lack the variation and switch-period columns (the layout before
    those axes): reading it names the resume, which adds the columns with their defaults;
    then it reads."""
    older = """
    CREATE TABLE samples (
        family TEXT NOT NULL, N INTEGER NOT NULL, sample INTEGER NOT NULL,
        seed INTEGER NOT NULL, delay_scale REAL NOT NULL, max_delay REAL NOT NULL,
        sync_error_initial REAL, sync_error_final REAL, t_sync REAL,
        converged INTEGER NOT NULL, diverged INTEGER NOT NULL,
        PRIMARY KEY (family, N, delay_scale, sample));
    CREATE TABLE traces (
        family TEXT NOT NULL, N INTEGER NOT NULL, sample INTEGER NOT NULL,
        delay_scale REAL NOT NULL, trace BLOB NOT NULL,
        PRIMARY KEY (family, N, delay_scale, sample));
    CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
    """
    db = tmp_path / "results.sqlite"
    con = sqlite3.connect(db)
    con.executescript(older)
    con.execute("INSERT INTO meta VALUES ('fingerprint', 'f')")
    con.execute("INSERT INTO samples VALUES ('ring', 4, 0, 1, 1.0, 0.5, 1.0, 0.1, 2.0, 1, 0)")
    con.execute("INSERT INTO traces VALUES ('ring', 4, 0, 1.0, x'00000000')")
    con.commit()
    assert "variation" not in [r[1] for r in con.execute("PRAGMA table_info(samples)")]
    con.close()
    with pytest.raises(JaxsyncError, match="written by an older jaxsync .*lacks variation"):
        open_read_only(db)
    con = open_store(db, "f")
    assert con.execute("SELECT variation, switch_period FROM samples").fetchall() == [
        ("constant", 0.0)]
    con.close()
    open_read_only(db).close()
