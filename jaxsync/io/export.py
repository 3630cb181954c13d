"""A study's results in the formats other tools read: the ``samples`` table as a pandas
DataFrame or a Parquet file, the stored sync-error traces as an xarray Dataset.

SQLite (``results.sqlite``) stays the store; these are read from it. pandas, pyarrow and
xarray are optional (``pip install 'jaxsync[formats]'``): without them the functions say
how to install them.
"""

from __future__ import annotations

import importlib
import sqlite3
from pathlib import Path

import numpy as np

from ..errors import JaxsyncError
from ..study.store import KEY_COLUMNS

__all__ = ["export_parquet", "samples_frame", "traces_dataset"]


def _need(module: str, package: str):
    try:
        return importlib.import_module(module)
    except ImportError:
        raise JaxsyncError(f"{package} is not installed; install it with "
                           f"pip install 'jaxsync[formats]' (or pip install {package})") from None


def _store(out: str | Path) -> Path:
    db = Path(out) / "results.sqlite"
    if not db.is_file():
        raise JaxsyncError(f"{db} does not exist; run the study first")
    return db


def samples_frame(out: str | Path):
    """The ``samples`` table of the study in ``out`` as a pandas DataFrame, one row per
    sample in the order of :data:`~jaxsync.study.store.KEY_COLUMNS`; columns as in
    ARCHITECTURE.md section 2, ``converged`` and ``diverged`` as booleans."""
    pd = _need("pandas", "pandas")
    con = sqlite3.connect(f"file:{_store(out)}?mode=ro", uri=True)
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
    import json
    con = sqlite3.connect(f"file:{_store(out)}?mode=ro", uri=True)
    try:
        row = con.execute("SELECT value FROM meta WHERE key = 't_grid'").fetchone()
        rows = con.execute(f"SELECT family, N, delay_scale, sample, trace, variation, "
                           f"switch_period FROM traces ORDER BY {KEY_COLUMNS}").fetchall()
    finally:
        con.close()
    if row is None or not rows:
        raise JaxsyncError(f"{out}: the study stored no traces")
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
    """``samples.parquet`` in ``out`` from the ``samples`` table (written to a temporary
    name and renamed into place)."""
    _need("pyarrow", "pyarrow")
    df = samples_frame(out)
    path = Path(out) / "samples.parquet"
    tmp = path.with_name(path.name + ".partial")
    df.to_parquet(tmp, index=False)
    tmp.replace(path)
    return path
