"""The continuous-time delay certificate of the single-delay loop

    x'(t) = A x(t) - K x(t - tau),   tau in [0, tau_bar]   (docs/math.md section 6),

with NumPy/SciPy only:

* the exact delay margin (Chen, Gu & Nett 1995: the unit-modulus eigenvalues of a
  quadratic pencil give every crossing of the imaginary axis, Newton-refined),
* the rightmost characteristic root of x' = A x + A1 x(t - tau) by Chebyshev collocation
  of the DDE's infinitesimal generator (Breda, Maset & Vermiglio), Newton-refined,
* the worst-case rightmost real part over [0, tau_bar], and
* :func:`certify_continuous`, the :class:`~.common.Certificate` of all of it.

All inputs are real float64 arrays; outputs are Python floats.
"""

from __future__ import annotations

import functools
import math

import numpy as np

# scipy.linalg is imported inside the functions that use it, so that a cached design
# (jaxsync simulate, study) loads without it

from ...models.time import Time
from ..dense import eigvals, norm2, solve, svdvals
from ..minimize import bounded_scalar
from ..report import distinct
from .common import (MARGIN_RESOLUTION, Certificate, _as_square, _TWO_PI, margin_clears,
                     omega_max, rate_tolerance)

__all__ = [
    "certify_continuous",
    "decay_rate_continuous",
    "delay_margin_continuous",
    "rightmost_root_continuous",
]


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
    """Exact delay margin of x'(t) = A x(t) - K x(t - tau) (docs/math.md section 6).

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
    general-purpose set-up, which outweighs the products of the small generator
    matrices."""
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
    of x'(t) = A x(t) - K x(t - tau)  (docs/math.md section 6).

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



def certify_continuous(A, K, tau_bar, tau_limit: int | None = None,
                       progress=None) -> Certificate:
    """Certify x' = A x - K x(t - tau) on [0, tau_bar]: certified iff A - K is Hurwitz,
    delay_margin_continuous > tau_bar (1 + MARGIN_RESOLUTION) (:func:`margin_clears`) and
    decay_rate_continuous(A, K, tau_bar) < -tol, tol = :func:`rate_tolerance` (A, K) (a
    rate within tol of the axis is decided by rounding, so it does not certify).
    ``tau_limit`` and ``progress`` are the discrete certificate's; they are not used here."""
    A = _as_square(A, "A")
    K = _as_square(K, "K")
    om = omega_max(A, Time.CONTINUOUS)
    tol = rate_tolerance(A, K)
    reasons: list[str] = []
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
