"""The delay certificate of either time domain: :func:`certify` parses the domain and hands
the loop to its implementation (:mod:`.continuous` or :mod:`.discrete`)."""

from __future__ import annotations

from ...models.time import Time, check_time
from .common import Certificate, _as_square
from .continuous import certify_continuous
from .discrete import certify_discrete

__all__ = ["certify"]

#: the certificate of each time domain
_CERTIFY = {Time.CONTINUOUS: certify_continuous, Time.DISCRETE: certify_discrete}


def certify(A, K, tau_bar, time: Time | str, tau_limit: int | None = None,
            progress=None) -> Certificate:
    """Certify x' = A x - K x(t - tau) (resp. x(t+1) = A x(t) - K x(t - tau)) on [0, tau_bar].

    continuous (:func:`~.continuous.certify_continuous`): certified iff A - K is Hurwitz,
        delay_margin_continuous > tau_bar (1 + MARGIN_RESOLUTION) (:func:`margin_clears`)
        and decay_rate_continuous(A, K, tau_bar) < -tol;
    discrete (:func:`~.discrete.certify_discrete`, integer tau_bar): certified iff
        delay_margin_discrete >= tau_bar (every integer delay 0..tau_bar stable) and
        decay_rate_discrete(A, K, tau_bar) < 1 - tol. The margin is searched up to
        ``tau_limit`` (default min(2 tau_bar + 10, tau_bar + 200)); if the loop is stable
        up to there the reported margin is a lower bound (``margin_is_lower_bound``).
    tol = :func:`rate_tolerance` (A, K): a rate within tol of the stability boundary is
    decided by rounding, so it does not certify. ``time``: a :class:`~jaxsync.models.time.Time`
    or its value.
    """
    A = _as_square(A, "A")
    K = _as_square(K, "K")
    time = check_time(time)
    return _CERTIFY[time](A, K, tau_bar, tau_limit=tau_limit, progress=progress)
