"""Exact delay certificate for the single-delay loop of the collaborative protocol.

MATH.md section 6: the network synchronizes for every graph with a directed spanning tree
and every delay vector in [0, tau_bar]^N iff the single-delay loop

    continuous:  x'(t)   = A x(t) - K x(t - tau),   tau in [0, tau_bar] (real),
    discrete:    x(t+1)  = A x(t) - K x(t - tau),   tau in {0, 1, ..., tau_bar} (integer),

is asymptotically stable for every admissible tau.  Here K is the n x n *loop* matrix:
K = rho B B^T P_eps (continuous, ``arespecial-con``) or K = rho B K_eps (discrete,
``arespecial-dis``), see :mod:`jaxsync.design.protocol`.

This module computes, with NumPy/SciPy only,

* ``omega_max`` (paper labels ``omega-max`` / ``omega-max-d``),
* the exact delay margin (Chen, Gu & Nett 1995 for continuous time; Schur tests of the
  lifted companion matrices for discrete time),
* the rightmost characteristic root of x' = A x + A1 x(t - tau) by Chebyshev collocation
  of the DDE's infinitesimal generator (Breda, Maset & Vermiglio), Newton-refined,
* the worst-case decay rate over all admissible delays, and
* :func:`certify`, which bundles all of it into a :class:`Certificate`.

All inputs are real float64 arrays; outputs are Python floats / ints.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

__all__ = [
    "Certificate",
    "certify",
    "decay_rate_continuous",
    "decay_rate_discrete",
    "delay_margin_continuous",
    "delay_margin_discrete",
    "lifted_matrix",
    "omega_max",
    "rightmost_root_continuous",
    "spectral_radius_discrete",
]

_TWO_PI = 2.0 * math.pi


def _as_square(M, name: str) -> np.ndarray:
    M = np.atleast_2d(np.asarray(M, dtype=float))
    if M.ndim != 2 or M.shape[0] != M.shape[1]:
        raise ValueError(f"{name} must be a square matrix, got shape {M.shape}")
    return M


def _check_time(time: str) -> str:
    if time not in ("continuous", "discrete"):
        raise ValueError(f"time must be 'continuous' or 'discrete', got {time!r}")
    return time


# ---------------------------------------------------------------------------------------
# omega_max
# ---------------------------------------------------------------------------------------


def omega_max(A, time: str, tol: float = 1e-6) -> float:
    """Largest frequency of a marginally stable eigenvalue of A (paper ``omega-max``/``-d``).

    continuous (``omega-max``):  omega_max = max{ omega >= 0 : det(j omega I - A) = 0 },
        and 0 if A is Hurwitz;
    discrete (``omega-max-d``):  omega_max = max{ omega in [0, pi] : det(e^{j omega} I - A) = 0 },
        and 0 if A is Schur.

    An eigenvalue counts as lying on the imaginary axis (unit circle) when
    |Re lambda| <= tol * max(1, ||A||_2)  (resp. | |lambda| - 1 | <= tol * max(1, ||A||_2)).
    The default tol = 1e-6 accommodates the ~eps^(1/k) error of computed eigenvalues of
    Jordan blocks of size k <= 3 (chains of integrators).  Eigenvalues strictly outside the
    closed left half plane (closed unit disc) are ignored here; the protocol design refuses
    such targets separately.
    """
    A = _as_square(A, "A")
    _check_time(time)
    lam = np.linalg.eigvals(A)
    scale = max(1.0, float(np.linalg.norm(A, 2)))
    if time == "continuous":
        on_axis = np.abs(lam.real) <= tol * scale
        freqs = np.abs(lam.imag[on_axis])
    else:
        on_circle = np.abs(np.abs(lam) - 1.0) <= tol * scale
        freqs = np.abs(np.angle(lam[on_circle]))
    return float(freqs.max()) if freqs.size else 0.0


# ---------------------------------------------------------------------------------------
# continuous-time delay margin (Chen, Gu & Nett 1995)
# ---------------------------------------------------------------------------------------


def _crossing_newton(A0, A1, w, tau, iters: int = 8):
    """Refine a crossing (w, tau) of det(j w I - A0 - A1 e^{-j w tau}) = 0 by Newton.

    With M(w, tau) = j w I - A0 - A1 e^{-j w tau} and f = det M, Jacobi's formula gives
    f_w / f = tr(M^{-1} M_w), f_tau / f = tr(M^{-1} M_tau) with
    M_w = j I + j tau A1 e^{-j w tau},  M_tau = j w A1 e^{-j w tau}.
    The Newton step [f_w f_tau][dw dtau]^T = -f, divided by f, is the real 2 x 2 system
    Re/Im of  g_w dw + g_tau dtau = -1.  Returns (w, tau) or None if it did not converge.
    """
    n = A0.shape[0]
    eye = np.eye(n)
    for _ in range(iters):
        e = np.exp(-1j * w * tau)
        M = 1j * w * eye - A0 - A1 * e
        Mw = 1j * eye + 1j * tau * A1 * e
        Mt = 1j * w * A1 * e
        try:
            X = np.linalg.solve(M, np.stack([Mw, Mt], axis=0))
        except np.linalg.LinAlgError:
            return w, tau  # exactly singular: already on the crossing
        gw, gt = np.trace(X[0]), np.trace(X[1])
        J = np.array([[gw.real, gt.real], [gw.imag, gt.imag]])
        try:
            dw, dt = np.linalg.solve(J, np.array([-1.0, 0.0]))
        except np.linalg.LinAlgError:
            return None
        if not (np.isfinite(dw) and np.isfinite(dt)):
            return None
        w, tau = w + dw, tau + dt
        if abs(dw) <= 1e-14 * max(1.0, abs(w)) and abs(dt) <= 1e-14 * max(1.0, abs(tau)):
            break
    return w, tau


def _crossing_residual(A0, A1, w, tau) -> float:
    """sigma_min(j w I - A0 - A1 e^{-j w tau}) / (|w| + ||A0|| + ||A1||)."""
    n = A0.shape[0]
    M = 1j * w * np.eye(n) - A0 - A1 * np.exp(-1j * w * tau)
    smin = np.linalg.svd(M, compute_uv=False)[-1]
    return float(smin / (abs(w) + np.linalg.norm(A0, 2) + np.linalg.norm(A1, 2)))


def _crossing_candidates(A0, A1, tol: float = 1e-4):
    """All (w > 0, tau in [0, 2 pi / w)) with det(j w I - A0 - A1 e^{-j w tau}) = 0.

    Chen-Gu-Nett: z = e^{-j w tau} makes A0 + z A1 and -(A0 + conj(z) A1) share the
    eigenvalue j w, hence (multiplying the singular Kronecker sum by z, conj(z) = 1/z)
    z is a unit-modulus eigenvalue of the quadratic pencil

        z^2 (A1 (x) I) + z (A0 (x) I + I (x) A0) + (I (x) A1),

    solved through the companion linearisation
        [0, I; -M0, -M1] v = z [I, 0; 0, M2] v,
    M2 = A1 (x) I, M1 = A0 (x) I + I (x) A0, M0 = I (x) A1.  For each unit z the eigenvalues
    j w (w > 0) of A0 + z A1 give tau = ((-arg z) mod 2 pi) / w.  Every candidate is
    Newton-refined on det(j w I - A0 - A1 e^{-j w tau}) = 0 and kept only if the refined
    (or, failing Newton, the raw) point has a small relative residual.
    """
    n = A0.shape[0]
    I = np.eye(n)
    M2 = np.kron(A1, I)
    M1 = np.kron(A0, I) + np.kron(I, A0)
    M0 = np.kron(I, A1)
    N2 = n * n
    Z = np.zeros((N2, N2))
    II = np.eye(N2)
    L = np.block([[Z, II], [-M0, -M1]])
    R = np.block([[II, Z], [Z, M2]])
    zs = sla.eig(L, R, right=False, homogeneous_eigvals=True)
    alpha, beta = zs[0], zs[1]
    scale_a = np.linalg.norm(A0, 2) + np.linalg.norm(A1, 2)
    out = []
    for a, b in zip(alpha, beta):
        if abs(b) <= 1e-13 * abs(a):  # infinite eigenvalue
            continue
        z = a / b
        if not np.isfinite(z) or abs(abs(z) - 1.0) > tol:
            continue
        z = z / abs(z)
        lam = np.linalg.eigvals(A0 + z * A1)
        for mu in lam:
            if abs(mu.real) > tol * max(1.0, scale_a) or mu.imag <= 1e-12 * max(1.0, scale_a):
                continue
            w = float(mu.imag)
            tau = ((-np.angle(z)) % _TWO_PI) / w
            raw = _crossing_residual(A0, A1, w, tau)
            if raw < 1e-12:
                out.append((w, tau))
                continue
            refined = _crossing_newton(A0, A1, w, tau)
            if refined is not None and refined[0] > 0:
                w_r, tau_r = refined
                tau_r = tau_r % (_TWO_PI / w_r)
                if _crossing_residual(A0, A1, w_r, tau_r) < 1e-9:
                    out.append((w_r, tau_r))
                    continue
            if raw < 1e-6:
                out.append((w, tau))
    return out


def delay_margin_continuous(A, K) -> float:
    """Exact delay margin of x'(t) = A x(t) - K x(t - tau) (MATH.md section 6).

    Characteristic equation det(s I - A + e^{-s tau} K) = 0.  Returns 0.0 if A - K is not
    Hurwitz (unstable, or marginal, already at tau = 0); otherwise the smallest tau > 0 at
    which a characteristic root lies on the imaginary axis, computed exactly by the method
    of Chen, Gu & Nett (1995) with A0 = A, A1 = -K (see ``_crossing_candidates``), so that
    the loop is stable for every tau in [0, margin).  Returns ``inf`` when no root ever
    reaches the axis (delay-independent stability).  A root at s = 0 would require A - K
    singular, which a Hurwitz A - K excludes, so only w > 0 crossings are searched.
    """
    A = _as_square(A, "A")
    K = _as_square(K, "K")
    if np.max(np.linalg.eigvals(A - K).real) >= 0.0:
        return 0.0
    cands = _crossing_candidates(A, -K)
    if not cands:
        return math.inf
    return float(min(tau for _, tau in cands))


# ---------------------------------------------------------------------------------------
# discrete-time margin and spectral radius
# ---------------------------------------------------------------------------------------


def lifted_matrix(A, K, tau: int) -> np.ndarray:
    """Lifted companion matrix of x(t+1) = A x(t) - K x(t - tau), integer tau >= 0.

    State X(t) = (x(t), x(t-1), ..., x(t-tau)) of dimension n (tau + 1), X(t+1) = M X(t):

        tau = 0:  M = A - K;
        tau > 0:  M = [[A, 0, ..., 0, -K],
                       [I, 0, ..., 0,  0],
                       [0, I, ..., 0,  0],
                        ...
                       [0, 0, ..., I,  0]].

    Its eigenvalues are the roots of det(z^{tau+1} I - z^tau A + K) = 0.
    """
    A = _as_square(A, "A")
    K = _as_square(K, "K")
    tau = int(tau)
    if tau < 0:
        raise ValueError(f"tau must be a non-negative integer, got {tau}")
    n = A.shape[0]
    if tau == 0:
        return A - K
    m = n * (tau + 1)
    M = np.zeros((m, m))
    M[:n, :n] = A
    M[:n, n * tau:] = -K
    M[n:, :n * tau] = np.eye(n * tau)
    return M


def _low_rank(K):
    """K = U V^T with r = numerical rank of K (SVD, relative threshold 1e-13)."""
    Uf, sv, Vt = np.linalg.svd(K)
    r = int(np.sum(sv > 1e-13 * sv[0])) if sv.size and sv[0] > 0 else 0
    if r == K.shape[0]:
        return K, np.eye(K.shape[0])
    return Uf[:, :r] * sv[:r], Vt[:r].T


def _reduced_lifted(A, U, V, tau: int) -> np.ndarray:
    """Lifting of x(t+1) = A x(t) - U w(t - tau), w = V^T x, on (x(t), w(t-1), ..., w(t-tau)):

        [[A,   0, ..., 0, -U],
         [V^T, 0, ..., 0,  0],
         [0,   I, ..., 0,  0],
          ...
         [0,   0, ..., I,  0]]      of size n + r tau.

    Its characteristic polynomial is det(z^{tau+1} I - z^tau A + U V^T) / z^{(n-r) tau},
    so it has the nonzero eigenvalues of ``lifted_matrix`` (which only adds zeros).
    """
    n, r = A.shape[0], U.shape[1]
    if tau == 0:
        return A - U @ V.T
    if r == 0:
        return A
    m = n + r * tau
    M = np.zeros((m, m))
    M[:n, :n] = A
    M[:n, m - r:] = -U
    M[n:n + r, :n] = V.T
    M[n + r:, n:m - r] = np.eye(r * (tau - 1))
    return M


def _radii(A, K, taus):
    U, V = _low_rank(K)
    return [float(np.max(np.abs(np.linalg.eigvals(_reduced_lifted(A, U, V, int(t))))))
            for t in taus]


def spectral_radius_discrete(A, K, tau: int) -> float:
    """Spectral radius of ``lifted_matrix(A, K, tau)``: the loop is stable iff it is < 1.

    Computed on the equivalent rank-reduced lifting (``_reduced_lifted``, size
    n + rank(K) tau instead of n (tau + 1)), which has the same nonzero eigenvalues.
    """
    A = _as_square(A, "A")
    K = _as_square(K, "K")
    if int(tau) < 0:
        raise ValueError(f"tau must be a non-negative integer, got {tau}")
    return _radii(A, K, [tau])[0]


def delay_margin_discrete(A, K, tau_limit: int) -> int:
    """Discrete delay margin of x(t+1) = A x(t) - K x(t - tau) (MATH.md section 6).

    For tau = 0, 1, ..., tau_limit the lifted companion matrix (``lifted_matrix``) is tested
    for Schur stability (spectral radius < 1).  Returns the largest tau_max such that all
    of 0..tau_max are stable; -1 if the loop is unstable already at tau = 0.  If every
    tau up to tau_limit is stable the result is tau_limit, which is then only a *lower
    bound* on the margin.
    """
    A = _as_square(A, "A")
    K = _as_square(K, "K")
    tau_limit = int(tau_limit)
    if tau_limit < 0:
        raise ValueError(f"tau_limit must be >= 0, got {tau_limit}")
    U, V = _low_rank(K)
    for tau in range(tau_limit + 1):
        if np.max(np.abs(np.linalg.eigvals(_reduced_lifted(A, U, V, tau)))) >= 1.0:
            return tau - 1
    return tau_limit


def decay_rate_discrete(A, K, tau_bar: int) -> float:
    """Worst-case spectral radius max_{tau = 0..tau_bar} rho(lifted_matrix(A, K, tau)).

    All delays 0..tau_bar are stable iff the result is < 1; every solution then decays at
    least like r^t for any r above it.
    """
    tau_bar = int(tau_bar)
    if tau_bar < 0:
        raise ValueError(f"tau_bar must be >= 0, got {tau_bar}")
    return float(max(_radii(_as_square(A, "A"), _as_square(K, "K"), range(tau_bar + 1))))


# ---------------------------------------------------------------------------------------
# continuous-time rightmost root (Chebyshev collocation of the infinitesimal generator)
# ---------------------------------------------------------------------------------------


def _cheb(N: int):
    """Chebyshev points x_j = cos(j pi / N), j = 0..N, and differentiation matrix (Trefethen)."""
    x = np.cos(np.pi * np.arange(N + 1) / N)
    c = np.ones(N + 1)
    c[0] = c[-1] = 2.0
    c *= (-1.0) ** np.arange(N + 1)
    X = np.tile(x, (N + 1, 1)).T
    dX = X - X.T
    D = np.outer(c, 1.0 / c) / (dX + np.eye(N + 1))
    D -= np.diag(D.sum(axis=1))
    return x, D


def _generator_matrix(A, A1, tau: float, N: int) -> np.ndarray:
    """Chebyshev collocation of the infinitesimal generator of x' = A x + A1 x(t - tau).

    Write A1 = U V^T (rank r, from an SVD; U = A1, V = I when A1 has full rank) and
    w(t) = V^T x(t), so that x' = A x + U w(t - tau).  The state (x(t), w_t) with
    w_t(theta) = w(t + theta), theta in [-tau, 0], w_t(0) = V^T x(t), has the same
    characteristic roots det(s I - A - A1 e^{-s tau}) = 0.  The history w_t is sampled at
    theta_j = tau (x_j - 1) / 2, j = 1..N (theta_N = -tau; theta_0 = 0 is eliminated by
    w(0) = V^T x), giving the (n + r N) square matrix

        x'          = A x + U w(theta_N),
        w'(theta_j) = (2/tau) (D_j0 V^T x + sum_{k>=1} D_jk w(theta_k)),   j = 1..N,

    with D the Chebyshev differentiation matrix.  With U = A1, V = I this is exactly the
    collocation of Breda, Maset & Vermiglio on n (N + 1) unknowns with the domain condition
    phi'(0) = A phi(0) + A1 phi(-tau) substituted.
    """
    n = A.shape[0]
    Uf, sv, Vt = np.linalg.svd(A1)
    r = int(np.sum(sv > 1e-13 * max(sv[0], 1e-300))) if sv.size else 0
    if r == n:
        U, V = A1, np.eye(n)
    else:
        U, V = Uf[:, :r] * sv[:r], Vt[:r].T
    _, D = _cheb(N)
    D = (2.0 / tau) * D
    G = np.zeros((n + r * N, n + r * N))
    G[:n, :n] = A
    if r == 0:
        return G[:n, :n]
    G[:n, n + r * (N - 1):] = U
    G[n:, :n] = np.kron(D[1:, :1], V.T)
    G[n:, n:] = np.kron(D[1:, 1:], np.eye(r))
    return G


def _newton_root(A, A1, tau: float, s: complex, iters: int = 20):
    """Newton on f(s) = det(s I - A - A1 e^{-s tau}): s <- s - 1 / tr(M(s)^{-1} M'(s)),
    M'(s) = I + tau A1 e^{-s tau}.  Returns the refined root or None."""
    n = A.shape[0]
    eye = np.eye(n)
    for _ in range(iters):
        e = np.exp(-s * tau)
        M = s * eye - A - A1 * e
        Md = eye + tau * A1 * e
        try:
            g = np.trace(np.linalg.solve(M, Md))
        except np.linalg.LinAlgError:
            return s
        if g == 0 or not np.isfinite(g):
            return None
        step = 1.0 / g
        s = s - step
        if abs(step) <= 1e-15 * max(1.0, abs(s)):
            break
    return s


def _default_nodes(A, A1, tau: float) -> int:
    """Collocation size resolving e^{s theta} on [-tau, 0] for the roots of interest:
    their frequencies are of the order of rho(A) + ||A1||, and Chebyshev interpolation
    needs about (frequency * tau) / 2 nodes plus a dozen for spectral accuracy."""
    r = float(np.max(np.abs(np.linalg.eigvals(A)))) + float(np.linalg.norm(A1, 2))
    return int(min(150, 12 + math.ceil(0.6 * tau * r)))


def rightmost_root_continuous(A, A1, tau: float, n_cheb: int | None = None,
                              refine: bool = True) -> complex:
    """Rightmost characteristic root of x'(t) = A x(t) + A1 x(t - tau).

    Roots of det(s I - A - A1 e^{-s tau}) = 0.  tau = 0 gives the rightmost eigenvalue of
    A + A1.  For tau > 0 the infinitesimal generator of the DDE is discretised by
    Chebyshev collocation on n_cheb + 1 nodes (Breda, Maset & Vermiglio, 2005; see
    ``_generator_matrix``); its rightmost eigenvalue converges spectrally to the rightmost
    root.  Default n_cheb = 12 + ceil(0.6 tau (rho(A) + ||A1||)), at most 150.  With
    ``refine`` the result is polished by Newton on the determinant (accepted only if it
    moves by less than 1e-3 (1 + |s|), i.e. stays on the same root).  Of a
    conjugate pair the root with Im s >= 0 is returned.
    """
    A = _as_square(A, "A")
    A1 = _as_square(A1, "A1")
    tau = float(tau)
    if tau < 0:
        raise ValueError(f"tau must be >= 0, got {tau}")
    if tau == 0.0:
        lam = np.linalg.eigvals(A + A1)
    else:
        N = _default_nodes(A, A1, tau) if n_cheb is None else int(n_cheb)
        lam = np.linalg.eigvals(_generator_matrix(A, A1, tau, N))
    s = lam[np.argmax(lam.real)]
    if refine and tau > 0.0:
        s_new = _newton_root(A, A1, tau, complex(s))
        if s_new is not None and abs(s_new - s) < 1e-3 * (1.0 + abs(s)):
            s = s_new
    s = complex(s)
    return s if s.imag >= 0 else s.conjugate()


def decay_rate_continuous(A, K, tau_bar: float, n_grid: int = 41, n_cheb: int | None = None,
                          refine: bool = True) -> float:
    """Worst-case rightmost real part  max_{tau in [0, tau_bar]} Re s_rightmost(tau)
    of x'(t) = A x(t) - K x(t - tau)  (MATH.md section 6).

    Evaluated on a uniform grid of n_grid delays (always containing 0 and tau_bar), then
    refined by bounded scalar maximisation (Brent) on the two grid cells around the grid
    maximum.  Negative: every delay in [0, tau_bar] is exponentially stable with at least
    this rate; non-negative: some delay in [0, tau_bar] is not asymptotically stable.
    """
    return _worst_case_continuous(A, K, tau_bar, n_grid=n_grid, n_cheb=n_cheb,
                                  refine=refine)[0]


def _worst_case_continuous(A, K, tau_bar, n_grid=41, n_cheb=None, refine=True):
    """(worst rightmost real part, tau attaining it) over [0, tau_bar]; see above."""
    # imported here: scipy.optimize takes longer to import than a cached design to load
    from scipy.optimize import minimize_scalar
    A = _as_square(A, "A")
    A1 = -_as_square(K, "K")
    tau_bar = float(tau_bar)
    if tau_bar < 0:
        raise ValueError(f"tau_bar must be >= 0, got {tau_bar}")

    def f(t):
        return rightmost_root_continuous(A, A1, t, n_cheb=n_cheb).real

    if tau_bar == 0.0:
        return f(0.0), 0.0
    taus = np.linspace(0.0, tau_bar, max(int(n_grid), 2))
    vals = np.array([f(t) for t in taus])
    i = int(np.argmax(vals))
    best, best_tau = float(vals[i]), float(taus[i])
    if refine:
        lo = taus[max(i - 1, 0)]
        hi = taus[min(i + 1, len(taus) - 1)]
        res = minimize_scalar(lambda t: -f(t), bounds=(lo, hi), method="bounded",
                              options={"xatol": 1e-7 * max(1.0, tau_bar)})
        if -res.fun > best:
            best, best_tau = float(-res.fun), float(res.x)
    return best, best_tau


# ---------------------------------------------------------------------------------------
# certificate
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Certificate:
    """Result of :func:`certify` for the single-delay loop with loop matrix K.

    delay_margin: continuous: exact margin (``inf`` = delay-independent, 0.0 = unstable at
        tau = 0); discrete: largest integer tau_max with 0..tau_max all stable (-1 =
        unstable at 0); if it equals the search limit it is a lower bound, flagged by
        ``margin_is_lower_bound``.
    decay_rate: worst case over [0, tau_bar]: continuous: rightmost real part (< 0 is
        stable); discrete: spectral radius (< 1 is stable).
    tau_bar, omega_max: the requested delay bound (int in discrete time) and ``omega-max``.
    certified: the loop is stable for every admissible delay.
    reasons: why not (empty when certified).
    """

    delay_margin: float | int
    decay_rate: float
    tau_bar: float | int
    omega_max: float
    certified: bool
    reasons: tuple[str, ...] = ()
    margin_is_lower_bound: bool = False


def certify(A, K, tau_bar, time: str, tau_limit: int | None = None) -> Certificate:
    """Certify x' = A x - K x(t - tau) (resp. x(t+1) = A x(t) - K x(t - tau)) on [0, tau_bar].

    continuous: certified iff A - K is Hurwitz, delay_margin_continuous > tau_bar and
        decay_rate_continuous(A, K, tau_bar) < 0;
    discrete (integer tau_bar): certified iff delay_margin_discrete >= tau_bar (every
        integer delay 0..tau_bar stable) and decay_rate_discrete(A, K, tau_bar) < 1.  The
        margin is searched up to ``tau_limit`` (default 2 tau_bar + 10); if the loop is
        stable up to there the reported margin is a lower bound.
    """
    A = _as_square(A, "A")
    K = _as_square(K, "K")
    _check_time(time)
    om = omega_max(A, time)
    reasons: list[str] = []
    if time == "continuous":
        tau_bar = float(tau_bar)
        if tau_bar < 0:
            raise ValueError(f"tau_bar must be >= 0, got {tau_bar}")
        hurwitz = bool(np.max(np.linalg.eigvals(A - K).real) < 0.0)
        margin = delay_margin_continuous(A, K)
        rate = decay_rate_continuous(A, K, tau_bar)
        if not hurwitz:
            reasons.append("the loop A - K is not Hurwitz: unstable already without delay")
        elif not margin > tau_bar:
            reasons.append(f"delay margin {margin:.6g} does not exceed tau_bar = {tau_bar:.6g}")
        if not rate < 0.0:
            reasons.append(f"worst-case rightmost root real part {rate:.6g} over "
                           f"[0, {tau_bar:.6g}] is not negative")
        return Certificate(float(margin), float(rate), tau_bar, om, not reasons, tuple(reasons))

    if float(tau_bar) != int(tau_bar) or int(tau_bar) < 0:
        raise ValueError(f"discrete tau_bar must be a non-negative integer, got {tau_bar}")
    tau_bar = int(tau_bar)
    limit = 2 * tau_bar + 10 if tau_limit is None else max(int(tau_limit), tau_bar)
    radii = []
    margin = limit
    U, V = _low_rank(K)
    for tau in range(limit + 1):
        r = float(np.max(np.abs(np.linalg.eigvals(_reduced_lifted(A, U, V, tau)))))
        if tau <= tau_bar:
            radii.append(r)
        if r >= 1.0:
            margin = tau - 1
            break
    if len(radii) < tau_bar + 1:  # unstable before tau_bar: finish the worst case
        radii += _radii(A, K, range(len(radii), tau_bar + 1))
    rate = float(max(radii))
    if margin < 0:
        reasons.append("the loop A - K is not Schur: unstable already without delay")
    elif margin < tau_bar:
        reasons.append(f"delay margin {margin} steps is below tau_bar = {tau_bar} "
                       f"(delay {margin + 1} is unstable)")
    if not rate < 1.0:
        reasons.append(f"worst-case spectral radius {rate:.6g} over delays 0..{tau_bar} "
                       "is not below 1")
    return Certificate(int(margin), rate, tau_bar, om, not reasons, tuple(reasons),
                       margin_is_lower_bound=(margin == limit))
