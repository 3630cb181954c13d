"""The continuous algebraic Riccati equation of the automatic (rho, eps) search, which
solves about a hundred of them per design (MATH.md section 5).

:func:`solve_care` is SciPy's ``scipy.linalg.solve_continuous_are(a, b, q, r)`` for real
matrices without the cross term and the descriptor matrix, step by step (SciPy 1.17's
``_solve_continuous_are``: the same LAPACK calls on the same arrays, hence the same bits;
tests/test_protocol.py checks it on random problems against SciPy), without SciPy's
argument checks and array-API dispatch, which cost about a third of its time on the
3 x 3 target. The caller passes finite float arrays of consistent shapes, q and r
symmetric, r nonsingular.
"""

from __future__ import annotations

import numpy as np
from numpy.linalg import LinAlgError, cond, norm


def solve_care(a: np.ndarray, b: np.ndarray, q: np.ndarray, r: np.ndarray) -> np.ndarray:
    """X with a^T X + X a - X b r^{-1} b^T X + q = 0, a - b r^{-1} b^T X Hurwitz.

    The extended Hamiltonian pencil H - s J,

        H = [[a, 0, b], [-q, -a^T, 0], [0, b^T, r]],   J = diag(I, I, 0),

    balanced (powers of two, symmetric in the two state blocks), compressed to 2m x 2m by
    the orthogonal complement of its last n columns, ordered (QZ) with its stable
    eigenvalues first; X = U10 U00^{-1} from the stable deflating subspace [U00; U10].
    Raises LinAlgError where SciPy does (U00 singular; eigenvalues too close to the
    imaginary axis)."""
    from scipy.linalg import lu, matrix_balance, ordqz, qr, solve_triangular
    # .conj() of these real arrays is a copy, kept where SciPy has it: the operands of
    # each product and solve then have SciPy's memory layout too
    m, n = b.shape
    H = np.empty((2 * m + n, 2 * m + n))
    H[:m, :m] = a
    H[:m, m:2 * m] = 0.0
    H[:m, 2 * m:] = b
    H[m:2 * m, :m] = -q
    H[m:2 * m, m:2 * m] = -a.conj().T
    H[m:2 * m, 2 * m:] = 0.0
    H[2 * m:, :m] = 0.0
    H[2 * m:, m:2 * m] = b.conj().T
    H[2 * m:, 2 * m:] = r
    J = np.zeros((2 * m + n, 2 * m + n))
    J[:2 * m, :2 * m] = np.eye(2 * m)
    # balancing of |H| + |J| off the diagonal; the two state blocks scaled reciprocally
    M = np.abs(H) + np.abs(J)
    np.fill_diagonal(M, 0.0)
    _, (sca, _) = matrix_balance(M, separate=1, permute=0)
    balanced = not np.allclose(sca, np.ones_like(sca))
    if balanced:
        sca = np.log2(sca)
        s = np.round((sca[m:2 * m] - sca[:m]) / 2)
        sca = 2 ** np.r_[s, -s, sca[2 * m:]]
        scale = sca[:, None] * np.reciprocal(sca)
        H *= scale
        J *= scale
    Q, _ = qr(H[:, -n:])
    H = Q[:, n:].conj().T.dot(H[:, :2 * m])
    J = Q[:2 * m, n:].conj().T.dot(J[:2 * m, :2 * m])
    u = ordqz(H, J, sort="lhp", overwrite_a=True, overwrite_b=True, check_finite=False,
              output="real")[-1]
    u00, u10 = u[:m, :m], u[m:, :m]
    up, ul, uu = lu(u00)
    if 1 / cond(uu) < np.spacing(1.0):
        raise LinAlgError("Failed to find a finite solution.")
    y = solve_triangular(uu.conj().T, u10.conj().T, lower=True)
    x = solve_triangular(ul.conj().T, y, unit_diagonal=True).conj().T.dot(up.conj().T)
    if balanced:
        x *= sca[:m, None] * sca[:m]
    u_sym = u00.conj().T.dot(u10)
    n_u_sym = norm(u_sym, 1)
    u_sym = u_sym - u_sym.conj().T
    if norm(u_sym, 1) > np.max([np.spacing(1000.0), 0.1 * n_u_sym]):
        raise LinAlgError("The associated Hamiltonian pencil has eigenvalues too close to "
                          "the imaginary axis")
    return (x + x.conj().T) / 2
