"""The study store: the SQLite layout of ``results.sqlite`` (ARCHITECTURE.md section 2)
and the functions that open, lock, fill and read it.

Tables: ``samples`` (one row per sample), ``traces`` (each sample's sync error on the
output grid, float32), ``meta`` (fingerprint, t grid, the parsed study file and the
version, for resumes and merges). A sample's coordinates are KEY_COLUMNS; one transaction
per batch (:func:`store_chunk`) keeps a crash from leaving half a batch.
"""

from __future__ import annotations

import fcntl
import json
import sqlite3
from pathlib import Path

import numpy as np

from ..errors import ScenarioError
from .sampling import SampleKey

SCHEMA = """
CREATE TABLE IF NOT EXISTS samples (
    family TEXT NOT NULL, N INTEGER NOT NULL, sample INTEGER NOT NULL, seed INTEGER NOT NULL,
    delay_scale REAL NOT NULL, max_delay REAL NOT NULL,
    sync_error_initial REAL, sync_error_final REAL, t_sync REAL,
    converged INTEGER NOT NULL, diverged INTEGER NOT NULL,
    variation TEXT NOT NULL DEFAULT 'constant', switch_period REAL NOT NULL DEFAULT 0,
    PRIMARY KEY (family, N, delay_scale, variation, switch_period, sample));
CREATE TABLE IF NOT EXISTS traces (
    family TEXT NOT NULL, N INTEGER NOT NULL, sample INTEGER NOT NULL,
    delay_scale REAL NOT NULL, trace BLOB NOT NULL,
    variation TEXT NOT NULL DEFAULT 'constant', switch_period REAL NOT NULL DEFAULT 0,
    PRIMARY KEY (family, N, delay_scale, variation, switch_period, sample));
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
"""

#: the columns a store of a study without the variation and switch axes lacks, added
#: with their defaults when it is opened (its rows are all constant, fixed-graph ones)
_AXIS_COLUMNS = (("variation", "TEXT NOT NULL DEFAULT 'constant'"),
                 ("switch_period", "REAL NOT NULL DEFAULT 0"))

#: the order of a sample's coordinates in the stores and the summary
KEY_COLUMNS = "family, N, delay_scale, variation, switch_period, sample"

#: the meta key of the jaxsync version that wrote a store (a merge compares it)
META_VERSION = "version"


def study_meta(scenario, version: str) -> dict:
    """The meta entries a study store records for a later merge: the parsed study file
    (JSON) and the jaxsync version (the fingerprint is written by the store itself)."""
    return {"scenario": json.dumps(scenario.data, sort_keys=True), META_VERSION: version}

#: the columns of a row of the samples and traces tables, in the order of the rows below
SAMPLE_COLUMNS = ("family, N, sample, seed, delay_scale, max_delay, sync_error_initial, "
                  "sync_error_final, t_sync, converged, diverged, variation, switch_period")
TRACE_COLUMNS = "family, N, sample, delay_scale, trace, variation, switch_period"


def lock_store(path: Path):
    """An exclusive ``flock`` on the results file, held while this process writes it, so
    two studies never compute and insert the same rows; refused (one line) when another
    process holds it. Returns the open file that holds the lock (close it to release)."""
    fh = open(path, "ab")
    try:
        fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        fh.close()
        raise ScenarioError(f"{path}: another jaxsync study process holds its lock (it is "
                            f"writing this folder); wait for it to finish, or use another "
                            f"--out") from None
    return fh


def _add_axis_columns(con: sqlite3.Connection) -> None:
    for table in ("samples", "traces"):
        have = {r[1] for r in con.execute(f"PRAGMA table_info({table})")}
        with con:
            for name, decl in _AXIS_COLUMNS:
                if name not in have:
                    con.execute(f"ALTER TABLE {table} ADD COLUMN {name} {decl}")


def open_store(path: Path, fingerprint: str) -> sqlite3.Connection:
    """The results database (created if new), checked to be an intact store of this study."""
    con = sqlite3.connect(path)
    try:
        ok = con.execute("PRAGMA quick_check").fetchone()
        if ok is None or ok[0] != "ok":
            raise sqlite3.DatabaseError(ok[0] if ok else "no answer to quick_check")
        con.executescript(SCHEMA)
        _add_axis_columns(con)
        row = con.execute("SELECT value FROM meta WHERE key = 'fingerprint'").fetchone()
        if row is None:
            con.execute("INSERT INTO meta VALUES ('fingerprint', ?)", (fingerprint,))
            con.commit()
    except sqlite3.DatabaseError as exc:
        con.close()
        raise ScenarioError(f"{path} is not an intact jaxsync results database ({exc}); "
                            f"move it away (its finished rows may be recoverable with "
                            f"sqlite3 .recover) or use another --out folder") from None
    if row is not None and row[0] != fingerprint:
        con.close()
        raise ScenarioError(f"{path} holds results of a different study (the study file "
                            f"changed); use another --out folder or delete it")
    return con


def key_tuple(k: SampleKey) -> tuple:
    """A sample key as the store's coordinates (KEY_COLUMNS)."""
    return (k.family, int(k.N), float(k.delay_scale), k.variation, float(k.switch_period),
            int(k.sample))


def done_keys(con: sqlite3.Connection) -> set:
    """The coordinates (:func:`key_tuple`) of the samples already stored."""
    return {(f, int(N), float(s), v, float(sw), int(k)) for f, N, s, v, sw, k in
            con.execute(f"SELECT {KEY_COLUMNS} FROM samples")}


def store_chunk(con: sqlite3.Connection, rows: list, traces: list, t_grid: list) -> None:
    """One transaction per batch: all its rows or none (a duplicate key is an error)."""
    with con:
        con.executemany(f"INSERT INTO samples ({SAMPLE_COLUMNS}) VALUES "
                        f"({', '.join('?' * 13)})", rows)
        con.executemany(f"INSERT INTO traces ({TRACE_COLUMNS}) VALUES (?,?,?,?,?,?,?)", traces)
        con.execute("INSERT OR REPLACE INTO meta VALUES ('t_grid', ?)", (json.dumps(t_grid),))


def load_traces(con: sqlite3.Connection):
    """(t grid, {(family, N, scale, variation, switch period): array (samples, K)}) from
    the traces table."""
    row = con.execute("SELECT value FROM meta WHERE key = 't_grid'").fetchone()
    t = np.array(json.loads(row[0])) if row else None
    out: dict = {}
    for f, N, s, v, sw, blob in con.execute(
            "SELECT family, N, delay_scale, variation, switch_period, trace FROM traces "
            f"ORDER BY {KEY_COLUMNS}"):
        out.setdefault((f, int(N), float(s), v, float(sw)), []).append(
            np.frombuffer(blob, np.float32))
    return t, {k: np.stack(v) for k, v in out.items()}
