"""The continuous algebraic Riccati equation of the automatic (rho, eps) search, which
solves about a hundred of them per design (docs/math.md section 5).

:func:`solve_care` is SciPy's ``scipy.linalg.solve_continuous_are(a, b, q, r)`` for real
matrices without the cross term and the descriptor matrix, step by step: SciPy 1.17's
``_solve_continuous_are`` with its helpers (``matrix_balance``, ``qr``, ``ordqz``,
``solve_triangular``) written out as the LAPACK calls they make, with the same arguments
and workspace queries, hence the same bits (tests/test_protocol.py checks them on random
problems against SciPy, so a SciPy that changes its algorithm shows there). What is left
out is SciPy's argument checks and array-API dispatch, most of its time on the 3 x 3
target. The caller passes finite float arrays of consistent shapes, q and r symmetric,
r nonsingular.
"""

from __future__ import annotations

import warnings

import numpy as np
from numpy.linalg import LinAlgError, cond, norm


def solve_care(a: np.ndarray, b: np.ndarray, q: np.ndarray, r: np.ndarray) -> np.ndarray:
    """X with a^T X + X a - X b r^{-1} b^T X + q = 0, a - b r^{-1} b^T X Hurwitz.

    The extended Hamiltonian pencil H - s J,

        H = [[a, 0, b], [-q, -a^T, 0], [0, b^T, r]],   J = diag(I, I, 0),

    balanced (powers of two, symmetric in the two state blocks), compressed to 2m x 2m by
    the orthogonal complement of its last n columns, ordered (QZ) with its stable
    eigenvalues first; X = U10 U00^{-1} from the stable deflating subspace [U00; U10].
    Raises LinAlgError (and ValueError, and warns LinAlgWarning) where SciPy does."""
    from scipy.linalg import lapack, lu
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
    # balancing of |H| + |J| off the diagonal (matrix_balance: xGEBAL, scaling only); the
    # two state blocks scaled reciprocally
    M = np.abs(H) + np.abs(J)
    np.fill_diagonal(M, 0.0)
    _, lo, hi, ps, info = lapack.dgebal(M, scale=1, permute=0, overwrite_a=False)
    if info < 0:
        raise ValueError(f"xGEBAL exited with the internal error \"illegal value in "
                         f"argument number {-info}.\"")
    sca = np.ones_like(ps, dtype=float)
    sca[lo:hi + 1] = ps[lo:hi + 1]
    balanced = not np.allclose(sca, np.ones_like(sca))
    if balanced:
        sca = np.log2(sca)
        s = np.round((sca[m:2 * m] - sca[:m]) / 2)
        sca = 2 ** np.r_[s, -s, sca[2 * m:]]
        scale = sca[:, None] * np.reciprocal(sca)
        H *= scale
        J *= scale
    Q = _full_q(H[:, -n:])
    H = Q[:, n:].conj().T.dot(H[:, :2 * m])
    J = Q[:2 * m, n:].conj().T.dot(J[:2 * m, :2 * m])
    u = _ordered_qz_z(H, J)
    u00, u10 = u[:m, :m], u[m:, :m]
    up, ul, uu = lu(u00)
    if 1 / cond(uu) < np.spacing(1.0):
        raise LinAlgError("Failed to find a finite solution.")
    y = _solve_triangular(uu.conj().T, u10.conj().T, lower=True, unit=False)
    x = _solve_triangular(ul.conj().T, y, lower=False, unit=True).conj().T.dot(up.conj().T)
    if balanced:
        x *= sca[:m, None] * sca[:m]
    u_sym = u00.conj().T.dot(u10)
    n_u_sym = norm(u_sym, 1)
    u_sym = u_sym - u_sym.conj().T
    if norm(u_sym, 1) > np.max([np.spacing(1000.0), 0.1 * n_u_sym]):
        raise LinAlgError("The associated Hamiltonian pencil has eigenvalues too close to "
                          "the imaginary axis")
    return (x + x.conj().T) / 2


