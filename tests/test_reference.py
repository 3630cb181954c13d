"""Tests of the independent reference solvers in ``tests/reference.py``.

Each check compares with something obtained another way: the exact method-of-steps
solution of x' = -x(t - 1), the Lambert-W characteristic root of the same equation, the
closed loop assembled as one big matrix with Kronecker products (a linear ODE when every
delay is zero, solved directly; a lifted linear recursion in discrete time), and a
fixed-step RK4 written here with grid-aligned delays and cubic Hermite history.
"""

import time

import numpy as np
import pytest
import scipy.linalg as sla
from scipy.integrate import solve_ivp
from scipy.special import lambertw

from paper import AT, BT, CT, F_PAPER
from reference import (
    breakpoints,
    simulate_reference_continuous,
    simulate_reference_discrete,
    solve_dde_linear,
    sync_error,
)

#: run beside the modules sharing Case 2's design and compiled programs (conftest.py)
pytestmark = pytest.mark.shares("paper-case-2")

K_PAPER = (BT.T @ sla.solve_continuous_are(AT, BT, 0.1 * np.eye(3), np.eye(1)))  # rho = 1
CASE2_EDGES = [[4, 0, 1.0], [0, 1, 1.0], [1, 2, 1.0], [2, 3, 1.0], [3, 4, 1.0]]


def make_model(time_, agents, x0s, prot, edges, delays, xhat0=None, chi0=None):
    A, B, C, F, K = prot
    N, n = len(agents), A.shape[0]
    return {"time": time_,
            "agents": [{"A": np.asarray(a[0]).tolist(), "B": np.asarray(a[1]).tolist(),
                        "C": np.asarray(a[2]).tolist(), "x0": np.asarray(x0).tolist()}
                       for a, x0 in zip(agents, x0s)],
            "protocol": {"A": A.tolist(), "B": B.tolist(), "C": C.tolist(), "F": F.tolist(),
                         "K": K.tolist()},
            "edges": [list(e) for e in edges], "delays": list(delays),
            "protocol_x0": {"xhat": (np.zeros((N, n)) if xhat0 is None else xhat0).tolist(),
                            "chi": (np.zeros((N, n)) if chi0 is None else chi0).tolist()}}


def target_copies_model(N, edges, delays, seed=0, chi0=None):
    rng = np.random.default_rng(seed)
    x0s = [rng.uniform(-1, 1, 3) for _ in range(N)]
    return make_model("continuous", [(AT, BT, CT)] * N, x0s, (AT, BT, CT, F_PAPER, K_PAPER),
                      edges, delays, chi0=chi0)


# ---------------------------------------------------------------------------------------
# big-matrix assembly, written independently of reference.py
# ---------------------------------------------------------------------------------------


def big_system(model, discrete=False):
    """z = [x (all agents); xhat (N n); chi (N n)],  z' (or z(t+1)) = M z + G w,
    w = stacked w_i, y = Cy z, chi = S z.  Laplacian of the raw weights (continuous) or of
    the row-stochastic d_ij (discrete)."""
    pr = model["protocol"]
    A, B, C, F, K = (np.array(pr[k], float) for k in "ABCFK")
    Ai = [np.array(a["A"], float) for a in model["agents"]]
    Bi = [np.array(a["B"], float) for a in model["agents"]]
    Ci = [np.array(a["C"], float) for a in model["agents"]]
    N, n = len(Ai), A.shape[0]
    Adj = np.zeros((N, N))
    for j, i, a in model["edges"]:
        Adj[int(i), int(j)] += a
    if discrete:
        Adj = Adj / (1.0 + Adj.sum(1, keepdims=True))
    L = np.diag(Adj.sum(1)) - Adj
    I_N, I_n = np.eye(N), np.eye(n)
    Ab, Bb, Cb = sla.block_diag(*Ai), sla.block_diag(*Bi), sla.block_diag(*Ci)
    nx = Ab.shape[0]
    Z = np.zeros
    if discrete:
        Mchi = (np.kron(I_N, A) - np.kron(L, A), np.kron(I_N, A))   # (chi, xhat) blocks
    else:
        Mchi = (np.kron(I_N, A) - np.kron(L, I_n), np.eye(N * n))
    M = np.block([
        [Ab, Z((nx, N * n)), Z((nx, N * n))],
        [np.kron(L, F) @ Cb, np.kron(I_N, A - F @ C), Z((N * n, N * n))],
        [Z((N * n, nx)), Mchi[1], Mchi[0]]])
    G = np.vstack([Bb, np.kron(L, B), np.kron(I_N, B)])
    Cy = np.hstack([Cb, Z((Cb.shape[0], 2 * N * n))])
    S = np.hstack([Z((N * n, nx + N * n)), np.eye(N * n)])
    z0 = np.concatenate([np.concatenate([a["x0"] for a in model["agents"]]),
                         np.ravel(model["protocol_x0"]["xhat"]),
                         np.ravel(model["protocol_x0"]["chi"])])
    return M, G, Cy, S, np.kron(I_N, K), z0


