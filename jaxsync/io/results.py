"""Writing the result files of ``jaxsync simulate``, ``study`` and ``tune`` (docs/formats.md),
for the command line and the Python API alike.

Every writer is atomic: files are written under temporary names and renamed into place
(:mod:`jaxsync.io.outfiles`), so a failure leaves a folder as it was. The figures come from
:mod:`jaxsync.io.plots`, which receives arrays and tables only.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .figure_data import OutputsFigure
from .outfiles import check_out_dir, new_folder, result_files, staged, write_text

__all__ = ["outputs_figure", "save_simulation", "write_study_summary", "write_tuning"]


def outputs_figure(res):
    """The :class:`~jaxsync.io.figure_data.OutputsFigure` of a
    :class:`~jaxsync.sim.api.SimulationResult` (with traces)."""
    m = res.model
    # with a recorded subset ([simulation] record), the types of the agents drawn
    types = tuple(m.types) if res.recorded is None else tuple(m.types[k]
                                                              for k in res.recorded)
    return OutputsFigure(name=res.name, N=m.N, time=m.time, max_delay=float(np.max(m.delays)),
                         types=types, outcome=res.outcome, t_sync=float(res.t_sync),
                         t=res.t, y=res.y, sync_error=res.sync_error)


def save_simulation(res, out: str | Path, plot: bool = True, plotter=None) -> list[Path]:
    """Write the files of a :class:`~jaxsync.sim.api.SimulationResult` into ``out``
    (created if needed): result.json, trajectories.npz (``agents``: the recorded agents'
    indices, where [simulation] record chose some), model.json with model.npz beside it,
    outputs.png. All are
    written under temporary names first and renamed once every one is written, so a
    failure leaves the folder as it was (and no folder where there was none). Without
    traces (``res.y`` None) trajectories.npz holds t and sync_error only, and there is no
    plot. ``plotter``: a started :class:`jaxsync.io.plotter.Plotter` draws the figure (the
    command line's, whose matplotlib is imported while the simulation runs); else it is
    drawn here."""
    if not all(hasattr(res, a) for a in ("result_json", "model", "sync_error")):
        from ..errors import ArgumentError
        raise ArgumentError(f"save_simulation: got {type(res).__name__}; give the result of "
                            f"jaxsync.simulate(scenario)")
    plot = plot and res.y is not None
    out = check_out_dir(out, files=result_files(plot))
    files = [out / name for name in result_files(plot)]
    with new_folder(out), staged(files) as tmp:
        tmp[0].write_text(json.dumps(res.result_json(), indent=2, allow_nan=False) + "\n")
        with open(tmp[1], "wb") as fh:
            arrays = {"t": res.t, "sync_error": res.sync_error}
            if res.y is not None:
                arrays["y"] = res.y
            if res.y is not None and res.recorded is not None:
                arrays["agents"] = np.asarray(res.recorded, np.int64)
            # uncompressed: float trajectories hardly compress, and zlib would take
            # longer than a large network's simulation
            np.savez(fh, **arrays)
        with open(tmp[2], "w") as fh, open(tmp[3], "wb") as fz:
            res.model.write_files(fh, fz)
        if plot:
            fig = outputs_figure(res)
            if plotter is None or not plotter.draw("plot_outputs", fig, tmp[4]):
                from .plots import plot_outputs
                plot_outputs(fig, tmp[4])
    return files


def write_study_summary(out: Path, summary: dict, t, traces: dict, t_sync: dict,
                        plots: bool = True, plotter=None) -> None:
    """summary.json and (``plots``) the study figures into ``out``; ``t``, ``traces`` and
    ``t_sync`` as :func:`jaxsync.io.plots.plot_study` takes them; ``plotter``: a started
    :class:`jaxsync.io.plotter.Plotter` draws them (else they are drawn here)."""
    write_text(out / "summary.json", json.dumps(summary, indent=2, allow_nan=False) + "\n")
    if plots and (plotter is None
                  or not plotter.draw("plot_study", summary, t, traces, t_sync, out)):
        from .plots import plot_study
        plot_study(summary, t, traces, t_sync, out)


def write_tuning(out: Path, result: dict, evs: dict | None = None, bnd=None) -> None:
    """tuning.json (the JSON-safe ``result``) and, given the evaluations ``evs`` and the
    certified boundary ``bnd``, the tuning figures (:func:`jaxsync.io.plots.plot_tuning`)."""
    out.mkdir(parents=True, exist_ok=True)
    write_text(out / "tuning.json", json.dumps(result, indent=2, allow_nan=False) + "\n")
    if evs is not None:
        from .plots import plot_tuning
        plot_tuning(result, evs, bnd, out)
