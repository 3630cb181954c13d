"""Tests of jaxsync.design.certificate against independent references.

Every check compares with something computed another way: closed forms (pi/(2k), the
discrete scalar boundary, Lambert W), a dense frequency sweep of det(j w I - A + z K),
direct roots of characteristic polynomials, or simulation of the delayed system.
"""

import functools
import warnings
import math

import numpy as np
import pytest
import scipy.linalg as sla
from scipy.special import lambertw

from jaxsync.design.certificate import (
    Certificate,
    certify,
    decay_rate_continuous,
    decay_rate_discrete,
    delay_margin_continuous,
    delay_margin_discrete,
    lifted_matrix,
    omega_max,
    rightmost_root_continuous,
    spectral_radius_discrete,
)

from sweep import sweep_margin

# Paper's target (docs/math.md section 6).
A_PAPER = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
B_PAPER = np.array([[0.0], [0.0], [1.0]])

MARGIN_TABLE = {  # docs/math.md section 6, rho -> margins for eps in MARGIN_EPS
    0.6: [0.6435, 0.8186, 1.0016, 1.1945, 1.3319, 1.4888],
    1.0: [0.5333, 0.7218, 0.9219, 1.1355, 1.2908, 1.4731],
    2.0: [0.3372, 0.4982, 0.7051, 0.9686, 1.1786, 1.4327],
}
MARGIN_EPS = [1.0, 0.3, 0.1, 0.03, 0.01, 0.001]

DECAY_TABLE = {  # docs/math.md section 6, worst case over tau in [0, 0.6]
    0.6: [-0.063, -0.143, -0.112, -0.069, -0.042],
    1.0: [+0.158, -0.204, -0.241, -0.134, -0.075],
    2.0: [+0.791, +0.253, -0.214, -0.283, -0.170],
    4.0: [+1.570, +0.978, +0.425, -0.169, -0.302],
}
DECAY_EPS = [1.0, 0.3, 0.1, 0.03, 0.01]


def paper_loop(rho, eps):
    """K = rho B B^T P_eps with P_eps from arespecial-con (scipy directly, not protocol.py)."""
    P = sla.solve_continuous_are(A_PAPER, B_PAPER, eps * np.eye(3), np.eye(1))
    return rho * B_PAPER @ B_PAPER.T @ P


# ---------------------------------------------------------------------------------------
# independent references
# ---------------------------------------------------------------------------------------




def simulate_dde_log_growth(A, K, tau, n_delays, M=32, seed=0, dims=None):
    """RK4 for x' = A x - K x(t - tau), batched over systems (A: (S,n,n), K, tau: (S,)).
    ``dims`` (S,): system s lives in the first dims[s] coordinates (A and K zero beyond,
    where its history and state are zero too), so systems of several sizes run together.

    Step h = tau / M so the delayed arguments t - tau, t - tau + h/2, t - tau + h are
    the grid points and midpoints of a previous step (method of steps); midpoints are
    stored from cubic Hermite interpolation (x and x' at both ends), which is 4th order.
    History x(t) = x0 (random) for t <= 0.  Runs n_delays * M steps; the state is
    renormalised every delay so nothing overflows.  Returns log(max |x| over the last
    delay window) - log(max |x| over the first delay window), per system.
    """
    rng = np.random.default_rng(seed)
    S, n = A.shape[0], A.shape[1]
    h = (tau / M)[:, None]
    x0 = rng.standard_normal((S, n))
    if dims is not None:
        x0[np.arange(n)[None, :] >= np.asarray(dims)[:, None]] = 0.0
    grid = np.repeat(x0[None], M + 1, axis=0)  # ring buffer of x on the last M+1 grid points
    mids = np.repeat(x0[None], M, axis=0)      # ring buffer of the last M midpoints
    At, Kt = np.transpose(A, (0, 2, 1)), np.transpose(K, (0, 2, 1))
    logscale = np.zeros(S)
    first = None
    env = np.zeros(S)

    def f(x, d):  # batched A x - K d
        return np.matmul(x[:, None, :], At)[:, 0] - np.matmul(d[:, None, :], Kt)[:, 0]

    x = x0.copy()
    k1 = f(x, grid[1])
    for k in range(n_delays * M):
        # grid point j lives in slot j mod (M+1), the midpoint of [j, j+1] in slot j mod M;
        # delayed points: j = k - M (slot k+1), k - M + 1 (slot k+2), midpoint k - M (slot k)
        d1 = grid[(k + 2) % (M + 1)]
        dm = mids[k % M]
        k2 = f(x + 0.5 * h * k1, dm)
        k3 = f(x + 0.5 * h * k2, dm)
        k4 = f(x + h * k3, d1)
        xn = x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        fn = f(xn, d1)           # x' at t_{k+1}: the Hermite midpoint's and the next k1
        mids[k % M] = 0.5 * (x + xn) + h / 8.0 * (k1 - fn)
        grid[(k + 1) % (M + 1)] = xn  # replaces x(t_k - tau), no longer needed
        x, k1 = xn, fn
        env = np.maximum(env, np.linalg.norm(xn, axis=1))
        if (k + 1) % M == 0:  # one delay window done
            logenv = np.log(env) + logscale
            if first is None:
                first = np.maximum(logenv, np.log(np.linalg.norm(x0, axis=1)))
            scale = np.max(np.linalg.norm(grid, axis=2), axis=0)
            grid /= scale[None, :, None]
            mids /= scale[None, :, None]
            x = x / scale[:, None]
            k1 = k1 / scale[:, None]
            logscale += np.log(scale)
            env = np.zeros(S)
    return logenv - first


