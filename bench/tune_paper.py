"""The recorded tuning comparison on the paper's agents (tau_bar = 0.6).

    python bench/tune_paper.py [--out studies/tune] [--skip-cost] [--from-paper-rule]

1. ``run_tuning`` on jaxsync/scenarios/paper_tune.toml (the same as ``jaxsync tune FILE
   --out DIR``): writes DIR/tuning.json and the plots.
2. The cost of one loss gradient on the training batch: on the JAX step forward mode
   (``jax.jvp`` over the two directions, the reference) against reverse mode
   (``jax.value_and_grad``), wall time of a warm call and XLA's temporary buffer size
   (``memory_analysis``), and the primal; on the compiled kernel the tangent network's
   run (what tuning uses, jaxsync/tune/tangent.py) against the primal's ``run_batch``
   over the same horizon, and its distance from ``jax.jvp``: DIR/gradient_cost.json.
3. With --from-paper-rule: the same tuning started at the paper's rule instead of the
   automatic design (DIR/from_paper_rule/), to show the optimiser does the work.

Prints the comparison and checks the issue's targets (exit status 1 if one fails).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
from importlib import resources
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from jaxsync.models import load_scenario  # noqa: E402
from jaxsync import tune as tn  # noqa: E402
from jaxsync.sim.batch import run_batch  # noqa: E402
from jaxsync.tune import tangent as tg  # noqa: E402


def _timed(f, *args, reps=2):
    jax.block_until_ready(f(*args))            # compile + first run
    best = math.inf
    for _ in range(reps):
        t0 = time.perf_counter()
        jax.block_until_ready(f(*args))
        best = min(best, time.perf_counter() - t0)
    return best


def gradient_cost(prob) -> dict:
    tr = prob.train
    theta = jnp.log(jnp.array(prob.auto()))
    args = (theta, tr.params, tr.b, tr.carry)
    fns = tn.loss_functions(prob)
    rev = jax.jit(jax.value_and_grad(fns.loss))
    out = {"train_samples": tr.S, "agent_slots": tr.layout.n_agents,
           "steps": prob.n_out * prob.stride, "T_loss": prob.T_loss}
    for name, f in (("primal", fns.value), ("forward", fns.value_grad), ("reverse", rev)):
        mem = f.lower(*args).compile().memory_analysis()
        out[name] = {"wall_s": _timed(f, *args),
                     "temp_bytes": int(mem.temp_size_in_bytes) if mem else None}
    v_f, g_f = fns.value_grad(*args)
    v_r, g_r = rev(*args)
    out["forward_vs_reverse_max_rel_diff"] = float(jnp.max(jnp.abs(g_f - g_r))
                                                   / jnp.max(jnp.abs(g_r)))
    # the compiled kernel: the primal batch (one run_batch over T_loss) against the
    # tangent network's run (the value and gradient the tuner uses)
    o = prob.options
    th = np.asarray(theta)
    K = tg.gain_and_tangents(prob.A, prob.B, prob.time, th)[0]
    primal = lambda: run_batch(tr.packed.with_gain(K), prob.T_loss, prob.dt,  # noqa: E731
                               points=prob.n_out + 1, record_y=False, progress=False)
    vg = lambda: tg.tangent_value_and_grad(prob.tangent, prob.A, prob.B,  # noqa: E731
                                           prob.time, th, prob.T_loss, prob.dt, prob.n_out,
                                           o.floor, o.floor_width)
    out["kernel_primal"] = {"wall_s": _timed(primal), "backend": primal().backend}
    out["kernel_forward"] = {"wall_s": _timed(vg), "backend": vg()[2].backend}
    v_k, g_k, _ = vg()
    out["kernel_vs_jvp_value_rel_diff"] = abs(v_k - float(v_f)) / abs(float(v_f))
    out["kernel_vs_jvp_grad_rel_diff"] = float(np.max(np.abs(g_k - np.asarray(g_f)))
                                               / np.max(np.abs(np.asarray(g_f))))
    out["ratio_jax"] = out["forward"]["wall_s"] / out["primal"]["wall_s"]
    out["ratio_kernel"] = out["kernel_forward"]["wall_s"] / out["kernel_primal"]["wall_s"]
    return out


def summary(res: dict) -> list[str]:
    lines = []
    for k in ("initial", "final", "paper_rule", "grid_best"):
        d = res[k]
        ts = d["t_sync_median"]
        lines.append(f"{k:>10}: rho = {d['rho']:.4g}, eps = {d['eps']:.4g}, t_sync median = "
                     f"{'never' if ts is None else f'{ts:.4g}'}, loss = {d['loss']:.4f}, "
                     f"margin = {d['delay_margin']:.4f}, certified = {d['certified']}, "
                     f"converged {d['converged_fraction']:.0%}")
    return lines


def checks(res: dict) -> list[tuple[str, bool, str]]:
    f, g, p, a = (res[k]["t_sync_median"] for k in ("final", "grid_best", "paper_rule",
                                                    "initial"))
    inf = math.inf
    f, g, p, a = (inf if v is None else v for v in (f, g, p, a))
    return [
        ("tuned within 10% of the grid's best (or better)", f <= 1.10 * g,
         f"{f:.4g} vs {g:.4g}"),
        ("tuned at least 1.5x faster than the paper's rule", 1.5 * f <= p,
         f"{f:.4g} vs {p:.4g} (ratio {p / f:.3g})"),
        ("tuned no slower than the automatic design", f <= a, f"{f:.4g} vs {a:.4g}"),
        ("tuned certified (margin > tau_bar)", bool(res["final"]["certified"]) and
         res["final"]["delay_margin"] > res["tau_bar"],
         f"margin {res['final']['delay_margin']:.4g} > {res['tau_bar']}"),
        ("every iterate certified", all(h["certified"] for h in res["history"]), ""),
    ]


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default="studies/tune")
    ap.add_argument("--skip-cost", action="store_true")
    ap.add_argument("--from-paper-rule", action="store_true")
    args = ap.parse_args()
    out = Path(args.out)
    path = resources.files("jaxsync").joinpath("scenarios/paper_tune.toml")
    sc = load_scenario(str(path))
    t0 = time.perf_counter()
    res = tn.run_tuning(sc, out, progress=True)
    wall = time.perf_counter() - t0
    lines = [f"run_tuning: {wall:.0f} s wall on {platform.node() or 'this machine'} "
             f"({os.cpu_count()} cores, {jax.devices()[0].platform})"] + summary(res)
    prob = tn.build_problem(sc)
    # the paper's rule rarely reaches tol within T: its t_sync over a 3x longer horizon
    pr = res["paper_rule"]
    long = tn.evaluate(prob, pr["rho"], pr["eps"], T=3 * prob.T, full=False)
    fin = tn.evaluate(prob, res["final"]["rho"], res["final"]["eps"], T=3 * prob.T,
                      full=False)
    extra = {"T": 3 * prob.T, "paper_rule": long.to_json(), "final": fin.to_json()}
    (out / "long_horizon.json").write_text(json.dumps(tn.json_safe(extra), indent=2) + "\n")
    lines.append(f"over T = {3 * prob.T:g}: paper rule t_sync median "
                 f"{long.t_sync_median}, converged {long.converged_fraction:.0%}; "
                 f"tuned {fin.t_sync_median}")
    if not args.skip_cost:
        cost = gradient_cost(prob)
        cost["machine"] = {"platform": platform.platform(), "cores": os.cpu_count(),
                           "devices": [str(d) for d in jax.devices()]}
        (out / "gradient_cost.json").write_text(json.dumps(cost, indent=2) + "\n")
        lines.append("gradient cost (train batch, warm), JAX step: " + ", ".join(
            f"{k} {cost[k]['wall_s']:.2f} s / {cost[k]['temp_bytes'] / 2**20:.1f} MiB temp"
            for k in ("primal", "forward", "reverse")))
        kp, kf = cost["kernel_primal"]["wall_s"], cost["kernel_forward"]["wall_s"]
        lines.append(f"compiled kernel: primal {kp:.2f} s, value "
                     f"and gradient (tangent network) {kf:.2f} s "
                     f"= {cost['ratio_kernel']:.2f}x (JAX step: {cost['ratio_jax']:.2f}x); "
                     f"against jax.jvp: value {cost['kernel_vs_jvp_value_rel_diff']:.1e}, "
                     f"gradient {cost['kernel_vs_jvp_grad_rel_diff']:.1e}")
    if args.from_paper_rule:
        r2 = tn.run_tuning(sc, out / "from_paper_rule", progress=True,
                           options=tn.TuneOptions(start="paper_rule", steps=30))
        lines.append("started at the paper's rule:")
        lines += ["  " + s for s in summary(r2)]
    ok = True
    for name, passed, detail in checks(res):
        ok &= passed
        lines.append(f"[{'ok' if passed else 'FAIL'}] {name}: {detail}")
    text = "\n".join(lines)
    print(text)
    (out / "summary.txt").write_text(text + "\n")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
