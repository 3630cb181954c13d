"""Throughput of the continuous-time simulator: agent-steps per second, jaxsync (JAX, one
jitted scan) side by side with a vectorised NumPy RK4 loop of the same model, the same step
and the same Hermite history, in one run, interleaved repeat by repeat. Medians over
repeats; recorded: the ratio of the median rates and the median of the repeats' own ratios
("ratio_paired_median", which this VM's phases of speed move least).

    python bench/throughput.py [--N 2000] [--steps 2000] [--repeats 5] [--dtype float64]
    python bench/throughput.py --N 2000 --batch 2 --devices 2   # both cores

The main rates record 11 output points (the simulator's stepping); the kernel is also
timed at run_batch's default of 1001 points with y recorded ("dense_outputs").

``--batch B`` simulates B networks of N agents (seeds 0 .. B-1) in one batch, ``--devices
D`` shards it over D XLA CPU devices (an XLA CPU device runs its kernels on one thread, so
one network uses one core), ``--threads T`` gives the compiled kernel T threads per call
(over the samples; bench/run_all.sh sets JAXSYNC_THREADS=1, so a device is one core). The
NumPy loop always runs one network in this process (one core; NumPy's BLAS threads are
irrelevant for these tiny products).

Writes bench/results/throughput_N<N>[_B<B>_dev<D>].json (``--append``: one more run of the
record there, bench/records.py).
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time
from importlib import resources
from pathlib import Path

import numpy as np
import scipy.sparse as sp

sys.path.insert(0, str(Path(__file__).resolve().parent))
import records  # noqa: E402
from common import ensure_cpu_devices, paper_mix_network  # noqa: E402  (and sys.path)

import jaxsync  # noqa: E402
from jaxsync.design.scenario_design import design  # noqa: E402
from jaxsync.sim.network import NetworkModel, pack  # noqa: E402
from jaxsync.sim.pack import delay_table  # noqa: E402


HERE = Path(__file__).parent


class NumpyRK4:
    """The same RK4 + cubic-Hermite ring buffer as jaxsync.sim.integrate, in NumPy:
    per-type dense matrix products, the graph as a sparse Laplacian."""

    def __init__(self, m: NetworkModel, h: float):
        self.h = h
        self.A, self.B, self.C, self.F, self.K = m.A, m.B, m.C, m.F, m.K
        names = list(dict.fromkeys(m.types))
        self.groups = []
        for t in names:
            idx = np.array([i for i, tt in enumerate(m.types) if tt == t])
            Ak, Bk, Ck = m.type_models[t]
            self.groups.append((idx, Ak, Bk, Ck, np.stack([m.x0[i] for i in idx])))
        N = m.N
        j, i, a = m.edges[:, 0].astype(int), m.edges[:, 1].astype(int), m.edges[:, 2]
        Adj = sp.csr_matrix((a, (i, j)), shape=(N, N))
        self.L = (sp.diags(np.asarray(Adj.sum(1)).ravel()) - Adj).tocsr()
        tab = delay_table(m.delays, h, np.ones(N, bool))
        self.base, self.u, self.exact, self.birk = tab.base, tab.u, tab.exact, tab.birk
        self.ahead, self.arrive, self.arrive_w = tab.ahead, tab.arrive, tab.arrive_w
        self.Lbuf = int(np.ceil(m.delays.max() / h - 1e-9)) + 3
        self.N, self.p = N, m.p
        self.xhat, self.chi = m.xhat0.copy(), m.chi0.copy()

    def rhs(self, xs, xhat, chi, w):
        Z = self.L @ np.hstack([self.outputs(xs), chi, w])
        p, n = self.p, chi.shape[1]
        zeta, zh1, zh2 = Z[:, :p], Z[:, p:p + n], Z[:, p + n:]
        dxhat = xhat @ self.A.T + zh2 @ self.B.T + (zeta - xhat @ self.C.T) @ self.F.T
        dchi = chi @ self.A.T + w @ self.B.T + xhat - zh1
        dxs = [x @ Ak.T + w[idx] @ Bk.T for (idx, Ak, Bk, Ck, _), x in zip(self.groups, xs)]
        return dxs, dxhat, dchi

    def delayed(self, vb, dvb, n, ci, v_now):
        Lb, h = self.Lbuf, self.h
        r = np.arange(self.N)
        k0 = n + self.base[:, ci]
        u = self.u[:, ci][:, None]
        v0, m0 = vb[k0 % Lb, r], h * dvb[k0 % Lb, r]
        v1, m1 = vb[(k0 + 1) % Lb, r], h * dvb[(k0 + 1) % Lb, r]
        w = ((2 * u ** 3 - 3 * u ** 2 + 1) * v0 + (u ** 3 - 2 * u ** 2 + u) * m0
             + (-2 * u ** 3 + 3 * u ** 2) * v1 + (u ** 3 - u ** 2) * m1)
        if ci == 0:
            vm = vb[(k0 - 1) % Lb, r] if n != 1 else v_now - 2 * m0
            c2 = 0.5 * (v_now + vm) - v0
            d3 = 0.5 * (v_now - vm) - m0
            wb = v0 + m0 * u + c2 * u ** 2 + d3 * u ** 3
            w = np.where(self.birk[:, None], wb, w)
        w = np.where(self.exact[:, None], v_now, w)
        q = n + self.base[:, ci] + self.u[:, ci]
        return np.where(((q <= 0) if ci == 2 else (q < 0))[:, None], 0.0, w)

    def arrival(self, vb, dvb):
        """Stage inputs (w_2, w_3, w_4) of an arrival inside a step n >= 1."""
        S = (vb[0], self.h * dvb[0], vb[1], self.h * dvb[1])
        return [sum(self.arrive_w[:, j, l][:, None] * S[l] for l in range(4))
                for j in range(3)]

    def outputs(self, xs):
        y = np.zeros((self.N, self.p))
        for (idx, Ak, Bk, Ck, _), x in zip(self.groups, xs):
            y[idx] = x @ Ck.T
        return y

    def run(self, steps: int, stride: int = 0):
        """y after ``steps`` steps, (N, p); with ``stride`` > 0, y at t = 0 and every
        ``stride`` steps, (steps // stride + 1, N, p)."""
        h, K = self.h, self.K
        xs = [g[4].copy() for g in self.groups]
        xhat, chi = self.xhat.copy(), self.chi.copy()
        vb = np.zeros((self.Lbuf, self.N, self.p))
        dvb = np.zeros_like(vb)
        out = [self.outputs(xs)]
        for n in range(steps):
            v_n = -chi @ K.T
            k1 = self.rhs(xs, xhat, chi, self.delayed(vb, dvb, n, 0, v_n))
            vb[n % self.Lbuf], dvb[n % self.Lbuf] = v_n, -k1[2] @ K.T
            m_n = h * dvb[n % self.Lbuf]
            arr = (self.arrive == n)[:, None]
            W = self.arrival(vb, dvb)
            beta, s2q = self.ahead[:, 2][:, None], self.ahead[:, 1][:, None]
            first = (n == 0) & (beta > 0)

            def state(k, a):
                return ([x + a * dx for x, dx in zip(xs, k[0])], xhat + a * k[1],
                        chi + a * k[2])
            # stage 2 (first step: the Taylor line of v on the step)
            S2 = state(k1, h / 2)
            w2 = self.delayed(vb, dvb, n, 1, -S2[2] @ K.T)
            if n == 0:
                w2 = np.where(s2q > 0, v_n + s2q * m_n, w2)
            w2 = np.where(arr, W[0], w2)
            k2 = self.rhs(*S2, w2)
            # stage 3 (first step: moment mu_1 of the quadratic through v, v' and d_2)
            S3 = state(k2, h / 2)
            v3 = -S3[2] @ K.T
            d2 = 2 * (v3 - v_n)
            w3 = self.delayed(vb, dvb, n, 1, v3)
            b_ = beta
            q = d2 - m_n
            mu1 = v_n * b_ ** 2 / 2 + m_n * b_ ** 3 / 6 + q * b_ ** 4 / 12
            w3 = np.where(arr, W[1], np.where(first, 6 * mu1 - w2, w3))
            k3 = self.rhs(*S3, w3)
            # stage 4 (first step: moment mu_0 with d = (d_2 + d_3) / 2)
            S4 = state(k3, h)
            v4 = -S4[2] @ K.T
            d3 = v4 - v_n
            w4 = self.delayed(vb, dvb, n, 2, v4)
            q = 0.5 * (d2 + d3) - m_n
            mu0 = v_n * b_ + m_n * b_ ** 2 / 2 + q * b_ ** 3 / 3
            w4 = np.where(arr, W[2], np.where(first, 6 * mu0 - 2 * w2 - 2 * w3, w4))
            k4 = self.rhs(*S4, w4)
            xs = [x + h / 6 * (a + 2 * b + 2 * c + d)
                  for x, a, b, c, d in zip(xs, k1[0], k2[0], k3[0], k4[0])]
            xhat = xhat + h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
            chi = chi + h / 6 * (k1[2] + 2 * k2[2] + 2 * k3[2] + k4[2])
            if stride and (n + 1) % stride == 0:
                out.append(self.outputs(xs))
        return np.array(out) if stride else self.outputs(xs)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--N", type=int, default=2000)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--numpy-steps", type=int, default=200)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--dtype", default="float64")
    ap.add_argument("--batch", type=int, default=1, help="networks of N agents in the batch")
    ap.add_argument("--devices", type=int, default=1, help="XLA CPU devices to shard over")
    ap.add_argument("--kernel", default="both", choices=["both", "c", "jax", "auto"],
                    help="the regular steps in the compiled kernel (c), in JAX (jax), or both "
                         "side by side (default; the record's main rate is the kernel's)")
    ap.add_argument("--threads", type=int, default=None,
                    help="the kernel's threads per call (default: $JAXSYNC_THREADS, else the "
                         "cores over the devices)")
    ap.add_argument("--no-dense", action="store_true",
                    help="skip the kernel's run at 1001 recorded output points")
    ap.add_argument("--out", default=None, help="default bench/results/throughput_N<N>.json")
    ap.add_argument("--append", action="store_true",
                    help="add this run to the record at --out (one record, its runs and "
                         "their median: bench/records.py) instead of replacing it")
    args = ap.parse_args()
    ensure_cpu_devices(args.devices)
    import jax
    from jaxsync.sim.batch import run_batch
    with resources.as_file(resources.files("jaxsync") / "scenarios" / "paper_case2.toml") as f:
        s = jaxsync.load_scenario(f)
    d = design(s)
    ms = [paper_mix_network(d, args.N, seed=k) for k in range(args.batch)]
    m = ms[0]
    h = 0.01
    pk = pack(ms, h)
    T = args.steps * h
    modes = ["c", "jax"] if args.kernel == "both" else [args.kernel]
    compile_and_first, times = {}, {m_: [] for m_ in modes}
    for mode in modes:
        t0 = time.perf_counter()
        run_batch(pk, T, h, points=11, record_y=False, dtype=args.dtype, kernel_mode=mode,
                  kernel_threads=args.threads)
        compile_and_first[mode] = time.perf_counter() - t0
    # the kernel at run_batch's default output density too (1001 points with y: over
    # 2,000 steps an output every 2 steps), against the 11 points of the main rate
    dense = "c" in modes and not args.no_dense
    if dense:
        run_batch(pk, T, h, points=1001, record_y=True, dtype=args.dtype, kernel_mode="c",
                  kernel_threads=args.threads)
    dense_times, np_times = [], []
    np_sim = NumpyRK4(m, h)
    # interleaved, NumPy too: the machine's drift (this VM's speed moves in phases) hits
    # every contender of a repeat alike, and the per-repeat ratios are recorded
    for _ in range(args.repeats):
        for mode in modes:
            r = run_batch(pk, T, h, points=11, record_y=False, dtype=args.dtype,
                          kernel_mode=mode, kernel_threads=args.threads)
            times[mode].append(r.wall)
        if dense:
            dense_times.append(run_batch(pk, T, h, points=1001, record_y=True,
                                         dtype=args.dtype, kernel_mode="c",
                                         kernel_threads=args.threads).wall)
        t0 = time.perf_counter()
        y_np = np_sim.run(args.numpy_steps)
        np_times.append(time.perf_counter() - t0)
    jax_times = times[modes[0]]
    # same model, same step: the two agree (a correctness guard for the comparison)
    r_short = run_batch(pk, args.numpy_steps * h, h, points=2, record_y=True, dtype="float64",
                        kernel_mode=modes[0])
    agree = float(np.max(np.abs(r_short.y[0, -1] - y_np)))
    rates = {m_: args.batch * args.N * args.steps / statistics.median(v)
             for m_, v in times.items()}
    jax_rate = args.batch * args.N * args.steps / statistics.median(jax_times)
    np_rate = args.N * args.numpy_steps / statistics.median(np_times)
    rec = {"benchmark": "throughput", "N": args.N, "batch": args.batch,
           "devices": len(jax.devices()), "dt": h, "dtype": args.dtype,
           "edges": int(len(m.edges)), "jax_steps": args.steps,
           "numpy_steps": args.numpy_steps, "kernel": modes[0],
           "kernel_threads": args.threads or os.environ.get("JAXSYNC_THREADS"),
           "jax_wall_s": jax_times, "numpy_wall_s": np_times,
           "jax_compile_plus_first_run_s": compile_and_first[modes[0]],
           "by_kernel_mode": {m_: {"wall_s": times[m_], "agent_steps_per_s": rates[m_],
                                   "compile_plus_first_run_s": compile_and_first[m_]}
                              for m_ in modes},
           "dense_outputs": ({"points": 1001, "record_y": True, "kernel": "c",
                              "wall_s": dense_times, "agent_steps_per_s":
                              args.batch * args.N * args.steps
                              / statistics.median(dense_times)}
                             if dense else None),
           "jax_agent_steps_per_s": jax_rate, "numpy_agent_steps_per_s": np_rate,
           "ratio_jax_over_numpy": jax_rate / np_rate,
           # the median of the repeats' own ratios (each jaxsync run against the NumPy run
           # beside it)
           "ratio_paired_median": statistics.median(
               (args.batch * args.N * args.steps / tj) / (args.N * args.numpy_steps / tn)
               for tj, tn in zip(jax_times, np_times)),
           "max_abs_difference_jax_vs_numpy": agree,
           "machine": {"platform": platform.platform(), "processor": platform.processor(),
                       "python": platform.python_version(),
                       "devices": [str(dv) for dv in jax.devices()],
                       "cpu_affinity": sorted(os.sched_getaffinity(0))}}
    tag = "" if args.batch == 1 and args.devices == 1 else f"_B{args.batch}_dev{args.devices}"
    out = Path(args.out or HERE / "results" / f"throughput_N{args.N}{tag}.json")
    records.write(out, rec, records.throughput, append=args.append)
    print(f"N = {args.N} x batch {args.batch} on {len(jax.devices())} device(s): jaxsync "
          f"{jax_rate:.3g} agent-steps/s (median of {args.repeats}; "
          + ", ".join(f"{m_}: {v:.3g}" for m_, v in rates.items())
          + (f"; kernel at 1001 outputs: {rec['dense_outputs']['agent_steps_per_s']:.3g}"
             if dense else "") + "), "
          f"NumPy RK4 {np_rate:.3g} agent-steps/s, ratio {jax_rate / np_rate:.1f}x "
          f"(paired: {rec['ratio_paired_median']:.1f}x); "
          f"max |y_jax - y_numpy| = {agree:.2e}; wrote {out}")


if __name__ == "__main__":
    main()