def fine_rk4(model, T, h):
    """Fixed-step RK4 of z' = M z + G w, w_i(t) = -K chi_i(t - tau_i) (0 before arrival;
    current stage value for tau_i = 0). Every delay must be a multiple of h, so delayed
    stage times are grid points or step midpoints of earlier steps, where chi comes from
    the cubic Hermite interpolant of that step's end values and end derivatives. Returns
    y on the grid t = k h, shape (T/h + 1, N, p)."""
    M, G, Cy, S, Kb, z0 = big_system(model)
    tau = np.array(model["delays"], float)
    N, m = len(tau), Kb.shape[0] // len(tau)
    lag = np.round(tau / h).astype(int)
    assert np.allclose(lag * h, tau, rtol=0, atol=1e-12)
    steps = int(round(T / h))
    z_start, z_end, d_start, d_end = [], [], [], []   # per finished step

    def chi_past(k, c):
        """chi at t_k + c h (c in 0, 1/2, 1) from the Hermite interpolant of step k."""
        z0_, z1_, d0, d1 = z_start[k], z_end[k], d_start[k], d_end[k]
        if c == 0.0:
            z = z0_
        elif c == 1.0:
            z = z1_
        else:
            z = 0.5 * (z0_ + z1_) + h * (d0 - d1) / 8.0
        return S @ z

    def f(n_step, c, z):
        t_mid = (n_step + 0.5) * h
        w = np.zeros(N * m)
        chi_now = S @ z
        for i in range(N):
            sl = slice(i * m, (i + 1) * m)
            ch = slice(i * Kb.shape[1] // N, (i + 1) * Kb.shape[1] // N)
            if lag[i] == 0:
                w[sl] = -Kb[sl, ch] @ chi_now[ch]
            elif t_mid > tau[i]:
                w[sl] = -Kb[sl, ch] @ chi_past(n_step - lag[i], c)[ch]
        return M @ z + G @ w

    z = z0.copy()
    ys = [Cy @ z]
    for k in range(steps):
        k1 = f(k, 0.0, z)
        k2 = f(k, 0.5, z + 0.5 * h * k1)
        k3 = f(k, 0.5, z + 0.5 * h * k2)
        k4 = f(k, 1.0, z + h * k3)
        z_new = z + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        z_start.append(z)
        z_end.append(z_new)
        d_start.append(k1)
        d_end.append(f(k, 1.0, z_new))
        z = z_new
        ys.append(Cy @ z)
    N_, p = N, len(ys[0]) // N
    return np.array(ys).reshape(-1, N_, p)


# ---------------------------------------------------------------------------------------
# the DDE machinery on x' = -x(t - 1)
# ---------------------------------------------------------------------------------------


def exact_x_minus_x_delayed(t):
    """Method of steps by hand for x' = -x(t - 1), x = 1 on [-1, 0]."""
    return np.where(t <= 1, 1 - t,
                    np.where(t <= 2, 1 - t + (t - 1) ** 2 / 2,
                             1 - t + (t - 1) ** 2 / 2 - (t - 2) ** 3 / 6))


def test_dde_scalar_closed_form():
    t = np.linspace(0.0, 3.0, 601)
    x = solve_dde_linear([[0.0]], [[-1.0]], 1.0, lambda s: np.ones(1), 3.0, t)
    assert x.shape == (601, 1)
    assert np.max(np.abs(x[:, 0] - exact_x_minus_x_delayed(t))) < 1e-9


def test_dde_scalar_closed_form_tiny_segments():
    """Forcing many segments (history read across segment boundaries) changes nothing."""
    t = np.linspace(0.0, 3.0, 301)
    x = solve_dde_linear([[0.0]], [[-1.0]], 1.0, lambda s: np.ones(1), 3.0, t,
                         max_segment=0.07)
    assert np.max(np.abs(x[:, 0] - exact_x_minus_x_delayed(t))) < 1e-9


def test_dde_scalar_long_run_lambert_w():
    """For large t, x(t) = Re(c e^{s0 t}) with s0 = W_0(-1) the rightmost root of
    s + e^{-s} = 0 (the next roots have Re s < -2, negligible after t = 15)."""
    s0 = complex(lambertw(-1.0, 0))
    assert abs(s0 - (-0.3181 + 1.3372j)) < 1e-4
    t = np.linspace(15.0, 30.0, 400)
    x = solve_dde_linear([[0.0]], [[-1.0]], 1.0, lambda s: np.ones(1), 30.0, t)[:, 0]
    basis = np.stack([np.exp(s0.real * t) * np.cos(s0.imag * t),
                      np.exp(s0.real * t) * np.sin(s0.imag * t)], 1)
    coef = np.linalg.lstsq(basis, x, rcond=None)[0]
    rel = np.max(np.abs(basis @ coef - x) / np.exp(s0.real * t)) / np.linalg.norm(coef)
    assert rel < 1e-7


def test_dde_vector_zero_delay_is_an_ode():
    A0 = np.array([[0.0, 1.0], [-2.0, -0.3]])
    A1 = np.array([[0.1, 0.0], [0.5, -0.4]])
    t = np.linspace(0.0, 2.0, 11)
    x = solve_dde_linear(A0, A1, 0.0, lambda s: np.array([1.0, -1.0]), 2.0, t)
    exact = np.array([sla.expm((A0 + A1) * tk) @ [1.0, -1.0] for tk in t])
    assert np.max(np.abs(x - exact)) < 1e-10


def test_breakpoints():
    b = breakpoints([0.0, 0.3, 0.5, 0.3], 1.0, order=3)
    expected = sorted({0.3, 0.5, 0.6, 0.8, 1.0, 0.9})   # 0.3+0.3+0.3, 0.3+0.3+... <= 1
    assert np.allclose(b, expected)
    assert breakpoints([0.0, 0.0], 5.0).size == 0


# ---------------------------------------------------------------------------------------
# continuous network
# ---------------------------------------------------------------------------------------


def zero_delay_big_ode(model, t_out):
    M, G, Cy, S, Kb, z0 = big_system(model)
    Mc = M - G @ Kb @ S                       # w = -K chi(t) when every delay is zero
    sol = solve_ivp(lambda t, z: Mc @ z, (0.0, t_out[-1]), z0, method="DOP853",
                    t_eval=t_out, rtol=1e-13, atol=1e-15)
    N = len(model["agents"])
    return (Cy @ sol.y).T.reshape(len(t_out), N, -1)


def test_two_identical_agents_zero_delay_matches_big_ode():
    model = target_copies_model(2, [[0, 1, 1.0], [1, 0, 0.7]], [0.0, 0.0], seed=1)
    t = np.linspace(0.0, 20.0, 201)
    y = simulate_reference_continuous(model, 20.0, t)
    y_big = zero_delay_big_ode(model, t)
    assert y.shape == (201, 2, 1)
    assert np.max(np.abs(y - y_big)) < 1e-9 * max(1.0, np.max(np.abs(y_big)))
    assert sync_error(y)[-1] < 0.1 * sync_error(y)[0]   # it does synchronize


def test_heterogeneous_zero_delay_matches_big_ode():
    """Agents of different state dimensions (target plus extra stable states, hidden by a
    change of basis), a weighted directed graph, nonzero protocol initial states."""
    rng = np.random.default_rng(7)
    agents, x0s = [], []
    for extra in (0, 1, 2):
        n_i = 3 + extra
        Ai = sla.block_diag(AT, -np.diag(rng.uniform(0.5, 2.0, extra))) if extra else AT.copy()
        Bi = np.vstack([BT, rng.normal(size=(extra, 1))])
        Ci = np.hstack([CT, rng.normal(size=(1, extra))])
        Ti = np.eye(n_i) + 0.3 * rng.normal(size=(n_i, n_i))
        Tinv = np.linalg.inv(Ti)
        agents.append((Ti @ Ai @ Tinv, Ti @ Bi, Ci @ Tinv))
        x0s.append(rng.uniform(-1, 1, n_i))
    edges = [[0, 1, 1.3], [1, 2, 0.6], [2, 0, 0.9], [0, 2, 0.4]]
    model = make_model("continuous", agents, x0s, (AT, BT, CT, F_PAPER, K_PAPER), edges,
                       [0.0, 0.0, 0.0], xhat0=rng.uniform(-1, 1, (3, 3)),
                       chi0=rng.uniform(-1, 1, (3, 3)))
    t = np.linspace(0.0, 5.0, 101)
    y = simulate_reference_continuous(model, 5.0, t)
    y_big = zero_delay_big_ode(model, t)
    assert np.max(np.abs(y - y_big)) < 1e-9 * max(1.0, np.max(np.abs(y_big)))


def test_fine_rk4_reference_converges():
    """The test's own RK4 reference is 4th order (so it can vouch for the solver below)."""
    model = target_copies_model(2, [[0, 1, 1.0], [1, 0, 1.0]], [0.0, 0.02], seed=3,
                                chi0=np.full((2, 3), 0.5))
    y1 = fine_rk4(model, 0.4, 2e-3)
    y2 = fine_rk4(model, 0.4, 1e-3)
    y4 = fine_rk4(model, 0.4, 5e-4)
    e1, e2 = np.max(np.abs(y1[-1] - y4[-1])), np.max(np.abs(y2[-1] - y4[-1]))
    order = np.log2(e1 / e2 - 1.0)    # e_h ~ c h^q against h/4: e1 / e2 = 2^q + 1
    assert 3.5 < order < 4.5


def test_zero_and_sub_segment_delays_match_fine_rk4():
    """Delay 0 (current state) and 0.003 (shorter than any natural segment) on a 3-agent
    network, with a jump at the first arrival (chi0 != 0); plus a long delay 0.05."""
    edges = [[0, 1, 1.0], [1, 2, 0.8], [2, 0, 1.2], [1, 0, 0.5]]
    model = target_copies_model(3, edges, [0.0, 0.003, 0.05], seed=4,
                                chi0=np.random.default_rng(5).uniform(-1, 1, (3, 3)))
    h, T = 2.5e-4, 0.6
    y_rk = fine_rk4(model, T, h)
    t = np.arange(len(y_rk)) * h
    y = simulate_reference_continuous(model, T, t)
    err = np.max(np.abs(y - y_rk))
    assert err < 1e-9
    # the test is sensitive: treating the short delay as zero is off by far more
    model0 = dict(model, delays=[0.0, 0.0, 0.05])
    y0 = simulate_reference_continuous(model0, T, t)
    assert np.max(np.abs(y0 - y_rk)) > 1e3 * err


def test_paper_case2_matches_fine_rk4_short_horizon():
    """Ring 4->0->1->2->3->4, delays 0.1..0.5: history of several delays and their sums."""
    model = target_copies_model(5, CASE2_EDGES, [0.1, 0.2, 0.3, 0.4, 0.5], seed=0)
    h, T = 1e-3, 2.0
    y_rk = fine_rk4(model, T, h)
    idx = np.arange(0, len(y_rk), 50)
    y = simulate_reference_continuous(model, T, idx * h)
    assert np.max(np.abs(y - y_rk[idx])) < 1e-9


@pytest.mark.slow
def test_paper_case2_runtime_and_convergence():
    """N = 5, T = 100 (runtime printed, not asserted). The design (rho = 1, eps = 0.1) has
    delay margin 0.92 > 0.5 (docs/math.md section 6), so the ring must synchronize."""
    model = target_copies_model(5, CASE2_EDGES, [0.1, 0.2, 0.3, 0.4, 0.5], seed=0)
    t = np.linspace(0.0, 100.0, 1001)
    t0 = time.perf_counter()
    y = simulate_reference_continuous(model, 100.0, t)
    dt = time.perf_counter() - t0
    e = sync_error(y)
    print(f"\nreference continuous, paper Case 2 (N=5, T=100): {dt:.2f} s; "
          f"sync error {e[0]:.3g} -> {e[-1]:.3g}")
    assert y.shape == (1001, 5, 1)
    assert e[-1] < 1e-6 * e[0]


def test_continuous_input_checks():
    model = target_copies_model(2, [[0, 1, 1.0]], [0.0, 0.1])
    with pytest.raises(ValueError):
        simulate_reference_continuous(model, 1.0, [0.0, 2.0])
    with pytest.raises(ValueError):
        simulate_reference_continuous(dict(model, edges=[[1, 1, 1.0]]), 1.0, [0.0])
    with pytest.raises(ValueError):
        simulate_reference_discrete(model, 3)
    y = simulate_reference_continuous(model, 0.0, [0.0])
    assert np.allclose(y[0, :, 0], [a["x0"][0] for a in model["agents"]])


# ---------------------------------------------------------------------------------------
# discrete network
# ---------------------------------------------------------------------------------------


def lifted_recursion(model, T):
    """Z = [z; v(t-1); ...; v(t-D)] with z of big_system, Z(t+1) = Phi Z(t)."""
    M, G, Cy, S, Kb, z0 = big_system(model, discrete=True)
    tau = np.array(model["delays"]).astype(int)
    N, m = len(tau), Kb.shape[0] // len(tau)
    D = max(int(tau.max()), 1)
    nz, nv = M.shape[0], N * m
    V = -Kb @ S                                          # v(t) = V z(t)
    sel = [np.kron(np.diag((tau == k).astype(float)), np.eye(m)) for k in range(D + 1)]
    # w(t) = sel_0 v(t) + sum_k sel_k v(t - k)  (delay line starts at 0: no input yet)
    Wz = sel[0] @ V
    Phi = np.zeros((nz + D * nv, nz + D * nv))
    Phi[:nz, :nz] = M + G @ Wz
    for k in range(1, D + 1):
        Phi[:nz, nz + (k - 1) * nv: nz + k * nv] = G @ sel[k]
    Phi[nz:nz + nv, :nz] = V
    for k in range(2, D + 1):
        Phi[nz + (k - 1) * nv: nz + k * nv, nz + (k - 2) * nv: nz + (k - 1) * nv] = np.eye(nv)
    Zt = np.concatenate([z0, np.zeros(D * nv)])
    ys = []
    for _ in range(T + 1):
        ys.append(Cy @ Zt[:nz])
        Zt = Phi @ Zt
    return np.array(ys).reshape(T + 1, N, -1)


def random_discrete_model(seed, delays):
    rng = np.random.default_rng(seed)
    n, m, p = 4, 2, 2
    A = rng.normal(size=(n, n)) / np.sqrt(n)
    B, C = rng.normal(size=(n, m)), rng.normal(size=(p, n))
    F, K = 0.3 * rng.normal(size=(n, p)), 0.3 * rng.normal(size=(m, n))
    agents, x0s = [], []
    for n_i in (2, 3, 5, 4)[:len(delays)]:
        agents.append((0.8 * rng.normal(size=(n_i, n_i)) / np.sqrt(n_i),
                       rng.normal(size=(n_i, m)), rng.normal(size=(p, n_i))))
        x0s.append(rng.uniform(-1, 1, n_i))
    N = len(delays)
    edges = [[j, i, float(rng.uniform(0.5, 1.5))] for i in range(N) for j in range(N)
             if i != j and rng.random() < 0.6]
    return make_model("discrete", agents, x0s, (A, B, C, F, K), edges, delays,
                      xhat0=rng.uniform(-1, 1, (N, n)), chi0=rng.uniform(-1, 1, (N, n)))


@pytest.mark.parametrize("seed,delays", [(0, [0, 1, 2, 3]), (1, [3, 0, 2, 1]),
                                         (2, [2, 2, 0, 3]), (3, [0, 0, 0, 0])])
def test_discrete_matches_lifted_recursion(seed, delays):
    model = random_discrete_model(seed, delays)
    T = 40
    y = simulate_reference_discrete(model, T)
    y_lift = lifted_recursion(model, T)
    assert y.shape == (T + 1, len(delays), 2)
    scale = max(1.0, np.max(np.abs(y_lift)))
    assert np.max(np.abs(y - y_lift)) < 1e-12 * scale


def test_discrete_delay_is_felt():
    """Changing one delay by one step changes the outputs from exactly step 1 + tau on:
    the input of that agent (delay tau) first arrives at t = tau and shows in y at
    tau + 1 (strictly proper agents, y = C x)."""
    model = random_discrete_model(11, [1, 2, 0])
    y_a = simulate_reference_discrete(model, 10)
    y_b = simulate_reference_discrete(dict(model, delays=[1, 3, 0]), 10)
    diff = np.max(np.abs(y_a - y_b), axis=(1, 2))
    assert np.all(diff[:3] == 0.0) and diff[3] > 0


def test_discrete_input_checks():
    model = random_discrete_model(0, [0, 1])
    with pytest.raises(ValueError):
        simulate_reference_discrete(dict(model, delays=[0, 1.5]), 5)
    assert simulate_reference_discrete(dict(model, delays=[0.0, 1.0]), 5).shape == (6, 2, 2)


# ---------------------------------------------------------------------------------------
# sync error
# ---------------------------------------------------------------------------------------


def test_sync_error_by_hand():
    y = np.array([[[0.0, 1.0], [2.0, -1.0], [1.0, 0.5]],      # pairs: max |.|_inf = 2
                  [[1.0, 1.0], [1.0, 1.0], [1.0, 1.0]]])
    brute = [max(np.max(np.abs(yk[i] - yk[j])) for i in range(3) for j in range(3))
             for yk in y]
    assert np.allclose(sync_error(y), brute)
    assert np.allclose(sync_error(y), [2.0, 0.0])
