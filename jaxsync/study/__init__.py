"""Monte-Carlo studies: every sample a pure function of its key.

* :mod:`.sampling`: the sample keys of a study and the network each key draws;
* :mod:`.batches`: samples of one size grouped into padded batches and simulated;
* :mod:`.store`: the SQLite store that a study fills batch by batch (and resumes from),
  in the tables of :mod:`jaxsync.io.schema`;
* :mod:`.runner`: :func:`run_study`, the in-process study, and its summary;
* :mod:`.shards`: merging the shards of a job array (:func:`merge_studies`);
* :mod:`.dask_runner`: the batches on a dask.distributed cluster.

A study's files are written and read back by :mod:`jaxsync.io` (``export_csv`` and the
other formats: :mod:`jaxsync.io.export`). The names below are imported on first use, so
importing :mod:`jaxsync.study.sampling` does not import the simulator.
"""

_RUNNER = ("run_study", "write_summary", "summarise", "study_fingerprint")


def __getattr__(name):
    if name in _RUNNER:
        from . import runner
        return getattr(runner, name)
    if name == "merge_studies":
        from .shards import merge_studies
        return merge_studies
    raise AttributeError(f"module 'jaxsync.study' has no attribute {name!r}")
