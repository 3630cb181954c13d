"""Markdown tables of the recorded results (what BENCHMARKS.md shows).

    python bench/summary.py > bench/results/tables.md
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from records import runs  # noqa: E402

RES = Path(__file__).resolve().parent / "results"


def _j(name):
    p = RES / name
    return json.loads(p.read_text()) if p.exists() else None


def g(v, f=".3g"):
    return "-" if v is None else format(v, f)


def _matched_line(dt: str, b: dict) -> str:
    """jaxsync at one step against jitcdde at equal error (bold for dt = 0.01, the goal's
    comparison), or at the nearest error where no two tolerances bracket it."""
    head = f"jaxsync at dt = {dt} ({g(b['wall_s'])} s, error {g(b['max_abs_error'], '.2e')}): "
    if "speedup_at_equal_error" in b:
        it = b["jitcdde_interpolated_at_jaxsync_error"]
        x = f"{g(b['speedup_at_equal_error'], '.3g')}x"
        return (head + (f"**{x}**" if float(dt) == 0.01 else x) + " jitcdde at equal error "
                f"({g(it['wall_s'])} s, log-log interpolation between rtol "
                f"{it['between_rtol'][0]:.0e} and {it['between_rtol'][1]:.0e}).")
    if "jitcdde_nearest_error" in b:
        nb = b["jitcdde_nearest_error"]
        return (head + f"{g(b['speedup_over_jitcdde_nearest_error'], '.3g')}x jitcdde at the "
                f"nearest error (rtol {nb['rtol']:.0e}: {g(nb['wall_s'])} s, error "
                f"{g(nb['max_abs_error'], '.2e')}; no tolerance brackets it).")
    return head + "no jitcdde point to compare."


def accuracy(name):
    rec = _j(name)
    if not rec:
        return ""
    s = rec["summary"]
    jx = s["jaxsync_float64_dt0.01"]
    w0 = jx["wall_s"]
    rows = ["| contender | settings | wall [s] | compile [s] | max abs error | "
            "wall / jaxsync f64 dt 0.01 | load (1 min) |", "|---|---|---|---|---|---|---|"]
    for c in rec["contenders"]:
        n = c.get("contender", "")
        if n == "jaxsync":
            rows.append(f"| jaxsync {c['dtype']} | RK4 dt = {c['dt']:g} | "
                        f"{g(c['wall_median_s'])} | {g(c['compile_plus_first_run_s'], '.2g')} "
                        f"(+ first run) | {g(c['max_abs_error'], '.2e')} | "
                        f"{g(c['wall_median_s'] / w0, '.3g')}x | {c['load'][-1][0]} |")
        elif n == "jaxsync (JAX step alone)":
            rows.append(f"| jaxsync {c['dtype']}, JAX step alone (no compiled kernel) | "
                        f"RK4 dt = {c['dt']:g} | {g(c['wall_median_s'])} | "
                        f"{g(c['compile_plus_first_run_s'], '.2g')} (+ first run) | "
                        f"{g(c['max_abs_error'], '.2e')} | "
                        f"{g(c['wall_median_s'] / w0, '.3g')}x | {c['load'][-1][0]} |")
        elif n == "jitcdde":
            for p in sorted(c["points"], key=lambda p: -p["rtol"]):
                rows.append(f"| jitcdde | rtol {p['rtol']:.0e}, atol {p['atol']:.0e} | "
                            f"{g(p['wall_s'])} | {g(c.get('compile_s'), '.2g')} | "
                            f"{g(p['max_abs_error'], '.2e')} | "
                            f"{g(p['wall_s'] / w0, '.3g')}x | {p['load'][0]} |")
            if c.get("stopped"):
                rows.append(f"| jitcdde | {c['stopped']} | | | | | |")
        elif n.startswith("numpy"):
            rows.append(f"| NumPy RK4 loop | dt = 0.01 (same algorithm) | "
                        f"{g(c['wall_s'])} | - | "
                        f"{g(c['max_abs_error'], '.2e')} | {g(c['wall_s'] / w0, '.3g')}x | "
                        f"{c['load'][0]} |")
        elif n.startswith("scipy"):
            w = c.get("wall_s_extrapolated", c["wall_s"])
            ex = (f" (ran to t = {c['horizon']:g}: {g(c['wall_s'])} s, "
                  f"x {rec['T'] / c['horizon']:g})" if c.get("extrapolated") else "")
            err = g(c["max_abs_error"], ".2e") + (f" on [0, {c['horizon']:g}]"
                                                  if c.get("extrapolated") else "")
            rows.append(f"| SciPy method of steps | DOP853 rtol {c['rtol']:.0e}{ex} | "
                        f"{g(w)} | - | {err} | {g(w / w0, '.3g')}x | {c['load'][0]} |")
        elif n.startswith("ddeint") and "wall_s" in c:
            rows.append(f"| ddeint | odeint, grid {c['grid_step']:g} | {g(c['wall_s'])} | - | "
                        f"{g(c['max_abs_error'], '.2e')} | {g(c['wall_s'] / w0, '.3g')}x | "
                        f"{c['load'][0]} |")
    ref = rec["reference"]
    rows.append("")
    rows.append(f"Reference: {ref['solver']}, solve time {g(ref['solve_s'], '.4g')} s; "
                f"max |y_ref| = {g(ref['max_abs_y'], '.3g')}; N = {rec['N']}, "
                f"{rec['edges']} edges, T = {rec['T']:g}, error over {rec['output_times']} "
                f"output times.")
    # one line per jaxsync step (records before by_dt: dt = 0.01 only, from the summary)
    by_dt = s.get("by_dt") or {
        "0.01": {"wall_s": w0, "max_abs_error": jx["max_abs_error"], **s}}
    rows += [_matched_line(dt, b) for dt, b in by_dt.items()]
    if "jax_step_alone_dt0.01" in s:
        rows.append("Without the compiled kernel: " + _matched_line(
            "0.01", s["jax_step_alone_dt0.01"]).replace("**", "").replace(
            "jaxsync at", "the JAX step alone at"))
    chk = ref.get("jaxsync_fine_check")
    if chk:
        rows.append(f"Check of the jaxsync-fine reference used at N = 100 ({chk['solver']}): "
                    f"{g(chk['max_abs_error'], '.2e')} from this reference (its Richardson "
                    f"estimate: {g(chk['estimated_max_abs_error'], '.2e')}).")
    aff = rec.get("machine", {}).get("cpu_affinity")
    if aff and len(aff) == 1:
        rows.append(f"Every contender ran on one core (CPU {aff[0]}, `taskset`).")
    return "\n".join(rows)


def scaling():
    rec = _j("scaling.json")
    if not rec:
        return ""
    pts = [p for p in rec["points"] if "error" not in p]
    out = []
    size = [p for p in pts if p["sweep"] == "size"]
    Ns = sorted({p["N"] for p in size})

    def find(kind, dtype, N, kernel="c", threads=1):
        return next((p for p in size if p["kind"] == kind and p["dtype"] == dtype
                     and p["N"] == N and p.get("threads", 1) == threads
                     and (kind == "numpy" or p.get("kernel", "jax") == kernel)), None)
    out += ["| N | jaxsync f64 agent-steps/s | kernel on 2 threads | JAX step alone f64 | "
            "jaxsync f32 | NumPy RK4 | "
            "f64 / NumPy | compile f64 [s] | compile f32 [s] | peak RSS f64 [MB] | "
            "NumPy peak RSS [MB] | load |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for N in Ns:
        a, b = find("jax", "float64", N), find("jax", "float32", N)
        c = find("numpy", "float64", N)
        j = find("jax", "float64", N, "jax")
        t2 = find("jax", "float64", N, threads=2)
        ratio = a["agent_steps_per_s"] / c["agent_steps_per_s"] if a and c else None
        out.append(f"| {N:,} | {g(a and a['agent_steps_per_s'])} | "
                   f"{g(t2 and t2['agent_steps_per_s'])} | "
                   f"{g(j and j['agent_steps_per_s'])} | "
                   f"{g(b and b['agent_steps_per_s'])} | {g(c and c['agent_steps_per_s'])} | "
                   f"{g(ratio, '.3g')} | {g(a and a['compile_s_est'], '.2g')} | "
                   f"{g(b and b['compile_s_est'], '.2g')} | "
                   f"{g(a and a['max_rss_mb'], '.0f')} | "
                   f"{g(c and c['max_rss_mb'], '.0f')} | {(a or c)['load'][0]} |")
    batch = [p for p in pts if p["sweep"] == "batch"]
    if batch:
        Bs = sorted({p["batch"] for p in batch})

        def fb(dtype, dev, B):
            return next((p for p in batch if p["dtype"] == dtype and p.get("devices", 1) == dev
                         and p["batch"] == B), None)
        out += ["", "| batch (N = 50) | f64 agent-steps/s | f32 | f64, 2 CPU devices | "
                "samples/s (T = 20) f64 | f64 2 devices | compile f64 [s] | peak RSS f64 "
                "[MB] | load |", "|---|---|---|---|---|---|---|---|---|"]
        for B in Bs:
            a, b, c = fb("float64", 1, B), fb("float32", 1, B), fb("float64", 2, B)
            out.append(f"| {B} | {g(a and a['agent_steps_per_s'])} | "
                       f"{g(b and b['agent_steps_per_s'])} | "
                       f"{g(c and c['agent_steps_per_s'])} | "
                       f"{g(a and a['samples_T20_per_s'])} | "
                       f"{g(c and c['samples_T20_per_s'])} | "
                       f"{g(a and a['compile_s_est'], '.2g')} | "
                       f"{g(a and a['max_rss_mb'], '.0f')} | {(a or b or c)['load'][0]} |")
    return "\n".join(out)


def roofline():
    """Both runs: one device (roofline.json) and 2 devices (roofline_dev2.json, its newest
    run); the runs of the 2-device record as one row each of the compiled kernel at each N,
    with their median; the per-core records (roofline_pin*.json, ``--pin CPU``) one row per
    run and point."""
    out = [t for t in (_roofline(f) for f in ("roofline.json", "roofline_dev2.json")) if t]
    dev2 = _j("roofline_dev2.json")
    rl = runs(dev2)
    rows = [(k, p) for k, r in enumerate(rl, 1) for p in r["points"] if p.get("kernel") == "c"]
    if len(rl) > 1 and rows:
        t = ["| run (2 networks x 2 devices, compiled kernel, float64) | N | repeats | "
             "agent-steps/s | dense matmul GFLOP/s | fraction | fraction, paired by repeat "
             "| load |", "|---|---|---|---|---|---|---|---|"]
        for k, p in rows:
            pair = p.get("fraction_of_dense_matmul_paired_median")
            t.append(f"| {k} of {len(rl)} | {p['N']:,} | {len(p['wall_s'])} | "
                     f"{g(p['agent_steps_per_s'])} | "
                     f"{p['dense_matmul_roof_gflops']:.1f} | "
                     f"{100 * p['fraction_of_dense_matmul']:.1f}% | "
                     f"{'-' if pair is None else f'{100 * pair:.1f}%'} | {p['load'][-1][0]} |")
        med = dev2["median"]
        for N in sorted({p["N"] for _, p in rows}):
            q = f"N{N}_float64_c."
            t.append(f"| median of {len(rl)} | {N:,} | | {g(med[q + 'agent_steps_per_s'])} | "
                     f"{med[q + 'dense_matmul_roof_gflops']:.1f} | "
                     f"{100 * med[q + 'fraction_of_dense_matmul']:.1f}% | "
                     f"{100 * med[q + 'fraction_of_dense_matmul_paired_median']:.1f}% | |")
        out.append("\n".join(t))
    pinned = [(f.name, k, len(rl), r) for f in sorted(RES.glob("roofline_pin*.json"))
              for rl in [runs(_j(f.name))] for k, r in enumerate(rl, 1)]
    rows = [(f, k, n, r, p) for f, k, n, r in pinned for p in r["points"]]
    if rows:
        t = ["| record, run (one network, everything on one CPU) | CPU | N | step | "
             "agent-steps/s | that core's dense matmul GFLOP/s, by repeat | fraction, paired "
             "by repeat (median; range) | load |", "|---|---|---|---|---|---|---|---|"]
        for f, k, n, r, p in rows:
            fr = p["fraction_of_dense_matmul_paired"]
            step = {"c": "compiled kernel", "jax": "JAX"}.get(p.get("kernel", "jax"))
            t.append(f"| {f}, {k} of {n} | {r.get('pinned_cpu')} | {p['N']:,} | {step} | "
                     f"{g(p['agent_steps_per_s'])} | "
                     f"{', '.join(f'{x:.0f}' for x in p['dense_matmul_paired_gflops'])} | "
                     f"{100 * p['fraction_of_dense_matmul_paired_median']:.1f}% "
                     f"({100 * min(fr):.1f}% to {100 * max(fr):.1f}%) | {p['load'][-1][0]} |")
        out.append("\n".join(t))
    return "\n\n".join(out)


def _roofline(name):
    rl = runs(_j(name))
    if not rl:
        return ""
    rec = rl[-1]                                 # the newest run
    out = ["| N | dtype | step | networks x devices | agent-steps/s | "
           "model FLOP / agent-step | GFLOP/s | dense matmul "
           "GFLOP/s (best of NumPy, jax) | fraction | fraction, paired by repeat | "
           "jax thin (20000,8)@(8,8) | "
           "fraction | XLA bytes / agent-step | achieved GB/s (XLA bytes) | load |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for p in rec["points"]:
        dense = p["dense_matmul_roof_gflops"]
        thin = next(r["gflops"] for r in rec["matmul"] if r["what"] ==
                    "jax thin (20000, 8) @ (8, 8)" and r["dtype"] == p["dtype"])
        step = {"c": "compiled kernel", "jax": "JAX"}.get(p.get("kernel", "jax"))
        out.append(f"| {p['N']:,} | {p['dtype']} | {step} | {p.get('networks', 1)} x "
                   f"{p.get('devices', 1)} | {g(p['agent_steps_per_s'])} | "
                   f"{p['flops']['per_agent_step_model']:.0f} "
                   f"({p['flops']['per_agent_step_all']:.0f} all) | {g(p['gflops_model'])} | "
                   f"{dense:.1f} | {100 * p['fraction_of_dense_matmul']:.1f}% | "
                   + (f"{100 * p['fraction_of_dense_matmul_paired_median']:.1f}% | "
                      if "fraction_of_dense_matmul_paired_median" in p else "- | ")
                   + f"{thin:.1f} | "
                   f"{100 * p['fraction_of_thin_matmul']:.0f}% | "
                   + (f"{p['xla_bytes_per_agent_step']:.0f} | "
                      f"{p['achieved_bytes_per_s_xla'] / 1e9:.1f} | " if step == "JAX" else
                      "- (the JAX step's) | - | ")
                   + f"{p['load'][-1][0]} |")
    out += ["", f"| ceiling (same run, {rec.get('devices', 1)} XLA CPU device(s)) | "
            "dtype | rate |", "|---|---|---|"]
    for r in rec["matmul"]:
        out.append(f"| {r['what']} | {r['dtype']} | {r['gflops']:.2f} GFLOP/s |")
    for r in rec["bandwidth"]:
        out.append(f"| {r['what']} | float64 | {r['gbytes_per_s']:.1f} GB/s |")
    return "\n".join(out)


def _header(*cols) -> list:
    return ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]


def _where(r) -> str:
    """A throughput run's placement beyond batch x devices: pinning, the kernel's threads."""
    aff = r.get("machine", {}).get("cpu_affinity")
    pin = f" (pinned to CPU {aff[0]})" if aff and len(aff) == 1 else ""
    if r.get("kernel_threads") and int(r["kernel_threads"]) > 1:
        pin += f", kernel on {r['kernel_threads']} threads"
    return pin


def throughput():
    out = _header("N", "batch x devices", "jaxsync agent-steps/s (compiled kernel)",
                  "JAX step alone", "kernel / JAX step",
                  "NumPy RK4 agent-steps/s (1 network)", "ratio to NumPy",
                  "paired ratio (median of the repeats')",
                  "compile + first run [s]", "max abs y difference")
    for p in sorted(RES.glob("throughput_N*.json")):
        rec = json.loads(p.read_text())
        rl = runs(rec)
        for k, r in enumerate(rl, 1):
            pin = _where(r) + (f", run {k} of {len(rl)}" if len(rl) > 1 else "")
            bk = r.get("by_kernel_mode", {})
            j = bk.get("jax", {}).get("agent_steps_per_s")
            kr = r["jax_agent_steps_per_s"] / j if j and r.get("kernel") == "c" else None
            out.append(f"| {r['N']:,} | {r.get('batch', 1)} x {r.get('devices', 1)}{pin} | "
                       f"{g(r['jax_agent_steps_per_s'])} | {g(j)} | {g(kr, '.2g')}x | "
                       f"{g(r['numpy_agent_steps_per_s'])} | "
                       f"{g(r['ratio_jax_over_numpy'], '.2g')}x | "
                       f"{g(r.get('ratio_paired_median'), '.2g')}"
                       f"{'x' if r.get('ratio_paired_median') else ''} | "
                       f"{g(r['jax_compile_plus_first_run_s'], '.2g')} | "
                       f"{g(r['max_abs_difference_jax_vs_numpy'], '.1e')} |")
        if len(rl) > 1:
            m, r = rec["median"], rl[-1]
            j = m.get("jax_step_alone_agent_steps_per_s")
            out.append(f"| {r['N']:,} | {r.get('batch', 1)} x "
                       f"{r.get('devices', 1)}{_where(r)}, "
                       f"median of {len(rl)} runs | {g(m['jax_agent_steps_per_s'])} | "
                       f"{g(j)} | "
                       f"{g(j and m['jax_agent_steps_per_s'] / j, '.2g')}x | "
                       f"{g(m['numpy_agent_steps_per_s'])} | "
                       f"{g(m['ratio_jax_over_numpy'], '.2g')}x | "
                       f"{g(m.get('ratio_paired_median'), '.2g')}x | | |")
    return "\n".join(out)


def montecarlo():
    out = ["| run | samples | wall [s] | samples/s | agent-steps/s | load |",
           "|---|---|---|---|---|---|"]
    for name, lab in (("montecarlo.json", "1 CPU device"), ("montecarlo_dev2.json",
                                                            "2 XLA CPU devices"),
                      ("montecarlo_threads2.json", "1 CPU device, the kernel on 2 threads")):
        rec = _j(name)
        if not rec:
            continue
        b, o = rec["batch"], rec["one_at_a_time"]
        out.append(f"| batch of {b['samples']}, N = {rec['N']}, T = {rec['T']:g} ({lab}) | "
                   f"{b['samples']} | {g(b['wall_s'])} | {g(b['samples_per_s'])} | "
                   f"{g(b['agent_steps_per_s'])} | {b['load'][0]} |")
        out.append(f"| one at a time (one device: a single sample is not sharded; "
                   f"{o['extrapolated_from']}) | {b['samples']} | "
                   f"{g(o['extrapolated_total_s'])} (extrapolated) | "
                   f"{g(o['samples_per_s'])} | "
                   f"{g(rec['N'] * rec['T'] / rec['dt'] * o['samples_per_s'])} | "
                   f"{o['load'][-1][0]} |")
        out.append(f"| **batch speed-up ({lab})** | | | "
                   f"**{g(rec['speedup_batch_over_one_at_a_time'], '.3g')}x** | | |")
        if "study" in rec:
            st = rec["study"]
            out.append(f"| run_study {st['file']} (whole, compile included) | "
                       f"{st['samples']} | "
                       f"{g(st['wall_s'])} | {g(st['samples_per_s'])} | - | "
                       f"{st['load'][0]} |")
    return "\n".join(out)


def main() -> None:
    for title, body in (("Matched accuracy, N = 100", accuracy("accuracy_N100_T20.json")),
                        ("Matched accuracy, N = 10", accuracy("accuracy_N10_T20.json")),
                        ("Throughput", throughput()), ("Scaling", scaling()),
                        ("Roofline", roofline()), ("Monte-Carlo", montecarlo())):
        print(f"### {title}\n\n{body}\n")


if __name__ == "__main__":
    main()
