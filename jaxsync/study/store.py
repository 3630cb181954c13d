"""The study store: the functions that open, check, lock, fill and read ``results.sqlite``,
whose tables :mod:`jaxsync.io.schema` lays out (docs/formats.md).

A sample's coordinates are KEY_COLUMNS; one transaction per batch (:func:`store_chunk`)
keeps a crash from leaving half a batch, so every sample row has its trace row.

The store knows its own schema (read from :data:`~jaxsync.io.schema.SCHEMA` itself) and
checks a file against it on every open, before it writes or reads a row: a foreign schema,
a value of a type jaxsync never writes, a trace of the wrong length or meta that is not
jaxsync's JSON is refused in one line. Damage a resume can undo (a dropped ``samples`` or
``traces`` table, sample rows without their trace or traces without their sample) is
repaired by :func:`open_store` with a warning: the unpaired rows are deleted and the
resume computes those samples again, which are pure functions of their keys. Reading a
store (:func:`open_read_only`, for the merge and the status) never changes it, so there
the same damage is refused, naming the resume that repairs it.
"""

from __future__ import annotations

import fcntl
import functools
import json
import sqlite3
import warnings
from pathlib import Path

import numpy as np

from ..errors import ScenarioError
from ..io.schema import (AXIS_COLUMNS, KEY_COLUMNS, META_VERSION, SAMPLE_COLUMNS, SCHEMA,
                         TRACE_COLUMNS)
from .sampling import SampleKey

__all__ = ["AXIS_COLUMNS", "KEY_COLUMNS", "META_SHARDS", "META_VERSION", "SAMPLE_COLUMNS",
           "SCHEMA", "TRACE_COLUMNS", "done_keys", "key_tuple", "load_traces", "lock_store",
           "open_read_only", "open_store", "record_shards", "store_chunk", "store_shards",
           "study_meta"]

#: the meta key of the shards run into a store: a JSON list of [i, n] pairs, null for the
#: whole study; a store written before jaxsync recorded them lacks it
META_SHARDS = "shards"

#: the SQLite storage classes (``typeof``) a value of each declared column type may have
_STORED_AS = {"TEXT": ("text",), "INTEGER": ("integer",), "REAL": ("real", "integer"),
              "BLOB": ("blob",)}
_PY_TYPES = {"text": str, "integer": int, "real": float, "blob": bytes, "null": type(None)}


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


@functools.cache
def _schema() -> dict[str, dict[str, tuple[str, bool]]]:
    """{table: {column: (declared type, NOT NULL)}} of SCHEMA, as SQLite reads it."""
    con = sqlite3.connect(":memory:")
    con.executescript(SCHEMA)
    tables = [r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type = 'table'")]
    out = {t: _columns(con, t) for t in tables}
    con.close()
    return out


def _columns(con: sqlite3.Connection, table: str) -> dict[str, tuple[str, bool]]:
    """{column: (declared type, NOT NULL)} of a table of the file (empty when absent)."""
    return {r[1]: (r[2].upper(), bool(r[3]))
            for r in con.execute(f"PRAGMA table_info({table})")}


class _Damage(Exception):
    """A store that differs from the schema: ``kind`` 'foreign' (not a jaxsync store),
    'values' (a row jaxsync never writes), 'meta' (meta that is not jaxsync's JSON) or
    'repairable' (what a resume repairs)."""

    def __init__(self, kind: str, what: str):
        super().__init__(what)
        self.kind, self.what = kind, what


def _check_tables(con: sqlite3.Connection) -> tuple[set, bool]:
    """(our tables missing from the file, whether the file is a new store). Raises
    _Damage('foreign') for a table of another layout or a file of other tables."""
    want = _schema()
    have = {r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type = 'table' "
                                      "AND name NOT LIKE 'sqlite_%'")}
    ours = have & set(want)
    other = con.execute("SELECT type, name FROM sqlite_master WHERE type != 'table' AND name "
                        f"IN ({', '.join('?' * len(want))})", tuple(want)).fetchone()
    if other is not None:
        raise _Damage("foreign", f"has a {other[0]} named {other[1]}, where a jaxsync study "
                                 f"store has its table")
    if not ours:
        if have:
            raise _Damage("foreign", f"holds tables ({', '.join(sorted(have))}) and none of "
                                     f"a jaxsync study store's ({', '.join(want)})")
        return set(want), True
    axis = {name for name, _ in AXIS_COLUMNS}
    for t in sorted(ours):
        cols = _columns(con, t)
        older = {c: v for c, v in want[t].items() if c not in axis}   # before the axes
        if cols != want[t] and not (axis & set(want[t]) and cols == older):
            raise _Damage("foreign", f"has a table {t} with columns ({', '.join(cols)}), not "
                                     f"a jaxsync study store's ({', '.join(want[t])})")
    fp = None
    if "meta" in have:
        fp = con.execute("SELECT value FROM meta WHERE key = 'fingerprint'").fetchone()
    held = sum(con.execute(f"SELECT count(*) FROM {t}").fetchone()[0]
               for t in ("samples", "traces") if t in have)
    if fp is None:
        if held:
            raise _Damage("foreign", "holds results but no study fingerprint (its meta "
                                     "table is missing or emptied)")
        return set(want) - have, True
    return set(want) - have, False


