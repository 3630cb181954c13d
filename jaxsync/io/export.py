"""A study's results in the formats other tools read, and the registry of the export
formats (:data:`EXPORTS`) that the command line's ``--export`` offers.

SQLite (``results.sqlite``, :mod:`jaxsync.io.schema`) stays the store; every export is
read from it, one row per sample in the order of :data:`~jaxsync.io.schema.KEY_COLUMNS`,
and written under a temporary name, then renamed into place. CSV needs nothing more;
pandas, pyarrow and xarray are optional (``pip install 'jaxsync[formats]'``): without
them a :class:`~jaxsync.errors.MissingDependencyError` says how to install them.

A new format is one writer here and one entry of :data:`EXPORTS`.
"""

from __future__ import annotations

import csv
import importlib
import json
import os
import sqlite3
from pathlib import Path
from typing import Callable, NamedTuple

import numpy as np

from ..errors import ArgumentError, MissingDependencyError, ScenarioError
from .outfiles import write_atomic
from .schema import KEY_COLUMNS

__all__ = ["EXPORTS", "ExportFormat", "export", "export_csv", "export_parquet",
           "samples_frame", "traces_dataset"]


def _need(module: str, package: str):
    """``module`` imported, else a one-line error naming the extra that installs it."""
    try:
        return importlib.import_module(module)
    except ImportError:
        raise MissingDependencyError(
            f"{package} is not installed; install it with pip install 'jaxsync[formats]' "
            f"(or pip install {package})") from None


def _store(out: str | Path) -> Path:
    if not isinstance(out, (str, os.PathLike)):
        raise ArgumentError(f"out = {out!r} is not a folder name; give a study's --out "
                            f"folder (a str or Path)")
    db = Path(out) / "results.sqlite"
    if not db.is_file():
        raise ScenarioError(f"{db} does not exist; run the study first")
    return db


def _samples_cursor(con: sqlite3.Connection, db: Path) -> sqlite3.Cursor:
    """The ``samples`` table in key order, or a one-line error for a damaged file."""
    try:
        return con.execute(f"SELECT * FROM samples ORDER BY {KEY_COLUMNS}")
    except sqlite3.DatabaseError as exc:
        raise ScenarioError(f"{db} is not an intact jaxsync results database ({exc}); "
                            f"rerun the study into another --out folder") from None


def export_csv(out: str | Path) -> Path:
    """``results.sqlite`` table ``samples`` as ``samples.csv`` in ``out`` (a header line of
    the column names, then one line per sample)."""
    db = _store(out)
    con = sqlite3.connect(db)
    try:
        cur = _samples_cursor(con, db)

        def write(tmp: Path) -> None:
            with tmp.open("w", newline="") as fh:
                w = csv.writer(fh)
                w.writerow([c[0] for c in cur.description])
                w.writerows(cur)

        return write_atomic(Path(out) / "samples.csv", write)
    finally:
        con.close()


def samples_frame(out: str | Path):
    """The ``samples`` table of the study in ``out`` as a pandas DataFrame, one row per
    sample in the order of :data:`~jaxsync.io.schema.KEY_COLUMNS`; columns as in
    docs/formats.md, ``converged`` and ``diverged`` as booleans."""
    pd = _need("pandas", "pandas")
    db = _store(out)
    con = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
    try:
        df = pd.read_sql_query(f"SELECT * FROM samples ORDER BY {KEY_COLUMNS}", con)
    finally:
        con.close()
    for c in ("converged", "diverged"):
        df[c] = df[c].astype(bool)
    return df


def traces_dataset(out: str | Path):
    """The stored sync-error traces as an xarray Dataset: variable ``sync_error`` with dims
    (sample, t), the output times as coordinate ``t``, and each sample's family, N,
    delay_scale, variation, switch_period and index as coordinates along ``sample`` (the
    samples table's order)."""
    xr = _need("xarray", "xarray")
    con = sqlite3.connect(f"file:{_store(out)}?mode=ro", uri=True)
    try:
        row = con.execute("SELECT value FROM meta WHERE key = 't_grid'").fetchone()
        rows = con.execute(f"SELECT family, N, delay_scale, sample, trace, variation, "
                           f"switch_period FROM traces ORDER BY {KEY_COLUMNS}").fetchall()
    finally:
        con.close()
    if row is None or not rows:
        raise ScenarioError(f"{out}: the study stored no traces")
    t = np.array(json.loads(row[0]))
    e = np.stack([np.frombuffer(r[4], np.float32) for r in rows])
    return xr.Dataset(
        {"sync_error": (("sample", "t"), e)},
        coords={"t": t,
                "family": ("sample", [r[0] for r in rows]),
                "N": ("sample", np.array([r[1] for r in rows])),
                "delay_scale": ("sample", np.array([r[2] for r in rows])),
                "variation": ("sample", [r[5] for r in rows]),
                "switch_period": ("sample", np.array([r[6] for r in rows])),
                "index": ("sample", np.array([r[3] for r in rows]))})


def export_parquet(out: str | Path) -> Path:
    """``samples.parquet`` in ``out`` from the ``samples`` table (the DataFrame of
    :func:`samples_frame`, without its index)."""
    _need("pyarrow", "pyarrow")
    df = samples_frame(out)
    return write_atomic(Path(out) / "samples.parquet",
                        lambda tmp: df.to_parquet(tmp, index=False))


class ExportFormat(NamedTuple):
    """One export format: ``write(out)`` writes ``file`` into the study folder ``out`` and
    returns its path; ``extra`` names the optional dependencies it needs (None: none)."""

    write: Callable[[str | Path], Path]
    file: str
    extra: str | None = None


#: the export formats by name (the command line's ``--export`` choices)
EXPORTS: dict[str, ExportFormat] = {
    "csv": ExportFormat(export_csv, "samples.csv"),
    "parquet": ExportFormat(export_parquet, "samples.parquet", extra="formats"),
}


def export(kind: str, out: str | Path) -> Path:
    """Write the study in ``out`` in the format ``kind`` (a key of :data:`EXPORTS`)."""
    try:
        fmt = EXPORTS[kind]
    except KeyError:
        raise ScenarioError(f"export format {kind!r} is not known; use one of "
                            f"{', '.join(sorted(EXPORTS))}") from None
    return fmt.write(out)
