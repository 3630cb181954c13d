"""Moving delays and switching graphs as whole processes: ``jaxsync simulate --no-traces``
of the paper's agents on one network of N agents (ring plus two random in-edges per agent,
weights U[0.5, 1.5], delays U[0.05, 0.5]), dt = 0.01, T = 100 (10,000 steps), each run a
fresh process with warm caches (one warm-up run per case first), the cases run in turn
round by round (A B C A B C ...), so the ratios to the constant-delay run are taken
within a round (the machine's speed drifts):

* ``constant``: constant delays on the one graph;
* ``sinusoid``: tau_i(t) = tau_i + 0.05 sin(pi t + 2 pi i / N);
* ``switching``: that graph and a second random one, switching every 1.0.

Writes the median wall seconds, the median of the rounds' ratios and the load average to
bench/results/varying_whole.json.

    python bench/varying_whole.py [--N 2000] [--T 100] [--rounds 5]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from importlib import resources
from pathlib import Path
from statistics import median

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent


def _edges(N: int, rng) -> list:
    i = np.concatenate([np.arange(N), np.repeat(np.arange(N), 2)])
    j = np.concatenate([(np.arange(N) - 1) % N, rng.integers(0, N, 2 * N)])
    keep = j != i
    first = np.sort(np.unique(j[keep] * N + i[keep], return_index=True)[1])
    j, i = j[keep][first], i[keep][first]
    a = rng.uniform(0.5, 1.5, len(j))
    return [[int(x), int(y), round(float(w), 6)] for x, y, w in zip(j, i, a)]


def write_cases(folder: Path, N: int, T: float) -> dict[str, Path]:
    """The three scenarios (the network inline), by case name."""
    rng = np.random.default_rng(1)
    types = [str(t) for t in np.array(["a1", "a2", "a3"])[rng.integers(0, 3, N)]]
    g1, g2 = _edges(N, rng), _edges(N, rng)
    delays = [round(float(v), 6) for v in rng.uniform(0.05, 0.5, N)]
    case2 = (resources.files("jaxsync") / "scenarios" / "paper_case2.toml").read_text()
    head = case2[:case2.index("[network]")]
    sim = f"\n[simulation]\nT = {T!r}\ndt = 0.01\npoints = 11\n"
    net = {
        "constant": f"edges = {g1}\n",
        "sinusoid": f"edges = {g1}\n"
                    'delay_variation = { kind = "sinusoid", amplitude = 0.05, '
                    'period = 2.0 }\n',
        "switching": f"graphs = [{g1}, {g2}]\nswitch_period = 1.0\n",
    }
    out = {}
    for name, body in net.items():
        f = folder / f"{name}.toml"
        f.write_text(head + f"[network]\nagents = {json.dumps(types)}\n{body}"
                     f"delays = {delays}\n" + sim)
        out[name] = f
    return out


def run(scenario: Path, out: Path) -> float:
    """One ``jaxsync simulate`` process: its wall seconds."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "jaxsync", "simulate", str(scenario), "--out",
                        str(out), "--no-traces", "--no-plot", "--quiet"], env=env,
                       capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        raise RuntimeError(f"simulate {scenario.name} failed: {r.stderr[-800:]}")
    return wall


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--N", type=int, default=2000)
    ap.add_argument("--T", type=float, default=100.0)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--out", default="varying_whole.json")
    args = ap.parse_args()
    load0 = [round(v, 2) for v in os.getloadavg()]
    with tempfile.TemporaryDirectory() as tmp:
        cases = write_cases(Path(tmp), args.N, args.T)
        walls: dict[str, list[float]] = {k: [] for k in cases}
        for k, f in cases.items():                  # warm-up: caches filled
            run(f, Path(tmp) / f"out_{k}")
        for _ in range(args.rounds):
            for k, f in cases.items():
                walls[k].append(run(f, Path(tmp) / f"out_{k}"))
    ratios = {k: median(w / c for w, c in zip(walls[k], walls["constant"])) for k in cases}
    rec = {"N": args.N, "T": args.T, "dt": 0.01, "steps": int(round(args.T / 0.01)),
           "rounds": args.rounds, "wall_s": walls,
           "median_s": {k: round(median(v), 3) for k, v in walls.items()},
           "vs_constant": {k: round(v, 3) for k, v in ratios.items()},
           "load_before": load0, "load_after": [round(v, 2) for v in os.getloadavg()],
           "cpus": os.cpu_count()}
    (HERE / "results" / args.out).write_text(json.dumps(rec, indent=1) + "\n")
    print(json.dumps({k: rec[k] for k in ("median_s", "vs_constant", "load_before",
                                         "load_after")}, indent=1))


if __name__ == "__main__":
    main()
