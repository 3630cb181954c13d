"""Studies split over machines without a service: shards of the sample keys for job arrays
(``jaxsync study FILE --out DIR --shard i/n``, the partition in
:func:`jaxsync.study.sampling.shard_keys`) and their merge (``jaxsync merge OUT DIR...``).

Every sample is a pure function of its key (study seed, family, N, delay scale, index), so
shard i of n is simply the keys of positions i, i + n, i + 2n, ... of the study's fixed key
order (:func:`jaxsync.study.sampling.all_keys`): round robin, which spreads every N over all
shards.
A shard's store records the parsed study file, its fingerprint, the jaxsync version and the
shards run into it. The merge checks that these agree and that the folders are one split
of the study holding every sample (:mod:`jaxsync.study.coverage`: no shard missing, given
twice or of another split, no unfinished shard), takes every row once, and writes
``summary.json`` and the plots exactly as the unsharded study does, so the merge of n
shards equals that study row for row. ``partial=True`` merges a set that misses shards or
samples anyway; its summary then says ``complete: false`` and what it lacks.
"""

from __future__ import annotations

import sqlite3
from pathlib import Path

from ..errors import JaxsyncError
from ..io.schema import META_VERSION, SAMPLE_COLUMNS, SCHEMA, TRACE_COLUMNS
from .coverage import assess, describe_gaps, read_folder
from .store import record_shards

__all__ = ["merge_studies"]


def merge_studies(out: str | Path, dirs: list[str | Path], *, plots: bool = True,
                  partial: bool = False) -> dict:
    """Merge the stores of the shards of one study into ``out`` and summarise them.

    Refused (one line), before anything is written: a folder that is not an intact study
    store, shards of different study files or jaxsync versions, folders that are not one
    split of the study (a folder or a shard given twice, the whole study beside a shard,
    shards of two splits), ``out`` among the inputs or a file; and, unless ``partial``, a
    set that misses a shard or a sample (an unfinished shard), naming them. A partial merge
    adds to the summary ``complete: false``, ``expected_samples``, ``missing_samples``,
    ``shards_present`` and ``shards_missing``. Returns the summary (as
    :func:`jaxsync.study.runner.run_study` does).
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
    folders = [read_folder(d) for d in dirs]
    ref = folders[0]
    for f in folders:
        if f.fingerprint != ref.fingerprint:
            raise JaxsyncError(f"merge: {f.path} holds a different study than {ref.path} "
                               f"(fingerprints {f.fingerprint} and {ref.fingerprint}); "
                               f"merge only shards of one study file")
        if f.version != ref.version:
            raise JaxsyncError(f"merge: {f.path} was written by jaxsync {f.version} and "
                               f"{ref.path} by {ref.version}; rerun the shards with one "
                               f"version")
    cov = assess(folders)
    if cov.problem is not None:
        raise JaxsyncError(f"merge: {cov.problem}")
    if not cov.complete and not partial:
        raise JaxsyncError(f"merge: {describe_gaps(cov)}; give every shard's folder (an "
                           f"unfinished one resumes with its 'jaxsync study FILE --out DIR "
                           f"--shard i/n' command), or --partial to merge these anyway")
    scenario = cov.scenario
    rows: dict = {}
    traces: dict = {}
    t_grid = None
    for d in dirs:
        con = sqlite3.connect(f"file:{d / 'results.sqlite'}?mode=ro", uri=True)
        for row in con.execute(f"SELECT {SAMPLE_COLUMNS} FROM samples"):
            # family, N, delay_scale, variation, switch_period, sample
            key = (row[0], row[1], row[4], row[11], row[12], row[2])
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
        for key, value in (("fingerprint", ref.fingerprint), ("scenario", ref.scenario),
                           (META_VERSION, ref.version)):
            con.execute("INSERT INTO meta VALUES (?, ?)", (key, value))
        if t_grid is not None:
            con.execute("INSERT INTO meta VALUES ('t_grid', ?)", (t_grid,))
        con.executemany(f"INSERT INTO samples ({SAMPLE_COLUMNS}) VALUES "
                        f"({', '.join('?' * 13)})", [rows[k] for k in sorted(rows)])
        con.executemany(f"INSERT INTO traces ({TRACE_COLUMNS}) VALUES (?,?,?,?,?,?,?)",
                        [traces[k] for k in sorted(traces)])
    # a complete merge is the whole study; a partial one holds the shards given (none
    # recorded when a folder of an older jaxsync records none)
    if cov.complete:
        record_shards(con, [None])
    elif all(f.shards is not None for f in folders):
        record_shards(con, [s for f in folders for s in f.shards])
    con.close()
    tmp.replace(db)
    # imported once the shards are read and checked: the runner imports the simulator (JAX),
    # which a refused merge does not need
    from .runner import write_summary
    con = sqlite3.connect(db)
    try:
        return write_summary(con, scenario, out, plots=plots, extra=None if cov.complete else {
            "complete": False, "expected_samples": cov.total, "missing_samples": cov.missing,
            "shards_present": cov.present(),
            "shards_missing": [f"{i}/{cov.split}" for i in cov.missing_shards]})
    finally:
        con.close()
