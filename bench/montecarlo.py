"""Monte-Carlo throughput: samples per second of a batch of 1024 networks of
N = 50 (the paper's agent mix, each sample its own random graph, delays and initial
states), against running them one at a time, and of a whole study (run_study).

    python bench/montecarlo.py                 # batch 1024, T = 20, dt = 0.01, + study
    python bench/montecarlo.py --devices 2     # the batch sharded over 2 XLA CPU devices
    python bench/montecarlo.py --threads 2 --no-study   # one device, the kernel on 2 threads
    python bench/montecarlo.py --no-study --batch 256

The batch and the one-at-a-time runs use one fixed layout (agent slots, padded edges,
tau_max = 0.6), so each compiles once; compile is done on a short horizon with the same
compiled chunk (chunk_outputs = 10, stride 10 steps) and excluded. One at a time: a
representative subset (--single, default 16 samples, each timed warm) extrapolated to the
batch size. Times are whole run_batch calls (packing excluded, device transfer
included), which the record says (``extrapolated_from``). The study is
bench/study_mc.toml (2 families x 128 samples, N = 50, T = 20) through
jaxsync.study.runner.run_study into a temporary folder, timed whole (compile included).

Writes bench/results/montecarlo[_dev<d>][_threads<t>].json.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=1024)
    ap.add_argument("--N", type=int, default=50)
    ap.add_argument("--T", type=float, default=20.0)
    ap.add_argument("--single", type=int, default=16, help="one-at-a-time subset size")
    ap.add_argument("--dtype", default="float64")
    ap.add_argument("--devices", type=int, default=1)
    ap.add_argument("--threads", type=int, default=None,
                    help="the compiled kernel's threads per call (default: $JAXSYNC_THREADS, "
                         "else the cores over the devices)")
    ap.add_argument("--study", action=argparse.BooleanOptionalAction, default=True)
    args = ap.parse_args()
    sys.path.insert(0, str(HERE))
    from common import ensure_cpu_devices
    ensure_cpu_devices(args.devices)

    import numpy as np
    from common import load, machine, max_rss_mb, median, paper_model, write

    import jax
    import jaxsync
    from jaxsync.sim.batch import run_batch
    from jaxsync.sim.network import pack

    dt, T, N, B = 0.01, args.T, args.N, args.batch
    models = [paper_model(N, seed=k) for k in range(B)]
    slots = tuple(max(sum(1 for t in m.types if t == name) for m in models)
                  for name in ("a1", "a2", "a3"))
    E = max(len(m.edges) for m in models)
    kw = dict(tau_max=0.6, type_slots=slots, n_edges=E, type_names=("a1", "a2", "a3"))
    run = dict(points=int(round(T / dt / 10)) + 1, record_y=False, dtype=args.dtype,
               chunk_outputs=10, kernel_threads=args.threads)
    warm = dict(run, points=11)              # T = 1: the same chunk (stride 10, 10 outputs)
    rec = {"benchmark": "montecarlo", "N": N, "T": T, "dt": dt, "dtype": args.dtype,
           "devices": [str(d) for d in jax.devices()], "machine": machine(),
           "kernel_threads": args.threads or os.environ.get("JAXSYNC_THREADS")}

    # ---- the batch
    pk = pack(models, dt, **kw)
    t0 = time.perf_counter()
    run_batch(pk, 1.0, dt, **warm)                      # compiles the chunk (stride 10)
    rec["batch_compile_plus_short_run_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    r = run_batch(pk, T, dt, **run)
    call = time.perf_counter() - t0
    rec["batch"] = {"samples": B, "wall_s": call, "wall_in_simulation_s": r.wall,
                    "load": load(), "samples_per_s": B / call,
                    "agent_steps_per_s": B * N * r.steps / call,
                    "converged": int(np.sum(np.isfinite(r.t_sync))),
                    "max_rss_mb": max_rss_mb()}
    print(f"batch of {B} x N = {N}, T = {T}: {call:.3g} s, {B / call:.3g} samples/s, "
          f"{B * N * r.steps / call:.3g} agent-steps/s (load {load()[0]})", flush=True)

    # ---- one at a time (same layout; a subset, extrapolated)
    k = min(args.single, B)
    singles = [pack([m], dt, **kw) for m in models[:k]]
    run_batch(singles[0], 1.0, dt, **warm)                # compile for batch size 1
    walls, loads = [], []
    for p in singles:
        t0 = time.perf_counter()
        run_batch(p, T, dt, **run)
        walls.append(time.perf_counter() - t0)
        loads.append(load())
    per = float(np.mean(walls))
    rec["one_at_a_time"] = {"timed_samples": k, "wall_s": walls, "load": loads,
                            "mean_wall_per_sample_s": per, "median_wall_s": median(walls),
                            "extrapolated_from": f"{k} of {B} samples timed, mean x {B}",
                            "extrapolated_total_s": per * B, "samples_per_s": 1.0 / per}
    rec["speedup_batch_over_one_at_a_time"] = per * B / rec["batch"]["wall_s"]
    print(f"one at a time: {per:.3g} s per sample ({k} timed), extrapolated {per * B:.3g} s "
          f"for {B}: batch speed-up {rec['speedup_batch_over_one_at_a_time']:.1f}x",
          flush=True)

    # ---- a whole study
    if args.study:
        s = jaxsync.load_scenario(HERE / "study_mc.toml")
        with tempfile.TemporaryDirectory() as d:
            t0 = time.perf_counter()
            summ = jaxsync.run_study(s, d, progress=False)
            wall = time.perf_counter() - t0
        n = sum(g["samples"] for g in summ["groups"])
        rec["study"] = {"file": "bench/study_mc.toml", "samples": n, "wall_s": wall,
                        "samples_per_s": n / wall, "load": load(),
                        "note": "whole run_study: design, sampling, compile, simulation, "
                                "SQLite, summary and plots"}
        print(f"study ({n} samples of N = 50, T = 20): {wall:.3g} s, {n / wall:.3g} samples/s",
              flush=True)
    name = "montecarlo" + (f"_dev{args.devices}" if args.devices > 1 else "") + (
        f"_threads{args.threads}" if args.threads else "") + ".json"
    print(f"wrote {write(name, rec)}")


if __name__ == "__main__":
    main()
