"""Scaling curves: agent-steps/s, compile time and peak memory against N and batch size.

jaxsync (float64, float32; the compiled kernel, and float64 also with the JAX step
alone, ``kernel: jax``) and the NumPy RK4 loop against N (one network, the paper's
agent mix), and jaxsync against the batch size (samples of N = 50), with compile time and
peak memory per point.

    python bench/scaling.py                       # both sweeps, lean sets (~5 min)
    python bench/scaling.py --full                # the recorded sets (~11 min)
    python bench/scaling.py --part size --sizes 10 1000 100000
    python bench/scaling.py --part batch --batches 1 16 256 1024 --devices 1 2

Every point runs in a fresh subprocess, so its compile time is a cold compile and its
peak memory (``ru_maxrss``, which includes the ~0.3 GB of the Python + JAX runtime; the
RSS before simulating is recorded too) is its own. ``--devices 2`` forces two XLA CPU
devices (``--xla_force_host_platform_device_count=2``), over which run_batch shards the
batch (one per core). The compiled kernel runs on one thread per call (``threads``: 1)
except in the size sweep's 2-thread points (one network's agents split over 2 threads,
N >= 10,000). Steps per point: about --work agent-steps per repeat (at least 20
steps). Writes bench/results/scaling.json (merged with earlier points of other parts).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


# --------------------------------------------------------------------------- worker

def worker(spec: dict) -> dict:
    sys.path.insert(0, str(HERE))
    from common import load, max_rss_mb, median, paper_model
    from throughput import NumpyRK4
    from jaxsync.sim.batch import run_batch
    from jaxsync.sim.network import pack

    N, B, dt = spec["N"], spec.get("batch", 1), 0.01
    models = [paper_model(N, seed=k) for k in range(B)]
    steps = max(20, int(round(spec["work"] / (N * B))))
    if spec.get("max_steps"):
        steps = min(steps, spec["max_steps"])
    out = dict(spec, steps=steps, dt=dt)
    if spec["kind"] == "numpy":
        import tracemalloc
        sim = NumpyRK4(models[0], dt)
        out["rss_before_mb"] = max_rss_mb()
        walls = []
        for r in range(spec["repeats"]):
            if r == 0:
                tracemalloc.start()
            t0 = time.perf_counter()
            sim.run(steps)
            walls.append(time.perf_counter() - t0)
            if r == 0:
                out["tracemalloc_peak_mb"] = tracemalloc.get_traced_memory()[1] / 2 ** 20
                tracemalloc.stop()
        out["wall_s"] = walls[1:] if len(walls) > 1 else walls  # first has tracemalloc on
        out["agent_steps_per_s"] = N * steps / median(out["wall_s"])
    else:
        import jax
        pk = pack(models, dt, tau_max=0.6)
        T = steps * dt
        out["rss_before_mb"] = max_rss_mb()
        out["devices"] = len(jax.devices())
        t0 = time.perf_counter()
        km = out["kernel"] = spec.get("kernel", "c")
        th = spec.get("threads", 1)        # the kernel's threads per call (one core: 1)
        run_batch(pk, T, dt, points=2, record_y=False, dtype=spec["dtype"], kernel_mode=km,
                  kernel_threads=th)
        out["compile_plus_first_run_s"] = time.perf_counter() - t0
        walls = []
        for _ in range(spec["repeats"]):
            walls.append(run_batch(pk, T, dt, points=2, record_y=False,
                                   dtype=spec["dtype"], kernel_mode=km,
                                   kernel_threads=th).wall)
        out["wall_s"] = walls
        out["compile_s_est"] = out["compile_plus_first_run_s"] - median(walls)
        out["agent_steps_per_s"] = N * B * steps / median(walls)
        # samples of T = 20 (2000 steps) per second, from the measured rate
        out["samples_T20_per_s"] = B * steps / median(walls) / 2000
    out["max_rss_mb"] = max_rss_mb()
    out["load"] = load()
    return out


def run_point(spec: dict, timeout: float) -> dict:
    env = dict(os.environ)
    if spec.get("devices", 1) > 1:
        env["XLA_FLAGS"] = (
            env.get("XLA_FLAGS", "")
            + f" --xla_force_host_platform_device_count={spec['devices']}").strip()
    t0 = time.perf_counter()
    try:
        p = subprocess.run([sys.executable, __file__, "--worker", json.dumps(spec)],
                           capture_output=True, text=True, timeout=timeout, env=env)
    except subprocess.TimeoutExpired:
        return dict(spec, error=f"timeout after {timeout} s")
    lines = [ln for ln in p.stdout.splitlines() if ln.startswith("{")]
    if p.returncode != 0 or not lines:
        return dict(spec, error=p.stderr[-2000:])
    rec = json.loads(lines[-1])
    rec["process_wall_s"] = time.perf_counter() - t0
    return rec


# --------------------------------------------------------------------------- main

def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--part", choices=["size", "batch", "all"], default="all")
    ap.add_argument("--full", action="store_true",
                    help="the recorded sets: 9 sizes f64, 5 f32 and NumPy, 6 batch sizes")
    ap.add_argument("--sizes", type=int, nargs="+", default=None,
                    help="float64 sizes (default 10 100 1000 10000 100000)")
    ap.add_argument("--float32-sizes", type=int, nargs="*", default=None,
                    help="default 100 10000 100000")
    ap.add_argument("--numpy-sizes", type=int, nargs="*", default=None,
                    help="default 100 1000 100000")
    ap.add_argument("--batches", type=int, nargs="+", default=None,
                    help="default 1 16 256 1024")
    ap.add_argument("--batch-N", type=int, default=50)
    ap.add_argument("--devices", type=int, nargs="+", default=[1, 2],
                    help="CPU device counts for the float64 batch sweep")
    ap.add_argument("--work", type=float, default=3e6, help="agent-steps per repeat")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--timeout", type=float, default=300)
    ap.add_argument("--out", default=str(HERE / "results" / "scaling.json"))
    args = ap.parse_args()
    full = {"sizes": [10, 30, 100, 300, 1000, 3000, 10000, 30000, 100000],
            "float32_sizes": [10, 100, 1000, 10000, 100000],
            "numpy_sizes": [10, 100, 1000, 10000, 100000],
            "batches": [1, 4, 16, 64, 256, 1024]}
    lean = {"sizes": [10, 100, 1000, 10000, 100000], "float32_sizes": [100, 10000, 100000],
            "numpy_sizes": [100, 1000, 100000], "batches": [1, 16, 256, 1024]}
    for k, v in (full if args.full else lean).items():
        if getattr(args, k) is None:
            setattr(args, k, v)
    if args.worker:
        print(json.dumps(worker(json.loads(args.worker))))
        return
    sys.path.insert(0, str(HERE))
    from common import load, machine

    specs = []
    if args.part in ("size", "all"):
        for N in args.sizes:
            specs.append({"sweep": "size", "kind": "jax", "dtype": "float64", "N": N})
        # one network, its agents on 2 threads
        for N in [N for N in args.sizes if N >= 10000]:
            specs.append({"sweep": "size", "kind": "jax", "dtype": "float64", "N": N,
                          "threads": 2})
        for N in args.sizes:        # the same without the compiled kernel (the JAX step)
            specs.append({"sweep": "size", "kind": "jax", "dtype": "float64", "N": N,
                          "kernel": "jax"})
        for N in args.float32_sizes:
            specs.append({"sweep": "size", "kind": "jax", "dtype": "float32", "N": N})
        for N in args.numpy_sizes:
            specs.append({"sweep": "size", "kind": "numpy", "dtype": "float64", "N": N,
                          "work": args.work / 10})
    if args.part in ("batch", "all"):
        for dev in args.devices:
            for dtype in (["float64", "float32"] if dev == 1 else ["float64"]):
                for B in args.batches:
                    specs.append({"sweep": "batch", "kind": "jax", "dtype": dtype,
                                  "N": args.batch_N, "batch": B, "devices": dev})
    out = Path(args.out)
    old = json.loads(out.read_text()) if out.exists() else {"points": []}
    keep = {"size": args.part == "batch", "batch": args.part == "size"}
    rec = {"benchmark": "scaling", "machine": machine(), "started": time.ctime(),
           "load_at_start": load(),
           "points": [p for p in old.get("points", []) if keep.get(p.get("sweep"), False)]}
    if keep["size"] or keep["batch"]:
        rec["note"] = "points of the other sweep kept from an earlier run"
    for s in specs:
        s.setdefault("work", args.work)
        s.setdefault("repeats", args.repeats)
        r = run_point(s, args.timeout)
        rec["points"].append(r)
        if "error" in r:
            print(f"{s}: ERROR {r['error'][-300:]}", flush=True)
        else:
            extra = (f", compile {r['compile_s_est']:.2f} s" if "compile_s_est" in r else "")
            print(f"{r['sweep']:5s} {r['kind']:5s} {r.get('kernel', 'c')} {r['dtype']} "
                  f"threads={r.get('threads', 1)} N={r['N']:>6} "
                  f"B={r.get('batch', 1):>4} dev={r.get('devices', 1)}: "
                  f"{r['agent_steps_per_s']:.3g} agent-steps/s{extra}, "
                  f"max RSS {r['max_rss_mb']:.0f} MB, load {r['load'][0]}", flush=True)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(rec, indent=2) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
