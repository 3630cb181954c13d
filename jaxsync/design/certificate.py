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

import functools
import math
from dataclasses import dataclass

import numpy as np

# scipy.linalg and slycot are imported inside the functions that use them, so that a cached
# design (jaxsync simulate, study) loads without them

from ..models import check_time
from .dense import eigvals, norm2, solve, svdvals
from .minimize import bounded_scalar

__all__ = [
    "MARGIN_RESOLUTION",
    "RATE_RESOLUTION",
    "Certificate",
    "certifies_discrete",
    "certify",
    "decay_rate_continuous",
    "decay_rate_discrete",
    "delay_margin_continuous",
    "delay_margin_discrete",
    "distinct",
    "lifted_matrix",
    "margin_clears",
    "omega_max",
    "rate_tolerance",
    "rightmost_root_continuous",
    "spectral_radius_discrete",
]

_TWO_PI = 2.0 * math.pi

#: Resolution of the certificate, relative to the loop's scale 1 + ||A||_2 + ||K||_2: a
#: worst-case rate counts as negative (continuous: rightmost real part) or below one
#: (discrete: spectral radius) only when it is so by more than this. The computed roots are
#: accurate to about 1e-14 of that scale (Newton-refined crossings and roots), so a rate
#: inside the band is decided by rounding, not by the loop.
RATE_RESOLUTION = 1e-9
#: A continuous-time margin clears tau_bar only when margin > tau_bar (1 + MARGIN_RESOLUTION):
#: the exact margin is computed to about 1e-14, and near the margin the worst-case rate is
#: about -(margin - tau_bar) times the roots' speed, so a margin within this band of tau_bar
#: leaves a rate that rounding decides.
MARGIN_RESOLUTION = 1e-6


def margin_clears(margin: float, tau_bar: float) -> bool:
    """Whether a continuous-time delay margin clears tau_bar by the certificate's resolution:
    margin > tau_bar (1 + MARGIN_RESOLUTION) (every delay in [0, tau_bar] stable, by a
    margin the numerics resolve)."""
    return bool(margin > float(tau_bar) * (1.0 + MARGIN_RESOLUTION))


def rate_tolerance(A, K) -> float:
    """The certificate's rate tolerance RATE_RESOLUTION (1 + ||A||_2 + ||K||_2): certified
    needs rate < -tolerance (continuous) or spectral radius < 1 - tolerance (discrete)."""
    return RATE_RESOLUTION * (1.0 + norm2(A) + norm2(K))


def distinct(a: float, b: float, digits: int = 6) -> tuple[str, str]:
    """a and b printed with at least ``digits`` significant digits and as many more (up
    to 17) as it takes to show that they differ."""
    for d in range(digits, 18):
        sa, sb = f"{a:.{d}g}", f"{b:.{d}g}"
        if sa != sb or a == b:
            return sa, sb
    return repr(float(a)), repr(float(b))


def _as_square(M, name: str) -> np.ndarray:
    M = np.atleast_2d(np.asarray(M, dtype=float))
    if M.ndim != 2 or M.shape[0] != M.shape[1]:
        raise ValueError(f"{name} must be a square matrix, got shape {M.shape}")
    return M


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
    check_time(time)
    lam = eigvals(A)
    scale = max(1.0, norm2(A))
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
            X = solve(M, np.stack([Mw, Mt], axis=0))
        except np.linalg.LinAlgError:
            return w, tau  # exactly singular: already on the crossing
        gw, gt = np.trace(X[0]), np.trace(X[1])
        J = np.array([[gw.real, gt.real], [gw.imag, gt.imag]])
        try:
            dw, dt = solve(J, np.array([-1.0, 0.0]))
        except np.linalg.LinAlgError:
            return None
        if not (np.isfinite(dw) and np.isfinite(dt)):
            return None
        w, tau = w + dw, tau + dt
        if abs(dw) <= 1e-14 * max(1.0, abs(w)) and abs(dt) <= 1e-14 * max(1.0, abs(tau)):
            break
    return w, tau


def _crossing_residual(A0, A1, w, tau, norms) -> float:
    """sigma_min(j w I - A0 - A1 e^{-j w tau}) / (|w| + ||A0|| + ||A1||);
    ``norms`` = (||A0||, ||A1||) (2-norms)."""
    n = A0.shape[0]
    M = 1j * w * np.eye(n) - A0 - A1 * np.exp(-1j * w * tau)
    smin = svdvals(M)[-1]
    return float(smin / (abs(w) + norms[0] + norms[1]))


def _homogeneous_eigvals(L: np.ndarray, R: np.ndarray):
    """The rows (alpha, beta) of ``scipy.linalg.eig(L, R, right=False,
    homogeneous_eigvals=True)`` for real L, R: SciPy's xGGEV call with its workspace query,
    without its argument checks and array-API dispatch (the same bits; beta comes back
    complex, as SciPy stacks it with alpha). LinAlgError where xGGEV does not converge."""
    from numpy.linalg import LinAlgError
    from scipy.linalg import lapack
    ggev = lapack.dggev
    lwork = ggev(L, R, lwork=-1)[-2][0].real.astype(np.int_)
    alphar, alphai, beta, _, _, _, info = ggev(L, R, False, False, lwork, False, False)
    if info < 0:
        raise ValueError(f"illegal value in argument {-info} of internal generalized eig "
                         "algorithm (ggev)")
    if info > 0:
        raise LinAlgError(f"generalized eig algorithm (ggev) did not converge (LAPACK "
                          f"info={info})")
    w = np.vstack((alphar + _I_F * alphai, beta))
    return w[0], w[1]


