"""Tests of the reference solvers (``tests/reference.py``) with time-varying delays and
switching graphs, each against something obtained another way:

- degenerate schedules (sinusoid of amplitude 0, piecewise rows all equal, a graph
  schedule of equal graphs) against the constant-delay, fixed-graph solver;
- x' = -k x(t - tau(t)) with a sinusoidal delay against its closed form by the method of
  steps (with one quadrature on the third interval), and against a fine fixed-step RK4
  with cubic Hermite history (written here) where the delay touches 0;
- the network with each kind of variation against a fixed-step RK4 of the big
  Kronecker-product system (``big_system`` of test_reference.py) with the schedule
  evaluated per step;
- zero delays with switching graphs against products of matrix exponentials (continuous)
  and of the lifted step matrices (discrete), which pins the switch to t = k P;
- halving rtol;
- the discrete recursion against a plain loop written out for two agents.
"""

import math

import numpy as np
import pytest
import scipy.linalg as sla
from scipy.integrate import quad
from scipy.optimize import brentq

from reference import (
    breakpoints_varying,
    simulate_reference_continuous,
    simulate_reference_discrete,
    solve_dde_linear_varying,
)
from test_reference import big_system, random_discrete_model, target_copies_model

E3 = [[0, 1, 1.0], [1, 2, 0.8], [2, 0, 1.2], [1, 0, 0.5]]
E3B = [[2, 1, 0.7], [0, 2, 1.1], [1, 0, 0.9]]          # another graph on the same agents


def sinusoid(amplitude, period, phases):
    return {"kind": "sinusoid", "amplitude": amplitude, "period": period,
            "phases": list(phases)}


def model3(delays, chi0=True, seed=4, **extra):
    chi = np.random.default_rng(5).uniform(-1, 1, (3, 3)) if chi0 else None
    return dict(target_copies_model(3, E3, delays, seed=seed, chi0=chi), **extra)


def rel_err(y, y_ref):
    return np.max(np.abs(y - y_ref)) / max(1.0, np.max(np.abs(y_ref)))


# ---------------------------------------------------------------------------------------
# fixed-step RK4 with the schedule per step, written independently of reference.py
# ---------------------------------------------------------------------------------------


def hermite(th, h, z0, z1, d0, d1):
    return ((2 * th**3 - 3 * th**2 + 1) * z0 + (th**3 - 2 * th**2 + th) * h * d0
            + (-2 * th**3 + 3 * th**2) * z1 + (th**3 - th**2) * h * d1)


