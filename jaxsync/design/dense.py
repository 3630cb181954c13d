"""NumPy's LAPACK routines on the design's small dense matrices, without ``np.linalg``'s
per-call dispatch.

The automatic (rho, eps) search calls eigenvalues, singular values and linear solves some
three thousand times on 3 x 3 to 20 x 20 matrices, where ``np.linalg``'s wrappers
(array-function dispatch, type promotion, shape checks) cost more than the LAPACK work.
These functions call the same generalized ufuncs (``numpy.linalg._umath_linalg``) with the
same type signatures and the same error handling for float64 and complex128 arrays, so
they return ``np.linalg``'s values bit for bit and raise its ``LinAlgError``\\ s
(tests/test_dense.py); other input, or a NumPy without those ufuncs, goes to
``np.linalg`` itself.
"""

from __future__ import annotations

import numpy as np
from numpy.linalg import LinAlgError

try:
    from numpy.linalg import _umath_linalg as _U
    _GUFUNCS = all(hasattr(_U, f) for f in ("eigvals", "svd", "solve", "solve1"))
except ImportError:     # a NumPy that moved them: np.linalg does the work
    _U, _GUFUNCS = None, False

_F, _C = np.dtype(np.float64), np.dtype(np.complex128)


def _eig_failed(err, flag):
    raise LinAlgError("Eigenvalues did not converge")


def _svd_failed(err, flag):
    raise LinAlgError("SVD did not converge")


def _singular(err, flag):
    raise LinAlgError("Singular matrix")


def _errors(handler):
    """np.linalg's error state around its gufuncs: LAPACK's failure (flagged as an invalid
    operation) calls ``handler``; overflow and the like are ignored."""
    return np.errstate(call=handler, invalid="call", over="ignore", divide="ignore",
                       under="ignore")


def _square(a) -> bool:
    return (type(a) is np.ndarray and a.ndim >= 2 and a.shape[-1] == a.shape[-2]
            and a.dtype in (_F, _C))


def eigvals(a) -> np.ndarray:
    """``np.linalg.eigvals(a)``: the eigenvalues of a (stack of) square matrices, real
    when every one is real (float64 input)."""
    if not (_GUFUNCS and _square(a)):
        return np.linalg.eigvals(a)
    if not np.isfinite(a).all():
        raise LinAlgError("Array must not contain infs or NaNs")
    real = a.dtype == _F
    with _errors(_eig_failed):
        w = _U.eigvals(a, signature="d->D" if real else "D->D")
    if real and (w.imag == 0).all():
        return w.real
    return w


def svdvals(a) -> np.ndarray:
    """``np.linalg.svd(a, compute_uv=False)``: the singular values of a (stack of)
    matrices, in descending order."""
    if not (_GUFUNCS and type(a) is np.ndarray and a.ndim >= 2 and a.dtype in (_F, _C)):
        return np.linalg.svd(a, compute_uv=False)
    with _errors(_svd_failed):
        return _U.svd(a, signature="d->d" if a.dtype == _F else "D->d")


def solve(a, b) -> np.ndarray:
    """``np.linalg.solve(a, b)``: x with a x = b (b a vector, or matrices of right-hand
    sides), for a and b both float64 or both complex128."""
    if not (_GUFUNCS and _square(a) and type(b) is np.ndarray and b.dtype == a.dtype):
        return np.linalg.solve(a, b)
    with _errors(_singular):
        return (_U.solve1 if b.ndim == 1 else _U.solve)(
            a, b, signature="dd->d" if a.dtype == _F else "DD->D")


def norm2(M) -> float:
    """||M||_2, the largest singular value of the 2-D matrix M: the value of
    ``np.linalg.norm(M, 2)`` (the same singular values, whose first is their maximum).
    0 for an empty matrix."""
    M = np.asarray(M, dtype=float)
    if M.ndim != 2:
        raise ValueError(f"norm2 takes a 2-D matrix, got shape {M.shape}")
    if M.size == 0:
        return 0.0
    return float(svdvals(M)[0])


def cond(x) -> float:
    """``float(np.linalg.cond(x))`` of one matrix: the ratio of its largest to its smallest
    singular value (inf where that is 0 / 0 and x has no NaN)."""
    if not (type(x) is np.ndarray and x.ndim == 2 and x.size):
        return float(np.linalg.cond(x))
    s = svdvals(x)
    with np.errstate(all="ignore"):
        r = s[0] / s[-1]
    if np.isnan(r) and not np.isnan(x).any():
        return np.inf
    return float(r)
