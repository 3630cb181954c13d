"""What a tuning gradient and a whole tune cost, each beside its own baseline in one run.

    python bench/tune_cost.py [--file bench/tune_small.toml] [--rounds 2] [--skip-process]

1. **One value and gradient on the training batch** of FILE against the primal on the same
   batch, for both steps: the JAX step (``jax.jvp`` over the two directions against the
   jitted primal loss) and the compiled kernel (one run of the tangent network,
   jaxsync/tune/tangent.py, against one ``run_batch`` of the primal batch over the same
   horizon), each a whole call, warm, the best of ``--reps``, interleaved round by round;
   and how far the kernel's value and gradient are from the JAX step's ``jax.jvp``.
2. **The whole process**: ``python -m jaxsync tune FILE`` against ``python -m jaxsync study
   FILE`` (the same samples simulated once), both warm (one run of each first), timed
   interleaved: study, tune, study per round; a round's ratio is its tune over the mean of
   its two studies.

Writes bench/results/tune_cost.json (``--append``: one more run of the record,
bench/records.py) with the load averages beside each round: ratios taken side by side are
what to compare when other work shares the machine.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from statistics import median

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
RESULTS = HERE / "results"
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(HERE))
import records  # noqa: E402


def load() -> list[float]:
    return [round(v, 2) for v in os.getloadavg()]


def _best(f, reps: int) -> float:
    best = math.inf
    for _ in range(reps):
        t0 = time.perf_counter()
        f()
        best = min(best, time.perf_counter() - t0)
    return best


def gradient_cost(file: str, rounds: int, reps: int) -> dict:
    """Section 1 of the module docstring."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from jaxsync import tune as tn
    from jaxsync.models import load_scenario
    from jaxsync.sim.batch import run_batch
    from jaxsync.tune import tangent as tg

    prob = tn.build_problem(load_scenario(file))
    tr = prob.train
    theta = np.log(np.array(prob.auto()))
    th = jnp.asarray(theta)
    fns = tn.loss_functions(prob)
    o = prob.options

    def jax_primal():
        jax.block_until_ready(fns.value(th, tr.params, tr.b, tr.carry))

    def jax_grad():
        jax.block_until_ready(fns.value_grad(th, tr.params, tr.b, tr.carry))

    def kernel_primal():
        r = run_batch(tr.packed.with_gain(tg.gain_and_tangents(prob.A, prob.B, prob.time,
                                                               theta)[0]),
                      prob.T_loss, prob.dt, points=prob.n_out + 1, record_y=False,
                      progress=False)
        assert r.backend == "kernel", r.backend_reason

    def kernel_grad():
        tg.tangent_value_and_grad(prob.tangent, prob.A, prob.B, prob.time, theta,
                                  prob.T_loss, prob.dt, prob.n_out, o.floor, o.floor_width)

    fs = {"jax_primal": jax_primal, "jax_value_grad": jax_grad,
          "kernel_primal": kernel_primal, "kernel_value_grad": kernel_grad}
    for f in fs.values():                     # compile, build, first run
        f()
    per = {k: [] for k in fs}
    loads = []
    for _ in range(rounds):
        loads.append(load())
        for k, f in fs.items():
            per[k].append(_best(f, reps))
    v_ref, g_ref = fns.value_grad(th, tr.params, tr.b, tr.carry)
    v_k, g_k, r = tg.tangent_value_and_grad(prob.tangent, prob.A, prob.B, prob.time, theta,
                                            prob.T_loss, prob.dt, prob.n_out, o.floor,
                                            o.floor_width)
    g_ref = np.asarray(g_ref)
    med = {k: median(v) for k, v in per.items()}
    return {
        "file": str(file), "train_samples": tr.S, "agent_slots": tr.layout.n_agents,
        "agents": int(sum(tr.packed.n_agents)), "steps": prob.n_out * prob.stride,
        "T_loss": prob.T_loss, "theta": theta.tolist(), "backend": r.backend,
        "wall_s": per, "median_s": med,
        "ratio_jax": med["jax_value_grad"] / med["jax_primal"],
        "ratio_kernel": med["kernel_value_grad"] / med["kernel_primal"],
        "kernel_vs_jax_value_grad": med["jax_value_grad"] / med["kernel_value_grad"],
        "value_rel_diff": float(abs(v_k - float(v_ref)) / abs(float(v_ref))),
        "grad_rel_diff": float(np.max(np.abs(g_k - g_ref)) / np.max(np.abs(g_ref))),
        "load": loads,
    }