def _bad_values(con: sqlite3.Connection) -> None:
    """Raises _Damage('values') for the first row whose value is of a type the schema's
    column never holds (text in a number column, ...), a trace whose length is not that
    of the output grid, or meta that is not the JSON jaxsync writes."""
    for table, want in _schema().items():
        cols = [c for c in _columns(con, table) if c in want]
        if not cols:        # a missing table, which the caller repairs or refuses
            continue
        allowed = {c: _STORED_AS[want[c][0]] + (() if want[c][1] else ("null",)) for c in cols}
        cond = " OR ".join(f"typeof({c}) NOT IN ({', '.join(repr(s) for s in allowed[c])})"
                           for c in cols)
        n = con.execute(f"SELECT count(*) FROM {table} WHERE {cond}").fetchone()[0]
        if n:
            row = con.execute(f"SELECT {', '.join(cols)} FROM {table} WHERE {cond} "
                              f"LIMIT 1").fetchone()
            c, v = next((c, v) for c, v in zip(cols, row) if not isinstance(
                v, tuple(_PY_TYPES[s] for s in allowed[c])))
            raise _Damage("values", f"has {n} row{'s' if n > 1 else ''} in table {table} "
                                    f"with a value jaxsync never writes (e.g. {c} = {v!r})")
    meta = dict(con.execute("SELECT key, value FROM meta").fetchall())
    for key in ("t_grid", "scenario", META_SHARDS):
        if key in meta:
            try:
                json.loads(meta[key])
            except ValueError:
                raise _Damage("meta", f"has a meta entry {key} that is not JSON "
                                        f"({meta[key][:40]!r})") from None
    grid = json.loads(meta["t_grid"]) if "t_grid" in meta else None
    if grid is not None and _columns(con, "traces"):
        if not isinstance(grid, list) or not all(isinstance(x, (int, float)) for x in grid):
            raise _Damage("meta", "has a meta entry t_grid that is not a list of times")
        n = con.execute("SELECT count(*) FROM traces WHERE length(trace) != ?",
                        (4 * len(grid),)).fetchone()[0]
        if n:
            raise _Damage("values", f"has {n} trace{'s' if n > 1 else ''} whose length is "
                                    f"not that of its {len(grid)}-point output grid")
    shards = json.loads(meta[META_SHARDS]) if META_SHARDS in meta else []
    if not isinstance(shards, list) or not all(
            s is None or (isinstance(s, list) and len(s) == 2
                          and all(isinstance(x, int) for x in s) and 0 <= s[0] < s[1])
            for s in shards):
        raise _Damage("meta", f"has a meta entry {META_SHARDS} that is not a list of "
                                f"[i, n] pairs ({meta[META_SHARDS][:40]!r})")


def _unpaired(con: sqlite3.Connection, table: str, other: str, paired: bool = False) -> str:
    """``FROM table WHERE ...``: its rows without a row of the same key in ``other`` (with
    one, ``paired``)."""
    keys = [c for c in KEY_COLUMNS.split(", ") if c in _columns(con, table)]
    match = " AND ".join(f"o.{c} = {table}.{c}" for c in keys)
    return (f"FROM {table} WHERE {'' if paired else 'NOT '}EXISTS (SELECT 1 FROM {other} "
            f"AS o WHERE {match})")


def _unpaired_counts(con: sqlite3.Connection) -> dict[str, int]:
    """{table: its rows without their partner row in the other table}, nonzero only."""
    out = {}
    for table, other in (("samples", "traces"), ("traces", "samples")):
        n = con.execute(f"SELECT count(*) {_unpaired(con, table, other)}").fetchone()[0]
        if n:
            out[table] = n
    return out


