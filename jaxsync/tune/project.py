"""The projection into the certified set as an optax transformation.

A tune step is ``optax.chain(opt, project_certified(...))``: ``opt`` proposes the update
u of theta = (log rho, log eps); the projection replaces it by Proj(theta + u) - theta,
Proj the projection of :func:`jaxsync.design.certified_set.project` (clip to the boxes,
then lower eps to the largest certified value at or below it; docs/math.md section 6), so
every iterate stays certified:

    theta_{k+1} = Proj( theta_k + opt_update(grad L_train(theta_k)) ).

The projected point itself is the transformation's state (:class:`ProjectState`, the last
entry of the chain's state), with whether the projection moved it: ``theta + update``
equals it up to one rounding, and the tuner takes its iterate from the state, so the
iterates are exactly the projection's values.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..design.certified_set import project

__all__ = ["ProjectState", "project_certified"]


class ProjectState(NamedTuple):
    """The last projected iterate and whether the projection moved it."""

    theta: np.ndarray
    projected: bool


def project_certified(A, B, time, tau_bar, rho_box: tuple, eps_box: tuple,
                      eps_rtol: float = 1e-6):
    """``optax.GradientTransformation`` whose update moves params to the certified
    projection of params + updates (module docstring); params = (log rho, log eps) of the
    target (A, B) in ``time`` with the delay bound ``tau_bar``."""
    import optax

    def init(params):
        return ProjectState(theta=np.asarray(params, float), projected=False)

    def update(updates, state, params=None):
        if params is None:
            raise ValueError("project_certified needs the current params")
        new = np.asarray(optax.apply_updates(params, updates), float)
        theta, projected = project(A, B, time, tau_bar, new, params, rho_box, eps_box,
                                   eps_rtol)
        return theta - np.asarray(params, float), ProjectState(theta, bool(projected))

    return optax.GradientTransformation(init, update)