@functools.lru_cache(maxsize=None)
def random_continuous_systems(count, seed, margin=None):
    """Random (A, K, margin), n in 2..4, A - K Hurwitz (max Re < -0.05), with a finite
    margin; K has full rank (a random normal matrix plus a positive shift). ``margin``
    (A, K) -> tau: the frequency sweep by default (the reference the Chen-Gu-Nett margin
    is checked against), or another method where only the selection matters."""
    if margin is None:
        margin = lambda A, K: sweep_margin(A, np.eye(A.shape[0]), K)  # noqa: E731
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < count:
        n = int(rng.integers(2, 5))
        A = rng.standard_normal((n, n))
        K = rng.standard_normal((n, n)) + rng.uniform(0.0, 2.0) * np.eye(n)
        if np.max(np.linalg.eigvals(A - K).real) >= -0.05:
            continue
        ref = margin(A, K)
        if math.isfinite(ref):
            out.append((A, K, ref))
    return tuple(out)


# ---------------------------------------------------------------------------------------
# omega_max
# ---------------------------------------------------------------------------------------


def test_the_margins_pencil_is_assembled_and_solved_as_with_numpy_and_scipy():
    """The Chen-Gu-Nett pencil's pieces give the bits of the general-purpose calls they
    stand for, on 200 random (A0, A1) of sizes 1 to 4: _kron those of np.kron, and
    _homogeneous_eigvals those of scipy.linalg.eig(L, R, right=False,
    homogeneous_eigvals=True)."""
    from jaxsync.design.certificate.continuous import _homogeneous_eigvals, _kron
    rng = np.random.default_rng(8)
    for k in range(200):
        n = int(rng.integers(1, 5))
        A0, A1 = rng.standard_normal((2, n, n))
        I = np.eye(n)
        assert np.array_equal(_kron(A1, I), np.kron(A1, I))
        assert np.array_equal(_kron(I, A0), np.kron(I, A0))
        N2 = n * n
        Z, II = np.zeros((N2, N2)), np.eye(N2)
        L = np.block([[Z, II], [-np.kron(I, A1), -(np.kron(A0, I) + np.kron(I, A0))]])
        R = np.block([[II, Z], [Z, np.kron(A1, I)]])
        want = sla.eig(L, R, right=False, homogeneous_eigvals=True)
        alpha, beta = _homogeneous_eigvals(L, R)
        assert beta.dtype == want[1].dtype == complex
        assert np.array_equal(alpha, want[0]) and np.array_equal(beta, want[1]), k


def test_omega_max_continuous():
    assert omega_max(A_PAPER, "continuous") == pytest.approx(1.0, abs=1e-12)
    assert omega_max(-np.eye(3) + np.diag([1.0, 1.0], 1), "continuous") == 0.0
    # Jordan block of size 2 at +-2j together with a stable mode, in a random basis
    J = np.zeros((5, 5))
    J[:2, :2] = [[0, 2], [-2, 0]]
    J[2:4, 2:4] = [[0, 2], [-2, 0]]
    J[:2, 2:4] = np.eye(2)
    J[4, 4] = -0.5
    T = np.random.default_rng(3).standard_normal((5, 5))
    assert omega_max(T @ J @ np.linalg.inv(T), "continuous") == pytest.approx(2.0, abs=1e-7)
    # integrator chain: eigenvalue 0 only
    assert omega_max(np.diag([1.0, 1.0], 1), "continuous") == 0.0


def test_omega_max_discrete():
    th = [0.3, 1.1]
    R = sla.block_diag(*[[[math.cos(t), -math.sin(t)], [math.sin(t), math.cos(t)]]
                         for t in th])
    Q = np.linalg.qr(np.random.default_rng(4).standard_normal((4, 4)))[0]
    assert omega_max(Q @ R @ Q.T, "discrete") == pytest.approx(1.1, abs=1e-12)
    assert omega_max(0.9 * R, "discrete") == 0.0
    assert omega_max(np.diag([-1.0, 0.5]), "discrete") == pytest.approx(math.pi, abs=1e-12)
    assert omega_max(np.diag([1.0, 0.5]), "discrete") == 0.0


# ---------------------------------------------------------------------------------------
# continuous delay margin
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("k", [0.1, 0.5, 1.0, 3.0, 20.0])
def test_scalar_margin_closed_form(k):
    """x' = -k x(t - tau): roots cross at s = j k when tau = pi / (2 k)."""
    assert delay_margin_continuous(np.zeros((1, 1)), np.array([[k]])) == pytest.approx(
        math.pi / (2 * k), rel=1e-12)


@pytest.mark.parametrize("a,k", [(0.5, 1.0), (-0.5, 1.0), (-1.0, 3.0), (0.9, 1.0)])
def test_scalar_margin_with_drift(a, k):
    """x' = a x - k x(t - tau), k > |a|: w = sqrt(k^2 - a^2), tau* = arccos(a / k) / w."""
    expect = math.acos(a / k) / math.sqrt(k * k - a * a)
    assert delay_margin_continuous(np.array([[a]]), np.array([[k]])) == pytest.approx(
        expect, rel=1e-12)


