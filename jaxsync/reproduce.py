"""``jaxsync reproduce``: the paper's simulation section (Case 1 and Case 2) as a figure
and a short report. The scenarios ship as package data (jaxsync/scenarios)."""

from __future__ import annotations

from importlib import resources
from pathlib import Path


from .design.report import format_report
from .design.scenario_design import design
from .models import load_scenario
from .io.outfiles import check_out_dir, write_text
from .io.plots import plot_cases
from .io.results import outputs_figure, save_simulation
from .sim.api import simulate

CASES = {"Case 1 (N = 3, path a21 = a32 = 1)": "paper_case1.toml",
         "Case 2 (N = 5, ring)": "paper_case2.toml"}


def reproduce(out: str | Path, progress: bool = False) -> str:
    """Design once, simulate both cases, write DIR/paper_cases.png and DIR/report.md."""
    out = check_out_dir(out, files=("report.md", "paper_cases.png"))
    results, lines = {}, ["# jaxsync: the paper's Case 1 and Case 2", ""]
    for k, (title, fname) in enumerate(CASES.items(), start=1):
        with resources.as_file(resources.files("jaxsync") / "scenarios" / fname) as f:
            sc = load_scenario(f)
        d = design(sc)
        res = simulate(sc, design=d, progress=progress)
        save_simulation(res, out / f"case{k}", plot=True)
        results[title] = outputs_figure(res)
        if k == 1:
            lines += ["## Design (the same for both cases: scale-free)", "", "```",
                      format_report(d), "```", ""]
        r = res.result_json()
        e = res.sync_error
        lines += [f"## {title}", "",
                  f"- delays {[float(v) for v in sc.network.delays]}, "
                  f"T = {sc.simulation.T:g}, dt = {sc.simulation.dt:g}",
                  f"- sync error {e[0]:.4g} at t = 0, {e[-1]:.3g} at T "
                  f"(ratio {e[-1] / e[0]:.2e})",
                  f"- t_sync (error below {sc.simulation.tol:g} x initial for good): "
                  f"{r['t_sync']}",
                  f"- converged: {r['converged']}, diverged: {r['diverged']}", ""]
    fig = plot_cases(results, out / "paper_cases.png")
    lines += [f"Figure: `{fig.name}` (outputs of all agents, both cases; sync error, log "
              f"scale). Per-case files in `case1/`, `case2/`."]
    text = "\n".join(lines) + "\n"
    write_text(out / "report.md", text)
    return text
