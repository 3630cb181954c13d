"""design/dense.py against np.linalg: the same bits, the same errors."""

import numpy as np
import pytest
from numpy.linalg import LinAlgError

from jaxsync.design import dense
from jaxsync.design.dense import cond, eigvals, norm2, solve, svdvals


def same(a, b) -> bool:
    """Equal dtype, shape and bits (NaN where NaN)."""
    a, b = np.asarray(a), np.asarray(b)
    return a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b, equal_nan=True)


def matrices(rng, count, complex_every=4):
    """Random square matrices of sizes 1 to 12 and scales 1e-8 to 1e8, some stacked, some
    complex, some symmetric (real eigenvalues), some triangular (exactly real ones)."""
    for k in range(count):
        n = int(rng.integers(1, 13))
        shape = (int(rng.integers(1, 5)), n, n) if k % 3 == 0 else (n, n)
        M = rng.standard_normal(shape) * 10.0 ** rng.uniform(-8, 8)
        if k % complex_every == 1:
            M = M + 1j * rng.standard_normal(shape)
        elif k % 7 == 2:
            M = M + np.swapaxes(M, -1, -2)
        elif k % 7 == 4:
            M = np.triu(M)
        yield k, M


@pytest.mark.skipif(int(np.__version__.split(".")[0]) < 2,
                    reason="NumPy 1.x names its gufuncs otherwise: dense.py uses np.linalg")
def test_the_gufuncs_are_there():
    """The fast path runs on this NumPy 2 (else every function here would be np.linalg's,
    and these tests would compare np.linalg with itself)."""
    assert dense._GUFUNCS


def test_eigvals_and_svdvals_are_numpys():
    rng = np.random.default_rng(0)
    reals = 0
    for k, M in matrices(rng, 600):
        w = eigvals(M)
        assert same(w, np.linalg.eigvals(M)), k
        reals += w.dtype == np.float64
        assert same(svdvals(M), np.linalg.svd(M, compute_uv=False)), k
    assert reals > 50               # the all-real case (a real result) was taken
    # other input goes to np.linalg: integers, float32, lists
    for M in (np.arange(9).reshape(3, 3), np.eye(3, dtype=np.float32),
              [[1.0, 2.0], [3.0, 4.0]]):
        assert same(eigvals(M), np.linalg.eigvals(M))
        assert same(svdvals(M), np.linalg.svd(M, compute_uv=False))
    R = rng.standard_normal((3, 5))          # svdvals of a rectangular matrix
    assert same(svdvals(R), np.linalg.svd(R, compute_uv=False))


def test_solve_is_numpys():
    rng = np.random.default_rng(1)
    for k, M in matrices(rng, 400):
        n = M.shape[-1]
        for b in (rng.standard_normal(n), rng.standard_normal(M.shape[:-1] + (2,))):
            b = b.astype(M.dtype)
            assert same(solve(M, b), np.linalg.solve(M, b)), k
    # mixed types go to np.linalg (which promotes)
    A, b = rng.standard_normal((3, 3)) + 1j, rng.standard_normal(3)
    assert same(solve(A, b), np.linalg.solve(A, b))


def test_cond_and_norm2_are_numpys():
    rng = np.random.default_rng(2)
    for k, M in matrices(rng, 300):
        if M.ndim == 2:
            assert cond(M) == float(np.linalg.cond(M)), k
    singular = np.array([[1.0, 2.0], [2.0, 4.0]])
    assert cond(singular) == float(np.linalg.cond(singular))
    zero = np.zeros((2, 2))                  # 0 / 0: inf, as np.linalg.cond
    assert cond(zero) == float(np.linalg.cond(zero)) == np.inf
    with pytest.raises(LinAlgError):
        cond(np.zeros((0, 0)))


def test_errors_are_numpys():
    """Non-finite input and singular systems raise np.linalg's LinAlgError; non-square
    and 1-D input its errors too."""
    bad = np.array([[1.0, np.nan], [0.0, 1.0]])
    for f in (eigvals, np.linalg.eigvals):
        with pytest.raises(LinAlgError, match="infs or NaNs"):
            f(bad)
    with pytest.raises(LinAlgError, match="Singular"):
        solve(np.array([[1.0, 2.0], [2.0, 4.0]]), np.ones(2))
    with pytest.raises(LinAlgError, match="Singular"):
        solve(np.zeros((2, 3, 3)), np.ones((2, 3, 1)))
    for f in (eigvals, lambda M: solve(M, np.ones(2))):
        with pytest.raises(LinAlgError):
            f(np.ones((2, 3)))
        with pytest.raises(LinAlgError):
            f(np.ones(3))
    # SVD of a non-finite matrix: whatever np.linalg does (an error or NaNs), dense does
    inf = np.array([[np.inf, 1.0], [0.0, 1.0]])
    try:
        want = np.linalg.svd(inf, compute_uv=False)
    except LinAlgError:
        with pytest.raises(LinAlgError):
            svdvals(inf)
    else:
        assert same(svdvals(inf), want)


def test_norm2_is_numpys_spectral_norm():
    """norm2 gives np.linalg.norm(M, 2)'s bits on random matrices of every shape up to
    6 x 6 (integer ones too), 0 for an empty matrix, and refuses a vector."""
    rng = np.random.default_rng(3)
    for k in range(300):
        M = rng.standard_normal(tuple(rng.integers(1, 7, 2))) * 10.0 ** rng.uniform(-8, 8)
        if k % 10 == 0:
            M = np.round(M).astype(int)
        assert norm2(M) == np.linalg.norm(M, 2), k
    assert norm2(np.zeros((0, 3))) == 0.0
    with pytest.raises(ValueError, match="2-D"):
        norm2(np.ones(3))