def test_scalar_margin_special_cases():
    # |k| < -a: delay-independent stability
    assert delay_margin_continuous(np.array([[-2.0]]), np.array([[1.0]])) == math.inf
    assert delay_margin_continuous(np.array([[-2.0]]), np.array([[-1.5]])) == math.inf
    # a - k >= 0: unstable without delay
    assert delay_margin_continuous(np.array([[1.0]]), np.array([[0.5]])) == 0.0
    assert delay_margin_continuous(np.array([[0.0]]), np.array([[0.0]])) == 0.0


def test_margin_table_paper_target():
    """docs/math.md section 6 margin table, every entry to 1e-4."""
    for rho, row in MARGIN_TABLE.items():
        for eps, ref in zip(MARGIN_EPS, row):
            got = delay_margin_continuous(A_PAPER, paper_loop(rho, eps))
            assert got == pytest.approx(ref, abs=1e-4), (rho, eps)
    # and the margin tends to pi / (2 omega_max) from below as eps -> 0
    m = delay_margin_continuous(A_PAPER, paper_loop(1.0, 1e-7))
    assert 1.5 < m < math.pi / 2


@pytest.mark.slow
def test_margin_matches_frequency_sweep_random():
    """60 random systems (n = 2..4, A - K Hurwitz, finite margin): Chen-Gu-Nett margin ==
    dense frequency sweep to 1e-4; also 20 more draws including delay-independent ones."""
    systems = random_continuous_systems(60, seed=11)
    for A, K, ref in systems:
        assert delay_margin_continuous(A, K) == pytest.approx(ref, abs=1e-4)
    rng = np.random.default_rng(12)
    n_inf = 0
    for _ in range(20):
        n = int(rng.integers(2, 4))
        A = -3.0 * np.eye(n) + 0.5 * rng.standard_normal((n, n))
        K = 0.8 * rng.standard_normal((n, n))
        if np.max(np.linalg.eigvals(A - K).real) >= 0:
            continue
        ref = sweep_margin(A, np.eye(n), K)
        got = delay_margin_continuous(A, K)
        n_inf += ref == math.inf
        assert got == ref or got == pytest.approx(ref, abs=1e-4)
    assert n_inf >= 3  # the delay-independent case is exercised


@pytest.mark.slow
def test_margin_matches_simulation_random():
    """Simulation (RK4, step tau/32, method of steps) of the random systems: growth of
    the envelope over the run is < -3 (decays by > e^3) at 0.98 of the margin and > +3 at
    1.05 of it.  Subset: systems whose rightmost roots at those delays allow a decision
    within 1000 delays (horizon 10 / |Re s|); 42 of the 60 (at least 35 required). The
    systems are those of the sweep test, drawn with the Chen-Gu-Nett margin in place of
    the sweep (the two agree on them, and the simulation is the check here)."""
    systems = random_continuous_systems(60, seed=11, margin=delay_margin_continuous)
    chosen = []
    for A, K, m in systems:
        r_lo = rightmost_root_continuous(A, -K, 0.98 * m).real
        r_hi = rightmost_root_continuous(A, -K, 1.05 * m).real
        assert r_lo < 0 < r_hi
        n_del = 10.0 / (min(-r_lo, r_hi) * m)
        if n_del <= 1000:
            chosen.append((A, K, m, n_del))
    assert len(chosen) >= 35
    # every size in one batch, padded with zeros to the largest
    nmax = max(c[0].shape[0] for c in chosen)

    def pad(M):
        P = np.zeros((nmax, nmax))
        P[:M.shape[0], :M.shape[1]] = M
        return P

    n_del = int(math.ceil(max(c[3] for c in chosen)))
    AA = np.stack([pad(c[0]) for c in chosen] * 2)
    KK = np.stack([pad(c[1]) for c in chosen] * 2)
    taus = np.array([0.98 * c[2] for c in chosen] + [1.05 * c[2] for c in chosen])
    dims = [c[0].shape[0] for c in chosen] * 2
    growth = simulate_dde_log_growth(AA, KK, taus, n_del, dims=dims)
    S = len(chosen)
    assert np.all(growth[:S] < -3.0), growth[:S]
    assert np.all(growth[S:] > 3.0), growth[S:]


# ---------------------------------------------------------------------------------------
# discrete delay margin
# ---------------------------------------------------------------------------------------


def k_boundary(tau):
    """x(t+1) = x(t) - k x(t - tau) is stable iff 0 < k < 2 sin(pi / (2 (2 tau + 1)))."""
    return 2.0 * math.sin(math.pi / (2.0 * (2 * tau + 1)))


@pytest.mark.parametrize("tau", range(0, 9))
def test_discrete_scalar_boundary_formula_by_roots(tau):
    """Check the closed form itself on the roots of z^{tau+1} - z^tau + k = 0."""
    kb = k_boundary(tau)
    for k, stable in ((kb * (1 - 1e-6), True), (kb * (1 + 1e-6), False), (0.5 * kb, True)):
        coeffs = np.zeros(tau + 2)
        coeffs[0], coeffs[1], coeffs[-1] = 1.0, -1.0, k
        if tau == 0:
            coeffs = np.array([1.0, -1.0 + k])
        r = np.max(np.abs(np.roots(coeffs)))
        assert (r < 1.0) == stable, (tau, k, r)
        assert spectral_radius_discrete(np.eye(1), np.array([[k]]), tau) == pytest.approx(
            r, abs=1e-9)


