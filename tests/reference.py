"""Independent reference solvers for the closed loop of ``model.json``.

Nothing here imports ``jaxsync``: this is the check the package's simulator is tested
against. The equations are docs/math.md section 5 (paper eqs. `pscp-con`, `pscp3`), written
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

Time-varying delays and switching graphs
-----------------------------------------
Optional ``model.json`` keys (``delays`` stays: the nominal delays):

``"delay_variation": {"kind": "sinusoid", "amplitude": a, "period": P, "phases": [...]}``
    tau_i(t) = delays[i] + a sin(2 pi t / P + phases[i]) (phases default 2 pi i / N);
    needs delays[i] >= a (tau_i >= 0, touching 0 allowed) and 2 pi a / P < 1 (so
    t - tau_i(t) increases). Discrete time, at step k: tau_i(k) = floor(delays[i] +
    a sin(2 pi k / P + phases[i]) + 1/2) (round half up, evaluated in float64 as
    written; it must not be negative).
``"delay_variation": {"kind": "piecewise", "period": P, "delays": [[...], ...]}``
    the delay vector is rows[r mod R] on [r P, (r + 1) P) (discrete: steps k in
    [r P, (r + 1) P), P an integer); ``delays`` must equal rows[0].
``"delay_variation": {"kind": "constant"}`` (or no key): the constant ``delays``.
``"graphs": [[[j, i, a_ij], ...], ...], "switch_period": P``
    graph floor(t / P) mod len(graphs) is active on [k P, (k + 1) P) (discrete: steps,
    P an integer); ``edges``, when given, must be graphs[0] (as a weighted adjacency).

Any other law, continuous time: ``simulate_reference_continuous(..., tau=fn)`` with a
callable ``fn(t) -> (N,)`` delays replaces ``delays`` and ``delay_variation`` (which is then
not read, whatever its kind); each fn(t)[i] continuous with t - tau_i(t) strictly
increasing; its breakpoints are the roots of t - tau_i(t) = b (brentq), and
``tau_kinks``, the times where some tau_i is not differentiable, are sources of
breakpoints like the switch times.

In every case w_i(t) = v_i(t - tau_i(t)), and w_i(t) = 0 while t - tau_i(t) < 0 (before
the first arrival; with piecewise delays that can happen again after a delay grows).

Continuous time: the integration restarts at every switch time (graphs, piecewise
delays), where the right-hand side jumps; the breakpoints (:func:`breakpoints_varying`)
are 0 and the switch times and, up to ``breakpoint_order`` levels, every t with
t - tau_i(t) = b for a breakpoint b of the level before (brentq for the sinusoid; b + d
inside the piece with delay d for piecewise delays). Segments are no longer than the
smallest positive lower bound of the delays (min over t of tau_i(t), over every row of a
piecewise law), so each delayed value is again read from a finished segment, but not
shorter than ``min_segment`` (0.02): where a delay is shorter than that (a sinusoid
touching 0), the delayed value falls inside the segment being solved, and that segment is
solved repeatedly with the previous solution as its own delayed values (fixed-point
iteration, a contraction for segments short against the loop gain) until two solutions
agree to max(atol, rtol |z|). A delay is treated as the current state (no delay) only
where it is identically 0 (a constant 0, a sinusoid with amplitude 0 and delay 0, a
piecewise row entry 0). What it guarantees: on every segment DOP853 integrates a smooth
right-hand side to rtol = 1e-11 (the jumps of the delayed inputs and of their first
``breakpoint_order`` derivatives are at segment ends), so the global error is the
integrator's, amplified only by the stability of the loop over the horizon. It does not
bound that amplification; the tests (test_reference_varying.py) measure it: a scalar
closed form to 1e-11 (1e-13 at rtol 1e-13), networks against an independent RK4 that
converges to the reference (2e-10 relative and shrinking at 4th order), rtol 1e-11
against 5e-12 to below 1e-9 (1e-14 seen): far below the 1e-5 relative the simulator is
held to.

Discrete time is the recursion with tau_i(k) and the graph of step k: exact up to
rounding. (A sinusoid whose x lands within round-off of a half integer can round either
way in another implementation, e.g. with float32 or another sin; exact halves, such as
sin(pi / 2) = 1.0, round up.)

Public API
----------
``simulate_reference_continuous(model, T, t_out)``  y at ``t_out``, shape (K, N, p)
    (``tau=fn``: the delays of a callable, ``tau_range``, ``tau_kinks``)
``simulate_reference_discrete(model, T)``           y at t = 0..T, shape (T+1, N, p)
``sync_error(y)``                                   max_ij |y_i - y_j|_inf per time
``solve_dde_linear(A0, A1, tau, history, T, t_out)`` x' = A0 x + A1 x(t - tau)
``solve_dde_linear_varying(A0, A1, tau_fn, history, T, t_out, tau_min, tau_max)``
                                                    x' = A0 x + A1 x(t - tau(t))
``breakpoints(delays, T)``, ``breakpoints_varying(laws, T, sources)``  the knots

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
import math
from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

__all__ = ["simulate_reference_continuous", "simulate_reference_discrete", "sync_error",
           "solve_dde_linear", "solve_dde_linear_varying", "breakpoints",
           "breakpoints_varying"]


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
    variation: dict | None = None       # checked ``delay_variation`` (None: constant)
    graphs: list | None = None          # in_edges per graph of the schedule (None: fixed)
    switch_period: float = 0.0

    def laplacian(self, in_edges: list) -> np.ndarray:
        """L = D - Adj of an in-edge list of this network (cached per list)."""
        cache = self.__dict__.setdefault("_laplacians", {})
        key = id(in_edges)
        if key not in cache:
            adj = _adjacency(in_edges, self.N)
            cache[key] = (np.diag(adj.sum(axis=1)) - adj, in_edges)   # keep the list alive
        return cache[key][0]

    def in_edges_at(self, t: float) -> list:
        """in_edges of the graph active at time t: floor(t / P) mod len(graphs)."""
        if self.graphs is None:
            return self.in_edges
        return self.graphs[int(np.floor(t / self.switch_period)) % len(self.graphs)]

    @property
    def N(self) -> int:
        return len(self.agents)

    @property
    def n(self) -> int:
        return self.A.shape[0]

    @property
    def p(self) -> int:
        return self.C.shape[0]


def read_model(folder) -> dict:
    """The ``model.json`` of ``folder`` as one dict listing every agent (``agents``,
    ``edges``, ``delays``, ``protocol_x0``), from either of its forms: the per-agent one,
    or ``types`` with the per-agent arrays in the ``model.npz`` that ``arrays`` names
    (``agent_type`` into the order of ``types``, ``x0`` padded with NaN past each agent's
    order)."""
    import json
    from pathlib import Path
    folder = Path(folder)
    model = json.loads((folder / "model.json").read_text())
    if "arrays" not in model:
        return model
    with np.load(folder / model["arrays"]) as z:
        arr = {k: z[k] for k in z.files}
    names = list(model["types"])
    agents = []
    for k, x0 in zip(arr["agent_type"], arr["x0"]):
        t = model["types"][names[int(k)]]
        n = len(t["A"])
        assert np.isnan(x0[n:]).all() and np.isfinite(x0[:n]).all()
        agents.append({"type": names[int(k)], "A": t["A"], "B": t["B"], "C": t["C"],
                       "x0": x0[:n].tolist()})
    out = {k: v for k, v in model.items() if k not in ("types", "arrays")}
    out.update(agents=agents, edges=arr["edges"].tolist(), delays=arr["delays"].tolist(),
               protocol_x0={"xhat": arr["xhat0"].tolist(), "chi": arr["chi0"].tolist()})
    return out


def _mat(v, name: str) -> np.ndarray:
    a = np.array(v, dtype=float)
    if a.ndim != 2:
        raise ValueError(f"{name} must be a matrix (list of rows), got shape {a.shape}")
    return a


def _parse(model: dict, variation: bool = True) -> _Network:
    """Read and check a ``model.json`` dict (shapes, indices, weights)."""
    pr = model["protocol"]
    A, B = _mat(pr["A"], "protocol.A"), _mat(pr["B"], "protocol.B")
    C = _mat(pr["C"], "protocol.C")
    F, K = _mat(pr["F"], "protocol.F"), _mat(pr["K"], "protocol.K")
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    if A.shape != (n, n) or B.shape != (n, m) or C.shape != (p, n):
        raise ValueError("protocol: A must be n x n, B n x m, C p x n")
    if F.shape != (n, p) or K.shape != (m, n):
        raise ValueError(f"protocol: F must be {n} x {p} and K {m} x {n}, "
                         f"got {F.shape}, {K.shape}")
    agents = []
    for k, a in enumerate(model["agents"]):
        Ai, Bi, Ci = _mat(a["A"], f"agents[{k}].A"), _mat(a["B"], f"agents[{k}].B"), \
            _mat(a["C"], f"agents[{k}].C")
        x0 = np.array(a["x0"], dtype=float).reshape(-1)
        ni = Ai.shape[0]
        if Ai.shape != (ni, ni) or Bi.shape != (ni, m) or Ci.shape != (p, ni) \
                or x0.shape != (ni,):
            raise ValueError(f"agents[{k}]: need A {ni}x{ni}, B {ni}x{m}, C {p}x{ni}, "
                             f"x0 ({ni},)")
        agents.append(_Agent(Ai, Bi, Ci, x0))
    N = len(agents)
    graphs, switch_period = None, 0.0
    if "graphs" in model or "switch_period" in model:
        if "graphs" not in model or "switch_period" not in model:
            raise ValueError("graphs and switch_period come together")
        switch_period = float(model["switch_period"])
        if not (switch_period > 0 and np.isfinite(switch_period)):
            raise ValueError(f"switch_period must be > 0, got {model['switch_period']}")
        if len(model["graphs"]) == 0:
            raise ValueError("graphs must hold at least one graph")
        graphs = [_in_edges(g, N, f"graphs[{k}]") for k, g in enumerate(model["graphs"])]
    if "edges" in model:
        in_edges = _in_edges(model["edges"], N, "edges")
        if graphs is not None and not np.array_equal(_adjacency(in_edges, N),
                                                     _adjacency(graphs[0], N)):
            raise ValueError("edges must be graphs[0] (the graph active at t = 0)")
    elif graphs is not None:
        in_edges = graphs[0]
    else:
        raise ValueError("the model needs edges (or graphs with switch_period)")
    delays = np.array(model["delays"], dtype=float).reshape(-1)
    if delays.shape != (N,) or np.any(delays < 0) or not np.all(np.isfinite(delays)):
        raise ValueError(f"delays: need {N} finite values >= 0")
    variation = _variation(model.get("delay_variation"), delays) if variation else None
    px = model.get("protocol_x0") or {}
    xhat0 = np.array(px.get("xhat", np.zeros((N, n))), dtype=float).reshape(N, n)
    chi0 = np.array(px.get("chi", np.zeros((N, n))), dtype=float).reshape(N, n)
    return _Network(model["time"], agents, A, B, C, F, K, in_edges, delays, xhat0, chi0,
                    variation, graphs, switch_period)


def _in_edges(edges, N: int, name: str) -> list:
    """in_edges[i] = [(j, a_ij), ...] of an edge list [[j, i, a_ij], ...]."""
    in_edges: list = [[] for _ in range(N)]
    for e in edges:
        j, i, a = int(e[0]), int(e[1]), float(e[2])
        if j != e[0] or i != e[1] or not (0 <= i < N and 0 <= j < N):
            raise ValueError(f"{name}: edge {e}: agent indices must be integers in 0..{N - 1}")
        if i == j:
            raise ValueError(f"{name}: edge {e}: self loops are not allowed")
        if not a > 0:
            raise ValueError(f"{name}: edge {e}: weight must be > 0")
        in_edges[i].append((j, a))        # repeated edges add up (Laplacian semantics)
    return in_edges


def _adjacency(in_edges: list, N: int) -> np.ndarray:
    adj = np.zeros((N, N))
    for i, lst in enumerate(in_edges):
        for j, a in lst:
            adj[i, j] += a
    return adj


def _variation(v, delays: np.ndarray) -> dict | None:
    """Check ``delay_variation`` (see the module docstring); None when constant. Returns
    {"kind": "sinusoid", "amplitude", "period", "phases" (N,)} or {"kind": "piecewise",
    "period", "rows" (R, N)}."""
    if v is None or v.get("kind") == "constant":
        return None
    N = delays.size
    kind = v.get("kind")
    period = float(v["period"])
    if not (period > 0 and np.isfinite(period)):
        raise ValueError(f"delay_variation.period must be > 0, got {v['period']}")
    if kind == "sinusoid":
        amp = float(v["amplitude"])
        if not (amp >= 0 and np.isfinite(amp)):
            raise ValueError(f"delay_variation.amplitude must be >= 0, got {v['amplitude']}")
        if 2.0 * math.pi * amp / period >= 1.0:
            raise ValueError("delay_variation: need 2 pi amplitude / period < 1 "
                             "(t - tau(t) increasing)")
        if "phases" in v and v["phases"] is not None:
            phases = np.array(v["phases"], dtype=float).reshape(-1)
            if phases.shape != (N,) or not np.all(np.isfinite(phases)):
                raise ValueError(f"delay_variation.phases: need {N} finite values")
        else:
            phases = 2.0 * math.pi * np.arange(N) / N
        return {"kind": "sinusoid", "amplitude": amp, "period": period, "phases": phases}
    if kind == "piecewise":
        rows = np.array(v["delays"], dtype=float)
        if rows.ndim != 2 or rows.shape[0] < 1 or rows.shape[1] != N or np.any(rows < 0) \
                or not np.all(np.isfinite(rows)):
            raise ValueError(f"delay_variation.delays: need rows of {N} finite values >= 0")
        if not np.array_equal(rows[0], delays):
            raise ValueError("delays must be delay_variation.delays[0] (the delays at t = 0)")
        return {"kind": "piecewise", "period": period, "rows": rows}
    raise ValueError(f"delay_variation.kind must be constant, sinusoid or piecewise, "
                     f"got {kind!r}")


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


# --------------------------------------------------------------------------- varying delays

class _SmoothLaw:
    """tau(t) = fn(t), continuous, lo <= tau(t) <= hi, with t - tau(t) strictly increasing.
    The read time t - tau(t) depends on t only (``mid``, the segment's midpoint, is for the
    piecewise law's interface)."""

    def __init__(self, fn, lo: float, hi: float):
        self.fn, self.lo, self.hi = fn, float(lo), float(hi)
        if self.lo < 0 or self.hi < self.lo:
            raise ValueError(f"need 0 <= tau_min <= tau_max, got {lo}, {hi}")

    def zero_on(self, mid: float) -> bool:
        """tau is identically 0 (an ordinary feedback term from the current state)."""
        return self.hi == 0.0

    def read(self, t: float, mid: float) -> float:
        return t - self.fn(t)

    def lower(self) -> float:
        """A lower bound of tau(t) over all t (0 when tau can touch 0)."""
        return self.lo

    def arrivals(self, b: float, T: float) -> list:
        """The t in (b, T] with t - tau(t) = b: one root, found by brentq in
        [b, b + tau_max] (t - tau(t) is increasing)."""
        if self.hi == 0.0:
            return []
        f = lambda t: t - self.fn(t) - b                       # noqa: E731
        lo, hi = b, b + self.hi
        if f(lo) >= 0.0:                                        # tau(b) = 0: t = b itself
            return []
        if f(hi) <= 0.0:                                        # round-off at tau = tau_max
            t = hi
        else:
            t = brentq(f, lo, hi, xtol=1e-15, rtol=4.0 * np.finfo(float).eps, maxiter=200)
        t = b + self.fn(t)          # polish: t = b + tau(t) contracts (|tau'| < 1)
        return [t] if b < t <= T else []


class _PiecewiseLaw:
    """tau(t) = values[floor(t / period) mod len(values)] (constant: one value, period
    inf). On a segment, which lies inside one piece, the piece is that of its midpoint."""

    def __init__(self, values, period: float = math.inf):
        self.values = [float(v) for v in values]
        self.period = float(period)

    def _tau(self, mid: float) -> float:
        if math.isinf(self.period):
            return self.values[0]
        return self.values[int(math.floor(mid / self.period)) % len(self.values)]

    def zero_on(self, mid: float) -> bool:
        return self._tau(mid) == 0.0

    def read(self, t: float, mid: float) -> float:
        return t - self._tau(mid)

    def lower(self) -> float:
        """The smallest positive value (pieces with delay 0 read the current state)."""
        pos = [v for v in self.values if v > 0]
        return min(pos) if pos else math.inf

    def arrivals(self, b: float, T: float) -> list:
        """t = b + d for each value d > 0, kept where the piece of t has that delay."""
        out = set()
        for d in set(self.values):
            t = b + d
            if d > 0 and t <= T and self._tau(t) == d:
                out.add(t)
        return sorted(out)


def _merge(points, T: float) -> list:
    """Sorted, with points closer than 1e-12 (relative to T) merged."""
    out: list = []
    for s in sorted(points):
        if not out or s - out[-1] > 1e-12 * max(1.0, T):
            out.append(s)
    return out


def breakpoints_varying(laws, T: float, sources=(), order: int = 3) -> np.ndarray:
    """Breakpoints of the method of steps for time-varying delays: the sources (0 and the
    switch times, where the right-hand side jumps) and, level by level up to ``order``,
    every t in (0, T] with t - tau_i(t) = b for a point b of the level before (there the
    delayed input, or its derivative of that order, is not smooth). Sorted, merged as in
    :func:`breakpoints`; the sources in (0, T) are included."""
    level = _merge({0.0} | {float(s) for s in sources if 0.0 <= s <= T}, T)
    pts = set(p for p in level if p > 0)
    for _ in range(order):
        nxt = set()
        for b in level:
            for law in laws:
                nxt.update(law.arrivals(b, T))
        level = _merge(nxt, T)
        pts.update(level)
    return np.array(_merge(pts, T))


class _VaryingHistory(_History):
    """:class:`_History` that answers a time past the last finished segment from
    ``ahead`` (the previous fixed-point iterate of the segment being solved)."""

    def __init__(self):
        super().__init__()
        self.ahead = None
        self.seg_start = 0.0

    def __call__(self, s: float) -> np.ndarray:
        if self.ahead is not None and (not self.ends or s > self.ends[-1]):
            return self.ahead(max(s, self.seg_start))
        return super().__call__(s)


def _method_of_steps_varying(rhs, z0: np.ndarray, T: float, laws, sources, t_out,
                             rtol: float, atol: float, method: str, breakpoint_order: int,
                             max_segment: float | None, min_segment: float,
                             max_iterations: int = 60):
    """:func:`_method_of_steps` for the delay laws ``laws`` (one per delayed term) and the
    switch times ``sources``. Knots: :func:`breakpoints_varying`. Segment length: at most
    the smallest positive lower bound of the delays, but not below ``min_segment`` (and at
    most ``max_segment``); where some tau(t) is shorter than the segment (a delay touching
    0, or one below ``min_segment``), the delayed values fall inside the segment being
    solved: that segment is solved again with the previous solution as the delayed values
    (fixed-point / Picard iteration, started from the state at the segment start) until
    two solutions differ by at most max(atol, rtol |z|) at 9 points of the segment."""
    t_out = np.asarray(t_out, float).reshape(-1)
    if T < 0 or (t_out.size and (t_out.min() < 0 or t_out.max() > T * (1 + 1e-12) + 1e-12)):
        raise ValueError("need T >= 0 and 0 <= t_out <= T")
    if T == 0:
        return np.tile(z0, (t_out.size, 1))
    lows = [law.lower() for law in laws if not (isinstance(law, _SmoothLaw) and law.hi == 0)]
    lo = min(lows) if lows else math.inf
    max_len = min(float(T), max(lo, float(min_segment)))
    if max_segment is not None:
        max_len = min(max_len, float(max_segment))
    knots = breakpoints_varying(laws, T, sources, breakpoint_order)
    hist = _VaryingHistory()
    z = np.array(z0, float)
    t_tol = 1e-12 * max(1.0, T)

    def solve(a, b, z):
        sol = solve_ivp(lambda t, y: rhs(t, y, hist, (a, b)), (a, b), z, method=method,
                        rtol=rtol, atol=atol, dense_output=True)
        if not sol.success:
            raise RuntimeError(f"solve_ivp failed on [{a}, {b}]: {sol.message}")
        return sol

    for a, b in _segments(T, knots, max_len):
        mid = 0.5 * (a + b)
        overlap = any(not law.zero_on(mid) and law.read(mid, mid) >= 0.0
                      and law.read(b, mid) > a + t_tol for law in laws)
        hist.seg_start = a
        if not overlap:
            hist.ahead = None
            sol = solve(a, b, z)
        else:
            z_a = z.copy()
            hist.ahead = lambda s, z_a=z_a: z_a           # first iterate: constant
            probe = np.linspace(a, b, 9)
            prev = None
            for _ in range(max_iterations):
                sol = solve(a, b, z)
                cur = sol.sol(probe)
                if prev is not None:
                    tol = max(atol, rtol * float(np.max(np.abs(cur))))
                    if np.max(np.abs(cur - prev)) <= tol:
                        break
                prev = cur
                hist.ahead = sol.sol
            else:
                raise RuntimeError(f"fixed-point iteration on [{a}, {b}] did not converge "
                                   f"in {max_iterations} solves (give a smaller min_segment)")
            hist.ahead = None
        hist.add(a, b, sol.sol)
        z = sol.y[:, -1]
    return np.array([hist(t) for t in t_out]).reshape(t_out.size, -1)


def solve_dde_linear_varying(A0, A1, tau_fn, x0_history_fn, T: float, t_out, tau_min: float,
                             tau_max: float, rtol: float = 1e-11, atol: float = 1e-13,
                             method: str = "DOP853", breakpoint_order: int = 3,
                             max_segment: float | None = None,
                             min_segment: float = 0.02) -> np.ndarray:
    """x'(t) = A0 x(t) + A1 x(t - tau(t)), x(s) = x0_history_fn(s) for s <= 0; x at t_out,
    shape (len(t_out), n). ``tau_fn`` is continuous with tau_min <= tau(t) <= tau_max and
    t - tau(t) strictly increasing (breakpoints: roots of t - tau(t) = b). The machinery of
    the network solver with time-varying delays."""
    A0, A1 = np.atleast_2d(np.asarray(A0, float)), np.atleast_2d(np.asarray(A1, float))
    law = _SmoothLaw(lambda t: float(tau_fn(t)), tau_min, tau_max)
    x0 = np.asarray(x0_history_fn(0.0), float).reshape(-1)

    def rhs(t, x, hist, seg):
        if law.hi == 0.0:
            return (A0 + A1) @ x
        mid = 0.5 * (seg[0] + seg[1])
        s = law.read(t, mid)
        if law.read(mid, mid) < 0.0:                # whole segment reads the prehistory
            xd = np.asarray(x0_history_fn(min(s, 0.0)), float).reshape(-1)
        else:
            xd = hist(max(s, 0.0))
        return A0 @ x + A1 @ xd

    return _method_of_steps_varying(rhs, x0, float(T), [law], (), t_out, rtol, atol, method,
                                    breakpoint_order, max_segment, min_segment)


# ------------------------------------------------------------------------ continuous network

def _layout(net: _Network):
    """Slices of x_i, xhat_i, chi_i in the flat state z = [x_0..x_{N-1}, xhat_0, chi_0,
    ...]."""
    xs, off = [], 0
    for ag in net.agents:
        xs.append(slice(off, off + ag.A.shape[0]))
        off += ag.A.shape[0]
    n = net.n
    xh = [slice(off + 2 * n * i, off + 2 * n * i + n) for i in range(net.N)]
    ch = [slice(off + 2 * n * i + n, off + 2 * n * (i + 1)) for i in range(net.N)]
    return xs, xh, ch, off + 2 * n * net.N


def _network_dz(net: _Network, layout, z: np.ndarray, w: list, in_edges: list) -> np.ndarray:
    """The closed loop's z' for the delayed inputs w_i and the graph ``in_edges``. The sums
    over neighbours sum_j a_ij (u_i - u_j) are the rows of L u, L = D - Adj the Laplacian
    of the raw weights, u stacked agent by agent (N, .)."""
    xs, xh, ch, dim = layout
    A, B, C, F = net.A, net.B, net.C, net.F
    L = net.laplacian(in_edges)
    N, n, off = net.N, net.n, xh[0].start
    Y = np.array([net.agents[i].C @ z[xs[i]] for i in range(N)])           # (N, p)
    P = z[off:].reshape(N, 2, n)                # [xhat_i, chi_i] per agent (see _layout)
    Xhat, Chi = P[:, 0], P[:, 1]                                           # (N, n)
    W = np.array(w)                                                        # (N, m)
    zeta, zh1, zh2 = L @ Y, L @ Chi, L @ W
    dz = np.empty(dim)
    dP = dz[off:].reshape(N, 2, n)
    dP[:, 0] = Xhat @ A.T + zh2 @ B.T + (zeta - Xhat @ C.T) @ F.T
    dP[:, 1] = Chi @ A.T + W @ B.T + Xhat - zh1
    for i in range(N):
        ag = net.agents[i]
        dz[xs[i]] = ag.A @ z[xs[i]] + ag.B @ W[i]
    return dz


def _delay_laws(net: _Network) -> list:
    """One delay law per agent (continuous time), from ``delays`` and ``delay_variation``."""
    v, d = net.variation, net.delays
    if v is None:
        return [_PiecewiseLaw([di]) for di in d]
    if v["kind"] == "piecewise":
        return [_PiecewiseLaw(v["rows"][:, i], v["period"]) for i in range(net.N)]
    amp, omega = v["amplitude"], 2.0 * math.pi / v["period"]
    laws = []
    for i in range(net.N):
        if d[i] < amp:
            raise ValueError(f"delay_variation: agent {i}'s delay {d[i]:g} - amplitude "
                             f"{amp:g} < 0 (the delay would turn negative)")
        fn = (lambda t, di=float(d[i]), ph=float(v["phases"][i]):
              di + amp * math.sin(omega * t + ph))
        laws.append(_SmoothLaw(fn, d[i] - amp, d[i] + amp))
    return laws


def _callable_laws(tau, N: int, T: float, tau_range) -> list:
    """One :class:`_SmoothLaw` per agent from the callable ``tau(t) -> (N,)`` delays (one
    call per time: the last value is kept for the other agents). ``tau_range``: (lo, hi),
    scalars or (N,), bounding tau_i(t) on [0, T]; None: the range of tau on 4001 points of
    [0, T], widened by 1 % (the bounds set only the segment length and the root bracket)."""
    last: list = [None, None]

    def at(t: float) -> np.ndarray:
        if last[0] != t:
            v = np.asarray(tau(t), float).reshape(-1)
            if v.shape != (N,) or not np.all(np.isfinite(v)) or np.any(v < 0):
                raise ValueError(f"tau({t}) must be {N} finite delays >= 0, got {v}")
            last[0], last[1] = t, v
        return last[1]

    if tau_range is None:
        grid = np.array([at(float(t)).copy() for t in np.linspace(0.0, T, 4001)])
        lo, hi = grid.min(axis=0), grid.max(axis=0)
        pad = 0.01 * (hi - lo) + 1e-12 * (hi > 0)
        lo, hi = np.maximum(lo - pad, 0.0), hi + pad
    else:
        lo, hi = (np.broadcast_to(np.asarray(x, float), (N,)) for x in tau_range)
    return [_SmoothLaw(lambda t, i=i: float(at(t)[i]), lo[i], hi[i]) for i in range(N)]


def _switch_times(net: _Network, T: float) -> list:
    """Times in (0, T) where a graph or a piecewise delay vector switches: k P."""
    out = []
    periods = []
    if net.graphs is not None and len(net.graphs) > 1:
        periods.append(net.switch_period)
    if net.variation is not None and net.variation["kind"] == "piecewise" \
            and len(net.variation["rows"]) > 1:
        periods.append(net.variation["period"])
    for P in periods:
        k = 1
        while k * P < T:
            out.append(k * P)
            k += 1
    return out


def simulate_reference_continuous(model: dict, T: float, t_out, rtol: float = 1e-11,
                                  atol: float = 1e-13, method: str = "DOP853",
                                  breakpoint_order: int = 3,
                                  max_segment: float | None = None,
                                  min_segment: float = 0.02, tau=None, tau_range=None,
                                  tau_kinks=()) -> np.ndarray:
    """y_i(t) of the continuous-time closed loop at the times ``t_out`` (0 <= t <= T),
    shape (len(t_out), N, p).

    ``tau``: a callable t -> (N,) delays tau_i(t), in place of the model's ``delays`` and
    ``delay_variation`` (module docstring), with optional bounds ``tau_range`` (lo, hi)
    and the times ``tau_kinks`` where some tau_i is not differentiable.

    ``max_segment`` caps the segment length further (for tests); segments never exceed the
    smallest positive delay anyway. With ``delay_variation`` or ``graphs`` (module
    docstring, "Time-varying delays and switching graphs"), segments are not made shorter
    than ``min_segment``: where a delay is shorter (a sinusoid touching 0), the segment is
    iterated to a fixed point instead."""
    tau_fn = tau
    net = _parse(model, variation=tau_fn is None)
    if net.time != "continuous":
        raise ValueError("simulate_reference_continuous needs a continuous-time model")
    layout = _layout(net)
    xs, xh, ch, dim = layout
    N, K = net.N, net.K
    tau = net.delays
    z0 = np.empty(dim)
    for i in range(N):
        z0[xs[i]], z0[xh[i]], z0[ch[i]] = net.agents[i].x0, net.xhat0[i], net.chi0[i]

    if tau_fn is None and net.variation is None and net.graphs is None:
        def rhs(t, z, hist, seg):
            mid = 0.5 * (seg[0] + seg[1])
            past = {}                                # one history look-up per distinct delay
            w = []
            for i in range(N):
                if tau[i] == 0.0:
                    w.append(-K @ z[ch[i]])          # no delay: current state
                elif mid < tau[i]:
                    w.append(np.zeros(K.shape[0]))   # before the first arrival
                else:
                    if tau[i] not in past:
                        past[tau[i]] = hist(t - tau[i])
                    w.append(-K @ past[tau[i]][ch[i]])
            return _network_dz(net, layout, z, w, net.in_edges)

        Z = _method_of_steps(rhs, z0, float(T), tau, t_out, rtol, atol, method,
                             breakpoint_order, max_segment)
    else:
        laws = _delay_laws(net) if tau_fn is None else _callable_laws(tau_fn, N, float(T),
                                                                      tau_range)
        sources = _switch_times(net, float(T)) + [float(s) for s in tau_kinks
                                                   if 0.0 < s < T]

        def rhs(t, z, hist, seg):
            mid = 0.5 * (seg[0] + seg[1])
            w = []
            for i, law in enumerate(laws):
                if law.zero_on(mid):
                    w.append(-K @ z[ch[i]])          # no delay on this segment
                elif law.read(mid, mid) < 0.0:
                    w.append(np.zeros(K.shape[0]))   # t - tau_i(t) < 0 on the segment
                else:
                    w.append(-K @ hist(max(law.read(t, mid), 0.0))[ch[i]])
            return _network_dz(net, layout, z, w, net.in_edges_at(mid))

        Z = _method_of_steps_varying(rhs, z0, float(T), laws, sources, t_out, rtol, atol,
                                     method, breakpoint_order, max_segment, min_segment)
    return np.stack([np.stack([net.agents[i].C @ zk[xs[i]] for i in range(N)]) for zk in Z])


# --------------------------------------------------------------------------- discrete network

def _discrete_delays(net: _Network):
    """tau(k) -> list of N integer delays at step k: ``delays``; a sinusoid rounded half
    up, floor(delays[i] + amplitude sin(2 pi k / period + phase_i) + 1/2); piecewise rows
    floor(k / period) mod len(rows) (period an integer)."""
    d = [int(round(x)) for x in net.delays]
    v = net.variation
    if v is None:
        return lambda k: d
    if v["kind"] == "piecewise":
        P = v["period"]
        if P != int(P):
            raise ValueError(f"discrete delay_variation.period must be an integer, got {P}")
        rows = v["rows"]
        if np.any(rows != np.round(rows)):
            raise ValueError("discrete delay_variation.delays must be integers")
        rows = [[int(x) for x in r] for r in np.round(rows)]
        return lambda k: rows[(k // int(P)) % len(rows)]
    amp, period, phases = v["amplitude"], v["period"], v["phases"]

    def tau(k):
        out = []
        for i in range(net.N):
            x = net.delays[i] + amp * math.sin(2.0 * math.pi * k / period + phases[i])
            ti = int(math.floor(x + 0.5))
            if ti < 0:
                raise ValueError(f"delay_variation: agent {i}'s delay rounds to {ti} < 0 "
                                 f"at step {k}")
            out.append(ti)
        return out

    return tau


def simulate_reference_discrete(model: dict, T: int) -> np.ndarray:
    """y_i(t), t = 0..T, of the discrete-time closed loop, shape (T+1, N, p). A plain
    recursion with one list of past v_i per agent."""
    net = _parse(model)
    if net.time != "discrete":
        raise ValueError("simulate_reference_discrete needs a discrete-time model")
    if T != int(T) or T < 0:
        raise ValueError("T must be an integer >= 0")
    T = int(T)
    # a sinusoid's nominal delays may be real: tau_i(k) rounds them with the sine per step
    sine = net.variation is not None and net.variation["kind"] == "sinusoid"
    for d in net.delays:
        if d != round(d) and not sine:
            raise ValueError(f"discrete delays must be integers, got {d}")
    tau_at = _discrete_delays(net)
    N, A, B, C, F, K = net.N, net.A, net.B, net.C, net.F, net.K

    def row_stochastic(in_edges):
        """d_ij = a_ij / (1 + d_in(i)) (`hodt-LDa`)."""
        dw = []
        for i in range(N):
            d_in = sum(a for _, a in in_edges[i])
            dw.append([(j, a / (1.0 + d_in)) for j, a in in_edges[i]])
        return dw

    if net.graphs is None:
        graph_dw = [row_stochastic(net.in_edges)]
        graph_at = lambda t: 0                                      # noqa: E731
    else:
        P = net.switch_period
        if P != int(P):
            raise ValueError(f"discrete switch_period must be an integer, got {P}")
        graph_dw = [row_stochastic(g) for g in net.graphs]
        graph_at = lambda t: (t // int(P)) % len(graph_dw)          # noqa: E731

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
        tau = tau_at(t)
        w = [v_hist[i][t - tau[i]] if t >= tau[i] else np.zeros(K.shape[0]) for i in range(N)]
        dw = graph_dw[graph_at(t)]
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
