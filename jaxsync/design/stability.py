"""Stability predicates for eigenvalues (and zeros), continuous and discrete time.

Continuous time: lambda is strictly stable when Re lambda < -tol (open left half-plane);
discrete time: when |lambda| < 1 - tol (open unit disc). ``tol`` is absolute; the callers
say which margin they need (0 for the gains' own checks, a rounding-level margin where
a computed eigenvalue on the boundary must count as unstable). A NaN eigenvalue is never
stable.
"""

from __future__ import annotations

import numpy as np

from ..models.time import Time, check_time
from .dense import eigvals


def stable_mask(lam, time: Time | str, tol: float = 0.0) -> np.ndarray:
    """Elementwise: Re lam < -tol (continuous) or |lam| < 1 - tol (discrete)."""
    lam = np.asarray(lam)
    if check_time(time).discrete:
        return np.abs(lam) < 1.0 - tol
    return lam.real < -tol


def unstable_mask(lam, time: Time | str, tol: float = 0.0) -> np.ndarray:
    """Elementwise: not strictly stable (closed right half-plane, or outside the open disc)."""
    return ~stable_mask(lam, time, tol)


def outside_closed_mask(lam, time: Time | str, tol: float = 0.0) -> np.ndarray:
    """Elementwise: strictly outside the closed stability region (Re lam > tol, or
    |lam| > 1 + tol): a mode that grows."""
    lam = np.asarray(lam)
    if check_time(time).discrete:
        return np.abs(lam) > 1.0 + tol
    return lam.real > tol


def all_stable(lam, time: Time | str, tol: float = 0.0) -> bool:
    """Every eigenvalue strictly stable (true for none)."""
    return bool(np.all(stable_mask(lam, time, tol)))


def is_stable(M, time: Time | str, tol: float = 0.0) -> bool:
    """The matrix M is Hurwitz (continuous) or Schur (discrete), with margin ``tol``."""
    return all_stable(eigvals(M), time, tol)