def test_discrete_scalar_margin_closed_form():
    """margin(k) = largest tau with k < k_boundary(tau) (k_boundary is decreasing)."""
    for tau in range(0, 12):
        k = math.sqrt(k_boundary(tau) * k_boundary(tau + 1))  # strictly between
        assert delay_margin_discrete(np.eye(1), np.array([[k]]), 40) == tau
    assert delay_margin_discrete(np.eye(1), np.array([[2.5]]), 5) == -1
    # a tiny gain is stable for every delay up to the limit: the limit is returned
    assert delay_margin_discrete(np.eye(1), np.array([[1e-3]]), 7) == 7


def test_discrete_margin_matches_simulation_random():
    """Random x(t+1) = A x(t) - K x(t - tau) (A a slow rotation times [0.97, 1], K = c A S,
    S > 0): direct recursion from a random history decays (by e^-6) for every tau in
    0..tau_max and grows (by e^6) at tau_max + 1.  Subset: systems with spectral radius
    <= 0.995 up to tau_max and >= 1.005 at tau_max + 1, so that 6 / |log r| steps decide."""
    rng = np.random.default_rng(21)
    checked = 0
    while checked < 25:
        n = int(rng.integers(2, 5))
        W = rng.standard_normal((n, n))
        A = sla.expm(rng.uniform(0.02, 0.3) * (W - W.T)) * rng.uniform(0.97, 1.0)
        V = np.linalg.qr(rng.standard_normal((n, n)))[0]
        K = math.exp(rng.uniform(math.log(0.03), math.log(1.5))) * A @ V @ np.diag(
            rng.uniform(0.3, 1.0, n)) @ V.T
        m = delay_margin_discrete(A, K, 30)
        if not 0 <= m < 12:
            continue
        radii = [spectral_radius_discrete(A, K, t) for t in range(m + 2)]
        if max(radii[:-1]) > 0.995 or radii[-1] < 1.005:
            continue
        checked += 1
        for tau in range(m + 2):
            r = radii[tau]
            steps = int(6.0 / abs(math.log(r))) + 60 * (tau + 1)
            hist = [rng.standard_normal(n) for _ in range(tau + 1)]  # x(-tau)..x(0)
            x0 = np.max(np.abs(hist))
            for _ in range(steps):
                hist.append(A @ hist[-1] - K @ hist[-1 - tau])
                hist.pop(0)
            growth = math.log(max(np.max(np.abs(h)) for h in hist) / x0)
            if tau <= m:
                assert growth < -3.0, (tau, m, growth)
            else:
                assert growth > 3.0, (tau, m, growth)


def test_lifted_spectral_radius_matches_determinant_roots():
    """For 2 x 2 (A, K) the roots of det(z^{tau+1} I - z^tau A + K) = 0, expanded as a
    polynomial determinant, have the same largest modulus as the lifted matrix."""
    rng = np.random.default_rng(5)
    P = np.polynomial.polynomial
    for _ in range(10):
        A = rng.standard_normal((2, 2))
        K = 0.5 * rng.standard_normal((2, 2))
        for tau in range(0, 5):
            ent = [[None, None], [None, None]]
            for i in range(2):
                for j in range(2):
                    c = np.zeros(tau + 2)  # ascending powers of z
                    c[tau + 1] += float(i == j)
                    c[tau] -= A[i, j]
                    c[0] += K[i, j]
                    ent[i][j] = c
            det = P.polysub(P.polymul(ent[0][0], ent[1][1]), P.polymul(ent[0][1], ent[1][0]))
            r = np.max(np.abs(P.polyroots(det)))
            assert spectral_radius_discrete(A, K, tau) == pytest.approx(r, rel=1e-8)
            L = lifted_matrix(A, K, tau)
            assert L.shape == (2 * (tau + 1),) * 2
            assert np.max(np.abs(np.linalg.eigvals(L))) == pytest.approx(r, rel=1e-8)
        assert decay_rate_discrete(A, K, 4) == pytest.approx(
            max(spectral_radius_discrete(A, K, t) for t in range(5)), rel=1e-15)


# ---------------------------------------------------------------------------------------
# rightmost root and continuous decay rate
# ---------------------------------------------------------------------------------------


def test_spectral_radius_low_rank_loop_matches_full_lifting():
    """Rank-1 loop K = b k^T (as in the protocol): the spectral radius equals that of the
    full n (tau + 1) lifted matrix, for delays up to 12."""
    rng = np.random.default_rng(6)
    for _ in range(5):
        n = 4
        W = rng.standard_normal((n, n))
        A = sla.expm(0.2 * (W - W.T))
        K = 0.3 * np.outer(rng.standard_normal(n), rng.standard_normal(n))
        for tau in (0, 1, 5, 12):
            full = np.max(np.abs(np.linalg.eigvals(lifted_matrix(A, K, tau))))
            assert spectral_radius_discrete(A, K, tau) == pytest.approx(full, rel=1e-9)