#: SciPy's imaginary unit of its eigenvalue assembly (single precision; the products with
#: it are exact)
_I_F = np.array(1j, dtype="F")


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
    M2 = _kron(A1, I)
    M1 = _kron(A0, I) + _kron(I, A0)
    M0 = _kron(I, A1)
    N2 = n * n
    II = np.eye(N2)
    L = np.zeros((2 * N2, 2 * N2))
    L[:N2, N2:] = II
    L[N2:, :N2] = -M0
    L[N2:, N2:] = -M1
    R = np.zeros((2 * N2, 2 * N2))
    R[:N2, :N2] = II
    R[N2:, N2:] = M2
    alpha, beta = _homogeneous_eigvals(L, R)
    norms = (norm2(A0), norm2(A1))
    scale_a = norms[0] + norms[1]
    units = []
    for a, b in zip(alpha, beta):
        if abs(b) <= 1e-13 * abs(a):  # infinite eigenvalue
            continue
        z = a / b
        if not np.isfinite(z) or abs(abs(z) - 1.0) > tol:
            continue
        units.append(z / abs(z))
    # the eigenvalues of every A0 + z A1 in one stacked call (each matrix's own LAPACK
    # call, the same bits as one by one)
    lams = eigvals(np.stack([A0 + z * A1 for z in units])) if units else []
    out = []
    for z, lam in zip(units, lams):
        for mu in lam:
            if abs(mu.real) > tol * max(1.0, scale_a) or mu.imag <= 1e-12 * max(1.0, scale_a):
                continue
            w = float(mu.imag)
            tau = ((-np.angle(z)) % _TWO_PI) / w
            raw = _crossing_residual(A0, A1, w, tau, norms)
            if raw < 1e-12:
                out.append((w, tau))
                continue
            refined = _crossing_newton(A0, A1, w, tau)
            if refined is not None and refined[0] > 0:
                w_r, tau_r = refined
                tau_r = tau_r % (_TWO_PI / w_r)
                if _crossing_residual(A0, A1, w_r, tau_r, norms) < 1e-9:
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
    if np.max(eigvals(A - K).real) >= 0.0:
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


#: Delays whose rank-reduced lifting (size n + rank(K) tau) is at most _EIG_TEST are tested
#: by its eigenvalues, larger ones by the argument principle on the circle
#: (:func:`_roots_outside`, whose cost grows like the delay instead of its cube, with the
#: eigenvalues as the fallback up to size _EIG_FALLBACK where it cannot decide); spectral
#: radii up to size _EIG_RADIUS come from the eigenvalues, beyond it from a bisection of
#: the circle's radius, which resolves them to the relative DISCRETE_RESOLUTION and
#: reports the upper end (never below the radius).
_EIG_TEST = 24
_EIG_RADIUS = 60
_EIG_FALLBACK = 200
#: samples of a fine stability test (:meth:`_DiscreteLoop.inside`)
_FINE_SAMPLES = 2 ** 20
DISCRETE_RESOLUTION = 1e-5


def _bivariate_det(A, K) -> np.ndarray:
    """Coefficients G[a, b] of g(z, w) = det(z I - A + w K) = sum_ab G[a, b] z^a w^b.

    g has degree n in z and at most n in w, so its values at the (n+1)-th roots of unity
    in both variables determine it: G = fft2(values) / (n+1)^2, exact up to rounding.
    """
    n = A.shape[0]
    u = np.exp(_TWO_PI * 1j * np.arange(n + 1) / (n + 1))
    D = np.linalg.det(u[:, None, None, None] * np.eye(n) - A + u[None, :, None, None] * K)
    return (np.fft.fft2(D) / (n + 1) ** 2).real


def _circle_values(G, wscale, tau: int, r: float, th) -> np.ndarray:
    """c^n g(r e^{j theta}, e^{-j tau theta} r^-tau) at the angles ``th`` (see
    :func:`_roots_outside`; ``wscale`` carries c^n r^-tau b for the w^b terms)."""
    n = G.shape[0] - 1
    zp = np.ones((th.size, n + 1), complex)               # z^a, a = 0..n
    wp = np.ones((th.size, n + 1), complex)               # w^b, w = e^{-j tau theta}
    z, w = r * np.exp(1j * th), np.exp(-1j * (tau * th % _TWO_PI))
    for k in range(1, n + 1):
        zp[:, k] = zp[:, k - 1] * z
        wp[:, k] = wp[:, k - 1] * w
    return np.einsum("ma,ab,mb->m", zp, G * wscale[None, :], wp)