def _damage_message(path: Path, d: _Damage, *, writing: bool) -> str:
    if d.kind == "foreign":
        fix = ("move it away or use another --out folder" if writing else
               "give the --out folders of 'jaxsync study'")
        return f"{path} is not a jaxsync study store: it {d.what}; {fix}"
    if d.kind == "values":
        fix = ("delete those rows with sqlite3 (the resume computes them again), or move "
               "the file away or use another --out folder")
        return f"{path} is damaged: it {d.what}; {fix}"
    if d.kind == "meta":
        fix = ("move it away or use another --out folder" if writing else
               "rerun that study or shard into a new folder")
        return f"{path} is damaged: it {d.what}; {fix}"
    return (f"{path} is damaged: it {d.what}; resume it with 'jaxsync study FILE --out "
            f"{path.parent}' (with its --shard), which repairs it, then try again")


def _describe_unpaired(counts: dict[str, int]) -> str:
    names = {"samples": "sample row{} without {} trace", "traces": "trace{} without {} sample"}
    return " and ".join(f"{n} " + names[t].format("s" if n > 1 else "",
                                                  "their" if n > 1 else "its")
                        for t, n in counts.items())


def _complete_tables(con: sqlite3.Connection, missing: set) -> list[str]:
    """Create the missing tables and axis columns (nothing is lost); returns the tables
    that were missing, for the warning."""
    con.executescript(SCHEMA)
    for table in ("samples", "traces"):
        have = _columns(con, table)
        with con:
            for name, decl in AXIS_COLUMNS:
                if name not in have:
                    con.execute(f"ALTER TABLE {table} ADD COLUMN {name} {decl}")
    return [f"table {t} was missing" for t in sorted(missing) if t != "meta"]


def _delete_unpaired(con: sqlite3.Connection) -> list[str]:
    """Delete the rows of samples without their trace and of traces without their sample
    (in one transaction); returns what was deleted, for the warning."""
    notes = []
    counts = _unpaired_counts(con)
    if counts:
        with con:
            for table, other in (("samples", "traces"), ("traces", "samples")):
                con.execute(f"DELETE {_unpaired(con, table, other)}")
        notes.append(f"{_describe_unpaired(counts)} deleted")
    return notes


def _stray(con: sqlite3.Connection, keys) -> None:
    """Raises _Damage('values') for stored samples (with their trace: one without is
    deleted by the repair) that are not keys of the study."""
    rows = con.execute(f"SELECT {KEY_COLUMNS} {_unpaired(con, 'samples', 'traces', True)}")
    stray = [k for k in _key_rows(rows) if keys.position(k) is None]
    if stray:
        f, N, s, v, sw, k = min(stray)
        raise _Damage("values", f"has {len(stray)} sample row{'s' if len(stray) > 1 else ''} "
                                f"that the study does not have (e.g. family {f!r}, N = {N}, "
                                f"delay scale {s:g}, sample {k})")


def _quick_check(con: sqlite3.Connection) -> None:
    ok = con.execute("PRAGMA quick_check").fetchone()
    if ok is None or ok[0] != "ok":
        raise sqlite3.DatabaseError(ok[0] if ok else "no answer to quick_check")


def _unreadable(path: Path, exc: Exception, fix: str) -> ScenarioError:
    return ScenarioError(f"{path} is not an intact jaxsync results database ({exc}); {fix}")