def test_rightmost_root_lambert_w():
    """s + e^{-s} = 0, i.e. s e^s = -1: roots W_k(-1); the principal branch is rightmost."""
    branches = [complex(lambertw(-1.0, k)) for k in range(-4, 5)]
    exact = max(branches, key=lambda s: (s.real, s.imag))  # W_0 and W_-1 are a conjugate pair
    assert exact == pytest.approx(complex(lambertw(-1.0, 0)), abs=1e-14)
    got = rightmost_root_continuous(np.zeros((1, 1)), -np.ones((1, 1)), 1.0)
    assert abs(got - exact) < 1e-6
    assert abs(got - (-0.3181315 + 1.3372357j)) < 1e-6
    # without Newton refinement the collocation alone is already accurate
    got0 = rightmost_root_continuous(np.zeros((1, 1)), -np.ones((1, 1)), 1.0, refine=False)
    assert abs(got0 - exact) < 1e-6


def test_rightmost_root_decoupled_lambert_w():
    """x' = T diag(a) T^{-1} x + T diag(b) T^{-1} x(t - tau): scalar modes
    s = a + W_k(b tau e^{-a tau}) / tau; the rightmost over all modes and branches."""
    rng = np.random.default_rng(8)
    for _ in range(5):
        a = rng.uniform(-1.0, 0.5, 3)
        b = rng.uniform(-2.0, 1.0, 3)
        tau = rng.uniform(0.2, 3.0)
        T = rng.standard_normal((3, 3))
        Ti = np.linalg.inv(T)
        roots = [a[i] + complex(lambertw(b[i] * tau * math.exp(-a[i] * tau), k)) / tau
                 for i in range(3) for k in range(-3, 4)]
        exact = max(roots, key=lambda s: s.real)
        got = rightmost_root_continuous(T @ np.diag(a) @ Ti, T @ np.diag(b) @ Ti, tau)
        assert got.real == pytest.approx(exact.real, abs=1e-8)
        assert abs(got.imag) == pytest.approx(abs(exact.imag), abs=1e-8)


def test_rightmost_root_oscillatory_lambert_w():
    """x' = T R T^{-1} x + b x(t - tau), R = [[al, w], [-w, al]]: complex modes a = al +- j w,
    roots s = a + W_k(b tau e^{-a tau}) / tau; frequencies up to w tau = 40 need the
    default collocation size to grow with tau."""
    rng = np.random.default_rng(10)
    for _ in range(12):
        w, al, b = rng.uniform(1.0, 8.0), rng.uniform(-1.0, 0.5), rng.uniform(-3.0, 2.0)
        tau = rng.uniform(0.5, 40.0 / w)
        a = complex(al, w)
        roots = [a + complex(lambertw(b * tau * np.exp(-a * tau), k)) / tau
                 for k in range(-40, 41)]
        exact = max(roots, key=lambda s: s.real)
        T = rng.standard_normal((2, 2))
        A = T @ np.array([[al, w], [-w, al]]) @ np.linalg.inv(T)
        got = rightmost_root_continuous(A, b * np.eye(2), tau)
        assert got.real == pytest.approx(exact.real, abs=1e-8), (w, tau)
        assert got.imag == pytest.approx(abs(exact.imag), abs=1e-8)


def test_rightmost_root_zero_delay_and_collocation_size():
    rng = np.random.default_rng(9)
    A = rng.standard_normal((4, 4))
    A1 = rng.standard_normal((4, 4))
    lam = np.linalg.eigvals(A + A1)
    assert rightmost_root_continuous(A, A1, 0.0).real == pytest.approx(lam.real.max(),
                                                                       abs=1e-12)
    # collocation on 12 and on 48 nodes agree (spectral convergence), and Newton keeps it
    s12 = rightmost_root_continuous(A, A1, 0.7, n_cheb=12, refine=False)
    s48 = rightmost_root_continuous(A, A1, 0.7, n_cheb=48, refine=False)
    assert abs(s12 - s48) < 1e-8
    # the root satisfies the characteristic equation
    s = rightmost_root_continuous(A, A1, 0.7)
    M = s * np.eye(4) - A - A1 * np.exp(-0.7 * s)
    assert np.linalg.svd(M, compute_uv=False)[-1] < 1e-10 * np.linalg.norm(M, 2)


def test_decay_table_paper_target():
    """docs/math.md section 6 worst-case rightmost real part over [0, 0.6], to 1e-3.

    Erratum: entry (rho 4, eps 1) is +1.570 in docs/math.md but the worst case is 1.5712,
    attained at tau = 0.532 between grid points; docs/math.md's value is the maximum over
    the grid tau = 0, 0.05, ..., 0.6 (1.5704).  Both facts are asserted for that entry.
    """
    for rho, row in DECAY_TABLE.items():
        for eps, ref in zip(DECAY_EPS, row):
            K = paper_loop(rho, eps)
            got = decay_rate_continuous(A_PAPER, K, 0.6)
            if (rho, eps) != (4.0, 1.0):
                assert got == pytest.approx(ref, abs=1e-3), (rho, eps)
                continue
            coarse = max(rightmost_root_continuous(A_PAPER, -K, t).real
                         for t in np.linspace(0.0, 0.6, 13))
            assert coarse == pytest.approx(ref, abs=1e-3)
            dense = [rightmost_root_continuous(A_PAPER, -K, t).real
                     for t in np.linspace(0.5, 0.56, 601)]
            assert got == pytest.approx(max(dense), abs=1e-6)
            assert got == pytest.approx(1.5712, abs=1e-4)