def _roots_outside(G, r_K: int, tau: int, r: float, max_samples: int = 0) -> int | None:
    """Number of roots of det(z^{tau+1} I - z^tau A + K) with |z| > r (None: undecided).

    Argument principle: q(z) = z^{n tau} f(z) with f(z) = det(z I - A + z^{-tau} K) =
    g(z, z^{-tau}) (``G`` from :func:`_bivariate_det`), so the roots inside |z| < r number
    n tau + W, W the winding number of f(r e^{j theta}) over theta in [0, 2 pi), and n - W
    lie outside. f is a trigonometric polynomial in theta of degrees -r_K tau .. n
    (r_K = rank K); it is sampled at M = 8 (n + r_K tau) + 64 equally spaced points, and
    every interval whose phase step is not below pi / 2 is halved (its midpoint sampled)
    until every step is below pi / 2; undecided where an interval would have to be
    shorter than 2 pi / M_max, M_max = max(8 M, ``max_samples``). A simple root at
    distance d from the circle needs intervals of about d / r near it, so the cost is M
    plus a few samples per halving there. The test bounds isolated roots only: a tight
    cluster inside one interval can lose part of its turns (two double roots just
    outside can count as 2 of 4; a cluster counted as none has not been seen). f is
    scaled by the positive constant min(1, r^tau)^n, which
    leaves W unchanged and keeps r^{-tau} from overflowing. A sample with |f| below 1e-12
    of the largest means a root on the circle to rounding: undecided.
    """
    n = G.shape[0] - 1
    # c^n g(z, r^-tau e^{-j tau theta}) with c = min(1, r^tau): the w^b term gets the
    # factor c^n r^(-tau b) = r^(tau (n - b)) (r < 1) or r^(-tau b) (r >= 1), both <= 1
    b = np.arange(n + 1)
    wscale = r ** (tau * (n - b)) if r < 1.0 else r ** (-tau * b.astype(float))
    M = 8 * (n + r_K * tau) + 64
    min_width = _TWO_PI / max(8 * M, max_samples)
    th = (_TWO_PI / M) * np.arange(M)
    F = _circle_values(G, wscale, tau, r, th)
    while True:
        mag = np.abs(F)
        if not np.all(np.isfinite(mag)) or mag.min() <= 1e-12 * mag.max():
            return None
        step = np.angle(np.roll(F, -1) / F)
        bad = np.flatnonzero(np.abs(step) >= 0.5 * math.pi)
        if bad.size == 0:
            return n - int(round(step.sum() / _TWO_PI))
        right = np.append(th[1:], _TWO_PI)                # each interval's right end
        width = right[bad] - th[bad]
        if np.min(width) < 2.0 * min_width * (1.0 - 1e-9):
            return None
        mid = th[bad] + 0.5 * width
        th = np.insert(th, bad + 1, mid)
        F = np.insert(F, bad + 1, _circle_values(G, wscale, tau, r, mid))


def _newton_discrete(G, tau: int, z: complex, iters: int = 60) -> complex | None:
    """Newton on f(z) = g(z, z^{-tau}) = sum_ab G[a, b] z^{a - tau b} (a root of the loop's
    characteristic equation, z != 0); None if it does not converge."""
    n = G.shape[0] - 1
    e = (np.arange(n + 1)[:, None] - tau * np.arange(n + 1)[None, :]).astype(float)
    best, best_f = None, math.inf
    for _ in range(iters):
        if z == 0 or not np.isfinite(z):
            break
        p = np.exp(e * np.log(z))                     # z^(a - tau b)
        f, df = np.sum(G * p), np.sum(G * e * p) / z
        if abs(f) < best_f:
            best, best_f = complex(z), abs(f)
        elif abs(f) > 4.0 * best_f and best is not None:
            break                                     # stagnating at rounding level
        if df == 0:
            break
        step = f / df
        z = z - step
        if abs(step) <= 1e-11 * abs(z):
            return complex(z)
    # the steps level off at rounding (about 1e-13 |z| here): the best iterate, whose
    # modulus the callers verify with a fine count
    return best if best is not None and best_f < 1e-6 * np.sum(np.abs(G)) else None