def _lapack(f, name: str, *args, **kwargs):
    """``f`` with its optimal workspace (a query with lwork = -1 first, as SciPy's
    safecall), its outputs without the workspace and info; ValueError on an illegal
    argument."""
    kwargs["lwork"] = -1
    ret = f(*args, **kwargs)
    kwargs["lwork"] = ret[-2][0].real.astype(np.int_)
    ret = f(*args, **kwargs)
    if ret[-1] < 0:
        raise ValueError(f"illegal value in {-ret[-1]}th argument of internal {name}")
    return ret[:-2]


def _full_q(a: np.ndarray) -> np.ndarray:
    """The M x M orthogonal Q of ``scipy.linalg.qr(a)`` (M x N, M > N, mode 'full'):
    xGEQRF, then xORGQR on the factors padded to M columns."""
    from scipy.linalg import lapack
    qr, tau = _lapack(lapack.dgeqrf, "geqrf", a, overwrite_a=False)
    M, N = a.shape
    qqr = np.empty((M, M), dtype=qr.dtype.char)
    qqr[:, :N] = qr
    Q, = _lapack(lapack.dorgqr, "gorgqr/gungqr", qqr, tau, overwrite_a=1)
    return Q


def _ordered_qz_z(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """The right Schur vectors Z of ``scipy.linalg.ordqz(A, B, sort='lhp',
    output='real')`` (A and B overwritten): xGGES unsorted, then xTGSEN with the
    eigenvalues of negative real part (beta != 0) selected first."""
    from scipy.linalg import LinAlgWarning, lapack
    n = A.shape[0]
    lwork = lapack.dgges(lambda x: None, A, B, lwork=-1)[-2][0].real.astype(int)
    AA, BB, _, ar, ai, beta, Q, Z, _, info = lapack.dgges(
        lambda x: None, A, B, lwork=lwork, overwrite_a=True, overwrite_b=True, sort_t=0)
    if info < 0:
        raise ValueError(f"Illegal value in argument {-info} of gges")
    elif 0 < info <= n:
        warnings.warn("The QZ iteration failed. (a,b) are not in Schur form, but "
                      "ALPHAR(j), ALPHAI(j), and BETA(j) should be correct for "
                      f"J={info-1},...,N", LinAlgWarning, stacklevel=3)
    elif info == n + 1:
        raise LinAlgError("Something other than QZ iteration failed")
    elif info == n + 2:
        raise LinAlgError("After reordering, roundoff changed values of some complex "
                          "eigenvalues so that leading eigenvalues in the Generalized "
                          "Schur form no longer satisfy sort=True. This could also be due "
                          "to scaling.")
    elif info == n + 3:
        raise LinAlgError("Reordering failed in <s,d,c,z>tgsen")
    alpha = ar + ai * 1.j
    select = np.empty_like(alpha, dtype=bool)
    nonzero = beta != 0
    select[~nonzero] = False
    select[nonzero] = np.real(alpha[nonzero] / beta[nonzero]) < 0.0
    *_, ZZ, _, _, _, _, info = lapack.dtgsen(select, AA, BB, Q, Z, ijob=0,
                                             lwork=4 * n + 16, liwork=1)
    if info < 0:
        raise ValueError(f"Illegal value in argument {-info} of tgsen")
    elif info == 1:
        raise ValueError("Reordering of (A, B) failed because the transformed matrix pair "
                         "(A, B) would be too far from generalized Schur form; the problem "
                         "is very ill-conditioned. (A, B) may have been partially "
                         "reordered.")
    return ZZ


def _solve_triangular(a: np.ndarray, b: np.ndarray, lower: bool, unit: bool) -> np.ndarray:
    """``scipy.linalg.solve_triangular(a, b, lower=lower, unit_diagonal=unit)``: xTRTRS
    on a, or on a^T (the transposed system) where a is not Fortran-ordered."""
    from scipy.linalg import lapack
    if a.flags.f_contiguous:
        x, info = lapack.dtrtrs(a, b, overwrite_b=False, lower=lower, trans=0,
                                unitdiag=unit)
    else:
        x, info = lapack.dtrtrs(a.T, b, overwrite_b=False, lower=not lower, trans=1,
                                unitdiag=unit)
    if info > 0:
        raise LinAlgError(f"singular matrix: resolution failed at diagonal {info-1}")
    if info < 0:
        raise ValueError(f"illegal value in {-info}-th argument of internal trtrs")
    return x