def test_decay_rate_is_max_over_delays():
    """The refined worst case is >= a dense independent grid maximum (401 delays) and
    exceeds it by at most what the grid spacing allows; signs agree with the margin."""
    K = paper_loop(2.0, 0.1)  # margin 0.7051: stable on [0, 0.6], unstable on [0, 0.8]
    for tau_bar in (0.6, 0.8):
        grid = max(rightmost_root_continuous(A_PAPER, -K, t).real
                   for t in np.linspace(0, tau_bar, 401))
        got = decay_rate_continuous(A_PAPER, K, tau_bar)
        assert grid - 1e-12 <= got <= grid + 1e-4
    assert decay_rate_continuous(A_PAPER, K, 0.6) < 0 < decay_rate_continuous(A_PAPER, K, 0.8)


# ---------------------------------------------------------------------------------------
# certify
# ---------------------------------------------------------------------------------------


def test_certify_continuous():
    K = paper_loop(2.0, 0.1)
    c = certify(A_PAPER, K, 0.6, "continuous")
    assert isinstance(c, Certificate)
    assert c.certified and c.reasons == ()
    assert c.delay_margin == pytest.approx(0.7051, abs=1e-4)
    assert c.decay_rate == pytest.approx(-0.214, abs=1e-3)
    assert c.omega_max == pytest.approx(1.0)
    bad = certify(A_PAPER, K, 0.75, "continuous")
    assert not bad.certified
    assert any("delay margin" in r for r in bad.reasons)
    unstable = certify(A_PAPER, np.zeros((3, 3)), 0.1, "continuous")
    assert not unstable.certified and unstable.delay_margin == 0.0
    assert any("Hurwitz" in r for r in unstable.reasons)


def test_certify_discrete():
    k = math.sqrt(k_boundary(3) * k_boundary(4))  # stable for tau <= 3, unstable at 4
    c = certify(np.eye(1), np.array([[k]]), 3, "discrete")
    assert c.certified and c.delay_margin == 3 and not c.margin_is_lower_bound
    roots = np.roots([1.0, -1.0, 0, 0, k])  # tau = 3
    assert c.decay_rate == pytest.approx(max(
        max(np.abs(np.roots(np.r_[1.0, -1.0, np.zeros(t - 1), k]))) if t else abs(1 - k)
        for t in range(4)), rel=1e-9)
    assert c.decay_rate >= np.max(np.abs(roots)) - 1e-12
    bad = certify(np.eye(1), np.array([[k]]), 4, "discrete")
    assert not bad.certified and bad.delay_margin == 3
    assert any("delay margin" in r for r in bad.reasons)
    low = certify(np.eye(1), np.array([[1e-3]]), 2, "discrete")
    assert low.certified and low.margin_is_lower_bound and low.delay_margin == 14


@pytest.mark.parametrize("k", [0.7, 1.0, 3.0])
def test_certificate_refuses_tau_bar_at_the_margin_to_rounding(k):
    """x' = -k x(t - tau) has the exact margin pi / (2 k). A tau_bar 4.5e-16 or one ulp
    below it is not certified (the worst-case rate there is zero to rounding, and the
    network would oscillate for ever), with the certificate's resolution named; 1e-4 below
    it is, and the rate is the Lambert-W root s = W(-k tau) / tau at tau_bar, below
    -tolerance."""
    A, K = np.zeros((1, 1)), np.array([[k]])
    m = math.pi / (2 * k)
    for tb in (m - 4.5e-16, np.nextafter(m, 0.0), m * (1 - 1e-9)):
        c = certify(A, K, tb, "continuous")
        assert not c.certified, tb
        assert any("resolution" in r for r in c.reasons)
    tb = m * (1 - 1e-4)
    c = certify(A, K, tb, "continuous")
    assert c.certified
    expect = (lambertw(-k * tb, 0) / tb).real
    assert c.decay_rate == pytest.approx(expect, rel=1e-6)
    assert c.decay_rate < -c.rate_tolerance < 0


def test_discrete_certificate_refuses_a_root_on_the_circle():
    """x(t+1) = x(t) - k x(t - 3) with k on the stability boundary of delay 3 has a root on
    the unit circle: spectral radius 1 to rounding, not certified; k 1e-4 inside is."""
    kb = k_boundary(3)
    assert max(abs(np.roots([1.0, -1.0, 0, 0, kb]))) == pytest.approx(1.0, abs=1e-12)
    c = certify(np.eye(1), np.array([[kb]]), 3, "discrete")
    assert not c.certified
    inside = certify(np.eye(1), np.array([[kb * (1 - 1e-4)]]), 3, "discrete")
    assert inside.certified and inside.decay_rate < 1 - inside.rate_tolerance


def test_distinct_prints_enough_digits():
    """Two different numbers are printed differently; equal ones with 6 digits."""
    from jaxsync.design.report import distinct
    a = 0.4351823456789
    assert distinct(a, a) == ("0.435182", "0.435182")
    sa, sb = distinct(a + 1e-12, a)
    assert sa != sb and float(sa) > float(sb)
    sa, sb = distinct(a, np.nextafter(a, 1.0))
    assert sa != sb


