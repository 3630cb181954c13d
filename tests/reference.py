"""Independent reference solvers for the closed loop of ``model.json``.

Nothing here imports ``jaxsync``: this is the check the package's simulator is tested
against. The equations are MATH.md section 5 (paper eqs. `pscp-con`, `pscp3`), written
out agent by agent, as plainly as possible:

continuous time, zeta_i = sum_j a_ij (y_i - y_j),

    xhat_i' = A xhat_i + B zetahat_i2 + F (zeta_i - C xhat_i)
    chi_i'  = A chi_i + B w_i + xhat_i - zetahat_i1
    x_i'    = A_i x_i + B_i w_i,   y_i = C_i x_i
    v_i = -K chi_i,  w_i(t) = v_i(t - tau_i)  (w_i(t) = 0 for t < tau_i)
    zetahat_i1 = sum_j a_ij (chi_i - chi_j),  zetahat_i2 = sum_j a_ij (w_i - w_j);

discrete time, the same with the shift, row-stochastic weights d_ij = a_ij / (1 + d_in(i))
in every sum, and

    chi_i(t+1) = A chi_i + B w_i + A xhat_i - A zetahat_i1.

Public API
----------
``simulate_reference_continuous(model, T, t_out)``  y at ``t_out``, shape (K, N, p)
``simulate_reference_discrete(model, T)``           y at t = 0..T, shape (T+1, N, p)
``sync_error(y)``                                   max_ij |y_i - y_j|_inf per time
``solve_dde_linear(A0, A1, tau, history, T, t_out)`` x' = A0 x + A1 x(t - tau)

Continuous time uses the method of steps: :func:`scipy.integrate.solve_ivp` (DOP853)
restarted at every breakpoint (the arrival times tau_i and their sums up to
``breakpoint_order`` terms, where the delayed inputs or their derivatives jump), with
every segment no longer than the smallest positive delay, so each delayed value is read
from the dense output of an *earlier*, finished segment. A zero delay is an ordinary
feedback term evaluated from the current state.
"""

from __future__ import annotations

import bisect
import itertools
from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp

__all__ = ["simulate_reference_continuous", "simulate_reference_discrete", "sync_error",
           "solve_dde_linear", "breakpoints"]


# --------------------------------------------------------------------------- model

@dataclass
class _Agent:
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    x0: np.ndarray


@dataclass
class _Network:
    time: str
    agents: list           # of _Agent
    A: np.ndarray          # protocol / target model
    B: np.ndarray
    C: np.ndarray
    F: np.ndarray
    K: np.ndarray          # v_i = -K chi_i
    in_edges: list         # in_edges[i] = [(j, a_ij), ...], raw weights a_ij
    delays: np.ndarray
    xhat0: np.ndarray      # (N, n)
    chi0: np.ndarray       # (N, n)

    @property
    def N(self) -> int:
        return len(self.agents)

    @property
    def n(self) -> int:
        return self.A.shape[0]

    @property
    def p(self) -> int:
        return self.C.shape[0]


def _mat(v, name: str) -> np.ndarray:
    a = np.array(v, dtype=float)
    if a.ndim != 2:
        raise ValueError(f"{name} must be a matrix (list of rows), got shape {a.shape}")
    return a


