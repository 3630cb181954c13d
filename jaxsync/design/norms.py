"""The spectral norm of the design's small matrices."""

from __future__ import annotations

import numpy as np


def norm2(M) -> float:
    """||M||_2, the largest singular value of the 2-D matrix M: the value of
    ``np.linalg.norm(M, 2)`` (the same singular values, whose first is their maximum),
    without its general-purpose dispatch, which takes three quarters of its time on a
    3 x 3 matrix (the search computes about a thousand). 0 for an empty matrix."""
    M = np.asarray(M, dtype=float)
    if M.ndim != 2:
        raise ValueError(f"norm2 takes a 2-D matrix, got shape {M.shape}")
    if M.size == 0:
        return 0.0
    return float(np.linalg.svd(M, compute_uv=False)[0])
