"""The certified set of the protocol parameters (rho, eps), docs/math.md section 6.

(rho, eps) is certified for tau_bar when the single-delay loop x' = A x - B K(rho, eps)
x(t - tau) has an exact delay margin above tau_bar (continuous time, Chen-Gu-Nett,
:func:`~jaxsync.design.certificate.margin_clears`), resp. when every integer delay
0..tau_bar is Schur stable (discrete time,
:func:`~jaxsync.design.certificate.certifies_discrete`). Numerically, for the targets
tested (tests/test_tune.py) the margin is non-increasing in eps for fixed rho, so the
certified eps for a rho form an interval (0, eps_max(rho)); :func:`eps_max` does not rely
on it: it scans a log grid downwards from the given upper end and bisects the first
certified/uncertified bracket, which returns the largest certified eps below the upper
end at the bisection resolution (exact whenever the certified set is an interval).

The tuner (:mod:`jaxsync.tune`) keeps its iterates in this set with :func:`project`.
"""

from __future__ import annotations

import math
import warnings

import numpy as np

from ..errors import DesignError
from ..models.time import check_time
from .blas import single_blas_thread
from .certificate import (certifies_discrete, delay_margin_continuous, delay_margin_discrete,
                          margin_clears, omega_max)
from .protocol import feedback_gain, low_gain_riccati

__all__ = ["certified", "eps_max", "gain", "margin", "paper_rule", "project"]


def gain(A, B, rho, eps, time):
    """The protocol gain K(rho, eps) (docs/math.md section 5) with the low-gain Riccati
    solution's ill-conditioning warnings silenced (tiny eps is still a valid gain)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")      # tiny eps: ill-conditioned but still a gain
        P = low_gain_riccati(A, B, eps, time)
    return feedback_gain(A, B, P, rho, time)


@single_blas_thread
def margin(A, B, rho: float, eps: float, time: str, tau_limit: int | None = None):
    """Exact delay margin of the single-delay loop of (rho, eps) (docs/math.md section 6):
    continuous: ``delay_margin_continuous(A, B K)``; discrete: ``delay_margin_discrete(A,
    B K, tau_limit)`` (a lower bound when it equals tau_limit).  A failed Riccati solve
    gives 0 (continuous) / -1 (discrete)."""
    time = check_time(time)
    try:
        K = gain(A, B, rho, eps, time)
    except DesignError:
        return 0.0 if time.continuous else -1
    if time.continuous:
        return float(delay_margin_continuous(A, B @ K))
    return int(delay_margin_discrete(A, B @ K, int(tau_limit)))


def certified(A, B, rho: float, eps: float, time: str, tau_bar) -> bool:
    """margin clears tau_bar by the certificate's resolution (continuous,
    :func:`~jaxsync.design.certificate.margin_clears`) resp. all integer delays 0..tau_bar
    stable with the worst spectral radius below 1 by the certificate's resolution
    (discrete, :func:`~jaxsync.design.certificate.certifies_discrete`)."""
    time = check_time(time)
    if time.continuous:
        return margin_clears(margin(A, B, rho, eps, time), tau_bar)
    try:
        K = gain(A, B, rho, eps, time)
    except DesignError:
        return False
    return certifies_discrete(A, B @ K, int(tau_bar))


def eps_max(A, B, rho: float, time: str, tau_bar, upper: float, lower: float = 1e-8,
            rtol: float = 1e-6, per_decade: int = 4):
    """Largest certified eps in [lower, upper] for this rho (None if there is none).

    Scans eps = upper, upper / 10^(1/per_decade), ... down to ``lower``; the first
    certified point g and the uncertified one above it are bisected in log eps until
    their ratio is below 1 + rtol; the certified end is returned (so the result is always
    certified).  If the certified eps form an interval (0, eps*] (numerically so, see the
    module docstring) this is min(upper, eps*) to relative accuracy rtol.
    """
    ok = lambda e: certified(A, B, rho, e, time, tau_bar)  # noqa: E731
    hi = float(upper)
    if ok(hi):
        return hi
    lg_hi, lg_lo = math.log(hi), math.log(lower)
    step = math.log(10.0) / per_decade
    g = None
    k = 1
    while True:
        le = max(lg_hi - k * step, lg_lo)
        if ok(math.exp(le)):
            g = le
            break
        if le <= lg_lo:
            return None
        k += 1
    a, b = g, min(g + step, lg_hi)          # a certified, b not
    while b - a > math.log1p(rtol):
        mid = 0.5 * (a + b)
        if ok(math.exp(mid)):
            a = mid
        else:
            b = mid
    return math.exp(a)


def project(A, B, time: str, tau_bar, theta, prev, rho_box: tuple, eps_box: tuple,
            eps_rtol: float = 1e-6):
    """Projection of theta = (log rho, log eps) into the certified set.

    1. clip rho and eps to the boxes;  2. keep eps if certified, else lower it to the
    largest certified eps below it (:func:`eps_max`);  3. if this rho has no certified eps
    in the box, move rho halfway back to the previous (certified) iterate ``prev`` and
    repeat (at most 30 halvings, then prev itself).  Returns (theta, projected: bool).
    """
    lr_lo, lr_hi = math.log(rho_box[0]), math.log(rho_box[1])
    le_lo, le_hi = math.log(eps_box[0]), math.log(eps_box[1])
    lr = min(max(float(theta[0]), lr_lo), lr_hi)
    le = min(max(float(theta[1]), le_lo), le_hi)
    moved = (lr, le) != (float(theta[0]), float(theta[1]))
    for _ in range(30):
        rho, eps = math.exp(lr), math.exp(le)
        if certified(A, B, rho, eps, time, tau_bar):
            return np.array([lr, le]), moved
        em = eps_max(A, B, rho, time, tau_bar, upper=eps, lower=eps_box[0],
                     rtol=eps_rtol)
        if em is not None:
            return np.array([lr, math.log(em)]), True
        lr = 0.5 * (lr + float(prev[0]))
        moved = True
    return np.array(prev, float), True


def paper_rule(A, B, time: str, tau_bar, factor: float, eps_box: tuple,
               eps_rtol: float = 1e-6):
    """The paper's choice: rho = factor / (2 cos(tau_bar omega_max)) (``omega-max``; just
    above the paper's bound for factor > 1) with the largest certified eps for that rho."""
    om = omega_max(A, time)
    rho = factor / (2.0 * math.cos(float(tau_bar) * om))
    em = eps_max(A, B, rho, time, tau_bar, upper=eps_box[1], lower=eps_box[0],
                 rtol=eps_rtol)
    if em is None:
        raise DesignError(f"the paper's rule rho = {rho:.4g} has no certified eps in "
                          f"[{eps_box[0]:g}, {eps_box[1]:g}]")
    return rho, em
