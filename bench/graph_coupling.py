"""The graph coupling alone (issue 7 analysis): ``sum_j a_ij (X_i - X_j)`` for the 5
columns (y, chi, w) the protocol needs at every RK4 stage, in the formulations XLA CPU
offers, on the random graphs of bench/throughput.py (spanning tree + N random edges).

    python bench/graph_coupling.py [--N 2000 100000] [--reps 200]

Formulations (all jitted, repeated in a fori_loop so dispatch does not count):
``segment_sum`` (gather senders, sorted scatter-add: what jaxsync uses), ``ell_rows`` and
``ell_1d`` (padded in-neighbour lists: max in-degree gathers of rows or of 1-D columns,
no scatter), ``dense`` (the Laplacian as a dense matrix, N <= 4000). Each is checked
against a SciPy sparse product. Writes bench/results/graph_coupling.json.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import scipy.sparse as sp

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import load, machine, random_edges, time_median, write  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

jax.config.update("jax_enable_x64", True)
R = 5                                        # columns: y (1), chi (3), w (1)


def graph(N: int, seed: int = 0):
    """bench/throughput.py's random graph, sorted by receiver: (src, dst, weight)."""
    e = random_edges(N, np.random.default_rng(seed))
    o = np.argsort(e[:, 1], kind="stable")
    return e[o, 0].astype(np.int32), e[o, 1].astype(np.int32), e[o, 2]


def formulations(N, src, dst, w):
    cnt = np.bincount(dst, minlength=N)
    dmax = int(cnt.max())
    nbr, ew, fill = np.zeros((dmax, N), np.int32), np.zeros((dmax, N)), np.zeros(N, int)
    for s_, d_, w_ in zip(src, dst, w):
        nbr[fill[d_], d_], ew[fill[d_], d_] = s_, w_
        fill[d_] += 1
    deg = jnp.asarray(np.bincount(dst, weights=w, minlength=N))
    src_j, dst_j, w_j, nbr_j, ew_j = map(jnp.asarray, (src, dst, w, nbr, ew))

    def seg(Z):                               # Z: (N, R) rows, as jaxsync lays it out
        agg = jax.ops.segment_sum(w_j[:, None] * Z[src_j], dst_j, num_segments=N,
                                  indices_are_sorted=True)
        return deg[:, None] * Z - agg

    def ell_rows(Z):
        agg = 0
        for k in range(dmax):
            agg = agg + ew_j[k][:, None] * Z[nbr_j[k]]
        return deg[:, None] * Z - agg

    def ell_1d(Z):
        cols = []
        for r in range(R):
            agg = 0
            for k in range(dmax):
                agg = agg + ew_j[k] * Z[:, r][nbr_j[k]]
            cols.append(deg * Z[:, r] - agg)
        return jnp.stack(cols, axis=1)

    out = {"segment_sum": seg, "ell_rows": ell_rows, "ell_1d": ell_1d}
    if N <= 4000:
        Lap = np.diag(np.asarray(deg)) - sp.csr_matrix((w, (dst, src)), shape=(N, N)).toarray()
        Lj = jnp.asarray(Lap)
        out["dense"] = lambda Z: Lj @ Z
    return out, dmax


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--N", type=int, nargs="+", default=[2000, 100000])
    ap.add_argument("--reps", type=int, default=200)
    args = ap.parse_args()
    rec = {"benchmark": "graph_coupling", "columns": R, "machine": machine(), "points": []}
    for N in args.N:
        src, dst, w = graph(N)
        Lsp = (sp.diags(np.bincount(dst, weights=w, minlength=N))
               - sp.csr_matrix((w, (dst, src)), shape=(N, N))).tocsr()
        X0 = np.random.default_rng(1).standard_normal((N, R))
        ref = Lsp @ X0
        fs, dmax = formulations(N, src, dst, w)
        reps = max(5, int(args.reps * 2000 / N))
        for name, f in fs.items():
            err = float(np.max(np.abs(np.asarray(jax.jit(f)(jnp.asarray(X0))) - ref)))

            @jax.jit
            def loop(Z, f=f):
                return jax.lax.fori_loop(0, reps, lambda i, z: 0.5 * z + 0.1 * f(z), Z)
            Z0 = jnp.asarray(X0)
            us = time_median(lambda: jax.block_until_ready(loop(Z0))) / reps * 1e6
            rec["points"].append({"N": N, "edges": int(len(src)), "max_in_degree": dmax,
                                  "formulation": name, "us_per_product": us,
                                  "ns_per_edge_column": us * 1e3 / (len(src) * R),
                                  "max_abs_error_vs_scipy": err, "load": load()})
            print(f"N = {N:>6} ({len(src)} edges, max in-degree {dmax}) {name:12s}: "
                  f"{us:8.1f} us per product, error {err:.1e}", flush=True)
    print(f"wrote {write('graph_coupling.json', rec)}")


if __name__ == "__main__":
    main()
