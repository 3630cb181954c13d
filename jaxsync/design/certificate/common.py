"""What the two time domains' delay certificates share: the certificate's resolutions, the
``omega-max`` frequency, and the :class:`Certificate` that both return.

The single-delay loop (docs/math.md section 6) is

    continuous:  x'(t)   = A x(t) - K x(t - tau),   tau in [0, tau_bar] (real),
    discrete:    x(t+1)  = A x(t) - K x(t - tau),   tau in {0, 1, ..., tau_bar} (integer),

with the n x n loop matrix K; :mod:`.continuous` and :mod:`.discrete` certify it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ...models.time import Time, check_time
from ..dense import eigvals, norm2

__all__ = [
    "MARGIN_RESOLUTION",
    "RATE_RESOLUTION",
    "Certificate",
    "margin_clears",
    "omega_max",
    "rate_tolerance",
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


def _as_square(M, name: str) -> np.ndarray:
    M = np.atleast_2d(np.asarray(M, dtype=float))
    if M.ndim != 2 or M.shape[0] != M.shape[1]:
        raise ValueError(f"{name} must be a square matrix, got shape {M.shape}")
    return M


def omega_max(A, time: Time | str, tol: float = 1e-6) -> float:
    """Largest frequency of a marginally stable eigenvalue of A (paper ``omega-max``/``-d``).

    continuous (``omega-max``):  omega_max = max{ omega >= 0 : det(j omega I - A) = 0 },
        and 0 if A is Hurwitz;
    discrete (``omega-max-d``):  omega_max = max{ omega in [0, pi] :
        det(e^{j omega} I - A) = 0 }, and 0 if A is Schur.

    An eigenvalue counts as lying on the imaginary axis (unit circle) when
    |Re lambda| <= tol * max(1, ||A||_2)  (resp. | |lambda| - 1 | <= tol * max(1, ||A||_2)).
    The default tol = 1e-6 accommodates the ~eps^(1/k) error of computed eigenvalues of
    Jordan blocks of size k <= 3 (chains of integrators).  Eigenvalues strictly outside the
    closed left half plane (closed unit disc) are ignored here; the protocol design refuses
    such targets separately.
    """
    A = _as_square(A, "A")
    time = check_time(time)
    lam = eigvals(A)
    scale = max(1.0, norm2(A))
    if time.discrete:
        on_circle = np.abs(np.abs(lam) - 1.0) <= tol * scale
        freqs = np.abs(np.angle(lam[on_circle]))
    else:
        on_axis = np.abs(lam.real) <= tol * scale
        freqs = np.abs(lam.imag[on_axis])
    return float(freqs.max()) if freqs.size else 0.0


@dataclass(frozen=True)
class Certificate:
    """Result of :func:`~jaxsync.design.certificate.certify` for the single-delay loop with
    loop matrix K.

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