def open_store(path: Path, fingerprint: str, shard: tuple[int, int] | None = None,
               keys=None) -> sqlite3.Connection:
    """The results database (created if new), checked against the schema and to be a store
    of this study (``fingerprint``), before anything is written to it; what a resume can
    repair is repaired with a warning (module docstring). ``keys``: the study's keys (a
    :class:`~jaxsync.study.keyspace.KeySpace`, or anything with its ``position``); a
    stored sample that is none of them is refused. ``shard`` (i, n), None for the whole
    study, is added to the shards the store records (:func:`record_shards`)."""
    con = sqlite3.connect(path)
    try:
        _quick_check(con)
        missing, new = _check_tables(con)
        if new:
            con.executescript(SCHEMA)
            con.execute("INSERT OR REPLACE INTO meta VALUES ('fingerprint', ?)",
                        (fingerprint,))
            con.commit()
            missing = set()
        row = con.execute("SELECT value FROM meta WHERE key = 'fingerprint'").fetchone()
        if row[0] != fingerprint:
            raise ScenarioError(f"{path} holds results of a different study (the study file "
                                f"changed); use another --out folder or delete it")
        _bad_values(con)
        notes = _complete_tables(con, missing)
        if keys is not None:
            _stray(con, keys)
        notes += _delete_unpaired(con)
        record_shards(con, [shard], new=new)
    except _Damage as d:
        con.close()
        raise ScenarioError(_damage_message(path, d, writing=True)) from None
    except sqlite3.DatabaseError as exc:
        con.close()
        raise _unreadable(path, exc, "move it away (its finished rows may be recoverable "
                                     "with sqlite3 .recover) or use another --out "
                                     "folder") from None
    except BaseException:
        con.close()
        raise
    if notes:
        warnings.warn(f"{path} was damaged ({'; '.join(notes)}): repaired, and this run "
                      f"computes the samples it lacks again", stacklevel=2)
    return con


def open_read_only(path: Path) -> sqlite3.Connection:
    """The results database at ``path`` opened read-only (a merge's or a status's input),
    checked against the schema; a foreign, damaged or older store is refused in one line
    naming the fix (the resume that repairs it, where one does)."""
    try:
        con = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    except sqlite3.DatabaseError as exc:
        raise _unreadable(path, exc, "give the --out folders of 'jaxsync study'") from None
    try:
        _quick_check(con)
        missing, new = _check_tables(con)
        if new:
            raise _Damage("foreign", "holds no study (no fingerprint, no results)")
        if missing:
            raise _Damage("repairable", "lacks its table" + ("s " if len(missing) > 1 else " ")
                          + ", ".join(sorted(missing)))
        for table in ("samples", "traces"):
            lack = [c for c, _ in AXIS_COLUMNS if c not in _columns(con, table)]
            if lack:
                raise _Damage("repairable", f"was written by an older jaxsync (table {table} "
                                            f"lacks {', '.join(lack)})")
        _bad_values(con)
        counts = _unpaired_counts(con)
        if counts:
            raise _Damage("repairable", f"has {_describe_unpaired(counts)}")
    except _Damage as d:
        con.close()
        raise ScenarioError(_damage_message(path, d, writing=False)) from None
    except sqlite3.DatabaseError as exc:
        con.close()
        raise _unreadable(path, exc, "give the --out folders of 'jaxsync study'") from None
    return con


def store_shards(con: sqlite3.Connection) -> tuple | None:
    """The shards run into the store: a tuple of (i, n) pairs, ``None`` entries for the
    whole study; None when the store does not record them (written by an older jaxsync)."""
    row = con.execute("SELECT value FROM meta WHERE key = ?", (META_SHARDS,)).fetchone()
    if row is None:
        return None
    return tuple(None if s is None else (int(s[0]), int(s[1])) for s in json.loads(row[0]))


def record_shards(con: sqlite3.Connection, shards, *, new: bool = True) -> None:
    """Add ``shards`` ((i, n) pairs, None for the whole study) to those the store records.
    A store that holds samples but no record (an older jaxsync's) keeps none, as what its
    earlier runs covered is unknown (``new=False``); a merge then checks its keys alone."""
    have = store_shards(con)
    if have is None:
        if not new and con.execute("SELECT count(*) FROM samples").fetchone()[0]:
            return
        have = ()
    add = [s for s in dict.fromkeys(None if s is None else tuple(s) for s in shards)
           if s not in have]
    if add:
        value = json.dumps([None if s is None else list(s) for s in have + tuple(add)])
        with con:
            con.execute("INSERT OR REPLACE INTO meta VALUES (?, ?)", (META_SHARDS, value))


def key_tuple(k: SampleKey) -> tuple:
    """A sample key as the store's coordinates (KEY_COLUMNS)."""
    return (k.family, int(k.N), float(k.delay_scale), k.variation, float(k.switch_period),
            int(k.sample))


def _key_rows(rows) -> set:
    return {(f, int(N), float(s), v, float(sw), int(k)) for f, N, s, v, sw, k in rows}


def done_keys(con: sqlite3.Connection) -> set:
    """The coordinates (:func:`key_tuple`) of the samples already stored."""
    return _key_rows(con.execute(f"SELECT {KEY_COLUMNS} FROM samples"))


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
