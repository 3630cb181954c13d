"""Plots of the recorded benchmark JSON (bench/results/*.json -> bench/results/*.png).

    python bench/plots.py

accuracy_<tag>.png  work-precision: max error against the reference vs wall time
scaling_N.png       agent-steps/s, compile time and peak memory against N
scaling_batch.png   agent-steps/s and samples/s against the batch size (N = 50)
roofline.png        achieved GFLOP/s against arithmetic intensity, with the measured
                    matmul and bandwidth ceilings
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from records import runs  # noqa: E402

RES = Path(__file__).resolve().parent / "results"


def _load(name):
    p = RES / name
    return json.loads(p.read_text()) if p.exists() else None


def _save(fig, out: Path, dpi: int) -> Path:
    fig.tight_layout()
    fig.savefig(out, dpi=dpi)
    plt.close(fig)
    return out


def accuracy(path: Path) -> Path:
    rec = json.loads(path.read_text())
    fig, ax = plt.subplots(figsize=(6.4, 4.6))
    jx = [c for c in rec["contenders"] if c.get("contender") == "jaxsync"]
    for dt_ in ("float64", "float32"):
        pts = sorted([c for c in jx if c["dtype"] == dt_], key=lambda c: c["dt"])
        if pts:
            ax.loglog([c["wall_median_s"] for c in pts], [c["max_abs_error"] for c in pts],
                      "o-" if dt_ == "float64" else "s", label=f"jaxsync {dt_} (RK4, dt "
                      + ", ".join(f"{c['dt']:g}" for c in pts) + ")")
    for c in rec["contenders"]:
        name = c.get("contender", "")
        if name == "jitcdde" and c.get("points"):
            pts = sorted(c["points"], key=lambda p: p["rtol"])
            ax.loglog([p["wall_s"] for p in pts], [p["max_abs_error"] for p in pts], "^-",
                      label="jitcdde (rtol " + ", ".join(f"{p['rtol']:.0e}" for p in pts)
                      + f"; + {c.get('compile_s', float('nan')):.0f} s compile)")
        elif name.startswith("numpy"):
            ax.loglog([c["wall_s"]], [c["max_abs_error"]], "D",
                      label="NumPy RK4 loop, dt 0.01")
        elif name.startswith("scipy") and "wall_s" in c:
            lab = f"SciPy method of steps (DOP853, rtol {c['rtol']:.0e})"
            if c.get("extrapolated"):
                lab += (f", time extrapolated from [0, {c['horizon']:g}], error on "
                        f"[0, {c['horizon']:g}] only")
            ax.loglog([c.get("wall_s_extrapolated", c["wall_s"])], [c["max_abs_error"]], "v",
                      label=lab)
        elif name.startswith("ddeint") and "wall_s" in c:
            ax.loglog([c["wall_s"]], [c["max_abs_error"]], "x", ms=9,
                      label=f"ddeint (grid {c['grid_step']:g})")
    ax.set_xlabel("wall time [s] (compile excluded)")
    ax.set_ylabel("max |y - y_ref| over the output grid")
    ax.set_title(f"N = {rec['N']}, T = {rec['T']:g}, paper's agent mix "
                 f"(load {rec['machine']['load_at_start'][0]})", fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    out = path.with_suffix(".png")
    _save(fig, out, 120)
    return out


def scaling() -> list[Path]:
    rec = _load("scaling.json")
    if not rec:
        return []
    outs = []
    pts = [p for p in rec["points"] if "error" not in p]
    size = [p for p in pts if p["sweep"] == "size"]
    if size:
        fig, axs = plt.subplots(1, 3, figsize=(13, 4))
        for kind, dtype, km, th, st in (("jax", "float64", "c", 1, "o-"),
                                        ("jax", "float32", "c", 1, "s-"),
                                        ("jax", "float64", "c", 2, "^-"),
                                        ("jax", "float64", "jax", 1, "o:"),
                                        ("numpy", "float64", None, 1, "D--")):
            s = sorted([p for p in size if p["kind"] == kind and p["dtype"] == dtype
                        and p.get("threads", 1) == th
                        and (kind == "numpy" or p.get("kernel", "jax") == km)],
                       key=lambda p: p["N"])
            if not s:
                continue
            lab = ("NumPy RK4 loop" if kind == "numpy" else
                   f"jaxsync {dtype}" + (" (JAX step alone)" if km == "jax" else "")
                   + (f", kernel on {th} threads" if th > 1 else ""))
            axs[0].loglog([p["N"] for p in s], [p["agent_steps_per_s"] for p in s], st,
                          label=lab)
            if kind == "jax":
                axs[1].semilogx([p["N"] for p in s], [p["compile_s_est"] for p in s], st,
                                label=lab)
            axs[2].loglog([p["N"] for p in s], [p["max_rss_mb"] for p in s], st, label=lab)
        axs[0].axhline(1e7, color="gray", ls=":", label="goal 1e7")
        axs[0].set_ylabel("agent-steps / s")
        axs[1].set_ylabel("compile time [s] (first call - warm call)")
        axs[2].set_ylabel("peak RSS of the process [MB]")
        for a in axs:
            a.set_xlabel("N (one network)")
            a.grid(True, which="both", alpha=0.3)
            a.legend(fontsize=8)
        fig.suptitle("Scaling with N (paper's agent mix, dt = 0.01; one subprocess per point)",
                     fontsize=10)
        outs.append(_save(fig, RES / "scaling_N.png", 110))
    batch = [p for p in pts if p["sweep"] == "batch"]
    if batch:
        fig, axs = plt.subplots(1, 2, figsize=(10, 4))
        for dtype, dev, st in (("float64", 1, "o-"), ("float32", 1, "s-"),
                               ("float64", 2, "^-")):
            s = sorted([p for p in batch
                        if p["dtype"] == dtype and p.get("devices", 1) == dev],
                       key=lambda p: p["batch"])
            if not s:
                continue
            lab = f"{dtype}, {dev} CPU device{'s' if dev > 1 else ''}"
            axs[0].loglog([p["batch"] for p in s], [p["agent_steps_per_s"] for p in s], st,
                          label=lab)
            axs[1].loglog([p["batch"] for p in s], [p["samples_T20_per_s"] for p in s], st,
                          label=lab)
        axs[0].set_ylabel("agent-steps / s")
        axs[1].set_ylabel("samples / s (T = 20, dt = 0.01)")
        for a in axs:
            a.set_xlabel("batch size (samples of N = 50)")
            a.grid(True, which="both", alpha=0.3)
            a.legend(fontsize=8)
        outs.append(_save(fig, RES / "scaling_batch.png", 110))
    return outs


def roofline() -> list[Path]:
    rec = _load("roofline.json")
    if not rec:
        return []
    import numpy as np
    fig, ax = plt.subplots(figsize=(7, 5))
    bws = {r["level"]: r["gbytes_per_s"] for r in rec["bandwidth"] if "level" in r}
    x = np.logspace(-2.5, 2.5, 200)
    colors = {"float64": "C0", "float32": "C1"}
    for dtype in ("float64", "float32"):
        dense = sorted([r for r in rec["matmul"] if " dense " in r["what"]
                        and r["dtype"] == dtype], key=lambda r: -r["gflops"])
        if dense:
            for lev, ls in (("L2", "-"), ("DRAM", ":")):
                if lev in bws:
                    ax.loglog(x, np.minimum(dense[0]["gflops"], bws[lev] * x),
                              color=colors[dtype], lw=1, ls=ls,
                              label=f"roof: {dense[0]['what'].split()[0]} dense matmul "
                              f"{dtype} {dense[0]['gflops']:.0f} GFLOP/s, {lev} triad "
                              f"{bws[lev]:.0f} GB/s")
        for r in rec["matmul"]:
            if r["what"].startswith("jax thin") and r["dtype"] == dtype:
                ax.loglog([r["intensity_flop_per_byte"]], [r["gflops"]], "x",
                          color=colors[dtype])
                ax.annotate(r["what"][9:], (r["intensity_flop_per_byte"], r["gflops"]),
                            fontsize=6, color=colors[dtype])
        dev2 = (runs(_load("roofline_dev2.json")) or [{"points": []}])[-1]   # the newest run
        for p in rec["points"] + dev2["points"]:
            if p["dtype"] == dtype:
                kern = p.get("kernel", "jax") == "c"
                ax.loglog([p["intensity_xla_flop_per_byte"]], [p["gflops_model"]],
                          "o" if p["N"] <= 5000 else "s", color=colors[dtype], ms=8,
                          mfc=colors[dtype] if kern else "none",
                          label=f"jaxsync {'kernel' if kern else 'JAX'} N = {p['N']} x "
                                f"{p.get('devices', 1)} dev {dtype}: {p['gflops_model']:.2f} "
                                f"GFLOP/s ({100 * p['fraction_of_dense_matmul']:.1f}% of "
                                "dense)")
    ax.set_xlabel("arithmetic intensity [FLOP / byte] (XLA cost analysis of one RK4 step; "
                  "x: thin matmuls, compulsory bytes)", fontsize=8)
    ax.set_ylabel("GFLOP/s (model FLOPs x measured rate)")
    ax.set_title("Roofline, this machine, one run", fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=6, loc="lower right")
    return [_save(fig, RES / "roofline.png", 120)]


def main() -> None:
    import argparse
    global RES
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--results", default=str(RES))
    RES = Path(ap.parse_args().results)
    outs = [accuracy(p) for p in sorted(RES.glob("accuracy_*.json"))]
    outs += scaling() + roofline()
    for o in outs:
        print(f"wrote {o}")


if __name__ == "__main__":
    main()
