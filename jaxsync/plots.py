"""Matplotlib figures (Agg backend: no screen needed)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def _outputs_axes(ax_y, ax_e, res, title: str):
    t, y = res.t, res.y
    for i in range(y.shape[1]):
        for k in range(y.shape[2]):
            lbl = f"agent {i + 1} ({res.model.types[i]})" + (f", y{k + 1}" if y.shape[2] > 1 else "")
            ax_y.plot(t, y[:, i, k], lw=1.2, label=lbl)
    ax_y.set_title(title)
    ax_y.set_xlabel("t" if res.model.time == "continuous" else "step")
    ax_y.set_ylabel("outputs $y_i$")
    ax_y.legend(fontsize=7, ncol=2)
    ax_y.grid(alpha=0.3)
    e = np.where(res.sync_error > 0, res.sync_error, np.nan)
    ax_e.semilogy(t, e, lw=1.2, label=title)
    if np.isfinite(res.t_sync):
        ax_e.axvline(res.t_sync, ls="--", lw=0.8, color=ax_e.lines[-1].get_color())
    ax_e.set_xlabel("t" if res.model.time == "continuous" else "step")
    ax_e.set_ylabel(r"sync error $\max_{i,j}|y_i - y_j|$")
    ax_e.grid(alpha=0.3, which="both")


def plot_outputs(res, path: str | Path) -> Path:
    """Outputs of all agents over time and the sync error on a log scale."""
    fig, (a, b) = plt.subplots(2, 1, figsize=(8, 7), sharex=True)
    _outputs_axes(a, b, res, f"N = {res.model.N}")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return Path(path)


def plot_cases(results: dict, path: str | Path) -> Path:
    """The paper's promised figure: outputs of all agents (each case), sync errors."""
    n = len(results)
    fig, axes = plt.subplots(n + 1, 1, figsize=(8, 3.2 * (n + 1)))
    for ax, (name, res) in zip(axes[:-1], results.items()):
        _outputs_axes(ax, axes[-1], res, name)
    axes[-1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return Path(path)
