"""The tables of a study's ``results.sqlite`` (docs/formats.md): their SQL, the column
order of their rows and the order of a sample's coordinates.

The file format alone, shared by the study store that fills it
(:mod:`jaxsync.study.store`), the merge of shards and the exports that read it
(:mod:`jaxsync.io.export`), so that reading the file needs nothing of the study layer.

Tables: ``samples`` (one row per sample), ``traces`` (each sample's sync error on the
output grid, float32), ``meta`` (fingerprint, t grid, the parsed study file and the
version, for resumes and merges).
"""

from __future__ import annotations

__all__ = ["AXIS_COLUMNS", "KEY_COLUMNS", "META_VERSION", "SAMPLE_COLUMNS", "SCHEMA",
           "TRACE_COLUMNS"]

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
AXIS_COLUMNS = (("variation", "TEXT NOT NULL DEFAULT 'constant'"),
                ("switch_period", "REAL NOT NULL DEFAULT 0"))

#: the order of a sample's coordinates in the stores and the summary
KEY_COLUMNS = "family, N, delay_scale, variation, switch_period, sample"

#: the meta key of the jaxsync version that wrote a store (a merge compares it)
META_VERSION = "version"

#: the columns of a row of the samples and traces tables, in the order of the rows that
#: the study stores
SAMPLE_COLUMNS = ("family, N, sample, seed, delay_scale, max_delay, sync_error_initial, "
                  "sync_error_final, t_sync, converged, diverged, variation, switch_period")
TRACE_COLUMNS = "family, N, sample, delay_scale, trace, variation, switch_period"
