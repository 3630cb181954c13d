"""Matplotlib figures, drawn on :class:`matplotlib.figure.Figure` objects of their own and
written to PNG (the Agg renderer): no screen is needed, and pyplot's state (its backend, its
current figure) stays the caller's, so a notebook that writes a study's figures still
shows its own."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.ticker import LogFormatter

from ..models.time import check_time
from .figure_data import OutputsFigure
from .outfiles import save_figure


def _subplots(*args, figsize=None, **kw):
    """A new figure and its axes, as ``pyplot.subplots`` gives them, outside pyplot."""
    fig = Figure(figsize=figsize)
    return fig, fig.subplots(*args, **kw)


#: agents whose outputs are drawn in one axes
MAX_AGENTS_DRAWN = 40


def _time_label(time) -> str:
    """The time axis's label: t in continuous time, the step in discrete time (``time`` a
    :class:`~jaxsync.models.time.Time` or its value)."""
    return "step" if check_time(time).discrete else "t"


def _outputs_axes(ax_y, ax_e, f: OutputsFigure, title: str, label_y_axis_time: bool = True):
    t, y = f.t, f.y
    N = y.shape[1]
    # at most MAX_AGENTS_DRAWN agents, evenly spread (a line per agent of a large network
    # is neither readable nor affordable), a legend only for a few lines
    shown = np.unique(np.linspace(0, N - 1, min(N, MAX_AGENTS_DRAWN)).round().astype(int))
    for i in shown:
        for k in range(y.shape[2]):
            lbl = f"agent {i + 1} ({f.types[i]})" + (f", y{k + 1}" if y.shape[2] > 1 else "")
            ax_y.plot(t, y[:, i, k], lw=1.2, label=lbl)
    if len(shown) < N:
        title += f" ({len(shown)} of {N} agents drawn)"
    ax_y.set_title(title)
    if label_y_axis_time:     # not where the time axis is shared with ax_e below it
        ax_y.set_xlabel(_time_label(f.time))
    ax_y.set_ylabel("outputs $y_i$")
    if len(shown) * y.shape[2] <= 12:
        ax_y.legend(fontsize=7, ncol=2)
    ax_y.grid(alpha=0.3)
    e = np.where(f.sync_error > 0, f.sync_error, np.nan)
    ax_e.semilogy(t, e, lw=1.2, label=title)
    if np.isfinite(f.t_sync):
        ax_e.axvline(f.t_sync, ls="--", lw=0.8, color=ax_e.lines[-1].get_color())
    ax_e.set_xlabel(_time_label(f.time))
    ax_e.set_ylabel(r"sync error $\max_{i,j}|y_i - y_j|$")
    ax_e.grid(alpha=0.3, which="both")


def plot_outputs(f: OutputsFigure, path: str | Path) -> Path:
    """Outputs of all agents over time and the sync error on a log scale, titled with the
    scenario, its size, time, largest delay and outcome."""
    fig, (a, b) = _subplots(2, 1, figsize=(8, 7), sharex=True)
    time = check_time(f.time)
    unit = " steps" if time.discrete else ""
    outcome = f.outcome.split(" (")[0]
    if outcome == "converged":
        outcome = f"t_sync = {f.t_sync:.4g}"
    title = (f"{f.name}: N = {f.N}, {time.value} time, delays up to "
             f"{f.max_delay:g}{unit}; {outcome}")
    _outputs_axes(a, b, f, title, label_y_axis_time=False)
    # fixed margins: tight_layout would draw the figure once more to measure it
    fig.subplots_adjust(left=0.1, right=0.97, bottom=0.08, top=0.94, hspace=0.15)
    save_figure(fig, path, dpi=120)
    return Path(path)


def plot_cases(figures: dict, path: str | Path) -> Path:
    """The paper's promised figure: outputs of all agents (each case), sync errors;
    ``figures``: {title: :class:`~jaxsync.io.figure_data.OutputsFigure`}."""
    n = len(figures)
    fig, axes = _subplots(n + 1, 1, figsize=(8, 3.2 * (n + 1)))
    for ax, (name, f) in zip(axes[:-1], figures.items()):
        _outputs_axes(ax, axes[-1], f, name)
    _legend(axes[-1], fontsize=8)
    fig.tight_layout()
    save_figure(fig, path, dpi=120)
    return Path(path)


def warm_up() -> None:
    """Draw and encode one small figure (fonts, text layout, the Agg renderer, PNG): what
    the first real figure of a process would otherwise cost, done ahead by the plotter
    process of jaxsync/io/plotter.py."""
    import io
    fig, ax = _subplots(figsize=(2, 2))
    ax.semilogy([0.0, 1.0], [1.0, 10.0], label="x")
    ax.set_title("t")
    ax.set_xlabel("$y_i$")
    ax.legend(fontsize=7)
    fig.savefig(io.BytesIO(), dpi=50, format="png")


def _margins(fig, left: float, bottom: float, top: float, right: float = 0.2,
             wspace: float | None = None) -> None:
    """Fixed margins in inches (room for the tick labels and axis labels, the title)
    instead of ``tight_layout``, which draws the whole figure once more to measure it."""
    w, h = fig.get_size_inches()
    fig.subplots_adjust(left=left / w, bottom=bottom / h, right=1.0 - right / w,
                        top=1.0 - top / h, wspace=wspace)


def plot_study(summary: dict, t, traces: dict, t_sync: dict, out: str | Path) -> list[Path]:
    """The study figures: sync error against time (median and quartile band) per family,
    t_sync against N per family (log-log), success rate against delay scale with the
    certified boundary, histogram of t_sync. ``summary`` is summary.json's dict, ``t`` the
    output grid (None if no traces), ``traces`` {(family, N, scale): (samples, K) sync
    errors}, ``t_sync`` {family: synchronisation times}. Returns the files written: none
    for a summary without groups (an empty shard, whose every figure would be blank)."""
    out = Path(out)
    everything = summary["groups"]
    if not everything:
        return []
    # the figures of the theorem's setting: constant delays on a fixed graph (all groups
    # where the study has no such group)
    groups = [g for g in everything if g.get("variation", "constant") == "constant"
              and not g.get("switch_period", 0.0)] or everything
    theory = {(g["family"], g["N"], g["delay_scale"], g.get("variation", "constant"),
               g.get("switch_period", 0.0)) for g in groups}
    families = sorted({g["family"] for g in groups})
    scales = sorted({g["delay_scale"] for g in groups})
    ref = min(scales, key=lambda s: abs(s - 1.0))      # the delay scale closest to 1
    files = []
    if t is not None and traces:
        fig, axes = _subplots(1, len(families), figsize=(4.2 * len(families), 3.6),
                                 squeeze=False, sharey=True)
        for ax, fam in zip(axes[0], families):
            for key, tr in sorted(traces.items()):
                f, N, s = key[:3]
                if f != fam or s != ref or key not in theory:
                    continue
                rel = tr / np.maximum(tr[:, :1], 1e-300)
                with np.errstate(invalid="ignore"):
                    med = np.nanmedian(rel, axis=0)
                    lo = np.nanquantile(rel, 0.25, axis=0)
                    hi = np.nanquantile(rel, 0.75, axis=0)
                ax.semilogy(t, med, label=f"N = {N}")
                ax.fill_between(t, np.maximum(lo, 1e-17), np.maximum(hi, 1e-17), alpha=0.25)
            ax.set_title(f"{fam} (delay scale {ref:g})")
            ax.set_xlabel("t")
            ax.grid(alpha=0.3, which="both")
            _legend(ax, fontsize=8)
        axes[0][0].set_ylabel("sync error / initial (median, IQR)")
        _margins(fig, left=0.75, bottom=0.55, top=0.3, wspace=0.08)
        files.append(out / "sync_error.png")
        save_figure(fig, files[-1], dpi=110)
    fig, ax = _subplots(figsize=(5.5, 4))
    for fam in families:
        g = sorted((x for x in groups if x["family"] == fam and x["delay_scale"] == ref
                    and x["t_sync_median"] is not None), key=lambda x: x["N"])
        if g:
            N = np.array([x["N"] for x in g])
            med = np.array([x["t_sync_median"] for x in g])
            err = np.array([[x["t_sync_median"] - x["t_sync_q25"] for x in g],
                            [x["t_sync_q75"] - x["t_sync_median"] for x in g]])
            ax.errorbar(N, med, yerr=err, marker="o", capsize=3, label=fam)
    ax.set_xscale("log")
    ax.set_yscale("log")
    # plain numbers (27, not 2.7 x 10^1) at the ticks of a t_sync range under a decade:
    # labels of a width the fixed margins hold
    ax.yaxis.set_major_formatter(LogFormatter())
    ax.yaxis.set_minor_formatter(LogFormatter(labelOnlyBase=False, minor_thresholds=(2, 0.4)))
    ax.set_xlabel("N")
    ax.set_ylabel("t_sync (median, quartiles)")
    ax.set_title(f"t_sync against N (delay scale {ref:g})")
    ax.grid(alpha=0.3, which="both")
    _legend(ax, fontsize=8)
    _margins(fig, left=0.75, bottom=0.55, top=0.3)
    files.append(out / "t_sync_vs_N.png")
    save_figure(fig, files[-1], dpi=110)
    fig, ax = _subplots(figsize=(5.5, 4))
    # equal rates of several families would hide each other: each family its own marker,
    # nested by size (a line joins the scales where there are several)
    marks = "osD^vPX*"
    for c, fam in enumerate(families):
        rates = [np.mean([x["success_rate"] for x in groups
                          if x["family"] == fam and x["delay_scale"] == s]) for s in scales]
        ax.plot(scales, rates, marker=marks[c % len(marks)], ms=max(3.0, 10.0 - 1.5 * c),
                mfc="none", mew=1.4, lw=1.5, alpha=0.9, label=fam)
    if len(scales) == 1:        # one scale: a readable x range around it
        ax.set_xlim(scales[0] * 0.5, scales[0] * 1.5 if scales[0] > 0 else 1.0)
    if summary.get("certified_delay_scale"):
        ax.axvline(summary["certified_delay_scale"], color="k", ls="--",
                   label=f"certified (margin {summary['delay_margin']:.3g})")
    ax.set_xlabel("delay scale (delays U[0, scale * tau_bar])")
    ax.set_ylabel("success rate")
    ax.set_ylim(-0.05, 1.05)
    ax.grid(alpha=0.3)
    _legend(ax, fontsize=8)
    _margins(fig, left=0.75, bottom=0.55, top=0.15)
    files.append(out / "success_vs_delay.png")
    save_figure(fig, files[-1], dpi=110)
    fig, ax = _subplots(figsize=(5.5, 4))
    # one set of bins for every family, so that equal bars mean equal counts
    every = [x for fam in families for x in t_sync.get(fam, [])]
    bins = np.histogram_bin_edges(every, bins=30) if every else 30
    for fam in families:
        v = t_sync.get(fam, [])
        if v:
            ax.hist(v, bins=bins, alpha=0.5, label=fam)
    ax.set_xlabel("t_sync")
    ax.set_ylabel("samples")
    _legend(ax, fontsize=8)
    _margins(fig, left=0.8, bottom=0.55, top=0.15)
    files.append(out / "t_sync_hist.png")
    save_figure(fig, files[-1], dpi=110)
    if any("variation" in g for g in everything):
        files.append(_plot_robustness(summary, out / "robustness.png"))
    if len({g.get("switch_period", 0.0) for g in everything}) > 1:
        files.append(_plot_switching(summary, out / "success_vs_switch.png"))
    return files


def _plot_switching(summary: dict, path: Path) -> Path:
    """Success rate against the switch period (a fixed graph first, then the periods from
    the longest down), one panel per family, one line per delay variation and scale."""
    groups = summary["groups"]
    families = sorted({g["family"] for g in groups})
    periods = sorted({g["switch_period"] for g in groups},
                     key=lambda p: (p != 0.0, -p))
    labels = ["fixed" if p == 0.0 else f"{p:g}" for p in periods]
    combos = sorted({(g["variation"], g["delay_scale"]) for g in groups})
    fig, axes = _subplots(1, len(families), figsize=(5.2 * len(families), 4.2),
                             squeeze=False, sharey=True)
    for ax, fam in zip(axes[0], families):
        for v, sc in combos:
            rate = []
            for p in periods:
                r = [g["success_rate"] for g in groups if g["family"] == fam
                     and g["variation"] == v and g["delay_scale"] == sc
                     and g["switch_period"] == p]
                rate.append(np.mean(r) if r else np.nan)
            ax.plot(range(len(periods)), rate, marker="o",
                    label=f"{v}, delays up to {sc:g} tau_bar")
        ax.set_xticks(range(len(periods)), labels)
        _rate_axes(ax, fam, "switch period (a new graph of the family every period)")
    return _finish_rates(fig, axes, path)


def _plot_robustness(summary: dict, path: Path) -> Path:
    """Success rate against the delay scale, one panel per family, one line per (delay
    variation, switch period) group, with the constant-delay margin (dashed) and the
    time-varying certificate (dotted) as delay scales."""
    groups = summary["groups"]
    families = sorted({g["family"] for g in groups})
    combos = sorted({(g["variation"], g["switch_period"]) for g in groups})
    fig, axes = _subplots(1, len(families), figsize=(5.2 * len(families), 4.2),
                             squeeze=False, sharey=True)
    tau_bar = summary.get("tau_bar") or 0.0
    tv = summary.get("time_varying_margin")
    marks = "osD^vPX*"
    for ax, fam in zip(axes[0], families):
        for c, (v, sw) in enumerate(combos):
            g = sorted((x for x in groups if x["family"] == fam and x["variation"] == v
                        and x["switch_period"] == sw), key=lambda x: x["delay_scale"])
            if not g:
                continue
            lbl = v + ("" if not sw else f", switch every {sw:g}")
            # lines of equal rates overlap: nested markers of decreasing size show each
            style = dict(marker=marks[c % len(marks)], ms=max(3.0, 10.0 - 1.2 * c),
                         mfc="none", lw=2.2 - 0.2 * min(c, 8), alpha=0.85)
            ax.plot([x["delay_scale"] for x in g],
                    [np.mean([y["success_rate"] for y in groups if y["family"] == fam
                              and y["variation"] == v and y["switch_period"] == sw
                              and y["delay_scale"] == x["delay_scale"]]) for x in g],
                    label=lbl, **style)
        if summary.get("certified_delay_scale"):
            ax.axvline(summary["certified_delay_scale"], color="k", ls="--", lw=1,
                       label=f"constant-delay margin {summary['delay_margin']:.3g}")
        if tv and tau_bar:
            ax.axvline(tv / tau_bar, color="k", ls=":", lw=1.2,
                       label=f"time-varying certificate {tv:.3g}")
        _rate_axes(ax, fam, "delay scale (largest delay / tau_bar)")
    return _finish_rates(fig, axes, path)


def _legend(ax, **kw) -> None:
    """A legend where the axes have labelled artists (an empty one is left out, without
    matplotlib's warning)."""
    if ax.get_legend_handles_labels()[0]:
        ax.legend(**kw)


def _rate_axes(ax, family: str, xlabel: str) -> None:
    ax.set_title(family)
    ax.set_xlabel(xlabel)
    ax.set_ylim(-0.05, 1.05)
    ax.grid(alpha=0.3)


def _finish_rates(fig, axes, path: Path) -> Path:
    """Label, lay out, save and close a row of success-rate panels."""
    axes[0][0].set_ylabel("success rate")
    _legend(axes[0][-1], fontsize=7)
    _margins(fig, left=0.75, bottom=0.55, top=0.3, wspace=0.08)
    save_figure(fig, path, dpi=110)
    return path


def plot_tuning(result: dict, evs: dict, bnd, out: str | Path) -> list[Path]:
    """tune_loss.png (training loss and (rho, eps) per step), tune_sync_error.png (median
    and 10-90 % band of e/e0 on the validation samples), tune_grid.png (validation t_sync
    median over (rho, log eps), certified boundary, the four designs and the path), from the
tuning result (tuning.json's dict), the evaluations (:class:`jaxsync.tune.Evaluation`)
with their sync errors on their times, and the certified boundary ``bnd = (rho,
eps_max(rho))``."""
    out = Path(out)
    hist = result["history"]
    paths = []
    k = [h["step"] for h in hist]
    fig, (a, b) = _subplots(2, 1, figsize=(7, 6), sharex=True)
    a.plot(k, [h["loss"] for h in hist], "o-", ms=3)
    a.set_ylabel("training loss")
    a.grid(alpha=0.3)
    a.set_title("tuning of (rho, eps): loss per step")
    b.semilogy(k, [h["rho"] for h in hist], "o-", ms=3, label="rho")
    b.semilogy(k, [h["eps"] for h in hist], "s-", ms=3, label="eps")
    pr = [h["step"] for h in hist if h["projected"]]
    if pr:
        b.semilogy(pr, [hist[i]["eps"] for i in pr], "rx", label="projected")
    b.set_xlabel("step")
    _legend(b)
    b.grid(alpha=0.3, which="both")
    fig.tight_layout()
    paths.append(out / "tune_loss.png")
    save_figure(fig, paths[-1], dpi=120)

    fig, ax = _subplots(figsize=(8, 5))
    for name, ev in evs.items():
        r = ev.sync_error / ev.sync_error[:, :1]
        r = np.where(np.isfinite(r) & (r > 0), r, np.nan)
        med = np.nanmedian(r, axis=0)
        lo, hi = np.nanquantile(r, 0.1, axis=0), np.nanquantile(r, 0.9, axis=0)
        ts = ev.t_sync_median
        lbl = (f"{name}: rho={ev.rho:.3g}, eps={ev.eps:.3g}, t_sync med "
               f"{'never' if ts is None else f'{ts:.3g}'}")
        line, = ax.semilogy(ev.t, med, label=lbl)
        ax.fill_between(ev.t, lo, hi, color=line.get_color(), alpha=0.2)
    tol = result["settings"]["study"]["tol"]
    ax.axhline(tol, color="k", ls=":", lw=0.8)
    ax.set_xlabel(_time_label(result["time"]))
    ax.set_ylabel("sync error e(t) / e(0) (validation: median, 10-90 %)")
    _legend(ax, fontsize=8)
    ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    paths.append(out / "tune_sync_error.png")
    save_figure(fig, paths[-1], dpi=120)

    g = result["grid"]
    R, E = np.array(g["rho"]), np.array(g["eps"])
    Z = np.array([[np.nan if v is None else v for v in row] for row in g["t_sync_median"]],
                 float)
    fig, ax = _subplots(figsize=(8, 6))

    def edges(v):
        lv = np.log10(v)
        d = np.diff(lv)
        e = np.concatenate([[lv[0] - d[0] / 2], lv[:-1] + d / 2, [lv[-1] + d[-1] / 2]])
        return 10 ** e

    mesh = ax.pcolormesh(edges(R), edges(E), Z.T, shading="flat", cmap="viridis_r")
    fig.colorbar(mesh, ax=ax, label="validation t_sync median (blank: not certified "
                 "or never synchronised)")
    rb, eb = bnd
    ax.plot(rb, eb, "k-", lw=1.5, label="certified boundary eps_max(rho)")
    ax.plot([h["rho"] for h in hist], [h["eps"] for h in hist], ".-", color="tab:red", lw=1,
            ms=3,
            label="optimiser path")
    marks = {"initial": ("o", "auto design"), "paper_rule": ("^", "paper rule"),
             "grid_best": ("s", "grid best"), "final": ("*", "tuned")}
    for name, (m, lbl) in marks.items():
        ev = result[name]
        ts = ev["t_sync_median"]
        ax.plot(ev["rho"], ev["eps"], m, ms=12 if m == "*" else 9, mec="k", mfc="tab:red"
                if name == "final" else "w",
                label=f"{lbl} ({'never' if ts is None else f'{ts:.3g}'})")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlim(edges(R)[0], edges(R)[-1])
    ax.set_ylim(edges(E)[0], edges(E)[-1])
    ax.set_xlabel("rho")
    ax.set_ylabel("eps")
    ax.set_title(f"certified (rho, eps) for tau_bar = {result['tau_bar']}")
    _legend(ax, fontsize=8, loc="lower left")
    fig.tight_layout()
    paths.append(out / "tune_grid.png")
    save_figure(fig, paths[-1], dpi=120)
    return paths
