"""The whole GPU measurement in one script, unchanged on any CUDA machine with a
CUDA build of JAX (``pip install -U "jax[cuda12]"``); a few minutes on one device.

    python bench/gpu_all.py                # or: bash bench/gpu.sh
    python bench/gpu_all.py --quick        # ~1 minute
    python bench/gpu_all.py --smoke        # tiny sizes, runs on CPU too (CI check)

Measured, float32 and float64 (the paper's agent mix, dt = 0.01, each point compiled
once, compile time recorded, medians of warm repeats):

1. the device's matmul rate: dense 4096 x 4096 and thin (1e6, 8) @ (8, 8) (jax.jit);
2. one network against N (1e3 .. 1e6): agent-steps/s, compile, peak device memory;
3. a batch of N = 50 samples against the batch size (1 .. 16384): samples/s;
4. with several devices: the batch sharded over all of them (run_batch's default)
   against one device (shard=False), the same batch;
5. N = 100, T = 20 (the size bench/accuracy.py compares with jitcdde): wall time.

Writes bench/results/gpu_<platform>_<device kind>.json and prints a table.
"""

from __future__ import annotations

import argparse
import json
import platform
import re
import statistics
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

import numpy as np  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

import jaxsync  # noqa: E402
from jaxsync.design.scenario_design import design  # noqa: E402
from jaxsync.sim.batch import run_batch  # noqa: E402
from jaxsync.sim.network import pack  # noqa: E402

sys.path.insert(0, str(HERE))
from common import load, paper_mix_network, time_median  # noqa: E402


def peak_mem_mb(dev):
    try:
        st = dev.memory_stats() or {}
        return st.get("peak_bytes_in_use", 0) / 2 ** 20
    except Exception:
        return None


def timed_runs(pk, T, dtype, repeats, shard=True, points=2):
    t0 = time.perf_counter()
    run_batch(pk, T, 0.01, points=points, record_y=False, dtype=dtype, shard=shard)
    first = time.perf_counter() - t0
    walls = []
    for _ in range(repeats):
        r = run_batch(pk, T, 0.01, points=points, record_y=False, dtype=dtype, shard=shard)
        walls.append(r.wall)
    w = statistics.median(walls)
    return {"compile_plus_first_run_s": first, "compile_s_est": first - w, "wall_s": walls,
            "wall_median_s": w, "_sync_error": r.sync_error}