class _DiscreteLoop:
    """Roots of the discrete single-delay loop x(t+1) = A x(t) - K x(t - tau) for integer
    delays: eigenvalues of the rank-reduced lifted matrix where it is small, the argument
    principle on circles (about 8 (n + rank K tau) evaluations of det(z I - A + w K), a
    polynomial, per test) beyond."""

    def __init__(self, A, K):
        self.A, self.K = A, K
        self.G = _bivariate_det(A, K)
        self.U, self.V = _low_rank(K)
        self.r = self.U.shape[1]
        self.bound = max(1.0, norm2(A) + norm2(K))

    def _size(self, tau: int) -> int:
        return self.A.shape[0] + self.r * tau

    def _eig_radius(self, tau: int) -> float:
        return float(np.max(np.abs(eigvals(
            _reduced_lifted(self.A, self.U, self.V, tau)))))

    def radius(self, tau: int, above: float = 0.0,
               rtol: float = DISCRETE_RESOLUTION) -> float:
        """Spectral radius of ``lifted_matrix(A, K, tau)``: the eigenvalues of the reduced
        lifting up to size _EIG_RADIUS; beyond, the smallest circle radius found to hold
        every root (:func:`_roots_outside`), located from ``above`` (a radius known to
        have roots outside, 0 if none) by steps growing fourfold and then bisection to a
        relative ``rtol``: an upper bound within rtol of the radius."""
        if self.r == 0 or self._size(tau) <= _EIG_RADIUS:
            return self._eig_radius(tau)
        if above > 0.0:
            lo, step = float(above), rtol
            hi = lo * (1.0 + step)
            while not self.inside(tau, min(hi, self.bound)):
                lo, step = hi, 4.0 * step
                hi = float(above) * (1.0 + step)
                if hi > self.bound:
                    hi = self.bound * (1.0 + 1e-9)
                    break
        else:
            lo, hi = 0.0, self.bound * (1.0 + 1e-9)
        while hi - lo > rtol * hi:
            # a circle within the sampling's resolution of a root is undecided: another
            # point of the bracket is tried; in a narrow bracket the root is solved for
            out = None
            for frac in ((0.5, 0.3, 0.7, 0.1, 0.9) if hi - lo > 1e-3 * hi else (0.5,)):
                mid = lo + frac * (hi - lo)
                out = _roots_outside(self.G, self.r, tau, mid)
                if out is not None:
                    break
            if out is None:
                if self._size(tau) <= _EIG_FALLBACK:
                    return self._eig_radius(tau)
                return self._polish(tau, lo, hi, rtol)
            if out == 0:
                hi = mid
            else:
                lo = mid
        return hi

    def _polish(self, tau: int, lo: float, hi: float, rtol: float) -> float:
        """The radius when every root lies inside |z| < hi, some beyond lo, and the
        circles between are too close to a root for the sampling: Newton
        (:func:`_newton_discrete`) from the eight samples of smallest |f| on the middle
        circle, the largest modulus found in [lo (1 - 1e-3), hi], and a fine test that
        every root lies inside that modulus times 1 + rtol, which is returned; hi if that
        test fails."""
        n = self.G.shape[0] - 1
        M = 64 * (n + self.r * tau) + 512
        th = (_TWO_PI / M) * np.arange(M)
        z = 0.5 * (lo + hi) * np.exp(1j * th)
        e = (np.arange(n + 1)[:, None] - tau * np.arange(n + 1)[None, :]).astype(float)
        F = np.einsum("ab,mab->m", self.G, np.exp(e[None] * np.log(z)[:, None, None]))
        best = 0.0
        for k in np.argsort(np.abs(F))[:8]:
            root = _newton_discrete(self.G, tau, complex(z[k]))
            if root is not None and lo * (1 - 1e-3) <= abs(root) <= hi:
                best = max(best, abs(root))
        if best > 0.0 and self.inside(tau, best * (1.0 + rtol), fine=True):
            return best * (1.0 + rtol)
        return hi

    def _near_circle(self, tau: int, r: float) -> bool | None:
        """Whether every root lies inside |z| < r when some lie too near the circle for the
        sampling: the roots between the circles of radius r (1 -+ 1e-4) are counted
        (:func:`_roots_outside` on both), all of them are found by Newton from the local
        minima of |f| on the circle of radius r, and their moduli decide. None if the
        counts or the roots cannot be had."""
        d = 1e-4
        out_hi = _roots_outside(self.G, self.r, tau, r * (1 + d), _FINE_SAMPLES)
        if out_hi is None:
            return None
        if out_hi > 0:
            return False
        m = _roots_outside(self.G, self.r, tau, r * (1 - d), _FINE_SAMPLES)
        if m is None:
            return None
        if m == 0:
            return True
        n = self.G.shape[0] - 1
        M = 64 * (n + self.r * tau) + 512
        th = (_TWO_PI / M) * np.arange(M)
        z = r * np.exp(1j * th)
        e = (np.arange(n + 1)[:, None] - tau * np.arange(n + 1)[None, :]).astype(float)
        F = np.abs(np.einsum("ab,mab->m", self.G, np.exp(e[None] * np.log(z)[:, None, None])))
        minima = np.flatnonzero((F <= np.roll(F, 1)) & (F <= np.roll(F, -1)))
        roots: list[complex] = []
        for k in minima[np.argsort(F[minima])][:4 * m + 4]:
            root = _newton_discrete(self.G, tau, complex(z[k]))
            if (root is not None and r * (1 - d) < abs(root) < r * (1 + d)
                    and all(abs(root - q) > 1e-9 * r for q in roots)):
                roots.append(root)
        if len(roots) != m:
            return None
        return all(abs(q) < r for q in roots)

    def inside(self, tau: int, r: float, fine: bool = False) -> bool:
        """Every root of the loop with delay tau lies in the open disc |z| < r (a root on
        the circle to rounding counts as outside). ``fine``: sample finely enough to decide
        roots down to about 1e-5 r from the circle and solve for the roots nearer than that
        (:meth:`_near_circle`; the stability tests of the margin and the certified set),
        else to about 1e-4 (the running maximum of :meth:`worst`); undecided beyond, which
        counts as outside. Liftings up to size _EIG_FALLBACK that the default sampling
        cannot decide are decided by their eigenvalues; larger ones are sampled finely at
        once (the same halvings as the default sampling, continued)."""
        size = self._size(tau)
        if self.r == 0 or size <= _EIG_TEST:
            return self._eig_radius(tau) < r
        fine_now = fine and size > _EIG_FALLBACK
        out = _roots_outside(self.G, self.r, tau, r, _FINE_SAMPLES if fine_now else 0)
        if out is None and size <= _EIG_FALLBACK:
            return self._eig_radius(tau) < r
        if out is None and fine:
            return self._near_circle(tau, r) is True
        return out == 0

    def all_inside(self, tau_bar: int, r: float) -> bool:
        """Every delay 0..tau_bar has all its roots in |z| < r (fine tests, the largest
        delay first)."""
        return all(self.inside(t, r, fine=True) for t in range(int(tau_bar), -1, -1))

    def worst(self, taus, rtol: float = DISCRETE_RESOLUTION) -> float:
        """max over ``taus`` of the spectral radius, an upper bound resolved to a relative
        ``rtol`` where delays beyond size _EIG_RADIUS take part: the small ones by their
        eigenvalues; then the large ones from the largest down, each tested once against
        the running maximum (times 1 + rtol) and its radius located only when it has a
        root beyond it."""
        taus = sorted({int(t) for t in taus})
        small = [t for t in taus if self.r == 0 or self._size(t) <= _EIG_RADIUS]
        large = [t for t in taus if t not in set(small)]
        best = max((self._eig_radius(t) for t in small), default=0.0)
        skipped = 0.0            # bound on the radii of the delays found below best (1 + rtol)
        for tau in reversed(large):
            if best > 0.0 and self.inside(tau, best * (1.0 + rtol)):
                skipped = max(skipped, best * (1.0 + rtol))
                continue
            best = max(best, self.radius(tau, above=best, rtol=rtol))
        return max(best, skipped)


