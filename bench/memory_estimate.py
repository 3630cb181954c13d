"""The memory estimate that ``jaxsync simulate`` refuses requests by (jaxsync/sim/memory.py)
against the measured peak resident memory of the command, one subprocess per N.

The network: the paper's three agent types in turn on a ring of N agents, delays cycling
through 0.1, 0.2, 0.3, T = 0.1 (10 steps of 0.01), 11 output points, --no-plot. The peak
is ``ru_maxrss`` of the command's process (a wrapper reports RUSAGE_CHILDREN for it
alone). Writes ``bench/results/memory_estimate.json``: per N the estimate by part, the
measured peak and their ratio (the goal: within 2x at N = 10^4 and 10^5), and the growth
above the smallest N, estimated and measured.

    python bench/memory_estimate.py [--sizes 100 10000 100000]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))

from jaxsync import design, load_scenario  # noqa: E402
from jaxsync.sim.api import memory_estimate  # noqa: E402

PAPER = ROOT / "jaxsync" / "scenarios" / "paper_case1.toml"
WRAP = ("import resource, subprocess, sys; rc = subprocess.run(sys.argv[1:]).returncode; "
        "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss); sys.exit(rc)")


def scenario_text(N: int) -> str:
    text = PAPER.read_text()
    head = text[:text.index("[network]")]
    types = ["a1", "a2", "a3"]
    agents = ", ".join(f'"{types[i % 3]}"' for i in range(N))
    edges = ", ".join(f"[{i}, {(i + 1) % N}, 1.0]" for i in range(N))
    delays = ", ".join(("0.1", "0.2", "0.3")[i % 3] for i in range(N))
    return (head + f"[network]\nagents = [{agents}]\nedges = [{edges}]\ndelays = [{delays}]\n"
            "[simulation]\nT = 0.1\ndt = 0.01\npoints = 11\n")


def measure(N: int, tmp: Path) -> dict:
    f = tmp / f"ring{N}.toml"
    f.write_text(scenario_text(N))
    s = load_scenario(f)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        d = design(s)
    est = memory_estimate(s, d, s.simulation.dt, s.simulation.points, s.simulation.dtype)
    cmd = [sys.executable, "-c", WRAP, sys.executable, "-m", "jaxsync", "simulate", str(f),
           "--out", str(tmp / f"out{N}"), "--quiet", "--no-plot"]
    t0 = time.perf_counter()
    res = subprocess.run(cmd, capture_output=True, text=True,
                         env=dict(os.environ, PYTHONPATH=str(ROOT)))
    wall = time.perf_counter() - t0
    if res.returncode != 0:
        raise SystemExit(f"N = {N}: jaxsync simulate failed: {res.stderr.strip()}")
    peak = float(res.stdout.strip().splitlines()[-1]) * 1024      # ru_maxrss is in KiB
    parts = {k: getattr(est, k) for k in ("state", "ring", "tables", "outputs", "python",
                                          "base")}
    return {"N": N, "estimate_bytes": est.total, "estimate_parts": parts,
            "measured_peak_rss_bytes": peak, "ratio_estimate_over_measured": est.total / peak,
            "wall_s": wall, "loadavg": os.getloadavg()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[100, 10_000, 100_000])
    ap.add_argument("--out", default=str(HERE / "results" / "memory_estimate.json"))
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for N in args.sizes:
            r = measure(N, Path(tmp))
            rows.append(r)
            print(f"N = {N:>7}: estimate {r['estimate_bytes'] / 1e6:8.1f} MB, measured peak "
                  f"{r['measured_peak_rss_bytes'] / 1e6:8.1f} MB, ratio "
                  f"{r['ratio_estimate_over_measured']:.2f} ({r['wall_s']:.0f} s)")
    # the sharper comparison: what the request adds above the smallest N, estimated and
    # measured (the interpreter's and JAX's own memory cancel)
    r0 = rows[0]
    for r in rows[1:]:
        est = r["estimate_bytes"] - r0["estimate_bytes"]
        got = r["measured_peak_rss_bytes"] - r0["measured_peak_rss_bytes"]
        r["growth_over_smallest_N"] = {"estimate_bytes": est, "measured_bytes": got,
                                       "ratio": est / got if got > 0 else None}
        print(f"N = {r['N']:>7}: above N = {r0['N']}: estimate {est / 1e6:.1f} MB, measured "
              f"{got / 1e6:.1f} MB")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"what": "jaxsync simulate: memory estimate vs peak RSS",
                               "rows": rows}, indent=2) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
