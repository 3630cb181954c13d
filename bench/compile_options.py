"""XLA's classic against its MLIR fusion emitters on CPU (``xla_cpu_use_fusion_emitters``;
jaxsync compiles the kernel's chunk programs with the classic ones,
sim/programs.KERNEL_OPTIONS), for a run's chunk program (its other programs, the initial
carry and the first outputs, keep JAX's defaults as they do in jaxsync), side by side in
one process pinned to one core: the XLA compile time of each run's programs, the steps'
wall time (``BatchResult.wall``) once compiled, and whether the trajectories are the same
bits. The kernel case's "classic" is what jaxsync runs.

One network of N agents (the paper's agent mix, bench/common.paper_mix_network), each
backend (the compiled kernel, whose chunk program holds the JAX step of steps 0 and 1;
the JAX step) and a time-varying case (a sinusoidal delay, JAX step). The two settings
alternate in every repeat; each compiles afresh (jaxsync's program memo and JAX's caches
cleared, no persistent cache).

    python bench/compile_options.py          # -> bench/results/compile_options.json
"""

from __future__ import annotations

import argparse
import statistics

from common import ensure_one_core, load, machine, paper_design, paper_mix_network, write

SETTINGS = {"classic": {"xla_cpu_use_fusion_emitters": False}, "mlir": {}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--N", type=int, default=2000)
    ap.add_argument("--T", type=float, default=2.0, help="simulated time (dt = 0.01)")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--pin", type=int, default=1, help="the one CPU to run on")
    ap.add_argument("--out", default="compile_options.json")
    args = ap.parse_args()
    ensure_one_core(args.pin)
    import jax
    import numpy as np

    from jaxsync.models import DelayVariation
    from jaxsync.sim import batch, programs
    from jaxsync.sim.network import assemble, pack

    compile_s = [0.0]
    jax.monitoring.register_event_duration_secs_listener(
        lambda ev, d, **kw: compile_s.__setitem__(0, compile_s[0] + d)
        if ev == "/jax/core/compile/backend_compile_duration" else None)
    dt = 0.01
    d = paper_design()
    m = paper_mix_network(d, args.N)
    # delays of at least the amplitude, so that tau_i(t) >= 0
    sine = assemble(d, m.types, m.edges, np.maximum(m.delays, 0.05), seed=0,
                    variation=DelayVariation("sinusoid", amplitude=0.05, period=2.0))
    cases = {"kernel": (pack([m], dt), "c"), "jax": (pack([m], dt), "jax"),
             "sinusoid_jax": (pack([sine], dt), "jax")}
    rec = {"benchmark": "compile_options", "N": args.N, "T": args.T, "dt": dt,
           "pin": args.pin, "repeats": args.repeats, "settings": SETTINGS,
           "machine": machine(), "cases": {}}
    compiled = programs.compiled
    setting = ["classic"]

    def with_setting(fn, args, static, options=None):
        if fn.__name__ == "_run_chunk":
            options = dict(SETTINGS[setting[0]]) or None
        return compiled(fn, args, static, options)

    programs.compiled = with_setting
    for name, (pk, mode) in cases.items():
        comp = {s: [] for s in SETTINGS}
        wall = {s: [] for s in SETTINGS}
        ys = {}
        loads = []
        for k in range(args.repeats):
            order = list(SETTINGS) if k % 2 == 0 else list(SETTINGS)[::-1]
            for s in order:
                setting[0] = s
                programs._MEMO.clear()
                jax.clear_caches()
                compile_s[0] = 0.0
                r = batch.run_batch(pk, args.T, dt, points=11, kernel_mode=mode)
                comp[s].append(compile_s[0])
                r = batch.run_batch(pk, args.T, dt, points=11, kernel_mode=mode)
                wall[s].append(r.wall)
                ys[s] = np.asarray(r.y)
            loads.append(load())
        med_c = {s: statistics.median(v) for s, v in comp.items()}
        med_w = {s: statistics.median(v) for s, v in wall.items()}
        same = bool(np.array_equal(ys["classic"], ys["mlir"], equal_nan=True))
        diff = float(np.nanmax(np.abs(ys["classic"] - ys["mlir"])))
        rec["cases"][name] = {
            "kernel_mode": mode, "backend": r.backend, "compile_s": comp, "wall_s": wall,
            "median_compile_s": med_c, "median_wall_s": med_w,
            "compile_ratio_classic_over_mlir": med_c["classic"] / med_c["mlir"],
            "wall_ratio_classic_over_mlir": med_w["classic"] / med_w["mlir"],
            "same_bits": same, "max_y_difference": diff, "load": loads}
        print(f"{name} ({r.backend}): compile classic {med_c['classic']:.2f} s, mlir "
              f"{med_c['mlir']:.2f} s ({med_c['classic'] / med_c['mlir']:.2f}x); steps "
              f"classic {med_w['classic']:.3f} s, mlir {med_w['mlir']:.3f} s "
              f"({med_w['classic'] / med_w['mlir']:.3f}x); same bits: {same}")
    print(f"wrote {write(args.out, rec)}")


if __name__ == "__main__":
    main()