def spectral_radius_discrete(A, K, tau: int) -> float:
    """Spectral radius of ``lifted_matrix(A, K, tau)``: the loop is stable iff it is < 1.

    Liftings up to size 60: eigenvalues of the equivalent rank-reduced lifting
    (``_reduced_lifted``, size n + rank(K) tau, the same nonzero eigenvalues); larger
    ones: bisection of the radius of the circle on which the argument principle counts
    the roots outside (:func:`_roots_outside`), an upper bound within the relative
    DISCRETE_RESOLUTION (1e-5).
    """
    A = _as_square(A, "A")
    K = _as_square(K, "K")
    if int(tau) < 0:
        raise ValueError(f"tau must be a non-negative integer, got {tau}")
    return _DiscreteLoop(A, K).radius(int(tau))


def delay_margin_discrete(A, K, tau_limit: int) -> int:
    """Discrete delay margin of x(t+1) = A x(t) - K x(t - tau) (MATH.md section 6).

    For tau = 0, 1, ..., tau_limit the loop is tested for Schur stability (every root of
    det(z^{tau+1} I - z^tau A + K) in the open unit disc: eigenvalues of the lifted matrix
    for small tau, the argument principle on the unit circle beyond, see
    :class:`_DiscreteLoop`). Returns the largest tau_max such that all of 0..tau_max are
    stable; -1 if the loop is unstable already at tau = 0. If every tau up to tau_limit is
    stable the result is tau_limit, which is then only a *lower bound* on the margin.
    """
    A = _as_square(A, "A")
    K = _as_square(K, "K")
    tau_limit = int(tau_limit)
    if tau_limit < 0:
        raise ValueError(f"tau_limit must be >= 0, got {tau_limit}")
    loop = _DiscreteLoop(A, K)
    for tau in range(tau_limit + 1):
        if not loop.inside(tau, 1.0, fine=True):
            return tau - 1
    return tau_limit


def certifies_discrete(A, K, tau_bar: int) -> bool:
    """Whether every integer delay 0..tau_bar is stable by the certificate's resolution:
    every root inside the circle of radius 1 - :func:`rate_tolerance` (A, K)."""
    A, K = _as_square(A, "A"), _as_square(K, "K")
    return _DiscreteLoop(A, K).all_inside(tau_bar, 1.0 - rate_tolerance(A, K))


def decay_rate_discrete(A, K, tau_bar: int, taus=None,
                        rtol: float = DISCRETE_RESOLUTION) -> float:
    """Worst-case spectral radius max_{tau = 0..tau_bar} rho(lifted_matrix(A, K, tau)).

    All delays 0..tau_bar are stable iff the result is < 1; every solution then decays at
    least like r^t for any r above it. ``taus`` restricts the maximum to those delays
    (the automatic search's coarse objective). Exact to rounding where every lifting has
    size at most 60 (n + rank(K) tau); with larger ones an upper bound within the
    relative ``rtol`` (see :meth:`_DiscreteLoop.worst`). Cost: one argument-principle test
    (about 8 (n + rank K tau) evaluations of a polynomial) per large delay, plus a
    bisection for each that raises the maximum.
    """
    tau_bar = int(tau_bar)
    if tau_bar < 0:
        raise ValueError(f"tau_bar must be >= 0, got {tau_bar}")
    loop = _DiscreteLoop(_as_square(A, "A"), _as_square(K, "K"))
    return float(loop.worst(range(tau_bar + 1) if taus is None else taus, rtol=rtol))