# ---------------------------------------------------------------------------------------
# discrete certificate for long delays (argument principle) against closed forms and the
# lifted matrices
# ---------------------------------------------------------------------------------------


def _random_discrete_loop(rng, n):
    """A Schur-stable-at-zero-delay loop x(t+1) = A x(t) - K x(t - tau) with A on or near
    the unit circle (a rotation plus damping) and a small gain."""
    Q = np.linalg.qr(rng.standard_normal((n, n)))[0]
    A = Q * rng.uniform(0.97, 1.0)
    K = 0.02 * rng.standard_normal((n, n))
    return A, K


def test_discrete_margin_closed_form_at_long_delay():
    """x(t+1) = x(t) - k x(t - tau) is stable iff k < 2 sin(pi / (2 (2 tau + 1))): with k
    between the bounds of delays 300 and 301 the margin is exactly 300 (a limit below
    it returns the limit)."""
    k = math.sqrt(k_boundary(300) * k_boundary(301))
    assert delay_margin_discrete(np.eye(1), np.array([[k]]), 400) == 300
    assert delay_margin_discrete(np.eye(1), np.array([[k]]), 250) == 250


def test_roots_outside_counts_the_lifted_eigenvalues():
    """The argument-principle count of roots beyond a circle equals the count of lifted
    eigenvalues beyond it, on random 2 x 2 and 3 x 3 loops at delays 30 to 150 and radii
    around the spectral radius; it is undecided (None) only for a circle within 1e-3 of a
    root, and the stability test (which then solves the lifted matrix) always agrees."""
    from jaxsync.design.certificate.discrete import (_bivariate_det, _DiscreteLoop,
                                                     _roots_outside)
    rng = np.random.default_rng(3)
    checked = undecided = 0
    for n in (2, 3):
        for _ in range(3):
            A, K = _random_discrete_loop(rng, n)
            G = _bivariate_det(A, K)
            loop = _DiscreteLoop(A, K)
            for tau in (30, 80, 150):
                lam = np.abs(np.linalg.eigvals(lifted_matrix(A, K, tau)))
                rho = lam.max()
                for r in (0.9, 1.0, 1.05, rho * (1 - 1e-3), rho * (1 + 1e-3)):
                    got = _roots_outside(G, n, tau, r)
                    if got is None:
                        undecided += 1
                        assert np.min(np.abs(lam - r)) < 1e-3 * r
                    else:
                        assert got == int(np.sum(lam > r)), (n, tau, r)
                    assert loop.inside(tau, r) == (rho < r)
                    checked += 1
    assert checked == 90 and undecided <= 5


@pytest.mark.slow
def test_long_delay_radius_and_worst_case_bound_the_lifted_ones():
    """Beyond the eigenvalue sizes the spectral radius (delay 200) and the worst case over
    delays 0..tau_bar are upper bounds within a relative 2e-5 of the lifted matrices'
    values; the margin agrees with testing every lifted matrix."""
    rng = np.random.default_rng(4)
    for n, tau_bar in ((1, 150), (2, 80)):
        A, K = _random_discrete_loop(rng, n)
        exact = np.max(np.abs(np.linalg.eigvals(lifted_matrix(A, K, 200))))
        got = spectral_radius_discrete(A, K, 200)
        assert exact * (1 - 1e-12) <= got <= exact * (1 + 2e-5)
        radii = [np.max(np.abs(np.linalg.eigvals(lifted_matrix(A, K, t))))
                 for t in range(tau_bar + 1)]
        worst = decay_rate_discrete(A, K, tau_bar)
        assert max(radii) * (1 - 1e-12) <= worst <= max(radii) * (1 + 2e-5)
        stable = [r < 1 for r in radii]
        expect = (stable.index(False) - 1) if False in stable else tau_bar
        assert delay_margin_discrete(A, K, tau_bar) == expect


@pytest.mark.slow
def test_clustered_roots_of_a_low_gain_double_integrator():
    """A low-gain loop on a discrete double integrator has a pair of roots creeping to the
    unit circle as the delay grows (radii 1 - 1.8e-6 .. 1 - 1e-8 at delays 415 to 418):
    the margin is that of the lifted matrices exactly, and the radius at delay 230 is an
    upper bound within 2e-5 of the lifted one."""
    from jaxsync.design.protocol import feedback_gain, low_gain_riccati
    A = np.array([[1.0, 1.0], [0.0, 1.0]])
    B = np.array([[0.0], [1.0]])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        P = low_gain_riccati(A, B, 1e-10, "discrete")
    K = B @ feedback_gain(A, B, P, 0.1, "discrete")
    lifted = {t: np.max(np.abs(np.linalg.eigvals(lifted_matrix(A, K, t))))
              for t in (230, 417, 418, 419)}
    assert lifted[418] < 1.0 <= lifted[419] and lifted[417] < 1.0
    assert delay_margin_discrete(A, K, 425) == 418
    got = spectral_radius_discrete(A, K, 230)
    assert lifted[230] * (1 - 1e-12) <= got <= lifted[230] * (1 + 2e-5)


