"""Roofline: FLOPs per agent-step of the assembled model times jaxsync's
measured agent-steps/s, against the matrix-multiply rate and the memory bandwidth of the
same machine, all measured in the same run.

    python bench/roofline.py [--sizes 2000 20000] [--repeats 3]

FLOPs are counted from the model (per RK4 step: 4 right-hand sides; per right-hand side
the per-type products x_k A_k^T, w_k B_k^T, x_k C_k^T as 2 rows cols each, the protocol's
products with A, B, C, F, the graph sums over the padded edge list, 2 FLOPs per edge and
column, plus deg X; per step the 5 products v = -chi K^T): ``flops_model``. The RK4
combinations and the Hermite history look-ups add ``flops_overhead`` (counted the same
way). XLA's own cost analysis of one compiled RK4 step (flops and bytes accessed) is
recorded too and gives the arithmetic intensity of the roofline plot (of the JAX step;
the compiled kernel, ``--kernels c``, does the same arithmetic with its zeros skipped, so
its real FLOPs per agent-step are fewer than the model's, and is plotted at the same
intensity). ``--devices D`` runs a batch of D networks sharded over D XLA CPU devices
(one per core) and writes ``--out``. ``--pin CPU`` runs everything on that one CPU with one
BLAS thread and one kernel thread, so the roof is that core's own dense matmul rate.

Ceilings, measured here: dense float64/float32 matmul 1000x1000 (NumPy BLAS and jax.jit;
the better of the two is the roof, timed once up front and again just before each of the
kernel's repeats: ``fraction_of_dense_matmul_paired_median`` is the median of the repeats'
own fractions),
the thin shapes the model uses ((20000, 8) @ (8, 8), (20000, 3) @ (3, 3), (20000, 8) @
(8, 1), in a jitted fori_loop so dispatch does not count), and a STREAM-like triad
a = b + s c (NumPy on 160 MB arrays; jax.jit on arrays in L2, L3 and beyond). Writes
bench/results/roofline.json (or ``--out``; ``--append``: one more run of the record there,
bench/records.py); bench/plots.py draws bench/results/roofline.png.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import records  # noqa: E402
from common import (RESULTS, ensure_cpu_devices, ensure_one_core, load, machine,  # noqa: E402
                    median, paper_model)

if "--devices" in sys.argv:                      # before JAX starts: one device per core
    ensure_cpu_devices(int(sys.argv[sys.argv.index("--devices") + 1]))
if "--pin" in sys.argv:                          # before JAX and BLAS start: one core
    ensure_one_core(int(sys.argv[sys.argv.index("--pin") + 1]))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from jaxsync.sim import batch as sb  # noqa: E402
from jaxsync.sim.integrate import rk4_step  # noqa: E402
from jaxsync.sim.network import pack  # noqa: E402


# --------------------------------------------------------------------------- counting

def count_flops(m, layout) -> dict:
    """FLOPs of one RK4 step of the packed network (padded slots and edges included,
    since the simulator computes them), and per agent-step (divided by the real N)."""
    n, p, mm = m.n, m.p, m.K.shape[0]
    W = p + n + mm                          # graph columns: y, chi, w
    rhs = 0
    for name, o, s in zip(layout.type_names, layout.type_orders, layout.type_slots):
        rhs += s * (2 * o * p               # y = x C_k^T
                    + 2 * o * o + 2 * mm * o + o)   # x A_k^T + w B_k^T, sum
    Nt, E = layout.n_agents, layout.n_edges
    rhs += 2 * E * W + 2 * Nt * W           # segment sum of a_ij X_j, deg X - sum
    rhs += Nt * (2 * n * n + 2 * mm * n + 2 * n * p + p + 2 * p * n + 2 * n)   # xhat'
    rhs += Nt * (2 * n * n + 2 * mm * n + 3 * n)                              # chi'
    vprod = 5 * Nt * 2 * n * mm             # v at 4 stages + h v' for the buffer
    model = 4 * rhs + vprod
    state = sum(o * s for o, s in zip(layout.type_orders, layout.type_slots)) + 2 * n * Nt
    rk4 = 13 * state                        # 3 stage updates (2 each), combination (7)
    hermite = Nt * mm * (3 * 20 + 10)       # 3 look-ups, Birkhoff stage-1 cubic
    return {"per_step_model": model, "per_step_overhead": rk4 + hermite,
            "per_agent_step_model": model / m.N,
            "per_agent_step_all": (model + rk4 + hermite) / m.N,
            "per_rhs": rhs, "padded_agents": Nt, "padded_edges": E}


def xla_cost(pk, dtype) -> dict:
    """XLA's cost analysis of one vmapped RK4 step (the scan body)."""
    layout = pk.layout
    params, b, carry = sb.prepare(pk, dtype=dtype, shard=False)
    state, buf = carry.state, carry.buf
    h = 0.01

    def step(state, buf, n):
        vs = jax.vmap(lambda bb, st, bu: rk4_step(layout, params, bb, st, bu, n, h))
        return vs(b, state, buf)

    comp = jax.jit(step).lower(state, buf, jnp.int32(100)).compile()
    ca = comp.cost_analysis()
    if isinstance(ca, (list, tuple)):
        ca = ca[0]
    return {"flops": float(ca.get("flops", float("nan"))),
            "bytes_accessed": float(ca.get("bytes accessed", float("nan")))}


