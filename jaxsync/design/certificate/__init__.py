"""Exact delay certificate for the single-delay loop of the collaborative protocol.

docs/math.md section 6: the network synchronizes for every graph with a directed spanning
tree and every delay vector in [0, tau_bar]^N iff the single-delay loop

    continuous:  x'(t)   = A x(t) - K x(t - tau),   tau in [0, tau_bar] (real),
    discrete:    x(t+1)  = A x(t) - K x(t - tau),   tau in {0, 1, ..., tau_bar} (integer),

is asymptotically stable for every admissible tau.  Here K is the n x n *loop* matrix:
K = rho B B^T P_eps (continuous, ``arespecial-con``) or K = rho B K_eps (discrete,
``arespecial-dis``), see :mod:`jaxsync.design.protocol`.

Modules: :mod:`.common` (the resolutions, ``omega-max`` / ``omega-max-d``, the
:class:`Certificate`), :mod:`.continuous` (Chen-Gu-Nett margin, Chebyshev collocation of
the rightmost root, the worst case over [0, tau_bar]), :mod:`.discrete` (lifted matrices,
the argument principle on circles, the integer margin) and :mod:`.verdict`
(:func:`certify`, dispatched on the time domain).
"""

from .common import (MARGIN_RESOLUTION, RATE_RESOLUTION, Certificate, margin_clears,
                     omega_max, rate_tolerance)
from .continuous import (certify_continuous, decay_rate_continuous, delay_margin_continuous,
                         rightmost_root_continuous)
from .discrete import (DISCRETE_RESOLUTION, certifies_discrete, certify_discrete,
                       decay_rate_discrete, delay_margin_discrete, lifted_matrix,
                       spectral_radius_discrete)
from .verdict import certify

__all__ = [
    "DISCRETE_RESOLUTION",
    "MARGIN_RESOLUTION",
    "RATE_RESOLUTION",
    "Certificate",
    "certifies_discrete",
    "certify",
    "certify_continuous",
    "certify_discrete",
    "decay_rate_continuous",
    "decay_rate_discrete",
    "delay_margin_continuous",
    "delay_margin_discrete",
    "lifted_matrix",
    "margin_clears",
    "omega_max",
    "rate_tolerance",
    "rightmost_root_continuous",
    "spectral_radius_discrete",
]
