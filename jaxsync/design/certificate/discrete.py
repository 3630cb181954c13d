"""The discrete-time delay certificate of the single-delay loop

    x(t+1) = A x(t) - K x(t - tau),   tau in {0, 1, ..., tau_bar}   (docs/math.md section 6),

with NumPy only: each integer delay is a finite-dimensional system, the lifted companion
matrix of :func:`lifted_matrix`. Its stability is decided by the eigenvalues of the
rank-reduced lifting where that is small, and by the argument principle on circles beyond
(:class:`_DiscreteLoop`); this gives the spectral radii, the integer delay margin, the
worst-case spectral radius over 0..tau_bar and :func:`certify_discrete`.

All inputs are real float64 arrays; outputs are Python floats / ints.
"""

from __future__ import annotations

import math

import numpy as np

from ...models.time import Time
from ..dense import eigvals, norm2
from .common import Certificate, _as_square, _TWO_PI, omega_max, rate_tolerance

__all__ = [
    "DISCRETE_RESOLUTION",
    "certifies_discrete",
    "certify_discrete",
    "decay_rate_discrete",
    "delay_margin_discrete",
    "lifted_matrix",
    "spectral_radius_discrete",
]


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
    characteristic equation, z != 0); None if it does not converge. An iterate so far
    inside the circle that z^{-tau b} overflows is no root near it: the iteration stops
    there (the floating-point overflow is expected, and not reported)."""
    n = G.shape[0] - 1
    e = (np.arange(n + 1)[:, None] - tau * np.arange(n + 1)[None, :]).astype(float)
    best, best_f = None, math.inf
    for _ in range(iters):
        if z == 0 or not np.isfinite(z):
            break
        with np.errstate(over="ignore", invalid="ignore"):
            p = np.exp(e * np.log(z))                 # z^(a - tau b)
            f, df = np.sum(G * p), np.sum(G * e * p) / z
        if not (np.isfinite(f) and np.isfinite(df)):
            break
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
        every root (:func:`_roots_outside`), located from ``above`` (a radius shown to have
        roots outside, 0 if none) by steps growing fourfold and then bisection to a
        relative ``rtol``: an upper bound within rtol of the radius. A circle the sampling
        cannot decide is tested finely (:meth:`test`); one still undecided is no end of
        the bracket, whose lower end is always a circle shown to have roots outside it."""
        if self.r == 0 or self._size(tau) <= _EIG_RADIUS:
            return self._eig_radius(tau)
        if above > 0.0:
            lo, step = float(above), rtol
            hi = lo * (1.0 + step)
            while True:
                held = self._decided(tau, min(hi, self.bound))
                if held:
                    break
                if held is False:
                    lo = hi
                step = 4.0 * step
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
        # a circle well inside 1 may overflow z^{-tau b}: those samples are not finite and
        # sort last, so Newton starts from the finite ones of smallest |f|
        with np.errstate(over="ignore", invalid="ignore"):
            F = np.einsum("ab,mab->m", self.G, np.exp(e[None] * np.log(z)[:, None, None]))
        F = np.where(np.isfinite(F), F, np.inf)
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
        # samples where z^{-tau b} overflows are not finite: no minima there
        with np.errstate(over="ignore", invalid="ignore"):
            F = np.abs(np.einsum("ab,mab->m", self.G,
                                 np.exp(e[None] * np.log(z)[:, None, None])))
        F = np.where(np.isfinite(F), F, np.inf)
        minima = np.flatnonzero(np.isfinite(F) & (F <= np.roll(F, 1))
                                & (F <= np.roll(F, -1)))
        roots: list[complex] = []
        for k in minima[np.argsort(F[minima])][:4 * m + 4]:
            root = _newton_discrete(self.G, tau, complex(z[k]))
            if (root is not None and r * (1 - d) < abs(root) < r * (1 + d)
                    and all(abs(root - q) > 1e-9 * r for q in roots)):
                roots.append(root)
        if len(roots) != m:
            return None
        return all(abs(q) < r for q in roots)

    def test(self, tau: int, r: float, fine: bool = False) -> bool | None:
        """Whether every root of the loop with delay tau lies in the open disc |z| < r:
        True, False (some root on or beyond the circle), or None (undecided). ``fine``:
        sample finely enough to decide roots down to about 1e-5 r from the circle and
        solve for the roots nearer than that (:meth:`_near_circle`), else to about 1e-4.
        Liftings up to size _EIG_TEST are decided by their eigenvalues, and so are those
        up to size _EIG_FALLBACK that the sampling cannot decide; larger ones are sampled
        finely at once (the same halvings as the default sampling, continued)."""
        size = self._size(tau)
        if self.r == 0 or size <= _EIG_TEST:
            return self._eig_radius(tau) < r
        fine_now = fine and size > _EIG_FALLBACK
        out = _roots_outside(self.G, self.r, tau, r, _FINE_SAMPLES if fine_now else 0)
        if out is None and size <= _EIG_FALLBACK:
            return self._eig_radius(tau) < r
        if out is None and fine:
            return self._near_circle(tau, r)
        return None if out is None else out == 0

    def _decided(self, tau: int, r: float) -> bool | None:
        """:meth:`test` by the default sampling, and finely where that is undecided."""
        held = self.test(tau, r)
        return self.test(tau, r, fine=True) if held is None else held

    def inside(self, tau: int, r: float, fine: bool = False) -> bool:
        """Every root of the loop with delay tau lies in the open disc |z| < r (a root on
        the circle to rounding counts as outside), by :meth:`test`; undecided counts as
        outside (the stability tests of the margin and the certified set use ``fine``)."""
        return self.test(tau, r, fine) is True

    def all_inside(self, tau_bar: int, r: float) -> bool:
        """Every delay 0..tau_bar has all its roots in |z| < r (fine tests, the largest
        delay first)."""
        return all(self.inside(t, r, fine=True) for t in range(int(tau_bar), -1, -1))

    def worst(self, taus, rtol: float = DISCRETE_RESOLUTION) -> float:
        """max over ``taus`` of the spectral radius, an upper bound resolved to a relative
        ``rtol`` where delays beyond size _EIG_RADIUS take part: the small ones by their
        eigenvalues; then the large ones from the largest down, each tested against the
        running maximum (:meth:`_decided`) and its radius located only when it is not
        shown to lie inside it: from the running maximum up where the test shows a root
        beyond it, from the whole range where the test stays undecided. Every delay's
        radius is then at most the result, and the result within rtol of some delay's
        radius (no bracket rests on an undecided test, so the errors do not add up)."""
        taus = sorted({int(t) for t in taus})
        small = [t for t in taus if self.r == 0 or self._size(t) <= _EIG_RADIUS]
        large = [t for t in taus if t not in set(small)]
        best = max((self._eig_radius(t) for t in small), default=0.0)
        for tau in reversed(large):
            held = self._decided(tau, best) if best > 0.0 else False
            if held:
                continue
            bracket = best if held is False else 0.0
            best = max(best, self.radius(tau, above=bracket, rtol=rtol))
        return best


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
    """Discrete delay margin of x(t+1) = A x(t) - K x(t - tau) (docs/math.md section 6).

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



def certify_discrete(A, K, tau_bar, tau_limit: int | None = None,
                     progress=None) -> Certificate:
    """Certify x(t+1) = A x(t) - K x(t - tau) for the integer delays 0..tau_bar: certified
    iff delay_margin_discrete >= tau_bar (every integer delay 0..tau_bar stable) and
    decay_rate_discrete(A, K, tau_bar) < 1 - tol, tol = :func:`rate_tolerance` (A, K) (a
    radius within tol of the circle is decided by rounding, so it does not certify). The
    margin is searched up to ``tau_limit`` (default min(2 tau_bar + 10, tau_bar + 200)); if
    the loop is stable up to there the reported margin is a lower bound
    (``margin_is_lower_bound``). ``progress``, if given, is called with a one-line status
    now and then."""
    A = _as_square(A, "A")
    K = _as_square(K, "K")
    om = omega_max(A, Time.DISCRETE)
    tol = rate_tolerance(A, K)
    reasons: list[str] = []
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
