"""The contenders of bench/accuracy.py, each built from ``model.json`` alone
(docs/formats.md; the equations of docs/math.md section 5):

* :class:`JitcddeModel` - jitcdde (symbolic right-hand side compiled to C, adaptive
  Bogacki-Shampine 3(2) with Hermite-interpolated past);
* :func:`ddeint_solve` - ddeint (SciPy ``odeint`` method of steps with an interpolated
  past), if installed;
* the tight reference is tests/reference.py (SciPy DOP853, method of steps), see
  common.reference_solve.

The closed loop, agent by agent (zeta_i = sum_j a_ij (y_i - y_j)):

    x_i'    = A_i x_i + B_i w_i,                y_i = C_i x_i
    xhat_i' = A xhat_i + B zetahat_i2 + F (zeta_i - C xhat_i)
    chi_i'  = A chi_i + B w_i + xhat_i - zetahat_i1
    w_i(t)  = -K chi_i(t - tau_i), chi_i(t) = 0 for t <= 0 (so w_i = 0 before arrival)
    zetahat_i1 = sum_j a_ij (chi_i - chi_j), zetahat_i2 = sum_j a_ij (w_i - w_j)
"""

from __future__ import annotations

import time

import numpy as np


def _parse(model: dict):
    pr = model["protocol"]
    A, B, C, F, K = (np.array(pr[k], float) for k in "ABCFK")
    agents = [(np.array(a["A"], float), np.array(a["B"], float), np.array(a["C"], float),
               np.array(a["x0"], float)) for a in model["agents"]]
    N = len(agents)
    in_edges = [[] for _ in range(N)]
    for j, i, a in model["edges"]:
        in_edges[int(i)].append((int(j), float(a)))
    delays = np.array(model["delays"], float)
    px = model.get("protocol_x0") or {}
    n = A.shape[0]
    xhat0 = np.array(px.get("xhat", np.zeros((N, n))), float).reshape(N, n)
    chi0 = np.array(px.get("chi", np.zeros((N, n))), float).reshape(N, n)
    return A, B, C, F, K, agents, in_edges, delays, xhat0, chi0


def layout(model: dict):
    """Index slices of x_i, xhat_i, chi_i in the flat state, and the initial state."""
    A, B, C, F, K, agents, in_edges, delays, xhat0, chi0 = _parse(model)
    n = A.shape[0]
    xs, xh, ch, off = [], [], [], 0
    z0 = []
    for i, (Ai, _, _, x0) in enumerate(agents):
        k = Ai.shape[0]
        xs.append(list(range(off, off + k)))
        z0 += list(x0)
        off += k
        xh.append(list(range(off, off + n)))
        z0 += list(xhat0[i])
        off += n
        ch.append(list(range(off, off + n)))
        z0 += list(chi0[i])
        off += n
    return xs, xh, ch, np.array(z0), off


def _lin(M, v):
    """Symbolic M @ v with exact zeros skipped (M is numeric)."""
    out = []
    for row in M:
        acc = 0
        for c, s in zip(row, v):
            if c != 0.0:
                acc = acc + float(c) * s
        out.append(acc)
    return out


