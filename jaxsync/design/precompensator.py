"""Exact homogenisation: a precompensator that makes an agent behave like the target.

Paper eqs. `pre_con` / `sys_homo`: for agent ``s x = A x + B u, y = C x, z = C^m x`` build

    s xi = A_h xi + B_h z + E_h v,      u = C_h xi + D_h v + G_h z           (pre_con)

such that the compensated agent, from v to y, equals the target ``C_t (sI - A_t)^{-1} B_t``
*exactly*, and its remaining modes are strictly stable (the psi_i of `sys-rho`). The paper's
form has no ``G_h``; it is zero when an observer is used (``C^m != I``) and carries the
static state feedback when the full state is measured.

Construction (our own formulation of docs/math.md section 4, with the same ingredients):

1. *Reference model.* The precompensator runs a copy of the target,
   ``s xbar = A_t xbar + B_t v, y_c = C_t xbar``; since the target has uniform rank n_q,
   ``y_c^{(j)} = C_t A_t^j xbar`` for j < n_q and
   ``y_c^{(n_q)} = C_t A_t^{n_q} xbar + C_t A_t^{n_q-1} B_t v`` are all known.
2. *Structure algorithm* (Silverman). Starting from the p rows ``y_k = c_k x`` it
   repeatedly differentiates (shifts) the rows in which u does not appear and
   row-compresses the u-coefficients, keeping every row in the form
   ``P(s) y = M x + D u`` with P a polynomial row. It ends, for right-invertible agents,
   after k* = (largest infinite-zero order) steps with p rows whose ``D_S`` has full row
   rank p; the rank-increase sequence gives the infinite-zero orders. The u-free rows met
   on the way, ``eta = P_U(s) y = M_U x`` (as many as the sum of the infinite-zero
   orders), are the coordinates of the tracking error ``e = y - y_c``: they obey
   ``s eta = F eta + G nu`` with ``nu = P_S(s) e`` assignable through u. This replaces the
   dynamic extension (integrators put in front of the inputs until the decoupling matrix
   has full rank, docs/math.md section 4) and never needs a rank above k*.
3. *Tracking law.* ``D_S u = P_S(s) y_c - M_S x - K_eta (M_U x - P_U(s) y_c) + D_S N u_f``
   gives ``s eta = (F - G K_eta) eta`` (K_eta by LQR), so e -> 0 and y = y_c + e with e
   autonomous: the map v -> y is exactly the target's.
4. *Zero dynamics.* On ker M_U the closed loop is driven only by the free inputs u_f
   (the directions N of ker D_S). Its uncontrollable modes are the invariant zeros; the
   controllable part is placed by LQR (through SLICOT's AB01ND staircase).
5. *Observer.* If ``C^m != I`` the law uses a Luenberger estimate
   ``s xhat = A xhat + B u + L (z - C^m xhat)`` (L from the dual Riccati equation); the
   estimation error is autonomous and stable.

Discrete time is the same algebra with the shift in place of d/dt (Riccati equations
become their discrete versions).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# scipy.linalg and slycot are imported inside the functions that use them, so that a cached
# design (jaxsync simulate, study) loads without them

from ..errors import ScenarioError, StructureError
from ..models import LinearSystem, Target, Time, as_system, as_target, check_time
from .dense import eigvals, solve
from .protocol import observer_gain
from .stability import all_stable
from .structure import Structure, TargetStructure, analyse, check_agent, check_target

#: margin by which the compensated agent's internal modes must be strictly stable
_STABLE_MARGIN = 1e-9

_RANK_TOL = 1e-9


# --------------------------------------------------------------------------- results

@dataclass(frozen=True, eq=False)
class Precompensator:
    """`pre_con`: ``s xi = A_h xi + B_h z + E_h v``, ``u = C_h xi + D_h v + G_h z``."""

    A_h: np.ndarray
    B_h: np.ndarray
    E_h: np.ndarray
    C_h: np.ndarray
    D_h: np.ndarray
    G_h: np.ndarray
    observer: bool

    @property
    def order(self) -> int:
        return self.A_h.shape[0]


@dataclass(frozen=True, eq=False)
class CompensatedAgent:
    """Agent plus precompensator: ``s x_c = A x_c + B v, y = C x_c``, state (x, xi).

    ``to_target`` maps x_c to the target state ``xbar_i = O^{-1} (y, sy, ..., s^{n_q-1} y)``
    of `sys_homo`: ``s xbar_i = A_t xbar_i + B_t (v + psi_i)``, with psi_i a stable
    transient. ``stable_eigenvalues`` are the modes besides eig(A_t).
    """

    name: str
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    to_target: np.ndarray
    precompensator: Precompensator
    structure: Structure
    rank_reached: int
    stable_eigenvalues: np.ndarray
    n_agent: int

    @property
    def order(self) -> int:
        return self.A.shape[0]


@dataclass(frozen=True, eq=False)
class StructureAlgorithm:
    """Output of :func:`structure_algorithm` (rows ``P(s) y = M x + D u``).

    ``P_*[r, j, k]`` is the coefficient of ``s^j y_k`` in row r.
    """

    P_S: np.ndarray   # (p, L+1, p) final rows, D_S full row rank
    M_S: np.ndarray   # (p, n)
    D_S: np.ndarray   # (p, m)
    P_U: np.ndarray   # (n_a, L+1, p) u-free rows met on the way
    M_U: np.ndarray   # (n_a, n)
    ranks: tuple[int, ...]   # rank of D after each step

    @property
    def steps(self) -> int:
        return len(self.ranks)

    @property
    def infinite_zero_orders(self) -> tuple[int, ...]:
        """r_k - r_{k-1} infinite zeros of order k (ascending list, one per zero)."""
        out, prev = [], 0
        for k, r in enumerate(self.ranks, start=1):
            out += [k] * (r - prev)
            prev = r
        return tuple(out)


# --------------------------------------------------------------------------- algebra

def structure_algorithm(A: np.ndarray, B: np.ndarray, C: np.ndarray) -> StructureAlgorithm:
    """Silverman's structure algorithm in the form described in the module docstring.

    Raises StructureError when no full-rank D is reached within n + 1 steps (the agent is
    not right-invertible).
    """
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    L = n + 1
    P = np.zeros((p, L + 1, p))
    P[np.arange(p), 0, np.arange(p)] = 1.0
    M = C.astype(float).copy()
    D = np.zeros((p, m))
    solved = np.zeros(p, dtype=bool)
    UP, UM, ranks = [], [], []
    tol = _RANK_TOL * max(1.0, np.linalg.norm(A, 2), np.linalg.norm(B, 2))
    for _ in range(L):
        Z = ~solved
        # the u-free rows are coordinates of the error system
        UP.append(P[Z].copy())
        UM.append(M[Z].copy())
        # differentiate (shift) them: s(M x) = M A x + M B u
        P[Z] = np.roll(P[Z], 1, axis=1)
        D[Z] = M[Z] @ B
        M[Z] = M[Z] @ A
        # row-compress the u-coefficients of all p rows
        U, s, _ = np.linalg.svd(D)
        r = int(np.sum(s > tol))
        T = U.T
        P = np.einsum("ab,bjk->ajk", T, P)
        M, D = T @ M, T @ D
        D[r:] = 0.0
        solved = np.arange(p) < r
        norms = np.sqrt(np.sum(M ** 2, axis=1) + np.sum(D ** 2, axis=1))
        P, M, D = P / norms[:, None, None], M / norms[:, None], D / norms[:, None]
        ranks.append(r)
        if r == p:
            break
    else:
        raise StructureError("the structure algorithm reached no full-rank decoupling matrix: "
                             "the agent is not right-invertible")
    return StructureAlgorithm(P_S=P, M_S=M, D_S=D, P_U=np.concatenate(UP),
                              M_U=np.concatenate(UM), ranks=tuple(ranks))


def error_dynamics(sa: StructureAlgorithm, A: np.ndarray, B: np.ndarray):
    """(F, G) with ``s eta = F eta + G nu`` for ``eta = P_U(s) e``, ``nu = P_S(s) e``.

    Each shifted u-free row is a combination of u-free rows and final rows; the
    coefficients are found by least squares on the stacked (P, M, D) coefficients and the
    residual is checked.
    """
    na = sa.M_U.shape[0]
    m = B.shape[1]
    basis = np.vstack([
        np.hstack([sa.P_U.reshape(na, -1), sa.M_U, np.zeros((na, m))]),
        np.hstack([sa.P_S.reshape(sa.P_S.shape[0], -1), sa.M_S, sa.D_S]),
    ])
    shifted = np.hstack([np.roll(sa.P_U, 1, axis=1).reshape(na, -1), sa.M_U @ A, sa.M_U @ B])
    coef, *_ = np.linalg.lstsq(basis.T, shifted.T, rcond=None)
    resid = np.linalg.norm(basis.T @ coef - shifted.T) / max(1.0, np.linalg.norm(shifted))
    if resid > 1e-8:
        raise StructureError(f"structure algorithm: error coordinates are not closed under "
                             f"differentiation (residual {resid:.1e}); the agent is too "
                             f"ill-conditioned: rescale its state")
    coef = coef.T
    return coef[:, :na], coef[:, na:]


def _staircase_tol(A: np.ndarray, B: np.ndarray) -> float:
    """Absolute rank tolerance for AB01ND; its default (n^2 eps max(|A|, |B|)) splits
    random zero dynamics wrongly, as AB08ND's default does (see structure.py)."""
    return _RANK_TOL * max(1.0, np.linalg.norm(A, 1), np.linalg.norm(B, 1))