def _parse(model: dict) -> _Network:
    """Read and check a ``model.json`` dict (shapes, indices, weights)."""
    pr = model["protocol"]
    A, B, C = _mat(pr["A"], "protocol.A"), _mat(pr["B"], "protocol.B"), _mat(pr["C"], "protocol.C")
    F, K = _mat(pr["F"], "protocol.F"), _mat(pr["K"], "protocol.K")
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    if A.shape != (n, n) or B.shape != (n, m) or C.shape != (p, n):
        raise ValueError("protocol: A must be n x n, B n x m, C p x n")
    if F.shape != (n, p) or K.shape != (m, n):
        raise ValueError(f"protocol: F must be {n} x {p} and K {m} x {n}, got {F.shape}, {K.shape}")
    agents = []
    for k, a in enumerate(model["agents"]):
        Ai, Bi, Ci = _mat(a["A"], f"agents[{k}].A"), _mat(a["B"], f"agents[{k}].B"), \
            _mat(a["C"], f"agents[{k}].C")
        x0 = np.array(a["x0"], dtype=float).reshape(-1)
        ni = Ai.shape[0]
        if Ai.shape != (ni, ni) or Bi.shape != (ni, m) or Ci.shape != (p, ni) or x0.shape != (ni,):
            raise ValueError(f"agents[{k}]: need A {ni}x{ni}, B {ni}x{m}, C {p}x{ni}, x0 ({ni},)")
        agents.append(_Agent(Ai, Bi, Ci, x0))
    N = len(agents)
    in_edges: list = [[] for _ in range(N)]
    for e in model["edges"]:
        j, i, a = int(e[0]), int(e[1]), float(e[2])
        if j != e[0] or i != e[1] or not (0 <= i < N and 0 <= j < N):
            raise ValueError(f"edge {e}: agent indices must be integers in 0..{N - 1}")
        if i == j:
            raise ValueError(f"edge {e}: self loops are not allowed")
        if not a > 0:
            raise ValueError(f"edge {e}: weight must be > 0")
        in_edges[i].append((j, a))        # repeated edges add up (Laplacian semantics)
    delays = np.array(model["delays"], dtype=float).reshape(-1)
    if delays.shape != (N,) or np.any(delays < 0) or not np.all(np.isfinite(delays)):
        raise ValueError(f"delays: need {N} finite values >= 0")
    px = model.get("protocol_x0") or {}
    xhat0 = np.array(px.get("xhat", np.zeros((N, n))), dtype=float).reshape(N, n)
    chi0 = np.array(px.get("chi", np.zeros((N, n))), dtype=float).reshape(N, n)
    return _Network(model["time"], agents, A, B, C, F, K, in_edges, delays, xhat0, chi0)


# --------------------------------------------------------------------------- method of steps

def breakpoints(delays, T: float, order: int = 3) -> np.ndarray:
    """Sorted distinct sums tau_{k1} + ... + tau_{kr} (1 <= r <= order, repetition
    allowed) of the positive delays that lie in (0, T]. Points closer than 1e-12 (relative
    to T) are merged."""
    taus = sorted({float(t) for t in np.asarray(delays, float).reshape(-1) if t > 0})
    pts = set()
    for r in range(1, order + 1):
        for combo in itertools.combinations_with_replacement(taus, r):
            s = float(sum(combo))
            if s <= T:
                pts.add(s)
    out: list = []
    for s in sorted(pts):
        if not out or s - out[-1] > 1e-12 * max(1.0, T):
            out.append(s)
    return np.array(out)


def _segments(T: float, bps: np.ndarray, max_len: float) -> list:
    """Segment boundaries: 0, every breakpoint, T, with every gap split into equal pieces
    no longer than ``max_len``."""
    knots = [0.0] + [float(b) for b in bps if 0.0 < b < T] + [float(T)]
    segs = []
    for a, b in zip(knots[:-1], knots[1:]):
        if b - a <= 1e-12 * max(1.0, T):
            continue
        k = max(1, int(np.ceil((b - a) / max_len * (1 - 1e-12))))
        edges = np.linspace(a, b, k + 1)
        segs += list(zip(edges[:-1], edges[1:]))
    return segs


class _History:
    """The computed past: dense outputs of finished segments, looked up by time."""

    def __init__(self):
        self.starts: list = []
        self.ends: list = []
        self.sols: list = []

    def add(self, t0: float, t1: float, sol) -> None:
        self.starts.append(t0)
        self.ends.append(t1)
        self.sols.append(sol)

    def __call__(self, s: float) -> np.ndarray:
        """Full state at time s, 0 <= s <= end of the last finished segment (s is clipped
        into that range to absorb round-off at the boundaries)."""
        s = min(max(s, self.starts[0]), self.ends[-1])
        k = max(bisect.bisect_right(self.starts, s) - 1, 0)
        return self.sols[k](s)


