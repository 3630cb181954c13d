"""What the commands write and draw, and how a study's files are read back.

* :mod:`.results`: the result files of ``simulate``, ``study`` and ``tune``;
* :mod:`.outfiles`: every file written whole, through a temporary name, and the checks of
  an output folder before any work;
* :mod:`.schema`: the tables of a study's ``results.sqlite``;
* :mod:`.export`: a study's samples and traces in other formats, and the registry of the
  export formats (:data:`~jaxsync.io.export.EXPORTS`) behind ``--export``;
* :mod:`.plots`: the figures, drawn from the plain data of :mod:`.figure_data`, in this
  process or in a second one started by the command line (:mod:`.plotter`).

This package takes arrays, tables and results; it imports nothing of the study layer or
the tuner. The names below are imported on first use, so reading a file format does not
import matplotlib.
"""

_RESULTS = ("save_simulation", "write_study_summary", "write_tuning", "outputs_figure")
# (the function export() is jaxsync.io.export.export: the name here is the module)
_EXPORT = ("EXPORTS", "ExportFormat", "export_csv", "export_parquet", "samples_frame",
           "traces_dataset")


def __getattr__(name):
    if name in _RESULTS:
        from . import results
        return getattr(results, name)
    if name in _EXPORT:
        from . import export
        return getattr(export, name)
    raise AttributeError(f"module 'jaxsync.io' has no attribute {name!r}")
