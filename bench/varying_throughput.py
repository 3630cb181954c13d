"""Throughput of time-varying delays and switching graphs beside constant delays on a fixed
graph: one network of N agents (bench/common.paper_mix_network) pinned to one core,
run_batch's stepping time (``BatchResult.wall``, compilation excluded) in alternating
repeats, agent-steps per second, for

* constant delays, fixed graph, the compiled kernel (the default path);
* constant delays, fixed graph, the JAX step;
* sinusoidal delays (amplitude 0.05, period 2);
* piecewise delays (two rows, every 1.0);
* switching graphs (a second random graph, every 1.0);
* sinusoidal delays on switching graphs;

each of the last four by the compiled kernel and by the JAX step.

    taskset -c 1 python bench/varying_throughput.py
    # -> bench/results/varying_throughput.json
"""

from __future__ import annotations

import argparse
import statistics

import numpy as np

from common import ensure_one_core, load, machine, paper_design, paper_mix_network, \
    random_edges, write


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--N", type=int, default=2000)
    ap.add_argument("--T", type=float, default=4.0, help="simulated time, JAX step runs")
    ap.add_argument("--T-kernel", type=float, default=20.0, help="simulated time, kernel")
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--pin", type=int, default=1, help="the one CPU to run on")
    ap.add_argument("--out", default="varying_throughput.json")
    args = ap.parse_args()
    ensure_one_core(args.pin)
    from jaxsync.models import DelayVariation, GraphSchedule
    from jaxsync.sim.batch import run_batch
    from jaxsync.sim.network import assemble, pack
    dt = 0.01
    d = paper_design()
    base = paper_mix_network(d, args.N, seed=0)
    rng = np.random.default_rng(1)
    other = random_edges(args.N, rng)
    rows = (tuple(base.delays), tuple(rng.uniform(0, d.tau_bar, args.N)))
    sine = DelayVariation("sinusoid", amplitude=0.05, period=2.0)
    sch = GraphSchedule(graphs=(base.edges, other), switch_period=1.0)
    nominal = np.clip(base.delays, 0.05, d.tau_bar - 0.05)

    def model(**kw):
        delays = kw.pop("delays", base.delays)
        return assemble(d, base.types, base.edges, delays, seed=0, **kw)

    varying = {
        "sinusoid": model(delays=nominal, variation=sine),
        "piecewise": model(variation=DelayVariation("piecewise", period=1.0, delays=rows)),
        "switching graphs": model(schedule=sch),
        "sinusoid, switching": model(delays=nominal, variation=sine, schedule=sch),
    }
    cases = {"constant, kernel": (base, "c", args.T_kernel),
             "constant, JAX step": (base, "jax", args.T)}
    for k, m in varying.items():
        cases[f"{k}, kernel"] = (m, "c", args.T_kernel)
        cases[f"{k}, JAX step"] = (m, "jax", args.T)
    packed = {k: pack([m], dt) for k, (m, _, _) in cases.items()}
    walls: dict = {k: [] for k in cases}
    backends = {}
    for k, (m, mode, T) in cases.items():        # warm-up: compile, build the kernel
        r = run_batch(packed[k], T, dt, points=11, record_y=False, kernel_mode=mode)
        backends[k] = (r.backend, r.backend_reason)
    loads = []
    for rep in range(args.repeats):
        for k, (m, mode, T) in cases.items():
            walls[k].append(run_batch(packed[k], T, dt, points=11, record_y=False,
                                      kernel_mode=mode).wall)
        loads.append(load())
    rec = {"benchmark": "varying_throughput", "N": args.N, "dt": dt, "pin": args.pin,
           "repeats": args.repeats, "machine": machine(), "load": loads, "cases": {}}
    ref = None
    for k, (m, mode, T) in cases.items():
        med = statistics.median(walls[k])
        rate = args.N * round(T / dt) / med
        ref = ref if ref is not None or k != "constant, JAX step" else rate
        rec["cases"][k] = {"T": T, "wall_s": walls[k], "median_s": med,
                           "agent_steps_per_s": rate, "backend": backends[k][0],
                           "backend_reason": backends[k][1]}
    for k, c in rec["cases"].items():
        c["rate_over_constant_jax"] = c["agent_steps_per_s"] / ref
        print(f"{k:32s} {c['agent_steps_per_s']:.3g} agent-steps/s "
              f"({c['rate_over_constant_jax']:.2f}x the constant JAX step; {c['backend']})")
    print(f"wrote {write(args.out, rec)}")


if __name__ == "__main__":
    main()
