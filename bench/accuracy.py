"""Speed at matched accuracy: jaxsync (float64, float32) against jitcdde, the
vectorised NumPy RK4 loop of bench/throughput.py and SciPy methods of steps, all on the
same ``model.json``, each contender's error against a tight reference solve recorded next
to its time.

    python bench/accuracy.py                      # N = 100, paper's agent mix, T = 20
    python bench/accuracy.py --N 10 --T 20        # small: adds ddeint (grid 0.01)
    python bench/accuracy.py --scenario FILE.toml # a scenario with [network]
    python bench/accuracy.py --model model.json   # any model.json

The reference is tests/reference.py (SciPy DOP853 method of steps, rtol 1e-11, atol
1e-13, breakpoints at the arrival times): slow (minutes at N = 100), so it is cached in
bench/results/reference_cache/ under a hash of the model, T and the output grid
(--fresh-reference recomputes it; its solve time is recorded when it is computed).

Error = max over the output grid (every 0.5 s by default), agents and components of
|y - y_ref|; ``rel_error`` divides by max |y_ref|. jitcdde runs over a list of tolerances
(rtol, atol = rtol / 100); matched accuracy is jitcdde's wall time interpolated (log-log,
between the two tolerances that bracket it) at jaxsync's float64 error at dt = 0.01; the
loosest tolerance at least as accurate and the nearest in error are recorded too.
jaxsync float64 is timed before and again after the other contenders (the machine's speed
drifts over a run of many minutes); its wall time is the median of both sets.

Writes bench/results/accuracy_N<N>_T<T>.json.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import multiprocessing as mp
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import (RESULTS, errors, load, machine, median, paper_model,  # noqa: E402
                    reference_solve, write)
from throughput import NumpyRK4  # noqa: E402

import jaxsync  # noqa: E402
from jaxsync.sim.batch import run_batch  # noqa: E402
from jaxsync.sim.network import NetworkModel, assemble, pack  # noqa: E402


# --------------------------------------------------------------------------- models

def build_model(args) -> tuple[NetworkModel, str]:
    if args.model:
        return NetworkModel.read(args.model), args.model
    if args.scenario:
        s = jaxsync.load_scenario(args.scenario)
        net = s.network
        return (assemble(jaxsync.design(s), net.agents, net.edges, net.delays,
                         seed=s.simulation.seed), args.scenario)
    return (paper_model(args.N, seed=args.seed),
            f"paper_mix_network(N={args.N}, seed={args.seed})")


# --------------------------------------------------------------------------- contenders

def jaxsync_point(m, T, dt, t_out, yref, dtype, repeats, kernel_mode=None):
    """``kernel_mode``: run_batch's (None: its default, the compiled kernel where it
    builds; 'jax': the JAX step alone)."""
    pk = pack([m], dt)
    points = len(t_out)
    t0 = time.perf_counter()
    r = run_batch(pk, T, dt, points=points, record_y=True, dtype=dtype,
                  kernel_mode=kernel_mode)
    first = time.perf_counter() - t0
    walls, loads = [], []
    for _ in range(repeats):
        r = run_batch(pk, T, dt, points=points, record_y=True, dtype=dtype,
                      kernel_mode=kernel_mode)
        walls.append(r.wall)
        loads.append(load())
    if not np.allclose(r.t, t_out, atol=1e-9):
        raise RuntimeError("output grid mismatch: choose T / (points - 1) a multiple of dt")
    rec = {"contender": "jaxsync", "dtype": dtype, "dt": dt, "wall_s": walls,
           "wall_median_s": median(walls), "compile_plus_first_run_s": first,
           "agent_steps_per_s": m.N * r.steps / median(walls), "load": loads}
    rec.update(errors(r.y[0], yref))
    return rec


def _jitcdde_worker(model_json, T, t_out, tols, q, workdir, omp, helpers):
    """In a child process (jitcdde's compiled module and its memory stay there)."""
    try:
        from contenders import JitcddeModel
        import resource
        jm = JitcddeModel(model_json, module_location=None, omp=omp, anchor_helpers=helpers)
        jm.compile()
        q.put({"compile_s": jm.compile_s, "load": load()})
        for rtol in tols:
            t0 = time.perf_counter()
            y = jm.solve(T, t_out, rtol=rtol, atol=rtol / 100)
            q.put({"rtol": rtol, "atol": rtol / 100, "wall_s": time.perf_counter() - t0,
                   "load": load(), "y": y,
                   "max_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024})
        q.put("done")
    except Exception as e:          # reported, not fatal for the other contenders
        q.put({"error": repr(e)})
        q.put("done")


def jitcdde_points(model_json, T, t_out, yref, tols, budget_s, omp=False, helpers=True):
    """Compile once, solve at each tolerance (tightest last); stop when the budget is
    spent (the remaining tolerances are reported as skipped)."""
    ctx = mp.get_context("fork")
    q = ctx.Queue()
    workdir = tempfile.mkdtemp(prefix="jitcdde_")
    p = ctx.Process(target=_jitcdde_worker, args=(model_json, T, t_out, tols, q, workdir, omp,
                                                          helpers))
    p.start()
    out = {"contender": "jitcdde", "omp": omp, "automatic_anchor_helpers": helpers,
           "points": [], "budget_s": budget_s,
           "settings": "constant_past(initial state) + adjust_diff(); atol = rtol / 100; "
                       "compile_C(simplify=False, do_cse=False, chunk_size=100)"}
    t_start = time.perf_counter()
    while True:
        left = budget_s - (time.perf_counter() - t_start)
        try:
            msg = q.get(timeout=max(1.0, left))
        except Exception:
            out["stopped"] = f"budget of {budget_s} s spent; remaining tolerances skipped"
            p.kill()
            break
        if msg == "done":
            break
        if "error" in msg:
            out["error"] = msg["error"]
        elif "compile_s" in msg:
            out["compile_s"] = msg["compile_s"]
            out["compile_load"] = msg["load"]
        else:
            y = msg.pop("y")
            msg.update(errors(y, yref))
            out["points"].append(msg)
            print(f"  jitcdde rtol {msg['rtol']:.0e}: {msg['wall_s']:.3g} s, "
                  f"error {msg['max_abs_error']:.2e}", flush=True)
    p.join(timeout=10)
    return out


def scipy_mos_point(model_json, T, t_out, yref, rtol, horizon):
    """tests/reference.py's solver at a looser tolerance. Its segments never exceed the
    smallest delay, so with a tiny delay it needs hours for T = 20: over ``horizon`` < T
    it runs to the first output times only and its wall time is extrapolated linearly
    (recorded as such; the error then covers [0, horizon] only)."""
    sel = t_out <= horizon + 1e-12
    Th = float(t_out[sel][-1])
    t0 = time.perf_counter()
    y = reference_solve(model_json, Th, t_out[sel], rtol=rtol, atol=rtol / 100)
    wall = time.perf_counter() - t0
    rec = {"contender": "scipy_method_of_steps (tests/reference.py, DOP853)", "rtol": rtol,
           "atol": rtol / 100, "horizon": Th, "wall_s": wall, "load": load()}
    if Th < T:
        rec.update(extrapolated=True, wall_s_extrapolated=wall * T / Th,
                   note=f"ran to t = {Th:g} only; wall time x {T / Th:g}; "
                        f"error on [0, {Th:g}]")
    rec.update(errors(y, yref[sel]))
    return rec


def ddeint_point(model_json, T, t_out, yref, h):
    from contenders import ddeint_solve
    grid = np.linspace(0, T, int(round(T / h)) + 1)
    t0 = time.perf_counter()
    y = ddeint_solve(model_json, grid)
    wall = time.perf_counter() - t0
    sel = [int(round(t / h)) for t in t_out]
    rec = {"contender": "ddeint (odeint + linear interpolation of the past)", "grid_step": h,
           "wall_s": wall, "load": load()}
    rec.update(errors(y[sel], yref))
    return rec


def match(jit: dict, jx: dict) -> dict:
    """jitcdde at jaxsync's accuracy: (a) the loosest tolerance at least as accurate, (b)
    the nearest in error, (c) its wall time interpolated (log-log, between the two
    tolerances that bracket jaxsync's error) at exactly jaxsync's error."""
    pts = sorted(jit["points"], key=lambda p: p["max_abs_error"])
    e0, w0 = jx["max_abs_error"], jx["wall_median_s"]
    out: dict = {}
    if not pts:
        return out
    ok = [p for p in pts if p["max_abs_error"] <= e0]
    if ok:
        best = max(ok, key=lambda p: p["rtol"])
        out["jitcdde_as_accurate"] = {k: best[k] for k in ("rtol", "atol", "wall_s",
                                                            "max_abs_error")}
        out["speedup_over_jitcdde_as_accurate"] = best["wall_s"] / w0
    near = min(pts, key=lambda p: abs(np.log(p["max_abs_error"] / e0)))
    out["jitcdde_nearest_error"] = {k: near[k] for k in ("rtol", "wall_s", "max_abs_error")}
    out["speedup_over_jitcdde_nearest_error"] = near["wall_s"] / w0
    lo = [p for p in pts if p["max_abs_error"] <= e0]
    hi = [p for p in pts if p["max_abs_error"] > e0]
    if lo and hi:
        a, b = lo[-1], hi[0]                       # errors a <= e0 < b
        f = np.log(e0 / a["max_abs_error"]) / np.log(b["max_abs_error"] / a["max_abs_error"])
        wall = float(np.exp(np.log(a["wall_s"]) + f * np.log(b["wall_s"] / a["wall_s"])))
        out["jitcdde_interpolated_at_jaxsync_error"] = {
            "wall_s": wall, "between_rtol": [a["rtol"], b["rtol"]]}
        out["speedup_at_equal_error"] = wall / w0
    out["jitcdde_compile_s"] = jit.get("compile_s")
    return out


# --------------------------------------------------------------------------- reference

def cached_reference(model_json, T, t_out, fresh: bool):
    key = hashlib.sha256(json.dumps([model_json, T, list(map(float, t_out))],
                                    sort_keys=True).encode()).hexdigest()[:16]
    cache = RESULTS / "reference_cache" / f"ref_{key}.npz"
    if cache.exists() and not fresh:
        z = np.load(cache)
        return z["y"], {"cached": str(cache.relative_to(RESULTS.parent.parent)),
                        "solve_s": float(z["solve_s"]), "load": z["load"].tolist()}
    print("reference solve (tests/reference.py, rtol 1e-11): this takes a while ...",
          flush=True)
    t0 = time.perf_counter()
    y = reference_solve(model_json, T, t_out, rtol=1e-11, atol=1e-13)
    solve_s = time.perf_counter() - t0
    cache.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(cache, y=y, solve_s=solve_s, load=np.array(load()))
    return y, {"cached": None, "solve_s": solve_s, "load": load(),
               "stored": str(cache.relative_to(RESULTS.parent.parent))}


def fine_reference(m, T, t_out, dt: float = 0.01 / 16):
    """jaxsync itself at dt / 16 (RK4: about 65,000x below its dt = 0.01 error) when the
    method-of-steps reference is too slow; its own error is estimated from the solution at
    2 dt (Richardson: |y_dt - y_2dt| / 15) and recorded. Not independent of jaxsync: the
    independent check of jaxsync is the method-of-steps comparison (tests, N = 10 here)."""
    pk = pack([m], dt)
    t0 = time.perf_counter()
    y = run_batch(pk, T, dt, points=len(t_out), record_y=True).y[0]
    solve_s = time.perf_counter() - t0
    y2 = run_batch(pack([m], 2 * dt), T, 2 * dt, points=len(t_out), record_y=True).y[0]
    est = float(np.max(np.abs(y - y2))) / 15
    return y, {"cached": None, "solve_s": solve_s, "load": load(),
               "solver": f"jaxsync float64 RK4 at dt = {dt:g} (not independent of jaxsync)",
               "estimated_max_abs_error": est}


# --------------------------------------------------------------------------- main

def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--N", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--T", type=float, default=20.0)
    ap.add_argument("--out-step", type=float, default=0.5, help="output grid spacing")
    ap.add_argument("--scenario", default=None, help="a scenario TOML with [network]")
    ap.add_argument("--model", default=None, help="a model.json")
    ap.add_argument("--dt", type=float, nargs="+", default=[0.02, 0.01, 0.005])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--jitcdde-rtol", type=float, nargs="+",
                    default=[1e-4, 3e-5, 1e-5, 3e-6, 1e-6, 3e-7, 1e-7, 3e-8])
    ap.add_argument("--jitcdde-budget", type=float, default=900.0,
                    help="seconds for jitcdde's compile and solves together")
    ap.add_argument("--jitcdde-omp", action="store_true", help="compile jitcdde with OpenMP")
    ap.add_argument("--jitcdde-anchor-helpers", action=argparse.BooleanOptionalAction,
                    default=True, help="jitcdde's automatic_anchor_helpers (3x faster here)")
    ap.add_argument("--scipy-rtol", type=float, nargs="*", default=[1e-6])
    ap.add_argument("--scipy-horizon", type=float, default=None,
                    help="run the SciPy method of steps to this time only and extrapolate "
                         "(default: T when N <= 20, else 0.5)")
    ap.add_argument("--numpy", action=argparse.BooleanOptionalAction, default=True)
    ap.add_argument("--ddeint-step", type=float, nargs="*", default=None,
                    help="ddeint grid steps (default: 0.01 when N <= 10, none otherwise)")
    ap.add_argument("--fresh-reference", action="store_true")
    ap.add_argument("--reference", choices=["method-of-steps", "jaxsync-fine"],
                    default="method-of-steps",
                    help="the tight reference: tests/reference.py at rtol 1e-11 (independent, "
                         "about an hour at N = 100) or jaxsync at dt = 0.01 / 16")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()

    m, source = build_model(args)
    mj = m.to_json()
    T = args.T
    t_out = np.linspace(0.0, T, int(round(T / args.out_step)) + 1)
    rec = {"benchmark": "accuracy", "model": source, "N": m.N, "edges": int(len(m.edges)),
           "T": T, "output_times": len(t_out), "machine": machine(), "contenders": []}
    if args.reference == "jaxsync-fine":
        yref, rec["reference"] = fine_reference(m, T, t_out)
    else:
        yref, rec["reference"] = cached_reference(mj, T, t_out, args.fresh_reference)
        rec["reference"]["solver"] = ("tests/reference.py simulate_reference_continuous, "
                                      "DOP853, rtol 1e-11, atol 1e-13, breakpoint_order 1")
        # the check of the jaxsync-fine reference used where this one is too slow
        yfine, info = fine_reference(m, T, t_out)
        rec["reference"]["jaxsync_fine_check"] = {
            "solver": info["solver"],
            "estimated_max_abs_error": info["estimated_max_abs_error"],
            **errors(yfine, yref)}
    rec["reference"]["max_abs_y"] = float(np.max(np.abs(yref)))
    print(f"N = {m.N}, T = {T}: reference {rec['reference']}", flush=True)

    for dtype in ("float64", "float32"):
        for dt in (args.dt if dtype == "float64" else [0.01]):
            r = jaxsync_point(m, T, dt, t_out, yref, dtype, args.repeats)
            rec["contenders"].append(r)
            print(f"  jaxsync {dtype} dt {dt}: {r['wall_median_s']:.3g} s, "
                  f"error {r['max_abs_error']:.2e}", flush=True)
    jx = next(c for c in rec["contenders"] if c["dtype"] == "float64" and c["dt"] == 0.01)
    # the same at dt = 0.01 without the compiled kernel (what the JAX step alone costs)
    r = jaxsync_point(m, T, 0.01, t_out, yref, "float64", args.repeats, kernel_mode="jax")
    r["contender"] = "jaxsync (JAX step alone)"
    rec["contenders"].append(r)
    print(f"  jaxsync float64 dt 0.01, JAX step alone: {r['wall_median_s']:.3g} s, "
          f"error {r['max_abs_error']:.2e}", flush=True)

    if args.numpy:
        h = 0.01
        sim = NumpyRK4(m, h)
        steps = int(round(T / h))
        stride = int(round(args.out_step / h))
        t0 = time.perf_counter()
        y = sim.run(steps, stride)
        r = {"contender": "numpy_rk4 (bench/throughput.py NumpyRK4)", "dt": h,
             "wall_s": time.perf_counter() - t0, "load": load()}
        r["agent_steps_per_s"] = m.N * steps / r["wall_s"]
        r.update(errors(y, yref))
        rec["contenders"].append(r)
        print(f"  numpy rk4 dt 0.01: {r['wall_s']:.3g} s, error {r['max_abs_error']:.2e}",
              flush=True)

    horizon = args.scipy_horizon if args.scipy_horizon is not None else (
        T if m.N <= 20 else 0.5)
    for rtol in args.scipy_rtol:
        r = scipy_mos_point(mj, T, t_out, yref, rtol, horizon)
        rec["contenders"].append(r)
        print(f"  scipy method of steps rtol {rtol:.0e}: {r['wall_s']:.3g} s to t = "
              f"{r['horizon']:g}, error {r['max_abs_error']:.2e}", flush=True)

    ddeint_steps = args.ddeint_step if args.ddeint_step is not None else (
        [0.01] if m.N <= 10 else [])
    for h in ddeint_steps:
        try:
            r = ddeint_point(mj, T, t_out, yref, h)
        except ImportError:
            r = {"contender": "ddeint", "skipped": "ddeint not installed (pip install ddeint)"}
        rec["contenders"].append(r)
        print(f"  ddeint: {r}", flush=True)

    jit = jitcdde_points(mj, T, t_out, yref, sorted(args.jitcdde_rtol, reverse=True),
                         args.jitcdde_budget, omp=args.jitcdde_omp,
                         helpers=args.jitcdde_anchor_helpers)
    rec["contenders"].append(jit)

    # the machine's speed drifts over a run this long: time jaxsync float64 again after
    # the other contenders and use the median of both sets (before and after)
    for c in rec["contenders"]:
        if c.get("contender") == "jaxsync" and c["dtype"] == "float64":
            again = jaxsync_point(m, T, c["dt"], t_out, yref, "float64", args.repeats)
            c["wall_s_before"], c["wall_s_after"] = c["wall_s"], again["wall_s"]
            c["wall_s"] = c["wall_s_before"] + c["wall_s_after"]
            c["wall_median_s"] = median(c["wall_s"])
            c["agent_steps_per_s"] = m.N * round(T / c["dt"]) / c["wall_median_s"]
            c["load"] = c["load"] + again["load"]
            print(f"  jaxsync float64 dt {c['dt']} again: {median(again['wall_s']):.3g} s; "
                  f"median of both {c['wall_median_s']:.3g} s", flush=True)

    summary = {"jaxsync_float64_dt0.01": {"wall_s": jx["wall_median_s"],
                                          "max_abs_error": jx["max_abs_error"],
                                          "compile_plus_first_run_s":
                                              jx["compile_plus_first_run_s"]}}
    summary.update(match(jit, jx))
    alone = next(c for c in rec["contenders"]
                 if c.get("contender") == "jaxsync (JAX step alone)")
    summary["jax_step_alone_dt0.01"] = {"wall_s": alone["wall_median_s"],
                                        "max_abs_error": alone["max_abs_error"],
                                        **match(jit, alone)}
    summary["by_dt"] = {str(c["dt"]): {"wall_s": c["wall_median_s"],
                                       "max_abs_error": c["max_abs_error"], **match(jit, c)}
                        for c in rec["contenders"]
                        if c.get("contender") == "jaxsync" and c["dtype"] == "float64"}
    for c in rec["contenders"]:
        if c.get("contender", "").startswith("numpy_rk4"):
            summary["speedup_jaxsync_over_numpy_rk4"] = c["wall_s"] / jx["wall_median_s"]
        if c.get("contender", "").startswith("scipy_method"):
            w = c.get("wall_s_extrapolated", c["wall_s"])
            summary.setdefault("scipy_method_of_steps", []).append(
                {"rtol": c["rtol"], "wall_s_over_T": w,
                 "extrapolated": bool(c.get("extrapolated")),
                 "max_abs_error": c["max_abs_error"],
                 "speedup_jaxsync_over_it": w / jx["wall_median_s"]})
    rec["summary"] = summary
    tag = f"N{m.N}_T{T:g}" if not (args.model or args.scenario) else \
        f"{Path(args.model or args.scenario).stem}_T{T:g}"
    out = write(args.out or f"accuracy_{tag}.json", rec)
    print(json.dumps(summary, indent=2))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