# --------------------------------------------------------------------------- ceilings

def _best(fn, repeats=5):
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


class DenseRoof:
    """The dense 1000^3 matmul rate (the better of NumPy's BLAS and jax.jit), timed on
    demand, so main can time it between the kernel's repeats: this VM's speed moves in
    phases, and a fraction of two rates measured minutes apart moves with them."""

    def __init__(self, dtype: str):
        rng = np.random.default_rng(0)
        self.a = rng.standard_normal((1000, 1000)).astype(dtype)
        self.b = rng.standard_normal((1000, 1000)).astype(dtype)
        self.ja, self.jb = jnp.asarray(self.a), jnp.asarray(self.b)
        self.f = jax.jit(lambda x, y: x @ y)
        self.f(self.ja, self.jb).block_until_ready()

    def rates(self, repeats: int = 3) -> tuple[float, float]:
        """GFLOP/s of NumPy's and of jax.jit's product (medians of ``repeats``)."""
        t_np = _best(lambda: self.a @ self.b, repeats)
        t_jx = _best(lambda: self.f(self.ja, self.jb).block_until_ready(), repeats)
        return 2e9 / t_np / 1e9, 2e9 / t_jx / 1e9

    def gflops(self, repeats: int = 3) -> float:
        return max(self.rates(repeats))


def matmul_rates() -> list:
    out = []
    rng = np.random.default_rng(0)
    for dt in ("float64", "float32"):
        g_np, g_jx = DenseRoof(dt).rates(5)
        out.append({"what": "numpy dense 1000x1000 @ 1000x1000", "dtype": dt,
                    "gflops": g_np, "load": load()})
        out.append({"what": "jax dense 1000x1000 @ 1000x1000", "dtype": dt,
                    "gflops": g_jx, "load": load()})
        for rows, k, c in ((20000, 8, 8), (20000, 3, 3), (20000, 8, 1)):
            x = jnp.asarray(rng.standard_normal((rows, k)).astype(dt))
            q = np.linalg.qr(rng.standard_normal((k, k)))[0][:, :c].astype(dt)
            M = jnp.asarray(q)
            reps = 200
            if c == k:
                # chained x <- x M (M orthogonal: no growth), dispatch amortised
                g = jax.jit(lambda x, M: jax.lax.fori_loop(0, reps, lambda i, x: x @ M, x))
            else:
                # x M accumulated (the product must not be dead code)
                g = jax.jit(lambda x, M: jax.lax.fori_loop(
                    0, reps, lambda i, acc: acc + (x * (1.0 + i * 1e-9)) @ M,
                    jnp.zeros((x.shape[0], M.shape[1]), x.dtype)))
            g(x, M).block_until_ready()
            t = _best(lambda: g(x, M).block_until_ready())
            fl = 2 * rows * k * c * reps
            by = reps * (rows * k + rows * c) * np.dtype(dt).itemsize
            out.append({"what": f"jax thin ({rows}, {k}) @ ({k}, {c})", "dtype": dt,
                        "gflops": fl / t / 1e9, "intensity_flop_per_byte": fl / by,
                        "load": load()})
            xn, Mn = np.asarray(x), np.asarray(M)
            t = _best(lambda: [xn @ Mn for _ in range(20)]) / 20
            out.append({"what": f"numpy thin ({rows}, {k}) @ ({k}, {c})", "dtype": dt,
                        "gflops": 2 * rows * k * c / t / 1e9,
                        "intensity_flop_per_byte": fl / by, "load": load()})
    return out


