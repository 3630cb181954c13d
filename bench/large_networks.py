"""Large networks through the command line: ``jaxsync simulate --no-traces`` of the paper's
agents on N agents (ring plus two random in-edges per agent, weights U[0.5, 1.5], delays
U[0, 0.5]), the network given as files beside the scenario (types.npy, edges.npz,
delays.npy), each run a fresh process with warm caches.

Per N and thread count (``JAXSYNC_THREADS``): the whole process's wall time and peak
resident memory at two horizons; the stepping time is their difference (the steps between
the two horizons), the overhead the whole process minus its own stepping. The final sync
errors of the thread counts are compared (the kernel's agent split must not change
them beyond rounding).

    python bench/large_networks.py --sizes 100000 --threads 1 2 --T 1 2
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

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent


def write_network(folder: Path, N: int, T: float, seed: int = 1) -> Path:
    """The scenario and its three files; returns the scenario's path."""
    rng = np.random.default_rng(seed)
    types = np.array(["a1", "a2", "a3"])[rng.integers(0, 3, N)]
    i = np.concatenate([np.arange(N), np.repeat(np.arange(N), 2)])
    j = np.concatenate([(np.arange(N) - 1) % N, rng.integers(0, N, 2 * N)])
    keep = j != i
    first = np.sort(np.unique(j[keep] * N + i[keep], return_index=True)[1])
    j, i = j[keep][first], i[keep][first]
    np.save(folder / "types.npy", types)
    np.savez(folder / "edges.npz", j=j, i=i, a=rng.uniform(0.5, 1.5, len(j)))
    np.save(folder / "delays.npy", rng.uniform(0.0, 0.5, N))
    case2 = (resources.files("jaxsync") / "scenarios" / "paper_case2.toml").read_text()
    f = folder / f"s_T{T:g}.toml"
    f.write_text(case2[:case2.index("[network]")] + '[network]\nagents = "types.npy"\n'
                 'edges = "edges.npz"\ndelays = "delays.npy"\n\n[simulation]\n'
                 f"T = {T!r}\ndt = 0.01\npoints = 11\n")
    return f


def run(scenario: Path, out: Path, threads: int) -> dict:
    """One ``jaxsync simulate`` process: wall seconds, peak RSS (bytes), its result."""
    env = dict(os.environ, JAXSYNC_THREADS=str(threads), PYTHONPATH=str(ROOT))
    t0 = time.perf_counter()
    p = subprocess.Popen([sys.executable, "-m", "jaxsync", "simulate", str(scenario), "--out",
                          str(out), "--no-traces", "--no-plot", "--quiet"], env=env,
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(p.pid, 0)
    wall = time.perf_counter() - t0
    err = p.stderr.read().decode()
    p.returncode = os.waitstatus_to_exitcode(status)
    if p.returncode:
        raise SystemExit(f"simulate failed ({p.returncode}): {err}")
    res = json.loads((out / "result.json").read_text())
    return {"wall": wall, "rss": usage.ru_maxrss * 1024, "result": res}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[100_000])
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--T", type=float, nargs=2, default=[1.0, 2.0])
    ap.add_argument("--repeat", type=int, default=1,
                    help="runs per horizon; the fastest counts (others' load only adds)")
    ap.add_argument("--note", default="")
    ap.add_argument("--out", type=Path, default=HERE / "results" / "large_networks.json")
    args = ap.parse_args()
    rows = []
    for N in args.sizes:
        work = Path(tempfile.mkdtemp(prefix=f"large-{N}-"))
        files = [write_network(work, N, T) for T in args.T]
        run(files[0], work / "warm", max(args.threads))       # fill the caches
        for k in args.threads:
            a, b = (min((run(f, work / f"o{k}_{n}", k) for _ in range(args.repeat)),
                        key=lambda r: r["wall"]) for n, f in enumerate(files))
            steps = round((args.T[1] - args.T[0]) / 0.01)
            stepping = b["wall"] - a["wall"]
            own = round(args.T[1] / 0.01) * stepping / steps
            row = {"N": N, "threads": k, "wall_T1": a["wall"], "wall_T2": b["wall"],
                   "stepping_per_step": stepping / steps,
                   "agent_steps_per_s": N * steps / stepping,
                   "overhead": b["wall"] - own, "peak_rss": max(a["rss"], b["rss"]),
                   "rss_per_agent": max(a["rss"], b["rss"]) / N,
                   "sync_error_final": b["result"]["sync_error_final"]}
            rows.append(row)
            print(json.dumps(row), flush=True)
    for N in args.sizes:
        errs = [r["sync_error_final"] for r in rows if r["N"] == N]
        if len(errs) > 1:
            rel = max(abs(e - errs[0]) for e in errs) / abs(errs[0])
            print(f"N = {N}: final sync error over thread counts, relative spread {rel:.2e}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"T": args.T, "repeat": args.repeat, "note": args.note,
                                    "rows": rows}, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
