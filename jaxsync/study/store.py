"""The study store: the functions that open, lock, fill and read ``results.sqlite``, whose
tables :mod:`jaxsync.io.schema` lays out (docs/formats.md).

A sample's coordinates are KEY_COLUMNS; one transaction per batch (:func:`store_chunk`)
keeps a crash from leaving half a batch.
"""

from __future__ import annotations

import fcntl
import json
import sqlite3
from pathlib import Path

import numpy as np

from ..errors import ScenarioError
from ..io.schema import (AXIS_COLUMNS, KEY_COLUMNS, META_VERSION, SAMPLE_COLUMNS, SCHEMA,
                         TRACE_COLUMNS)
from .sampling import SampleKey

__all__ = ["AXIS_COLUMNS", "KEY_COLUMNS", "META_VERSION", "SAMPLE_COLUMNS", "SCHEMA",
           "TRACE_COLUMNS", "done_keys", "key_tuple", "load_traces", "lock_store",
           "open_store", "store_chunk", "study_meta"]


def study_meta(scenario, version: str) -> dict:
    """The meta entries a study store records for a later merge: the parsed study file
    (JSON) and the jaxsync version (the fingerprint is written by the store itself)."""
    return {"scenario": json.dumps(scenario.data, sort_keys=True), META_VERSION: version}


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
            for name, decl in AXIS_COLUMNS:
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