def _method_of_steps(rhs, z0: np.ndarray, T: float, delays, t_out: np.ndarray,
                     rtol: float, atol: float, method: str, breakpoint_order: int,
                     max_segment: float | None):
    """Integrate z' = rhs(t, z, history, segment) piecewise; return z at t_out, (K, dim).

    ``rhs`` receives the :class:`_History` of finished segments and the current segment
    (a, b); every delayed value it needs lies at times <= a."""
    t_out = np.asarray(t_out, float).reshape(-1)
    if T < 0 or (t_out.size and (t_out.min() < 0 or t_out.max() > T * (1 + 1e-12) + 1e-12)):
        raise ValueError("need T >= 0 and 0 <= t_out <= T")
    if T == 0:
        return np.tile(z0, (t_out.size, 1))
    pos = [float(d) for d in np.asarray(delays, float).reshape(-1) if d > 0]
    max_len = min(pos) if pos else T
    if max_segment is not None:
        max_len = min(max_len, float(max_segment))
    hist = _History()
    z = np.array(z0, float)
    for a, b in _segments(T, breakpoints(delays, T, breakpoint_order), max_len):
        sol = solve_ivp(lambda t, y: rhs(t, y, hist, (a, b)), (a, b), z, method=method,
                        rtol=rtol, atol=atol, dense_output=True)
        if not sol.success:
            raise RuntimeError(f"solve_ivp failed on [{a}, {b}]: {sol.message}")
        hist.add(a, b, sol.sol)
        z = sol.y[:, -1]
    return np.array([hist(t) for t in t_out]).reshape(t_out.size, -1)


def solve_dde_linear(A0, A1, tau: float, x0_history_fn, T: float, t_out, rtol: float = 1e-11,
                     atol: float = 1e-13, method: str = "DOP853", breakpoint_order: int = 3,
                     max_segment: float | None = None) -> np.ndarray:
    """x'(t) = A0 x(t) + A1 x(t - tau), x(s) = x0_history_fn(s) for s <= 0; x at t_out,
    shape (len(t_out), n). The same machinery as the network solver (breakpoints k tau)."""
    A0, A1 = np.atleast_2d(np.asarray(A0, float)), np.atleast_2d(np.asarray(A1, float))
    tau = float(tau)
    x0 = np.asarray(x0_history_fn(0.0), float).reshape(-1)

    def rhs(t, x, hist, seg):
        if tau == 0.0:
            return (A0 + A1) @ x
        s = t - tau
        if 0.5 * (seg[0] + seg[1]) < tau:           # whole segment reads the prehistory
            xd = np.asarray(x0_history_fn(min(s, 0.0)), float).reshape(-1)
        else:
            xd = hist(s)
        return A0 @ x + A1 @ xd

    return _method_of_steps(rhs, x0, T, [tau], t_out, rtol, atol, method, breakpoint_order,
                            max_segment)


# --------------------------------------------------------------------------- continuous network

def _layout(net: _Network):
    """Slices of x_i, xhat_i, chi_i in the flat state z = [x_0..x_{N-1}, xhat_0, chi_0, ...]."""
    xs, off = [], 0
    for ag in net.agents:
        xs.append(slice(off, off + ag.A.shape[0]))
        off += ag.A.shape[0]
    n = net.n
    xh = [slice(off + 2 * n * i, off + 2 * n * i + n) for i in range(net.N)]
    ch = [slice(off + 2 * n * i + n, off + 2 * n * (i + 1)) for i in range(net.N)]
    return xs, xh, ch, off + 2 * n * net.N