def stabilizing_gain(A: np.ndarray, B: np.ndarray, time: Time | str) -> np.ndarray:
    """LQR gain K (Q = I, R = I) with A - B K Hurwitz (Schur) on the controllable part.

    Uncontrollable modes (found with SLICOT AB01ND) are left in place; the caller decides
    whether they are acceptable.
    """
    import scipy.linalg as sla
    import slycot
    time = check_time(time)
    n, m = A.shape[0], B.shape[1]
    if n == 0 or m == 0:
        return np.zeros((m, n))
    Ac, Bc, nc, *_rest, Z, _tau = slycot.ab01nd(n, m, A.copy(), B.copy(), jobz="I",
                                                tol=_staircase_tol(A, B))
    K = np.zeros((m, n))
    if nc:
        A11, B1 = Ac[:nc, :nc], Bc[:nc, :]
        if time.discrete:
            X = sla.solve_discrete_are(A11, B1, np.eye(nc), np.eye(m))
            K1 = solve(np.eye(m) + B1.T @ X @ B1, B1.T @ X @ A11)
        else:
            X = sla.solve_continuous_are(A11, B1, np.eye(nc), np.eye(m))
            K1 = B1.T @ X
        K = np.hstack([K1, np.zeros((m, n - nc))]) @ Z.T
    return K