def _run(argv: list[str]) -> float:
    t0 = time.perf_counter()
    r = subprocess.run(argv, capture_output=True, text=True, cwd=ROOT)
    dt = time.perf_counter() - t0
    if r.returncode != 0:
        raise RuntimeError(f"{' '.join(argv)} failed ({r.returncode}): {r.stderr[-2000:]}")
    return dt


def whole_process(file: str, rounds: int) -> dict:
    """Section 2 of the module docstring."""
    py = sys.executable
    with tempfile.TemporaryDirectory() as tmp:
        def study():
            out = Path(tmp) / f"study{time.monotonic_ns()}"
            return _run([py, "-m", "jaxsync", "study", file, "--out", str(out)])

        def tune():
            out = Path(tmp) / f"tune{time.monotonic_ns()}"
            t = _run([py, "-m", "jaxsync", "tune", file, "--out", str(out), "--quiet"])
            return t, json.loads((out / "tuning.json").read_text())

        study()                               # warm: caches filled
        tune()
        rows = []
        for _ in range(rounds):
            l0 = load()
            s1 = study()
            t, res = tune()
            s2 = study()
            rows.append({"study_s": [s1, s2], "tune_s": t, "ratio": t / ((s1 + s2) / 2),
                         "load": [l0, load()], "timing": res["timing"],
                         "t_sync_median": {k: res[k]["t_sync_median"] for k in
                                           ("initial", "final", "paper_rule", "grid_best")}})
    return {"file": str(file), "rounds": rows,
            "median_ratio": median(r["ratio"] for r in rows)}


def headline(run: dict) -> dict:
    out = {}
    g = run.get("gradient")
    if g:
        out.update({"ratio_kernel": g["ratio_kernel"], "ratio_jax": g["ratio_jax"]})
    p = run.get("process")
    if p:
        out["tune_over_study"] = p["median_ratio"]
    return out


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--file", default=str(HERE / "tune_small.toml"))
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--reps", type=int, default=2)
    ap.add_argument("--skip-process", action="store_true")
    ap.add_argument("--skip-gradient", action="store_true")
    ap.add_argument("--append", action="store_true")
    ap.add_argument("--out", default=str(RESULTS / "tune_cost.json"))
    args = ap.parse_args()
    run = {"cpu": records.cpu_model(), "cores": os.cpu_count(), "load_start": load()}
    if not args.skip_gradient:
        g = gradient_cost(args.file, args.rounds, args.reps)
        run["gradient"] = g
        print(f"value and gradient, {g['train_samples']} samples, {g['agents']} agents, "
              f"{g['steps']} steps: JAX {g['median_s']['jax_value_grad']:.3g} s = "
              f"{g['ratio_jax']:.2f}x its primal {g['median_s']['jax_primal']:.3g} s; "
              f"kernel {g['median_s']['kernel_value_grad']:.3g} s = {g['ratio_kernel']:.2f}x "
              f"its primal {g['median_s']['kernel_primal']:.3g} s; kernel vs jax.jvp: "
              f"value {g['value_rel_diff']:.1e}, gradient {g['grad_rel_diff']:.1e}")
    if not args.skip_process:
        p = whole_process(args.file, args.rounds)
        run["process"] = p
        for r in p["rounds"]:
            print(f"whole tune {r['tune_s']:.1f} s, studies {r['study_s'][0]:.1f} / "
                  f"{r['study_s'][1]:.1f} s: {r['ratio']:.1f}x (load {r['load']})")
    run["load_end"] = load()
    records.write(Path(args.out), run, headline, append=args.append)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