def simulate_reference_continuous(model: dict, T: float, t_out, rtol: float = 1e-11,
                                  atol: float = 1e-13, method: str = "DOP853",
                                  breakpoint_order: int = 3,
                                  max_segment: float | None = None) -> np.ndarray:
    """y_i(t) of the continuous-time closed loop at the times ``t_out`` (0 <= t <= T),
    shape (len(t_out), N, p).

    ``max_segment`` caps the segment length further (for tests); segments never exceed the
    smallest positive delay anyway."""
    net = _parse(model)
    if net.time != "continuous":
        raise ValueError("simulate_reference_continuous needs a continuous-time model")
    xs, xh, ch, dim = _layout(net)
    N, A, B, C, F, K = net.N, net.A, net.B, net.C, net.F, net.K
    tau = net.delays

    def rhs(t, z, hist, seg):
        mid = 0.5 * (seg[0] + seg[1])
        past = {}                                    # one history look-up per distinct delay
        w = []
        for i in range(N):
            if tau[i] == 0.0:
                w.append(-K @ z[ch[i]])              # no delay: current state
            elif mid < tau[i]:
                w.append(np.zeros(K.shape[0]))       # before the first arrival
            else:
                if tau[i] not in past:
                    past[tau[i]] = hist(t - tau[i])
                w.append(-K @ past[tau[i]][ch[i]])
        y = [net.agents[i].C @ z[xs[i]] for i in range(N)]
        dz = np.empty(dim)
        for i in range(N):
            ag = net.agents[i]
            xhat, chi = z[xh[i]], z[ch[i]]
            zeta = np.zeros(C.shape[0])
            zh1 = np.zeros(A.shape[0])
            zh2 = np.zeros(K.shape[0])
            for j, a in net.in_edges[i]:
                zeta += a * (y[i] - y[j])
                zh1 += a * (chi - z[ch[j]])
                zh2 += a * (w[i] - w[j])
            dz[xs[i]] = ag.A @ z[xs[i]] + ag.B @ w[i]
            dz[xh[i]] = A @ xhat + B @ zh2 + F @ (zeta - C @ xhat)
            dz[ch[i]] = A @ chi + B @ w[i] + xhat - zh1
        return dz

    z0 = np.empty(dim)
    for i in range(N):
        z0[xs[i]], z0[xh[i]], z0[ch[i]] = net.agents[i].x0, net.xhat0[i], net.chi0[i]
    Z = _method_of_steps(rhs, z0, float(T), tau, t_out, rtol, atol, method, breakpoint_order,
                         max_segment)
    return np.stack([np.stack([net.agents[i].C @ zk[xs[i]] for i in range(N)]) for zk in Z])


# --------------------------------------------------------------------------- discrete network

def simulate_reference_discrete(model: dict, T: int) -> np.ndarray:
    """y_i(t), t = 0..T, of the discrete-time closed loop, shape (T+1, N, p). A plain
    recursion with one list of past v_i per agent."""
    net = _parse(model)
    if net.time != "discrete":
        raise ValueError("simulate_reference_discrete needs a discrete-time model")
    if T != int(T) or T < 0:
        raise ValueError("T must be an integer >= 0")
    T = int(T)
    tau = []
    for d in net.delays:
        if d != round(d):
            raise ValueError(f"discrete delays must be integers, got {d}")
        tau.append(int(round(d)))
    N, A, B, C, F, K = net.N, net.A, net.B, net.C, net.F, net.K
    # row-stochastic weights d_ij = a_ij / (1 + d_in(i)) (`hodt-LDa`)
    dw = []
    for i in range(N):
        d_in = sum(a for _, a in net.in_edges[i])
        dw.append([(j, a / (1.0 + d_in)) for j, a in net.in_edges[i]])

    x = [ag.x0.copy() for ag in net.agents]
    xhat = [net.xhat0[i].copy() for i in range(N)]
    chi = [net.chi0[i].copy() for i in range(N)]
    v_hist: list = [[] for _ in range(N)]          # v_hist[i][s] = v_i(s)
    ys = []
    for t in range(T + 1):
        y = [net.agents[i].C @ x[i] for i in range(N)]
        ys.append(np.stack(y))
        if t == T:
            break
        for i in range(N):
            v_hist[i].append(-K @ chi[i])
        w = [v_hist[i][t - tau[i]] if t >= tau[i] else np.zeros(K.shape[0]) for i in range(N)]
        new_x, new_xhat, new_chi = [], [], []
        for i in range(N):
            zeta = np.zeros(C.shape[0])
            zh1 = np.zeros(A.shape[0])
            zh2 = np.zeros(K.shape[0])
            for j, d in dw[i]:
                zeta += d * (y[i] - y[j])
                zh1 += d * (chi[i] - chi[j])
                zh2 += d * (w[i] - w[j])
            ag = net.agents[i]
            new_x.append(ag.A @ x[i] + ag.B @ w[i])
            new_xhat.append(A @ xhat[i] + B @ zh2 + F @ (zeta - C @ xhat[i]))
            new_chi.append(A @ chi[i] + B @ w[i] + A @ xhat[i] - A @ zh1)
        x, xhat, chi = new_x, new_xhat, new_chi
    return np.stack(ys)


# --------------------------------------------------------------------------- sync error

def sync_error(y) -> np.ndarray:
    """max over i, j of |y_i - y_j|_inf per time; y has shape (K, N, p), result (K,)."""
    y = np.asarray(y, float)
    if y.ndim != 3:
        raise ValueError(f"y must have shape (K, N, p), got {y.shape}")
    return np.max(y.max(axis=1) - y.min(axis=1), axis=-1)