def bandwidth() -> list:
    """Triad bandwidth: NumPy on 160 MB arrays, and jax.jit fori_loops of a <- s a + c on
    arrays that fit L2 (512 KiB), L3 (32 MiB) or neither (160 MB): 24 bytes per element
    and iteration (a read and written, c read)."""
    res = []
    n = 20_000_000
    b = np.random.default_rng(1).standard_normal(n)
    c = np.random.default_rng(2).standard_normal(n)
    a = np.empty(n)
    t = _best(lambda: np.add(b, 2.5 * c, out=a), 5)
    # b, c read, the temporary 2.5 c written and read, a written
    res.append({"what": "numpy triad a = b + s c (160 MB arrays, with temporary)",
                "bytes": 8 * n, "gbytes_per_s": 5 * 8 * n / t / 1e9, "load": load()})
    for n, label in ((2 ** 16, "L2"), (2 ** 22, "L3"), (20_000_000, "DRAM")):
        reps = max(2, int(2e8 // n))
        ja = jnp.asarray(np.random.default_rng(3).standard_normal(n))
        jc = jnp.asarray(np.random.default_rng(4).standard_normal(n))
        f = jax.jit(lambda a, c: jax.lax.fori_loop(0, reps, lambda i, a: 0.5 * a + c, a))
        f(ja, jc).block_until_ready()
        t = _best(lambda: f(ja, jc).block_until_ready(), 5)
        res.append({"what": f"jax triad a = s a + c, {8 * n / 2 ** 20:.1f} MiB arrays "
                            f"({label})", "level": label, "bytes": 8 * n,
                    "gbytes_per_s": 24 * n * reps / t / 1e9, "load": load()})
    return res


# --------------------------------------------------------------------------- main

def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[2000, 20000])
    ap.add_argument("--work", type=float, default=3e6, help="agent-steps per repeat")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--dtypes", nargs="+", default=["float64", "float32"])
    ap.add_argument("--kernels", nargs="+", default=["c", "jax"],
                    help="run_batch kernel modes to measure (c: the compiled kernel)")
    ap.add_argument("--devices", type=int, default=1,
                    help="XLA CPU devices; a batch of that many networks is sharded over them")
    ap.add_argument("--pin", type=int, default=None, metavar="CPU",
                    help="run everything on this one CPU, the dense roof with one BLAS "
                         "thread: the kernel's fraction of that core's own matmul rate")
    ap.add_argument("--out", default="roofline.json")
    ap.add_argument("--append", action="store_true",
                    help="add this run to the record at --out (one record, its runs and "
                         "their median: bench/records.py) instead of replacing it")
    args = ap.parse_args()
    D = len(jax.devices())
    rec = {"benchmark": "roofline", "machine": machine(), "points": [], "devices": D,
           "pinned_cpu": args.pin}              # the affinity: machine()["cpu_affinity"]
    rec["matmul"] = matmul_rates()
    rec["bandwidth"] = bandwidth()
    for N in args.sizes:
        m = paper_model(N)
        pk = pack([m] + [paper_model(N, seed=k) for k in range(1, D)], 0.01)
        fl = count_flops(m, pk.layout)
        steps = max(20, int(round(args.work / N)))
        for dtype, kmode in [(dt, km) for dt in args.dtypes for km in args.kernels]:
            run = lambda: sb.run_batch(pk, steps * 0.01, 0.01, points=2,  # noqa: E731
                                       record_y=False, dtype=dtype, kernel_mode=kmode)
            run()
            roof = DenseRoof(dtype)
            walls, loads, dense_now = [], [], []
            for _ in range(args.repeats):     # the dense rate timed next to each repeat
                dense_now.append(roof.gflops())
                walls.append(run().wall)
                loads.append(load())
            rate = D * N * steps / median(walls)
            xc = xla_cost(pack([m], 0.01), dtype)
            pt = {"N": N, "dtype": dtype, "kernel": kmode, "devices": D, "networks": D,
                  "steps": steps, "wall_s": walls, "load": loads,
                  "agent_steps_per_s": rate, "flops": fl, "xla_cost_per_step": xc,
                  "gflops_model": rate * fl["per_agent_step_model"] / 1e9,
                  "gflops_all": rate * fl["per_agent_step_all"] / 1e9,
                  "intensity_xla_flop_per_byte": xc["flops"] / xc["bytes_accessed"],
                  "xla_bytes_per_agent_step": xc["bytes_accessed"] / N}
            # the roof: the better of NumPy's BLAS and XLA on the dense 1000^3 product
            dense = max(r["gflops"] for r in rec["matmul"]
                        if " dense " in r["what"] and r["dtype"] == dtype)
            thin = next(r["gflops"] for r in rec["matmul"]
                        if r["what"] == "jax thin (20000, 8) @ (8, 8)" and r["dtype"] == dtype)
            bw = next(r["gbytes_per_s"] for r in rec["bandwidth"] if r.get("level") == "L2")
            pt["dense_matmul_roof_gflops"] = dense
            pt["fraction_of_dense_matmul"] = pt["gflops_model"] / dense
            # paired: each repeat's rate against the dense rate timed just before it
            pt["dense_matmul_paired_gflops"] = dense_now
            pt["fraction_of_dense_matmul_paired"] = [
                D * N * steps / w * fl["per_agent_step_model"] / 1e9 / g
                for w, g in zip(walls, dense_now)]
            pt["fraction_of_dense_matmul_paired_median"] = median(
                pt["fraction_of_dense_matmul_paired"])
            pt["fraction_of_thin_matmul"] = pt["gflops_model"] / thin
            pt["l2_memory_roof_gflops"] = bw * pt["intensity_xla_flop_per_byte"]
            pt["achieved_bytes_per_s_xla"] = rate * pt["xla_bytes_per_agent_step"]
            rec["points"].append(pt)
            print(f"N = {N} {dtype} kernel {kmode} x {D} device(s): {rate:.3g} "
                  f"agent-steps/s x "
                  f"{fl['per_agent_step_model']:.0f} FLOP/agent-step = "
                  f"{pt['gflops_model']:.2f} GFLOP/s; dense matmul (best) {dense:.1f} GFLOP/s "
                  f"({100 * pt['fraction_of_dense_matmul']:.1f}%; paired with each repeat "
                  f"{100 * pt['fraction_of_dense_matmul_paired_median']:.1f}%), "
                  f"thin (20000,8)@(8,8) "
                  f"{thin:.2f} GFLOP/s ({100 * pt['fraction_of_thin_matmul']:.0f}%); XLA: "
                  f"{xc['flops'] / N:.0f} FLOP and {xc['bytes_accessed'] / N:.0f} B per "
                  f"agent-step, load {loads[-1][0]}", flush=True)
    for r in rec["matmul"] + rec["bandwidth"]:
        print(f"  {r['what']} {r.get('dtype', '')}: "
              f"{r.get('gflops', r.get('gbytes_per_s')):.2f} "
              f"{'GFLOP/s' if 'gflops' in r else 'GB/s'}")
    out = records.write(RESULTS / args.out, rec, records.roofline, append=args.append)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
