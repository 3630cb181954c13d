"""Studies split over machines without a service: shards of the sample keys for job arrays
(``jaxsync study FILE --out DIR --shard i/n``, the partition in
:func:`jaxsync.study.sampling.shard_keys`) and their merge (``jaxsync merge OUT DIR...``).

Every sample is a pure function of its key (study seed, family, N, delay scale, index), so
shard i of n is simply the keys of positions i, i + n, i + 2n, ... of the study's fixed key
order (:func:`jaxsync.study.sampling.all_keys`): round robin, which spreads every N over all
shards.
A shard's store records the parsed study file, its fingerprint and the jaxsync version; the
merge checks that these agree, takes every row once (refusing two shards that hold the same
sample with different values), and writes ``summary.json`` and the plots exactly as the
unsharded study does, so the merge of n shards equals that study row for row.
"""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path

from ..errors import JaxsyncError
from ..models import scenario_from_dict
from ..io.schema import META_VERSION, SAMPLE_COLUMNS, SCHEMA, TRACE_COLUMNS

__all__ = ["merge_studies"]


def _read_meta(path: Path) -> dict:
    db = path / "results.sqlite"
    if not path.is_dir() or not db.is_file():
        raise JaxsyncError(f"{path} is not a study folder (no results.sqlite in it); give the "
                           f"--out folders of 'jaxsync study'")
    try:
        con = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
        meta = dict(con.execute("SELECT key, value FROM meta").fetchall())
        con.close()
    except sqlite3.DatabaseError as exc:
        raise JaxsyncError(f"{db} cannot be read as a study store ({exc}); give the --out "
                           f"folders of 'jaxsync study'") from None
    for key in ("fingerprint", "scenario", META_VERSION):
        if key not in meta:
            raise JaxsyncError(f"{db} lacks the study's {key} (written by an older jaxsync?); "
                               f"rerun that shard with this version")
    return meta


def merge_studies(out: str | Path, dirs: list[str | Path], *, plots: bool = True) -> dict:
    """Merge the stores of shards of one study into ``out`` and summarise them.

    Refused (one line): a folder that is not a study, shards of different study files or
    jaxsync versions, the same sample in two shards with different values, ``out`` among
    the inputs or a file. Returns the summary (as :func:`jaxsync.study.runner.run_study` does).
    """
    out = Path(out)
    dirs = [Path(d) for d in dirs]
    if not dirs:
        raise JaxsyncError("jaxsync merge needs at least one study folder to merge")
    if out.exists() and not out.is_dir():
        raise JaxsyncError(f"merge: OUT {out} is a file; give a folder (a new one, or the "
                           f"output of an earlier merge)")
    if any(d.resolve() == out.resolve() for d in dirs):
        raise JaxsyncError(f"merge: the output {out} is one of the inputs; give a new folder")
    metas = [_read_meta(d) for d in dirs]
    ref = metas[0]
    for d, m in zip(dirs, metas):
        if m["fingerprint"] != ref["fingerprint"]:
            raise JaxsyncError(f"merge: {d} holds a different study than {dirs[0]} "
                               f"(fingerprints {m['fingerprint']} and {ref['fingerprint']}); "
                               f"merge only shards of one study file")
        if m[META_VERSION] != ref[META_VERSION]:
            raise JaxsyncError(f"merge: {d} was written by jaxsync {m[META_VERSION]} and "
                               f"{dirs[0]} by {ref[META_VERSION]}; rerun the shards with one "
                               f"version")
    scenario = scenario_from_dict(json.loads(ref["scenario"]), source="merged study")
    rows: dict = {}
    traces: dict = {}
    t_grid = None
    for d in dirs:
        con = sqlite3.connect(f"file:{d / 'results.sqlite'}?mode=ro", uri=True)
        for row in con.execute(f"SELECT {SAMPLE_COLUMNS} FROM samples"):
            # family, N, delay_scale, variation, switch_period, sample
            key = (row[0], row[1], row[4], row[11], row[12], row[2])
            if key in rows and rows[key] != row:
                raise JaxsyncError(f"merge: sample {key} differs between shards ({d} and an "
                                   f"earlier one); the shards are not of one run")
            rows[key] = row
        for row in con.execute(f"SELECT {TRACE_COLUMNS} FROM traces"):
            traces[(row[0], row[1], row[3], row[5], row[6], row[2])] = row
        g = con.execute("SELECT value FROM meta WHERE key = 't_grid'").fetchone()
        t_grid = g[0] if g else t_grid
        con.close()
    out.mkdir(parents=True, exist_ok=True)
    db = out / "results.sqlite"
    tmp = out / "results.sqlite.partial"
    tmp.unlink(missing_ok=True)
    con = sqlite3.connect(tmp)
    con.executescript(SCHEMA)
    with con:
        for key in ("fingerprint", "scenario", META_VERSION):
            con.execute("INSERT INTO meta VALUES (?, ?)", (key, ref[key]))
        if t_grid is not None:
            con.execute("INSERT INTO meta VALUES ('t_grid', ?)", (t_grid,))
        con.executemany(f"INSERT INTO samples ({SAMPLE_COLUMNS}) VALUES "
                        f"({', '.join('?' * 13)})", [rows[k] for k in sorted(rows)])
        con.executemany(f"INSERT INTO traces ({TRACE_COLUMNS}) VALUES (?,?,?,?,?,?,?)",
                        [traces[k] for k in sorted(traces)])
    con.close()
    tmp.replace(db)
    # imported once the shards are read and checked: the runner imports the simulator (JAX),
    # which a refused merge does not need
    from .runner import write_summary
    con = sqlite3.connect(db)
    try:
        return write_summary(con, scenario, out, plots=plots)
    finally:
        con.close()