class JitcddeModel:
    """jitcdde of the closed loop in ``model.json``; ``compile`` once, then ``solve``."""

    def __init__(self, model: dict, module_location: str | None = None, omp: bool = False,
                 anchor_helpers: bool = False):
        self.anchor_helpers = anchor_helpers
        self.model = model
        self.omp = omp
        self.module_location = module_location
        self.compile_s = None

    def build(self):
        import symengine
        from jitcdde import jitcdde, t, y

        A, B, C, F, K, agents, in_edges, delays, xhat0, chi0 = _parse(self.model)
        if np.any(chi0 != 0):
            raise ValueError("this builder assumes chi(0) = 0 (a zero past of chi)")
        xs, xh, ch, z0, dim = layout(self.model)
        N = len(agents)
        # w_i(t) = -K chi_i(t - tau_i): the only delayed terms; a zero delay is the present
        w = []
        for i in range(N):
            tau = float(delays[i])
            chi_d = [y(k, t - tau) if tau > 0 else y(k) for k in ch[i]]
            w.append([-e for e in _lin(K, chi_d)])
        yv = [_lin(agents[i][2], [y(k) for k in xs[i]]) for i in range(N)]
        f = [None] * dim
        for i in range(N):
            Ai, Bi, Ci, _ = agents[i]
            xi = [y(k) for k in xs[i]]
            xhat = [y(k) for k in xh[i]]
            chi = [y(k) for k in ch[i]]
            p, nn, m = len(yv[i]), len(chi), len(w[i])
            zeta, zh1, zh2 = [0] * p, [0] * nn, [0] * m
            for j, a in in_edges[i]:
                zeta = [z + a * (yi - yj) for z, yi, yj in zip(zeta, yv[i], yv[j])]
                zh1 = [z + a * (ci - cj) for z, ci, cj in zip(zh1, chi, [y(k) for k in ch[j]])]
                zh2 = [z + a * (wi - wj) for z, wi, wj in zip(zh2, w[i], w[j])]
            dx = [u + v for u, v in zip(_lin(Ai, xi), _lin(Bi, w[i]))]
            innov = [z - c for z, c in zip(zeta, _lin(C, xhat))]
            dxh = [u + v + q for u, v, q in zip(_lin(A, xhat), _lin(B, zh2), _lin(F, innov))]
            dch = [u + v + xx - z
                   for u, v, xx, z in zip(_lin(A, chi), _lin(B, w[i]), xhat, zh1)]
            for k, e in zip(xs[i], dx):
                f[k] = e
            for k, e in zip(xh[i], dxh):
                f[k] = e
            for k, e in zip(ch[i], dch):
                f[k] = e
        f = [symengine.sympify(e) for e in f]
        pos = sorted({float(d) for d in delays if d > 0})
        self.dim, self.z0, self.xs = dim, z0, xs
        self.Cs = [a[2] for a in agents]
        self.dde = jitcdde(f, n=dim, delays=pos, max_delay=max(pos) if pos else 0.0,
                           verbose=False, module_location=self.module_location,
                           automatic_anchor_helpers=self.anchor_helpers)
        return self

    def compile(self, chunk_size: int = 100):
        """Generate and compile the C module (timed: ``compile_s``)."""
        t0 = time.perf_counter()
        self.build()
        self.dde.compile_C(simplify=False, do_cse=False, chunk_size=chunk_size,
                           omp=self.omp, verbose=False)
        self.compile_s = time.perf_counter() - t0
        return self

    def solve(self, T: float, t_out, rtol: float, atol: float, first_step: float = 1e-3,
              max_step: float = 10.0, discontinuities: str = "adjust_diff"):
        """y at t_out, (K, N, p). The past: every state constant at its initial value
        (chi = 0, so w = 0 before arrival); the kink at t = 0 is handled by
        ``adjust_diff`` (jitcdde's recommended default) or ``step_on_discontinuities``."""
        dde = self.dde
        dde.purge_past()
        dde.constant_past(self.z0, time=0.0)
        dde.set_integration_parameters(rtol=rtol, atol=atol, first_step=first_step,
                                       max_step=max_step, min_step=1e-12)
        if discontinuities == "adjust_diff":
            dde.adjust_diff()
        else:
            dde.step_on_discontinuities()
        out = []
        for tt in np.asarray(t_out, float):
            z = dde.integrate(float(tt)) if tt > dde.t else self._state_at(tt)
            out.append(np.stack([Ci @ z[ix] for Ci, ix in zip(self.Cs, self.xs)]))
        return np.array(out)

    def _state_at(self, tt):
        if abs(tt - self.dde.t) < 1e-12:
            return np.asarray(self.dde.get_state()[-1].state) if tt > 0 else self.z0
        if tt == 0.0:
            return self.z0
        raise ValueError("output times must increase")


def ddeint_solve(model: dict, t_out) -> np.ndarray:
    """ddeint (odeint + interpolated past) on the closed loop; y at t_out, (K, N, p)."""
    from ddeint import ddeint

    A, B, C, F, K, agents, in_edges, delays, xhat0, chi0 = _parse(model)
    xs, xh, ch, z0, dim = layout(model)
    N = len(agents)
    xs = [np.array(v) for v in xs]
    xh = [np.array(v) for v in xh]
    ch = [np.array(v) for v in ch]
    ch_all = np.stack(ch)                                       # (N, n)
    Cs = [a[2] for a in agents]
    src, dst, wgt = [], [], []
    for i, lst in enumerate(in_edges):
        for j, a in lst:
            src.append(j)
            dst.append(i)
            wgt.append(a)
    import scipy.sparse as sp
    Adj = sp.csr_matrix((wgt, (dst, src)), shape=(N, N))
    L = (sp.diags(np.asarray(Adj.sum(1)).ravel()) - Adj).tocsr()

    def f(Y, t):
        z = Y(t)
        w = np.zeros((N, K.shape[0]))
        for i in range(N):
            tau = delays[i]
            if t - tau > 0:
                w[i] = -K @ Y(t - tau)[ch[i]]
            elif tau == 0:
                w[i] = -K @ z[ch[i]]
        yy = np.stack([Cs[i] @ z[xs[i]] for i in range(N)])
        chi = z[ch_all]
        xhat = np.stack([z[v] for v in xh])
        zeta, zh1, zh2 = L @ yy, L @ chi, L @ w
        dz = np.empty(dim)
        dxh = xhat @ A.T + zh2 @ B.T + (zeta - xhat @ C.T) @ F.T
        dch = chi @ A.T + w @ B.T + xhat - zh1
        for i in range(N):
            Ai, Bi = agents[i][0], agents[i][1]
            dz[xs[i]] = Ai @ z[xs[i]] + Bi @ w[i]
            dz[xh[i]] = dxh[i]
            dz[ch[i]] = dch[i]
        return dz

    Z = ddeint(f, lambda t: z0, np.asarray(t_out, float))
    return np.array([np.stack([Cs[i] @ zk[xs[i]] for i in range(N)]) for zk in Z])