# ---------------------------------------------------------------------------------------
# continuous-time rightmost root (Chebyshev collocation of the infinitesimal generator)
# ---------------------------------------------------------------------------------------


@functools.lru_cache(maxsize=None)
def _cheb(N: int):
    """Chebyshev points x_j = cos(j pi / N), j = 0..N, and differentiation matrix
    (Trefethen); computed once per N (read-only arrays)."""
    x = np.cos(np.pi * np.arange(N + 1) / N)
    c = np.ones(N + 1)
    c[0] = c[-1] = 2.0
    c *= (-1.0) ** np.arange(N + 1)
    X = np.tile(x, (N + 1, 1)).T
    dX = X - X.T
    D = np.outer(c, 1.0 / c) / (dX + np.eye(N + 1))
    D -= np.diag(D.sum(axis=1))
    x.setflags(write=False)
    D.setflags(write=False)
    return x, D


def _kron(X, Y) -> np.ndarray:
    """np.kron(X, Y) of two matrices: the same products X_ij Y_kl, without np.kron's
    general-purpose set-up (it dominated the small generator matrices' assembly)."""
    return (X[:, None, :, None] * Y[None, :, None, :]).reshape(
        X.shape[0] * Y.shape[0], X.shape[1] * Y.shape[1])


class _DelayLoop:
    """x'(t) = A x(t) + A1 x(t - tau) for one (A, A1): what the collocation of every delay
    shares (A1's low-rank factors, the node scale) computed once, and the rightmost root of
    each delay asked about remembered."""

    def __init__(self, A, A1):
        self.A, self.A1 = A, A1
        n = A.shape[0]
        Uf, sv, Vt = np.linalg.svd(A1)
        r = int(np.sum(sv > 1e-13 * max(sv[0], 1e-300))) if sv.size else 0
        if r == n:
            self.U, self.V = A1, np.eye(n)
        else:
            self.U, self.V = Uf[:, :r] * sv[:r], Vt[:r].T
        self.r = r
        # frequencies of the roots of interest are of the order of rho(A) + ||A1||
        self.scale = float(np.max(np.abs(eigvals(A)))) + norm2(A1)
        self._roots: dict = {}

    def nodes(self, tau: float) -> int:
        """Collocation size resolving e^{s theta} on [-tau, 0] for the roots of interest:
        Chebyshev interpolation needs about (frequency * tau) / 2 nodes plus a dozen for
        spectral accuracy; at most 150."""
        return int(min(150, 12 + math.ceil(0.6 * tau * self.scale)))

    def generator(self, tau: float, N: int) -> np.ndarray:
        """Chebyshev collocation of the infinitesimal generator.

        Write A1 = U V^T (rank r, from an SVD; U = A1, V = I when A1 has full rank) and
        w(t) = V^T x(t), so that x' = A x + U w(t - tau).  The state (x(t), w_t) with
        w_t(theta) = w(t + theta), theta in [-tau, 0], w_t(0) = V^T x(t), has the same
        characteristic roots det(s I - A - A1 e^{-s tau}) = 0.  The history w_t is sampled
        at theta_j = tau (x_j - 1) / 2, j = 1..N (theta_N = -tau; theta_0 = 0 is eliminated
        by w(0) = V^T x), giving the (n + r N) square matrix

            x'          = A x + U w(theta_N),
            w'(theta_j) = (2/tau) (D_j0 V^T x + sum_{k>=1} D_jk w(theta_k)),   j = 1..N,

        with D the Chebyshev differentiation matrix.  With U = A1, V = I this is exactly the
        collocation of Breda, Maset & Vermiglio on n (N + 1) unknowns with the domain
        condition phi'(0) = A phi(0) + A1 phi(-tau) substituted.
        """
        n, r = self.A.shape[0], self.r
        _, D = _cheb(N)
        D = (2.0 / tau) * D
        G = np.zeros((n + r * N, n + r * N))
        G[:n, :n] = self.A
        if r == 0:
            return G[:n, :n]
        G[:n, n + r * (N - 1):] = self.U
        G[n:, :n] = _kron(D[1:, :1], self.V.T)
        G[n:, n:] = D[1:, 1:] if r == 1 else _kron(D[1:, 1:], np.eye(r))
        return G

    def rightmost(self, tau: float, n_cheb: int | None = None, refine: bool = True) -> complex:
        """See :func:`rightmost_root_continuous` (remembered per (tau, n_cheb, refine))."""
        return self.rightmost_many([tau], n_cheb, refine)[0]

    def rightmost_many(self, taus, n_cheb: int | None = None,
                       refine: bool = True) -> list[complex]:
        """:meth:`rightmost` of each delay of ``taus``; those not yet known are computed
        together (one stacked eigenvalue call per collocation size, Newton on all at once:
        the same operations, the same bits, as one by one)."""
        todo = [t for t in dict.fromkeys(taus) if (t, n_cheb, refine) not in self._roots]
        if todo:
            for t, s in zip(todo, self._rightmost_many(todo, n_cheb, refine)):
                self._roots[(t, n_cheb, refine)] = s
        return [self._roots[(t, n_cheb, refine)] for t in taus]

    def _rightmost_many(self, taus, n_cheb, refine) -> list[complex]:
        A, A1 = self.A, self.A1
        lams, by_size = {}, {}
        for t in taus:
            if t == 0.0:
                lams[t] = eigvals(A + A1)
            else:
                by_size.setdefault(self.nodes(t) if n_cheb is None else int(n_cheb),
                                   []).append(t)
        for N, ts in by_size.items():
            stacked = eigvals(np.stack([self.generator(t, N) for t in ts]))
            lams.update(zip(ts, stacked))
        s = {t: lams[t][np.argmax(lams[t].real)] for t in taus}
        delayed = [t for t in taus if t > 0.0]
        if refine and delayed:
            polished = _newton_roots(A, A1, delayed, [complex(s[t]) for t in delayed])
            for t, s_new in zip(delayed, polished):
                if s_new is not None and abs(s_new - s[t]) < 1e-3 * (1.0 + abs(s[t])):
                    s[t] = s_new
        out = []
        for t in taus:
            r = complex(s[t])
            out.append(r if r.imag >= 0 else r.conjugate())
        return out