def uncontrollable_modes(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Eigenvalues of the uncontrollable part of (A, B) (SLICOT AB01ND staircase)."""
    import slycot
    n, m = A.shape[0], B.shape[1]
    if n == 0:
        return np.zeros(0, dtype=complex)
    if m == 0:
        return eigvals(A)
    Ac, Bc, nc, *_ = slycot.ab01nd(n, m, A.copy(), B.copy(), jobz="N",
                                   tol=_staircase_tol(A, B))
    return eigvals(Ac[nc:, nc:]) if nc < n else np.zeros(0, dtype=complex)


def _reference_terms(P: np.ndarray, target: Target, n_q: int):
    """``P(s) y_c = X xbar + V v`` for the reference y_c = C_t xbar (see step 1)."""
    At, Bt, Ct = target.A, target.B, target.C
    X = np.zeros((P.shape[0], target.n))
    V = np.zeros((P.shape[0], Bt.shape[1]))
    Ak = np.eye(target.n)
    for j in range(P.shape[1]):
        Pj = P[:, j, :]
        if j > n_q:
            if np.any(np.abs(Pj) > 1e-12):
                raise StructureError(f"internal: derivative order {j} above n_q = {n_q}")
            continue
        if j == n_q:
            V = V + Pj @ Ct @ np.linalg.matrix_power(At, n_q - 1) @ Bt
        X = X + Pj @ Ct @ Ak
        Ak = Ak @ At
    return X, V


# --------------------------------------------------------------------------- design

def compensated_from_precompensator(agent: LinearSystem, pre: Precompensator):
    """(A_c, B_c, C_c) of agent + `pre_con` in the state (x, xi)."""
    A, B, C, Cm = agent.A, agent.B, agent.C, agent.Cm
    Ac = np.block([[A + B @ pre.G_h @ Cm, B @ pre.C_h], [pre.B_h @ Cm, pre.A_h]])
    Bc = np.vstack([B @ pre.D_h, pre.E_h])
    Cc = np.hstack([C, np.zeros((C.shape[0], pre.order))])
    return Ac, Bc, Cc


def design_precompensator(agent: LinearSystem, target: Target,
                          time: Time | str = Time.CONTINUOUS, name: str = "agent",
                          target_structure: TargetStructure | None = None,
                          structure: Structure | None = None) -> CompensatedAgent:
    """Check the agent (docs/math.md section 4 conditions) and build its exact precompensator.

    ``agent`` and ``target``: anything :func:`~jaxsync.models.as_system` accepts."""
    import scipy.linalg as sla
    time = check_time(time)
    agent = as_system(agent, name=name, time=time)
    target = as_target(target, time=time)
    if agent.p != target.p:
        raise ScenarioError(f"agent '{name}' has {agent.p} outputs but the target has "
                            f"{target.p}; every agent needs as many outputs as the target")
    ts = target_structure or check_target(target, time)
    st = structure or analyse(agent, time)
    check_agent(name, st, ts.n_q, time)
    A, B = agent.A, agent.B
    n, m = agent.n, agent.m

    sa = structure_algorithm(A, B, agent.C)
    if sa.infinite_zero_orders != st.infinite_zero_orders:
        raise StructureError(
            f"agent '{name}': the structure algorithm found infinite-zero orders "
            f"{list(sa.infinite_zero_orders)} but SLICOT AB08ND "
            f"{list(st.infinite_zero_orders)}; "
            f"the model is numerically ill-conditioned: rescale it")
    na = sa.M_U.shape[0]
    if np.linalg.matrix_rank(sa.M_U) != na:
        raise StructureError(f"agent '{name}': error coordinates are dependent; the model is "
                             f"numerically ill-conditioned: rescale it")
    F, G = error_dynamics(sa, A, B)
    K_eta = stabilizing_gain(F, G, time)
    if not all_stable(eigvals(F - G @ K_eta), time, _STABLE_MARGIN):
        raise StructureError(f"agent '{name}': the tracking-error dynamics could not be "
                             f"stabilised (internal error)")

    Dplus = np.linalg.pinv(sa.D_S)
    Nf = sla.null_space(sa.D_S)
    A_cl = A - B @ Dplus @ (sa.M_S + K_eta @ sa.M_U)
    # zero dynamics on ker M_U, driven by the free inputs u_f = directions Nf
    W = sla.null_space(sa.M_U) if na < n else np.zeros((n, 0))
    Az, Bz = W.T @ A_cl @ W, W.T @ B @ Nf
    fixed = uncontrollable_modes(Az, Bz)
    if fixed.size != st.invariant_zeros.size:
        raise StructureError(
            f"agent '{name}': the zero dynamics have {fixed.size} fixed modes but SLICOT "
            f"AB08ND "
            f"found {st.invariant_zeros.size} invariant zeros; the model is numerically "
            f"ill-conditioned: rescale it")
    Kz = stabilizing_gain(Az, Bz, time)
    Kx = -Dplus @ (sa.M_S + K_eta @ sa.M_U) - Nf @ Kz @ W.T
    Xs, Vs = _reference_terms(sa.P_S, target, ts.n_q)
    Xu, Vu = _reference_terms(sa.P_U, target, ts.n_q)
    if np.any(np.abs(Vu) > 1e-12):
        raise StructureError(f"agent '{name}': internal: u-free rows reach order n_q")
    K_xbar = Dplus @ (Xs + K_eta @ Xu)
    K_v = Dplus @ Vs

    nt = target.n
    q = agent.q
    if agent.full_state:
        pre = Precompensator(A_h=target.A.copy(), B_h=np.zeros((nt, q)), E_h=target.B.copy(),
                             C_h=K_xbar, D_h=K_v, G_h=Kx, observer=False)
        internal = [eigvals(A + B @ Kx)]
    else:
        Lg = observer_gain(A, agent.Cm, time)
        A_h = np.block([[A + B @ Kx - Lg @ agent.Cm, B @ K_xbar],
                        [np.zeros((nt, n)), target.A]])
        B_h = np.vstack([Lg, np.zeros((nt, q))])
        E_h = np.vstack([B @ K_v, target.B])
        C_h = np.hstack([Kx, K_xbar])
        pre = Precompensator(A_h=A_h, B_h=B_h, E_h=E_h, C_h=C_h, D_h=K_v,
                             G_h=np.zeros((m, q)), observer=True)
        internal = [eigvals(A + B @ Kx), eigvals(A - Lg @ agent.Cm)]
    stable_eigs = np.concatenate(internal)
    if not all_stable(stable_eigs, time, _STABLE_MARGIN):
        raise StructureError(f"agent '{name}': the compensated agent has modes "
                             f"{np.round(stable_eigs, 4).tolist()}, not all "
                             f"strictly stable (internal error)")
    Ac, Bc, Cc = compensated_from_precompensator(agent, pre)
    Oc = np.vstack([Cc @ np.linalg.matrix_power(Ac, k) for k in range(ts.n_q)])
    to_target = solve(ts.observability, Oc)
    return CompensatedAgent(name=name, A=Ac, B=Bc, C=Cc, to_target=to_target,
                            precompensator=pre, structure=st, rank_reached=sa.steps,
                            stable_eigenvalues=stable_eigs, n_agent=n)