def matmul(dtype, n_dense, rows_thin):
    out = []
    key = jax.random.PRNGKey(0)
    a = jax.random.normal(key, (n_dense, n_dense), dtype)
    f = jax.jit(lambda x, y: x @ y)
    t = time_median(lambda: f(a, a).block_until_ready())
    out.append({"what": f"dense {n_dense}^2", "dtype": dtype,
                "gflops": 2 * n_dense ** 3 / t / 1e9})
    x = jax.random.normal(key, (rows_thin, 8), dtype)
    M = jnp.asarray(np.linalg.qr(np.random.default_rng(0).standard_normal((8, 8)))[0], dtype)
    reps = 100
    g = jax.jit(lambda x, M: jax.lax.fori_loop(0, reps, lambda i, x: x @ M, x))
    t = time_median(lambda: g(x, M).block_until_ready())
    out.append({"what": f"thin ({rows_thin}, 8) @ (8, 8)", "dtype": dtype,
                "gflops": 2 * rows_thin * 64 * reps / t / 1e9})
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--smoke", action="store_true", help="tiny sizes (any backend)")
    ap.add_argument("--dtypes", nargs="+", default=["float32", "float64"])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    if args.smoke:
        sizes, batches, steps_N, dense, thin, multi_B = [100], [4], 50, 256, 10000, 8
    elif args.quick:
        sizes, batches, steps_N, dense, thin, multi_B = [10000, 1000000], [1, 1024], 200, \
            4096, 1000000, 4096
    else:
        sizes, batches, steps_N, dense, thin, multi_B = [1000, 10000, 100000, 1000000], \
            [1, 64, 1024, 16384], 500, 4096, 1000000, 16384
    devs = jax.devices()
    rec = {"benchmark": "gpu_all", "backend": jax.default_backend(),
           "devices": [str(d) for d in devs],
           "device_kind": devs[0].device_kind, "jax": jax.__version__,
           "host": platform.platform(), "load_at_start": load(),
           "mode": "smoke" if args.smoke else "quick" if args.quick else "full",
           "matmul": [], "size": [], "batch": [], "multi_device": [], "paper_N100_T20": []}
    if rec["backend"] != "gpu":
        print(f"note: backend is {rec['backend']!r}, not a GPU", file=sys.stderr)
    d = design(jaxsync.load_scenario(HERE.parent / "jaxsync" / "scenarios" /
                                     "paper_case2.toml"))
    for dtype in args.dtypes:
        rec["matmul"] += matmul(dtype, dense, thin)
        for r in rec["matmul"][-2:]:
            print(f"matmul {r['what']} {dtype}: {r['gflops']:.4g} GFLOP/s", flush=True)

    # 2. one network against N
    for N in sizes:
        m = paper_mix_network(d, N)
        pk = pack([m], 0.01)
        steps = steps_N if N < 1000000 else max(20, steps_N // 4)
        for dtype in args.dtypes:
            r = timed_runs(pk, steps * 0.01, dtype, args.repeats)
            r.update(N=N, dtype=dtype, steps=steps,
                     agent_steps_per_s=N * steps / r["wall_median_s"],
                     peak_device_mem_mb=peak_mem_mb(devs[0]), load=load())
            rec["size"].append(r)
            print(f"N = {N:>8} {dtype}: {r['agent_steps_per_s']:.3g} agent-steps/s, compile "
                  f"{r['compile_s_est']:.1f} s", flush=True)
        del pk

    # 3. batches of N = 50
    models = None
    for B in batches:
        models = [paper_mix_network(d, 50, seed=k) for k in range(B)]
        pk = pack(models, 0.01, tau_max=0.6)
        for dtype in args.dtypes:
            r = timed_runs(pk, steps_N * 0.01, dtype, args.repeats)
            r.update(N=50, batch=B, dtype=dtype, steps=steps_N,
                     agent_steps_per_s=50 * B * steps_N / r["wall_median_s"],
                     samples_T20_per_s=B * steps_N / r["wall_median_s"] / 2000,
                     peak_device_mem_mb=peak_mem_mb(devs[0]), load=load())
            rec["batch"].append(r)
            print(f"batch {B:>6} x N = 50 {dtype}: {r['agent_steps_per_s']:.3g} "
                  f"agent-steps/s, {r['samples_T20_per_s']:.3g} samples (T = 20) per s",
                  flush=True)

    # 4. several devices: sharded against one device
    if len(devs) > 1:
        models = [paper_mix_network(d, 50, seed=k) for k in range(multi_B)]
        pk = pack(models, 0.01, tau_max=0.6)
        for dtype in args.dtypes:
            errs = []
            for shard in (True, False):
                r = timed_runs(pk, steps_N * 0.01, dtype, args.repeats, shard=shard)
                errs.append(r["_sync_error"])
                r.update(N=50, batch=multi_B, dtype=dtype, shard=shard, devices=len(devs),
                         agent_steps_per_s=50 * multi_B * steps_N / r["wall_median_s"],
                         load=load())
                rec["multi_device"].append(r)
                print(f"batch {multi_B} {dtype} shard={shard} over {len(devs) if shard else 1}"
                      f" devices: {r['agent_steps_per_s']:.3g} agent-steps/s", flush=True)
            # the sharded batch must give the same results as the one-device batch
            diff = float(np.max(np.abs(errs[0] - errs[1])) / np.max(np.abs(errs[1])))
            rec["multi_device"][-1]["sharded_vs_one_device_rel_difference"] = diff
            print(f"  sharded vs one device: relative difference {diff:.1e}", flush=True)
    else:
        rec["multi_device_note"] = "one device: the sharded path is not exercised here"

    # 5. the jitcdde comparison's size (T = 20; the smoke run only checks it runs: T = 2)
    m = paper_mix_network(d, 100)
    pk = pack([m], 0.01)
    T_paper = 2.0 if args.smoke else 20.0
    for dtype in args.dtypes:
        r = timed_runs(pk, T_paper, dtype, args.repeats, points=41)
        r.update(N=100, T=T_paper, dtype=dtype, load=load())
        rec["paper_N100_T20"].append(r)
        print(f"N = 100, T = 20 {dtype}: {r['wall_median_s']:.3g} s", flush=True)

    kind = re.sub(r"[^A-Za-z0-9]+", "_", rec["device_kind"]).strip("_") or "device"
    out = Path(args.out) if args.out else HERE / "results" / \
        f"gpu_{rec['backend']}_{kind}{'_smoke' if args.smoke else ''}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    for part in rec.values():
        for r in part if isinstance(part, list) else []:
            if isinstance(r, dict):
                r.pop("_sync_error", None)
    out.write_text(json.dumps(rec, indent=2) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