def _solve_each(M, R):
    """np.linalg.solve of every matrix of a stack; the matrices that are exactly singular
    are marked (their solutions left zero) instead of failing the whole stack."""
    try:
        return solve(M, R), np.zeros(len(M), bool)
    except np.linalg.LinAlgError:
        X, singular = np.zeros_like(R), np.zeros(len(M), bool)
        for k in range(len(M)):
            try:
                X[k] = solve(M[k], R[k])
            except np.linalg.LinAlgError:
                singular[k] = True
        return X, singular


def _newton_roots(A, A1, taus, s0, iters: int = 20) -> list:
    """Newton on f(s) = det(s I - A - A1 e^{-s tau}) for each delay of ``taus`` from its
    start in ``s0``: s <- s - 1 / tr(M(s)^{-1} M'(s)), M'(s) = I + tau A1 e^{-s tau},
    until the step is below 1e-15 max(1, |s|) or after ``iters`` steps. Returns, per
    delay, the refined root (the current point where M(s) is exactly singular: already on
    the root), or None where the step breaks down."""
    eye = np.eye(A.shape[0])
    taus = np.asarray(taus, dtype=float)
    s = np.asarray(s0, dtype=complex).copy()
    out: list = [None] * len(taus)
    active = list(range(len(taus)))
    for _ in range(iters):
        if not active:
            break
        idx = np.array(active)
        sa, ta = s[idx], taus[idx]
        e = np.exp(-sa * ta)[:, None, None]
        M = sa[:, None, None] * eye - A - A1 * e
        Md = eye + ta[:, None, None] * A1 * e
        X, singular = _solve_each(M, Md)
        g = np.trace(X, axis1=1, axis2=2)
        going = []
        for k, i in enumerate(active):
            if singular[k]:
                out[i] = s[i]
            elif g[k] == 0 or not np.isfinite(g[k]):
                out[i] = None
            else:
                step = 1.0 / g[k]
                s[i] = s[i] - step
                if abs(step) <= 1e-15 * max(1.0, abs(s[i])):
                    out[i] = s[i]
                else:
                    going.append(i)
        active = going
    for i in active:
        out[i] = s[i]
    return out


def rightmost_root_continuous(A, A1, tau: float, n_cheb: int | None = None,
                              refine: bool = True) -> complex:
    """Rightmost characteristic root of x'(t) = A x(t) + A1 x(t - tau).

    Roots of det(s I - A - A1 e^{-s tau}) = 0.  tau = 0 gives the rightmost eigenvalue of
    A + A1.  For tau > 0 the infinitesimal generator of the DDE is discretised by
    Chebyshev collocation on n_cheb + 1 nodes (Breda, Maset & Vermiglio, 2005; see
    ``_DelayLoop.generator``); its rightmost eigenvalue converges spectrally to the
    rightmost root.  Default n_cheb = 12 + ceil(0.6 tau (rho(A) + ||A1||)), at most 150.
    With ``refine`` the result is polished by Newton on the determinant (accepted only if
    it moves by less than 1e-3 (1 + |s|), i.e. stays on the same root).  Of a conjugate
    pair the root with Im s >= 0 is returned.
    """
    A = _as_square(A, "A")
    A1 = _as_square(A1, "A1")
    tau = float(tau)
    if tau < 0:
        raise ValueError(f"tau must be >= 0, got {tau}")
    return _DelayLoop(A, A1).rightmost(tau, n_cheb, refine)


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