def rk4_dde(A0, A1, tau, hist0, T, h):
    """x' = A0 x + A1 x(t - tau(t)), x = hist0 on s <= 0: classical RK4 with step h; the
    delayed value from the cubic Hermite interpolant of the step that holds it (a time
    past the last finished step extrapolates that step's cubic). x on the grid."""
    A0, A1 = np.atleast_2d(A0), np.atleast_2d(A1)
    X, D0, D1 = [np.asarray(hist0(0.0), float)], [], []

    def x_at(s):
        if s <= 0:
            return np.asarray(hist0(s), float)
        if not D1:
            return X[0]
        j = min(int(s // h), len(D1) - 1)
        return hermite((s - j * h) / h, h, X[j], X[j + 1], D0[j], D1[j])

    def f(t, x):
        return A0 @ x + A1 @ x_at(t - tau(t))

    x = X[0]
    for k in range(int(round(T / h))):
        t = k * h
        k1 = f(t, x)
        k2 = f(t + h / 2, x + h / 2 * k1)
        k3 = f(t + h / 2, x + h / 2 * k2)
        k4 = f(t + h, x + h * k3)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        D0.append(k1)
        X.append(x)
        D1.append(f(t + h, x))
    return np.array(X)


def rk4_network(model, T, h):
    """RK4 (step h) of the closed loop z' = M_g z + G_g w with the schedule of the model
    read here from its keys: graph g and piecewise row from the step's midpoint (switches
    must be on the grid), the sinusoid at each stage time; w_i = -K chi_i(t - tau_i), 0
    while t - tau_i < 0, the current stage's chi_i where tau_i is identically 0; chi at
    earlier times from the cubic Hermite interpolant of its step (past the last finished
    step: that step's cubic extrapolated). y on the grid, shape (T/h + 1, N, p)."""
    graphs = model.get("graphs", [model["edges"]])
    P_g = model.get("switch_period", math.inf)
    systems = [big_system(dict(model, edges=g)) for g in graphs]
    _, _, Cy, S, Kb, z0 = systems[0]
    d = np.array(model["delays"], float)
    N = len(d)
    m, n = Kb.shape[0] // N, Kb.shape[1] // N
    var = model.get("delay_variation", {"kind": "constant"})

    def taus(t, t_mid):
        if var["kind"] == "sinusoid":
            return d + var["amplitude"] * np.sin(2 * np.pi * t / var["period"]
                                                 + np.array(var["phases"]))
        if var["kind"] == "piecewise":
            rows = np.array(var["delays"], float)
            return rows[int(t_mid // var["period"]) % len(rows)]
        return d

    def zero_delay(i, t_mid):
        if var["kind"] == "sinusoid":
            return d[i] == 0 and var["amplitude"] == 0
        return taus(0.0, t_mid)[i] == 0

    Z, D0, D1 = [z0.copy()], [], []

    def chi_at(s):
        j = min(int(s // h), len(D1) - 1)
        if j < 0:
            return S @ Z[0]
        return S @ hermite((s - j * h) / h, h, Z[j], Z[j + 1], D0[j], D1[j])

    def f(k, t, z):
        t_mid = (k + 0.5) * h
        M, G = systems[int(t_mid // P_g) % len(graphs)][:2]
        tau = taus(t, t_mid)
        w = np.zeros(N * m)
        for i in range(N):
            sl, ch = slice(i * m, (i + 1) * m), slice(i * n, (i + 1) * n)
            if zero_delay(i, t_mid):
                w[sl] = -Kb[sl, ch] @ (S @ z)[ch]
            elif t - tau[i] >= 0:
                w[sl] = -Kb[sl, ch] @ chi_at(t - tau[i])[ch]
        return M @ z + G @ w

    z = z0.copy()
    for k in range(int(round(T / h))):
        t = k * h
        k1 = f(k, t, z)
        k2 = f(k, t + h / 2, z + h / 2 * k1)
        k3 = f(k, t + h / 2, z + h / 2 * k2)
        k4 = f(k, t + h, z + h * k3)
        z = z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        D0.append(k1)
        Z.append(z)
        D1.append(f(k, t + h, z))
    return np.array([Cy @ zk for zk in Z]).reshape(len(Z), N, -1)


# ---------------------------------------------------------------------------------------
# (a) degenerate schedules are the constant problem
# ---------------------------------------------------------------------------------------


def test_sinusoid_of_amplitude_zero_is_the_constant_solve():
    """Dyadic delays: every breakpoint sum is exact, so both paths restart at the very same
    times and must agree to round-off; other delays place knots 1 ulp apart, which moves
    the two solutions apart only by the integrator's own error (~1e-10 at rtol 1e-11)."""
    T, t = 4.0, np.linspace(0.0, 4.0, 81)
    for delays, tol in (([0.25, 0.375, 0.5], 1e-12), ([0.2, 0.35, 0.5], 1e-10)):
        m = model3(delays)
        y0 = simulate_reference_continuous(m, T, t)
        y = simulate_reference_continuous(
            dict(m, delay_variation=sinusoid(0.0, 1.7, [0.3, 1.0, 2.0])), T, t)
        assert rel_err(y, y0) <= tol


@pytest.mark.parametrize("extra", [
    {"delay_variation": {"kind": "piecewise", "period": 0.7,
                         "delays": [[0.2, 0.35, 0.5]] * 3}},
    {"graphs": [E3, E3[::-1]], "switch_period": 0.7},       # same graph, edges reordered
], ids=["piecewise-equal-rows", "equal-graphs"])
def test_equal_pieces_are_the_constant_solve(extra):
    """The schedule restarts the integration at every switch (and at the arrivals of the
    switches): at rtol 1e-13 the solutions agree to 1e-11, so the difference is the
    integrator's error, none from the schedule itself."""
    T, t = 3.0, np.linspace(0.0, 3.0, 61)
    m = model3([0.2, 0.35, 0.5])
    y0 = simulate_reference_continuous(m, T, t, rtol=1e-13, atol=1e-15)
    y = simulate_reference_continuous(dict(m, **extra), T, t, rtol=1e-13, atol=1e-15)
    assert rel_err(y, y0) <= 1e-11


def test_breakpoints_varying():
    """Constant delays: the sums of breakpoints(); a sinusoid: every point is an arrival
    t - tau(t) = b of 0 or an earlier point; switch times are sources."""
    from reference import _PiecewiseLaw, _SmoothLaw, breakpoints
    laws = [_PiecewiseLaw([d]) for d in (0.0, 0.3, 0.5, 0.3)]
    assert np.allclose(breakpoints_varying(laws, 1.0), breakpoints([0.0, 0.3, 0.5, 0.3], 1.0))
    tau = lambda t: 0.4 + 0.2 * math.sin(1.3 * t + 0.5)             # noqa: E731
    pts = breakpoints_varying([_SmoothLaw(tau, 0.2, 0.6)], 3.0, sources=[1.0], order=2)
    known = [0.0, 1.0]
    for p in pts:
        if p == 1.0:
            continue
        assert any(abs(p - tau(p) - b) < 1e-14 for b in known), p
        known.append(p)
    assert len(pts) == 5              # 1.0; arrivals of 0 and of 1.0; and of those two
    # piecewise: b + d only where the piece holding b + d has delay d
    law = _PiecewiseLaw([0.3, 0.8], period=1.0)
    assert np.allclose(breakpoints_varying([law], 2.5, sources=[1.0, 2.0], order=1),
                       [0.3, 1.0, 1.8, 2.0, 2.3])


# ---------------------------------------------------------------------------------------
# (b) the scalar loop x' = -k x(t - tau(t)): closed form and a fine RK4
# ---------------------------------------------------------------------------------------


def test_scalar_varying_delay_closed_form():
    """x' = -k x(t - tau(t)), x = 1 on s <= 0, tau = d + a sin(w t + phi). With
    g(t) = t - tau(t) and g(t1) = 0, g(t2) = t1, g(t3) = t2:
    [0, t1]: the history is read, x = 1 - k t;
    [t1, t2]: x = x(t1) - k (t - t1) + k^2 (G(t) - G(t1)), G = int g = t^2/2 - d t +
    (a / w) cos(w t + phi);  [t2, t3]: x(t2) - k int_{t2}^t x(g(s)) ds (quad)."""
    d, a, P, phi, k = 1.0, 0.3, 4.0, 0.7, 1.3
    w = 2 * math.pi / P
    tau = lambda t: d + a * math.sin(w * t + phi)                 # noqa: E731
    g = lambda t: t - tau(t)                                      # noqa: E731
    t1 = brentq(g, 0.0, 2.0, xtol=1e-15)
    t2 = brentq(lambda t: g(t) - t1, t1, t1 + 2.0, xtol=1e-15)
    t3 = brentq(lambda t: g(t) - t2, t2, t2 + 2.0, xtol=1e-15)
    G = lambda s: s * s / 2 - d * s + a / w * math.cos(w * s + phi)   # noqa: E731
    x2 = lambda t: 1 - k * t1 - k * (t - t1) + k * k * (G(t) - G(t1))   # noqa: E731

    def exact(t):
        if t <= t1:
            return 1 - k * t
        if t <= t2:
            return x2(t)
        return x2(t2) - k * quad(lambda s: x2(g(s)), t2, t, epsabs=1e-14, epsrel=1e-14)[0]

    t = np.linspace(0.0, t3, 121)
    ex = np.array([exact(s) for s in t])
    x = solve_dde_linear_varying([[0.0]], [[-k]], tau, lambda s: np.ones(1), t3, t,
                                 d - a, d + a)[:, 0]
    assert np.max(np.abs(x - ex)) < 1e-11
    x = solve_dde_linear_varying([[0.0]], [[-k]], tau, lambda s: np.ones(1), t3, t,
                                 d - a, d + a, rtol=1e-13, atol=1e-15)[:, 0]
    assert np.max(np.abs(x - ex)) < 1e-13


def test_scalar_delay_touching_zero_matches_fine_rk4():
    """tau = 0.3 + 0.3 sin(w t + phi) reaches 0 (at t = 3.04): there the delayed value lies
    inside the segment being solved (fixed-point iteration). phi puts the first arrival
    (g = 0) at t = 0.5, on the RK4 grid, so RK4 converges at 4th order; it converges to
    the reference."""
    d = a = 0.3
    k, w = 1.3, 2 * math.pi / 4.0
    phi = math.asin(2 / 3) - w * 0.5
    tau = lambda t: d + a * math.sin(w * t + phi)                 # noqa: E731
    assert abs(0.5 - tau(0.5)) < 1e-15
    T = 4.0
    t = np.arange(0.0, T + 1e-9, 0.04)
    x = solve_dde_linear_varying([[0.0]], [[-k]], tau, lambda s: np.ones(1), T, t, 0.0,
                                 2 * a)[:, 0]
    errs = []
    for h in (2e-3, 1e-3):
        stride = int(round(0.04 / h))
        xr = rk4_dde([[0.0]], [[-k]], tau, lambda s: np.ones(1), T, h)[::stride, 0]
        errs.append(np.max(np.abs(x - xr)))
    assert errs[1] < 1e-11 and errs[0] > 4 * errs[1]
    # the fixed-point iteration's segment length does not matter
    x2 = solve_dde_linear_varying([[0.0]], [[-k]], tau, lambda s: np.ones(1), T, t, 0.0,
                                  2 * a, min_segment=0.05)[:, 0]
    assert np.max(np.abs(x2 - x)) < 1e-12


# ---------------------------------------------------------------------------------------
# the network against a fine RK4 of the big system
# ---------------------------------------------------------------------------------------


def aligned_sinusoid_phases(delays, amplitude, period, arrivals):
    """Phases that put agent i's first arrival t - tau_i(t) = 0 at arrivals[i]."""
    return [math.asin((t - d) / amplitude) - 2 * math.pi * t / period
            for t, d in zip(arrivals, delays)]


NETWORK_CASES = {
    # agent 1's delay 0.1 - 0.1 touches 0; first arrivals on the grid
    "sinusoid": dict(delays=[0.2, 0.1, 0.3], delay_variation=sinusoid(
        0.1, 2.0, aligned_sinusoid_phases([0.2, 0.1, 0.3], 0.1, 2.0, [0.25, 0.13, 0.31]))),
    # a row with a zero delay (current state) and jumps of w at every switch
    "piecewise": dict(delays=[0.2, 0.1, 0.3], delay_variation={
        "kind": "piecewise", "period": 0.5,
        "delays": [[0.2, 0.1, 0.3], [0.1, 0.0, 0.4], [0.3, 0.25, 0.05]]}),
    "graphs": dict(delays=[0.2, 0.1, 0.3], graphs=[E3, E3B], switch_period=0.6),
    "graphs+sinusoid": dict(delays=[0.2, 0.15, 0.3], graphs=[E3, E3B], switch_period=0.6,
                            delay_variation=sinusoid(0.1, 2.0, aligned_sinusoid_phases(
                                [0.2, 0.15, 0.3], 0.1, 2.0, [0.25, 0.19, 0.31]))),
}


@pytest.mark.parametrize("case", list(NETWORK_CASES))
def test_network_matches_fine_rk4(case):
    """chi(0) = 0, so w is continuous at the first arrivals; every switch and first arrival
    is on the RK4 grid, so RK4 keeps its 4th order, and it converges to the reference.
    With both graphs and sinusoids, the arrivals t - tau_i(t) = k P of the switches are
    off the grid (a jump of w' inside a step: RK4 drops to 3rd order there), so finer
    steps over a shorter horizon."""
    extra = dict(NETWORK_CASES[case])
    m = model3(extra.pop("delays"), chi0=False, **extra)
    T, hs = (1.2, (1e-3, 5e-4)) if case == "graphs+sinusoid" else (2.0, (2e-3, 1e-3))
    y_rk = [rk4_network(m, T, h)[::int(round(0.02 / h))] for h in hs]
    t = np.arange(len(y_rk[1])) * 0.02
    y = simulate_reference_continuous(m, T, t)
    e_coarse, e_fine = rel_err(y_rk[0], y), rel_err(y_rk[1], y)
    assert e_fine < 2e-10 and e_coarse > 4 * e_fine


# ---------------------------------------------------------------------------------------
# (c) halving rtol
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("case", ["sinusoid", "piecewise"])
@pytest.mark.slow
def test_halving_rtol_changes_little(case):
    """With jumps at the first arrivals (chi(0) != 0) and switching graphs."""
    extra = dict(NETWORK_CASES[case], graphs=[E3, E3B], switch_period=0.7)
    m = model3(extra.pop("delays"), **extra)
    T, t = 2.0, np.linspace(0.0, 2.0, 41)
    y1 = simulate_reference_continuous(m, T, t)
    y2 = simulate_reference_continuous(m, T, t, rtol=5e-12, atol=5e-14)
    assert rel_err(y1, y2) < 1e-9


# ---------------------------------------------------------------------------------------
# (e) switches at t = k P exactly: zero delays make the loop a switched linear system
# ---------------------------------------------------------------------------------------


def test_continuous_switching_zero_delays_is_a_product_of_exponentials():
    """All delays 0: z' = (M_g - G_g K S) z with g = floor(t / P) mod 2, so z(t) =
    e^{Mc_g (t - kP)} ... e^{Mc_0 P} z0; t_out includes the switch times themselves."""
    P, T = 0.7, 2.0
    m = model3([0.0, 0.0, 0.0], graphs=[E3, E3B], switch_period=P)
    mats = []
    for g in (E3, E3B):
        M, G, Cy, S, Kb, z0 = big_system(dict(m, edges=g))
        mats.append(M - G @ Kb @ S)
    t = np.array([0.0, 0.3, 0.7, 0.7 + 1e-9, 1.1, 1.4, 1.9, 2.0])

    def exact(tk):
        z, s, k = z0.copy(), 0.0, 0
        while s + P <= tk:
            z = sla.expm(mats[k % 2] * P) @ z
            s, k = s + P, k + 1
        return Cy @ (sla.expm(mats[k % 2] * (tk - s)) @ z)

    y_ex = np.array([exact(tk) for tk in t]).reshape(len(t), 3, 1)
    y = simulate_reference_continuous(m, T, t)
    assert rel_err(y, y_ex) < 1e-10
    # and the schedule matters: with the graphs in the other order it is far off
    y_swapped = simulate_reference_continuous(dict(m, edges=E3B, graphs=[E3B, E3]), T, t)
    assert rel_err(y_swapped, y_ex) > 1e-3


def test_discrete_switch_on_the_step_boundary():
    """Graph floor(k / P) mod 2 at step k. Step P (the first of graph 1) changes xhat, chi
    at P + 1, hence w (zero delays) at P + 1 and y at P + 2 (y = C x, x(k+1) = A x + B w):
    so y(0..P+1) equal the fixed graph-0 run exactly and y(P + 2) differs, which a switch
    one step early or late would not give. The whole run is the product of the step
    matrices of the zero-delay lifted system in that order."""
    P, T = 4, 13
    base = random_discrete_model(2, [0, 0, 0])
    g0 = [[0, 1, 1.0], [1, 2, 0.5]]
    g1 = [[2, 0, 1.3], [0, 2, 0.8], [2, 1, 0.6]]
    m = dict(base, edges=g0, graphs=[g0, g1], switch_period=P)
    y = simulate_reference_discrete(m, T)
    y_fixed = simulate_reference_discrete(dict(base, edges=g0), T)
    assert np.array_equal(y[:P + 2], y_fixed[:P + 2])
    assert np.max(np.abs(y[P + 2] - y_fixed[P + 2])) > 1e-6
    steps = []
    for g in (g0, g1):
        M, G, Cy, S, Kb, z0 = big_system(dict(base, edges=g), discrete=True)
        steps.append(M - G @ Kb @ S)
    z, ys = z0.copy(), []
    for k in range(T + 1):
        ys.append(Cy @ z)
        z = steps[(k // P) % 2] @ z
    y_ex = np.array(ys).reshape(T + 1, 3, -1)
    assert rel_err(y, y_ex) < 1e-12


# ---------------------------------------------------------------------------------------
# (d) discrete time with a variation: a plain loop for two agents
# ---------------------------------------------------------------------------------------


def hand_loop(model, T):
    """The discrete closed loop of two agents as z(k+1) = M_g z + G_g w(k) (big_system),
    w_i(k) = v_i(k - tau_i(k)) (0 before the first arrival), v(k) = -K chi(k), with
    tau_i(k) and g(k) evaluated here from the model's keys."""
    graphs = model.get("graphs", [model["edges"]])
    P = model.get("switch_period", 1)
    systems = [big_system(dict(model, edges=g), discrete=True) for g in graphs]
    _, _, Cy, S, Kb, z0 = systems[0]
    var = model.get("delay_variation", {"kind": "constant"})
    d = model["delays"]
    m = Kb.shape[0] // 2

    def tau(k, i):
        if var["kind"] == "sinusoid":
            x = d[i] + var["amplitude"] * math.sin(2 * math.pi * k / var["period"]
                                                  + var["phases"][i])
            return math.floor(x + 0.5)
        if var["kind"] == "piecewise":
            return int(var["delays"][(k // var["period"]) % len(var["delays"])][i])
        return int(d[i])

    z, v, ys, used = z0.copy(), [], [], set()
    for k in range(T + 1):
        ys.append(Cy @ z)
        v.append(-Kb @ S @ z)
        w = np.zeros(2 * m)
        for i in (0, 1):
            ti = tau(k, i)
            used.add((i, ti))
            if k - ti >= 0:
                w[i * m:(i + 1) * m] = v[k - ti][i * m:(i + 1) * m]
        M, G = systems[(k // P) % len(graphs)][:2]
        z = M @ z + G @ w
    return np.array(ys).reshape(T + 1, 2, -1), used


G2 = [[[0, 1, 1.0]], [[1, 0, 0.7]], [[0, 1, 0.4], [1, 0, 1.5]]]


@pytest.mark.parametrize("extra", [
    {"delays": [2, 3], "delay_variation": sinusoid(1.0, 7.0, [0.3, 1.1])},
    {"delays": [2, 3], "delay_variation": {"kind": "piecewise", "period": 3,
                                           "delays": [[2, 3], [0, 1], [4, 0]]}},
    {"delays": [1, 0], "edges": G2[0], "graphs": G2, "switch_period": 4},
    {"delays": [2, 1], "edges": G2[0], "graphs": G2, "switch_period": 3,
     "delay_variation": sinusoid(1.0, 7.0, [0.0, 2.0])},
    {"delays": [2, 3], "edges": G2[0], "graphs": G2, "switch_period": 2,
     "delay_variation": {"kind": "piecewise", "period": 5, "delays": [[2, 3], [0, 1]]}},
], ids=["sinusoid", "piecewise", "graphs", "graphs+sinusoid", "graphs+piecewise"])
def test_discrete_variation_matches_hand_loop(extra):
    m = dict(random_discrete_model(6, [0, 0]), **extra)
    T = 30
    y_ref, used = hand_loop(m, T)
    y = simulate_reference_discrete(m, T)
    assert y.shape == (T + 1, 2, 2)
    assert rel_err(y, y_ref) < 1e-12
    if "delay_variation" in extra:                       # the delays do vary
        assert len({ti for i, ti in used if i == 0}) >= 2
    # and the variation matters
    y_const = simulate_reference_discrete(
        {k: v for k, v in m.items()
         if k not in ("delay_variation", "graphs", "switch_period")},
        T)
    assert rel_err(y_const, y_ref) > 1e-6


def test_discrete_sinusoid_rounds_half_up():
    """tau(k) = floor(x + 1/2): delays 2, amplitude 1/2, period 4, phase 0 give x = 2.5
    exactly at k = 1, 5, 9, ... (sin(pi / 2) is 1.0 in floating point), so tau = 3 there
    and 2 elsewhere (x = 2 + 0.5 sin(k pi / 2) in {2, 2.5, 2 +- 1e-16, 1.5}): the same
    run as piecewise rows [3] at those steps, [2] at the others (round half even would give
    2 throughout)."""
    assert math.sin(2 * math.pi * 1 / 4) == 1.0 and math.sin(2 * math.pi * 5 / 4) == 1.0
    base = random_discrete_model(3, [0, 0])
    m = dict(base, delays=[2, 2], delay_variation=sinusoid(0.5, 4.0, [0.0, 0.0]))
    rows = {"kind": "piecewise", "period": 1, "delays": [[2, 2], [3, 3], [2, 2], [2, 2]]}
    y = simulate_reference_discrete(m, 12)
    assert np.array_equal(y, simulate_reference_discrete(dict(m, delay_variation=rows), 12))
    assert not np.array_equal(y, simulate_reference_discrete(dict(base, delays=[2, 2]), 12))


# ---------------------------------------------------------------------------------------
# input checks
# ---------------------------------------------------------------------------------------


def test_varying_input_checks():
    m = model3([0.2, 0.1, 0.3])
    bad = [
        dict(m, delay_variation=sinusoid(0.15, 2.0, [0, 1, 2])),        # tau_1 < 0
        dict(m, delay_variation=sinusoid(0.1, 0.5, [0, 1, 2])),         # 2 pi a / P >= 1
        dict(m, delay_variation=sinusoid(0.1, 2.0, [0, 1])),            # phases per agent
        dict(m, delay_variation={"kind": "piecewise", "period": 1.0,
                                 "delays": [[0.1, 0.1, 0.3]]}),          # delays != row 0
        dict(m, delay_variation={"kind": "wobble", "period": 1.0}),
        dict(m, graphs=[E3B, E3], switch_period=1.0),                   # edges != graphs[0]
        dict(m, graphs=[E3, E3B]),                                      # no switch_period
        dict(m, graphs=[E3, E3B], switch_period=0.0),
    ]
    for b in bad:
        with pytest.raises(ValueError):
            simulate_reference_continuous(b, 1.0, [0.0, 1.0])
    # edges may be left out (graphs[0] is active at t = 0); phases default to 2 pi i / N
    no_edges = {k: v for k, v in m.items() if k != "edges"}
    y1 = simulate_reference_continuous(dict(no_edges, graphs=[E3, E3B], switch_period=0.4),
                                       1.0, [1.0])
    y2 = simulate_reference_continuous(dict(m, graphs=[E3, E3B], switch_period=0.4), 1.0,
                                       [1.0])
    assert np.array_equal(y1, y2)
    v = {"kind": "sinusoid", "amplitude": 0.05, "period": 2.0}
    y1 = simulate_reference_continuous(dict(m, delay_variation=v), 1.0, [1.0])
    y2 = simulate_reference_continuous(
        dict(m, delay_variation=dict(v, phases=[0, 2 * math.pi / 3, 4 * math.pi / 3])), 1.0,
        [1.0])
    assert np.array_equal(y1, y2)
    d = random_discrete_model(0, [1, 2])
    for b in [dict(d, graphs=[d["edges"]], switch_period=2.5),
              dict(d, delay_variation={"kind": "piecewise", "period": 1.5,
                                       "delays": [[1, 2]]}),
              dict(d, delay_variation={"kind": "piecewise", "period": 2,
                                       "delays": [[1, 2], [0.5, 1]]}),
              dict(d, delay_variation=sinusoid(1.6, 20.0, [-math.pi / 2, 0]))]:   # rounds < 0
        with pytest.raises(ValueError):
            simulate_reference_discrete(b, 10)
