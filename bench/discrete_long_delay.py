"""Discrete designs with long delay bounds: whole-process time of ``jaxsync design`` for
tau_bar = 50, 100, 1000 on bench/discrete_long.toml, and the certificate of each design
checked against the lifted companion matrices at a few delays (their spectral radius is
the exact one; the certificate's is an upper bound within 1e-5 for large delays).

    python bench/discrete_long_delay.py [--taus 50 100 1000]

Writes bench/results/discrete_long_delay.json.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from jaxsync import load_scenario  # noqa: E402
from jaxsync.design.certificate import lifted_matrix, spectral_radius_discrete  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--taus", type=int, nargs="+", default=[50, 100, 1000])
    args = ap.parse_args()
    text = (HERE / "discrete_long.toml").read_text()
    rows = []
    for tb in args.taus:
        with tempfile.TemporaryDirectory() as tmp:
            f = Path(tmp) / "disc.toml"
            f.write_text(text.replace("tau_bar = 1000", f"tau_bar = {tb}"))
            out = Path(tmp) / "design.json"
            t0 = time.perf_counter()
            proc = subprocess.run([sys.executable, "-m", "jaxsync", "design", str(f), "--json",
                                   str(out)], capture_output=True, text=True)
            wall = time.perf_counter() - t0
            if proc.returncode:
                sys.exit(proc.stderr)
            d = json.loads(out.read_text())
            sc = load_scenario(f)
        A = sc.target.A
        K = sc.target.B @ np.asarray(d["K"])
        checks = []
        for tau in sorted({0, 1, tb // 10, tb // 2, tb, int(d["delay_margin"])}):
            if tau > 2100:
                continue
            t1 = time.perf_counter()
            exact = float(np.max(np.abs(np.linalg.eigvals(lifted_matrix(A, K, tau)))))
            t_lift = time.perf_counter() - t1
            t1 = time.perf_counter()
            ours = spectral_radius_discrete(A, K, tau)
            t_ours = time.perf_counter() - t1
            checks.append({"tau": tau, "lifted_radius": exact, "radius": ours,
                           "relative_excess": (ours - exact) / exact,
                           "lifted_s": round(t_lift, 3), "ours_s": round(t_ours, 3)})
        row = {"tau_bar": tb, "design_wall_s": round(wall, 2), "rho": d["rho"],
               "eps": d["eps"],
               "delay_margin": d["delay_margin"],
               "margin_is_lower_bound": d["delay_margin_is_lower_bound"],
               "decay_rate": d["decay_rate"], "certified": d["certified"],
               "load_after": [round(v, 2) for v in os.getloadavg()], "lifted_checks": checks}
        rows.append(row)
        print(json.dumps(row), flush=True)
    res = HERE / "results" / "discrete_long_delay.json"
    res.write_text(json.dumps({"rows": rows}, indent=2) + "\n")
    print(f"wrote {res}")


if __name__ == "__main__":
    main()