def _rotation_design(w, tau_bar, rho, eps):
    """The protocol for a discrete target rotating w rad a step (B, C: one chain) at the
    given (rho, eps), with its certificate; the loop matrix B Kv."""
    from jaxsync.design.protocol import design_protocol
    A = np.array([[math.cos(w), -math.sin(w)], [math.sin(w), math.cos(w)]])
    B = np.array([[0.0], [1.0]])
    d = design_protocol(A, B, np.array([[1.0, 0.0]]), "discrete", tau_bar, rho=rho, eps=eps)
    return A, B @ d.K, d


def _lifted_radius(A, K, tau):
    return float(np.max(np.abs(np.linalg.eigvals(lifted_matrix(A, K, tau)))))


@pytest.mark.slow
def test_long_delay_design_has_the_lifted_worst_case(monkeypatch):
    """A discrete design with tau_bar = 100 (a target rotating 0.012 rad a step, the low-gain
    corner rho = 1000, eps = 5.8e-12 where the automatic search ends): the eigenvalues of
    every lifted matrix, delays 0..100 and on to the margin, give the margin exactly, and
    the worst-case spectral radius and the radius of each delay are upper bounds within a
    relative 2e-5 of theirs. Checked twice: as shipped (liftings up to size 200 fall back
    to their eigenvalues) and with the argument principle alone beyond size 24, the path of
    longer delays, where an undecided test counted as a root outside and the bracket of
    the running maximum compounded to 6.8e-5 above the lifted value."""
    from jaxsync.design.certificate import discrete
    A, K, d = _rotation_design(0.012, 100, 1000.0, 5.8e-12)
    lifted = [_lifted_radius(A, K, t) for t in range(d.delay_margin + 2)]
    assert max(lifted[:d.delay_margin + 1]) < 1.0 <= lifted[d.delay_margin + 1]
    exact = max(lifted[:101])
    for eig_sizes in (False, True):
        if eig_sizes:
            for name in ("_EIG_RADIUS", "_EIG_FALLBACK"):
                monkeypatch.setattr(discrete, name, discrete._EIG_TEST)
        c = certify(A, K, 100, "discrete")
        assert c.certified and c.delay_margin == d.delay_margin
        assert exact * (1 - 1e-12) <= c.decay_rate <= exact * (1 + 2e-5), eig_sizes
        for tau in range(0, 101, 5):
            got = spectral_radius_discrete(A, K, tau)
            assert lifted[tau] * (1 - 1e-12) <= got <= lifted[tau] * (1 + 2e-5), tau


@pytest.mark.slow
def test_tau_bar_300_worst_case_is_the_lifted_one():
    """A long discrete delay (a target rotating 0.004 rad a step, tau_bar = 300, where the
    automatic search ends at rho = 1000, eps = 6.53e-13): of the lifted radii of every 30th
    delay and the last ten, which grow there, the largest is that of delay 300, and the
    worst-case spectral radius lies above it by at most a relative 2e-5 (it lay 1.0e-4
    above when an undecided test counted as a root outside)."""
    A, K, d = _rotation_design(0.004, 300, 1000.0, 6.53e-13)
    taus = list(range(0, 291, 30)) + list(range(291, 301))
    lifted = [_lifted_radius(A, K, t) for t in taus]
    assert np.all(np.diff(lifted[-11:]) > 0) and max(lifted) == lifted[-1]
    assert d.certified and d.delay_margin == 340
    assert lifted[-1] * (1 - 1e-12) <= d.decay_rate <= lifted[-1] * (1 + 2e-5)


def test_certify_accepts_the_tuners_boundary_point():
    """The tuner's largest certified eps (eps_max, bisected on certifies_discrete) on a
    discrete double integrator at tau_bar = 70 is certified by certify as well: the two use
    one predicate, although the reported worst-case rate is an upper bound."""
    from jaxsync.design import certified_set as cs
    A = np.array([[1.0, 1.0], [0.0, 1.0]])
    B = np.array([[0.0], [1.0]])
    em = cs.eps_max(A, B, 1.0, "discrete", 70, upper=1.0, lower=1e-12)
    assert em is not None
    K = B @ cs.gain(A, B, 1.0, em, "discrete")
    c = certify(A, K, 70, "discrete")
    assert c.certified and c.delay_margin >= 70
    assert cs.certified(A, B, 1.0, em, "discrete", 70)


def test_roots_of_many_delays_at_once_are_those_one_by_one():
    """The collocation of several delays at once (stacked eigenvalue calls, Newton on all
    of them) gives the bits of each delay alone, random loops of full and low rank."""
    from jaxsync.design.certificate.continuous import _DelayLoop
    rng = np.random.default_rng(7)
    for trial in range(40):
        n = int(rng.integers(1, 5))
        A = rng.standard_normal((n, n))
        A1 = (np.outer(rng.standard_normal(n), rng.standard_normal(n)) if trial % 3 == 0
              else rng.uniform(0.1, 2.0) * rng.standard_normal((n, n)))
        taus = [float(t) for t in np.linspace(0.0, rng.uniform(0.1, 3.0), 9)]
        together = _DelayLoop(A, A1).rightmost_many(taus)
        alone = [rightmost_root_continuous(A, A1, t) for t in taus]
        assert together == alone