def _worst_case_continuous(A, K, tau_bar, n_grid=41, n_cheb=None, refine=True, loop=None):
    """(worst rightmost real part, tau attaining it) over [0, tau_bar]; see above.
    ``loop``: the :class:`_DelayLoop` of (A, -K), when the caller already has one."""
    A = _as_square(A, "A")
    A1 = -_as_square(K, "K")
    tau_bar = float(tau_bar)
    if tau_bar < 0:
        raise ValueError(f"tau_bar must be >= 0, got {tau_bar}")
    loop = _DelayLoop(A, A1) if loop is None else loop

    def f(t):
        return loop.rightmost(float(t), n_cheb).real

    if tau_bar == 0.0:
        return f(0.0), 0.0
    taus = np.linspace(0.0, tau_bar, max(int(n_grid), 2))
    vals = np.array([r.real for r in loop.rightmost_many([float(t) for t in taus], n_cheb)])
    i = int(np.argmax(vals))
    best, best_tau = float(vals[i]), float(taus[i])
    if refine:
        lo = taus[max(i - 1, 0)]
        hi = taus[min(i + 1, len(taus) - 1)]
        res = bounded_scalar(lambda t: -f(t), lo, hi, xatol=1e-7 * max(1.0, tau_bar))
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
    certified: the loop is stable for every admissible delay, with its worst-case rate
        negative (below 1) by more than ``rate_tolerance`` (:func:`rate_tolerance`).
    reasons: why not (empty when certified).
    """

    delay_margin: float | int
    decay_rate: float
    tau_bar: float | int
    omega_max: float
    certified: bool
    reasons: tuple[str, ...] = ()
    margin_is_lower_bound: bool = False
    rate_tolerance: float = 0.0


def certify(A, K, tau_bar, time: str, tau_limit: int | None = None,
            progress=None) -> Certificate:
    """Certify x' = A x - K x(t - tau) (resp. x(t+1) = A x(t) - K x(t - tau)) on [0, tau_bar].

    continuous: certified iff A - K is Hurwitz, delay_margin_continuous > tau_bar (1 +
        MARGIN_RESOLUTION) (:func:`margin_clears`) and decay_rate_continuous(A, K, tau_bar)
        < -tol;
    discrete (integer tau_bar): certified iff delay_margin_discrete >= tau_bar (every
        integer delay 0..tau_bar stable) and decay_rate_discrete(A, K, tau_bar) < 1 - tol.
        The margin is searched up to ``tau_limit`` (default min(2 tau_bar + 10,
        tau_bar + 200)); if the loop is stable up to there the reported margin is a lower
        bound (``margin_is_lower_bound``).
    tol = :func:`rate_tolerance` (A, K): a rate within tol of the stability boundary is
    decided by rounding, so it does not certify.
    """
    A = _as_square(A, "A")
    K = _as_square(K, "K")
    check_time(time)
    om = omega_max(A, time)
    tol = rate_tolerance(A, K)
    reasons: list[str] = []
    if time == "continuous":
        tau_bar = float(tau_bar)
        if tau_bar < 0:
            raise ValueError(f"tau_bar must be >= 0, got {tau_bar}")
        hurwitz = bool(np.max(eigvals(A - K).real) < 0.0)
        margin = delay_margin_continuous(A, K)
        rate = decay_rate_continuous(A, K, tau_bar)
        if not hurwitz:
            reasons.append("the loop A - K is not Hurwitz: unstable already without delay")
        elif not margin_clears(margin, tau_bar):
            sm, st = distinct(margin, tau_bar)
            reasons.append(f"delay margin {sm} does not exceed tau_bar = {st} by the "
                           f"certificate's resolution (relative {MARGIN_RESOLUTION:.0e})")
        if not rate < -tol:
            reasons.append(f"worst-case rightmost root real part {rate:.6g} over "
                           f"[0, {tau_bar:.6g}] is not below -{tol:.1e} (the certificate's "
                           f"resolution)")
        return Certificate(float(margin), float(rate), tau_bar, om, not reasons, tuple(reasons),
                           rate_tolerance=tol)

    if float(tau_bar) != int(tau_bar) or int(tau_bar) < 0:
        raise ValueError(f"discrete tau_bar must be a non-negative integer, got {tau_bar}")
    tau_bar = int(tau_bar)
    limit = (min(2 * tau_bar + 10, tau_bar + 200) if tau_limit is None
             else max(int(tau_limit), tau_bar))
    loop = _DiscreteLoop(A, K)
    if progress is not None:
        progress(f"certificate: worst case over delays 0..{tau_bar}")
    rate = float(loop.worst(range(tau_bar + 1)))
    # an upper bound below 1 already shows every delay up to tau_bar stable
    margin, start = limit, (tau_bar + 1 if rate < 1.0 else 0)
    for tau in range(start, limit + 1):
        if progress is not None and tau % 50 == 0:
            progress(f"certificate: delay {tau} of up to {limit}")
        if not loop.inside(tau, 1.0, fine=True):
            margin = tau - 1
            break
    if margin < 0:
        reasons.append("the loop A - K is not Schur: unstable already without delay")
    elif margin < tau_bar:
        reasons.append(f"delay margin {margin} steps is below tau_bar = {tau_bar} "
                       f"(delay {margin + 1} is unstable)")
    # the rate is an upper bound: where it does not clear 1 - tol, every delay is tested
    # at that radius itself (the tuner's predicate, certifies_discrete)
    elif not (rate < 1.0 - tol or loop.all_inside(tau_bar, 1.0 - tol)):
        reasons.append(f"worst-case spectral radius {rate:.10g} over delays 0..{tau_bar} "
                       f"is not below 1 - {tol:.1e} (the certificate's resolution)")
    return Certificate(int(margin), rate, tau_bar, om, not reasons, tuple(reasons),
                       margin_is_lower_bound=(margin == limit), rate_tolerance=tol)
