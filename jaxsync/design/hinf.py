"""A sound H-infinity norm: SLICOT's AB13DD, verified (and where it missed, refined) by the
imaginary-axis eigenvalues of the Hamiltonian.

For G(s) = C (s I - A)^{-1} B + D with A Hurwitz, ||G||_inf = sup over w of
sigma_max(G(j w)). SLICOT's AB13DD (slycot.ab13dd) returns a gain it attains at a peak
frequency, so it is a lower bound; it can be a *local* peak (a lightly damped loop with two
peaks of nearly equal height), and a certificate that reads it as the norm can certify what
is not. This module makes it an upper bound by the test of Boyd, Balakrishnan & Kabamba
(1989), "A bisection method for computing the H-infinity norm of a transfer matrix and
related problems", Math. Control Signals Systems 2, 207-219:

    for gamma > sigma_max(D), with R = gamma^2 I - D^T D,

        H(gamma) = [ A + B R^{-1} D^T C              B R^{-1} B^T              ]
                   [ -C^T (I + D R^{-1} D^T) C      -(A + B R^{-1} D^T C)^T   ]

    has j w as an eigenvalue  iff  gamma is a singular value of G(j w);

so ||G||_inf < gamma iff H(gamma) has no eigenvalue on the imaginary axis (and gamma >
||D||). The check is the iteration of Bruinsma & Steinbuch (1990), "A fast algorithm to
compute the H-infinity-norm of a transfer function matrix", Systems & Control Letters 14,
287-293: with g the best gain attained so far (AB13DD's to start with),

    1. gamma = g (1 + VERIFY_RTOL); the eigenvalues of H(gamma) within IMAG_RTOL ||H||_1 of
       the imaginary axis give the candidate frequencies w_1 < ... < w_k (|Im|);
    2. sigma_max(G(j w)) is evaluated at every w_i and at points between consecutive
       ones: the midpoint (w_i + w_{i+1}) / 2 of Bruinsma-Steinbuch and, so that a round
       gets close to the peak, the other eighths, arithmetic and geometric (for the
       intervals that span decades); a genuine crossing pair w_a < w_b bounds an
       interval where sigma_max > gamma, and some midpoint lies inside it, whatever
       spurious candidates lie between;
    3. where the largest value exceeds gamma, g becomes that value (attained at its w)
       and the iteration repeats; otherwise no frequency exceeds gamma and it stops.

The result (gain g, frequency w) is attained, so g <= ||G||_inf, and verified:

    ||G||_inf <= g (1 + VERIFY_RTOL).

Where AB13DD found the global peak, step 1 finds no eigenvalue (or only spurious ones),
and its value is returned unchanged. The eigenvalue test is generous (IMAG_RTOL relative to
||H||_1, far above the rounding of an eigenvalue of H that is simple); a spurious
candidate costs one evaluation and cannot lower the result.

**Discrete time** (G(z) = C (z I - A)^{-1} B + D on the unit circle, A Schur) by the
bilinear map z = (1 + s) / (1 - s), which sends the unit circle onto the imaginary axis
(z = e^{j theta} for s = j tan(theta / 2)) and so preserves the norm:
G(z) = Gc(s) with, M = I + A (invertible: A is Schur),

    Ac = (A - I) M^{-1} (Hurwitz),   Bc = B,   Cc = 2 C M^{-2},   Dc = D - C M^{-1} B,

and the test above runs on (Ac, Bc, Cc, Dc), the gains evaluated on G(e^{j theta}) at
theta = 2 arctan(w) and the frequency reported as theta in [0, pi].
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from ..models.time import Time, check_time
from .dense import eigvals, norm2, solve, svdvals

__all__ = ["HINF_RTOL", "IMAG_RTOL", "VERIFY_RTOL", "HinfNorm", "hinf_norm", "is_stable"]

#: relative tolerance passed to AB13DD
HINF_RTOL = 1e-10
#: the returned gain g is verified: ||G||_inf <= g (1 + VERIFY_RTOL)
VERIFY_RTOL = 1e-9
#: an eigenvalue of H(gamma) is a candidate imaginary one when |Re| <= IMAG_RTOL ||H||_1
IMAG_RTOL = 1e-6
#: where between two consecutive candidates sigma_max is evaluated (fractions of the way)
_T = np.arange(1, 8) / 8.0
#: the refinement stops after this many rounds (it converges quadratically in practice)
MAX_ROUNDS = 100


class HinfNorm(NamedTuple):
    """:func:`hinf_norm`: ``gain`` = sigma_max(G) at ``frequency`` (attained, so a lower
    bound) with ||G||_inf <= gain (1 + VERIFY_RTOL); ``frequency`` is ``inf`` where the
    peak is at infinite frequency (continuous time, the value ||D||_2)."""

    gain: float
    frequency: float


def is_stable(M: np.ndarray, time: Time) -> bool:
    """Whether M is Hurwitz (continuous) or Schur (discrete)."""
    lam = eigvals(M)
    return bool(np.max(np.abs(lam)) < 1.0) if time.discrete \
        else bool(np.max(lam.real) < 0.0)


def _sigma_max(A, B, C, D, points: np.ndarray) -> np.ndarray:
    """sigma_max(C (x I - A)^{-1} B + D) at each complex x of ``points`` (inf: ||D||_2)."""
    out = np.empty(len(points))
    fin = np.isfinite(points)
    if not fin.all():
        out[~fin] = norm2(D)
    if fin.any():
        x = points[fin]
        n = A.shape[0]
        M = x[:, None, None] * np.eye(n) - A
        rhs = np.ascontiguousarray(np.broadcast_to(B.astype(complex), (len(x),) + B.shape))
        out[fin] = svdvals(C @ solve(M, rhs) + D)[:, 0]
    return out


def _hamiltonian(A, B, C, D, gamma: float) -> np.ndarray:
    """H(gamma) of the module docstring (gamma > sigma_max(D))."""
    n = A.shape[0]
    R = gamma * gamma * np.eye(B.shape[1]) - D.T @ D
    Ri = solve(R, np.hstack([D.T @ C, B.T]))
    Ri_Dt_C, Ri_Bt = Ri[:, :n], Ri[:, n:]
    F = A + B @ Ri_Dt_C
    H = np.empty((2 * n, 2 * n))
    H[:n, :n] = F
    H[:n, n:] = B @ Ri_Bt
    H[n:, :n] = -(C.T @ C + (C.T @ D) @ Ri_Dt_C)
    H[n:, n:] = -F.T
    return H


def _candidates(H: np.ndarray) -> np.ndarray:
    """The frequencies w >= 0 of the eigenvalues of H within IMAG_RTOL ||H||_1 of the
    imaginary axis, sorted, unique."""
    lam = eigvals(H)
    tol = IMAG_RTOL * max(float(np.abs(H).sum(axis=0).max()), np.finfo(float).tiny)
    return np.sort(lam.imag[(np.abs(lam.real) <= tol) & (lam.imag >= 0.0)])


def _refine(Ac, Bc, Cc, Dc, gain: float, freq: float, evaluate) -> tuple[float, float]:
    """Steps 1-3 of the module docstring on the continuous-time (Ac, Bc, Cc, Dc) from the
    attained (gain, freq); ``evaluate(w)`` gives sigma_max at the axis frequencies w."""
    d_norm = norm2(Dc)
    scale = max(norm2(Cc) * norm2(Bc), d_norm)
    if scale == 0.0:
        return 0.0, freq                  # G is identically 0
    for _ in range(MAX_ROUNDS):
        # at g = 0 (G vanishing on the axis so far) the test level is a resolution above
        gamma = max(gain * (1.0 + VERIFY_RTOL), VERIFY_RTOL * scale, d_norm * (1.0 + 1e-15))
        ws = _candidates(_hamiltonian(Ac, Bc, Cc, Dc, gamma))
        if ws.size == 0:
            return gain, freq
        lo, hi = ws[:-1, None], ws[1:, None]
        pos = lo > 0.0                    # geometric points where the interval is (0, inf)
        ratio = np.where(pos, hi, 1.0) / np.where(pos, lo, 1.0)
        pts = np.concatenate([ws, (lo + _T * (hi - lo)).ravel(), (lo * ratio ** _T).ravel()])
        vals = evaluate(pts)
        i = int(np.argmax(vals))
        if not vals[i] > gamma:
            return gain, freq             # only spurious candidates: nothing exceeds gamma
        gain, freq = float(vals[i]), float(pts[i])
    raise RuntimeError("the H-infinity refinement did not converge")


def _bilinear(A, B, C, D):
    """(Ac, Bc, Cc, Dc) of the module docstring: G(z) = Gc(s), z = (1 + s) / (1 - s)."""
    M = np.eye(A.shape[0]) + A
    Mi_B = np.linalg.solve(M, B)
    C_Mi = np.linalg.solve(M.T, C.T).T
    Ac = np.linalg.solve(M.T, (A - np.eye(A.shape[0])).T).T
    Cc = 2.0 * np.linalg.solve(M.T, C_Mi.T).T
    return Ac, B, Cc, D - C @ Mi_B


def hinf_norm(A, B, C, D, time: Time | str) -> HinfNorm:
    """(gain, frequency) of G = C (s I - A)^{-1} B + D (discrete: z, unit circle, frequency
    in [0, pi]): AB13DD with relative tolerance HINF_RTOL, verified and, where it returned
    a local peak, refined by the Hamiltonian test of the module docstring, so that the
    gain is attained and ||G||_inf <= gain (1 + VERIFY_RTOL). A must be Hurwitz (Schur):
    a ValueError otherwise."""
    from slycot import ab13dd
    time = check_time(time)
    A, B, C, D = (np.asarray(M, dtype=float) for M in (A, B, C, D))
    if not is_stable(A, time):
        raise ValueError("hinf_norm needs a stable A (Hurwitz in continuous time, Schur in "
                         "discrete time)")
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    dico = "D" if time.discrete else "C"
    gpeak, fpeak = ab13dd(dico, "I", "N", "D", n, m, p, A, np.eye(n), B, C, D, HINF_RTOL)
    gpeak, fpeak = float(gpeak), float(fpeak)
    if time.discrete:
        def evaluate(w):
            return _sigma_max(A, B, C, D, np.exp(2j * np.arctan(w)))
        w0 = math.tan(0.5 * fpeak) if fpeak < math.pi else math.inf
        g, w = _refine(*_bilinear(A, B, C, D), gpeak, w0, evaluate)
        return HinfNorm(g, fpeak if g == gpeak else 2.0 * math.atan(w))

    def evaluate(w):
        return _sigma_max(A, B, C, D, 1j * w)
    return HinfNorm(*_refine(A, B, C, D, gpeak, fpeak, evaluate))
