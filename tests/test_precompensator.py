"""The precompensator is exact: the compensated map v -> y equals the target model.

Independent references: the target's own Markov parameters and transfer matrix, the
prescribed structure of random agents (tests/factories.py) and eigenvalue multisets.

Markov parameters are compared for the frequency-scaled pair (A / sigma, B / sigma, C),
sigma = max(1, spectral radius of the compensated A). G(s) = T(s) for all s if and only if
G(sigma s) = T(sigma s), so this is the same test; it keeps the terms C A^k B of fast
stable modes from growing like |lambda|^k, which in floating point would swamp any
comparison after a few terms (|lambda| = 4 gives 4^25 ~ 1e15 at 25 terms).
"""

import numpy as np
import pytest

from jaxsync import StructureError, design_precompensator, make_system, make_target
from jaxsync.design.precompensator import structure_algorithm

from factories import markov, random_agent, random_agent_spec, random_target
from paper import AGENTS, AT, BT, CT

TOL = 1e-8


def markov_error(ca, target, n_agent):
    """max_k |G_k - T_k| / max_k |T_k| over k < 2 n + n_c scaled Markov parameters."""
    K = 2 * n_agent + ca.order
    sig = max(1.0, np.max(np.abs(np.linalg.eigvals(ca.A))))
    G = markov(ca.A / sig, ca.B / sig, ca.C, K)
    T = markov(target.A / sig, target.B / sig, target.C, K)
    return np.max(np.abs(G - T)) / np.max(np.abs(T))


def transfer_error(ca, target, rng, time):
    """Relative difference of the transfer matrices at random points off the spectra."""
    worst = 0.0
    for _ in range(4):
        s = complex(rng.uniform(0.5, 2.0), rng.uniform(-2, 2))
        if time == "discrete":
            s = 1.5 * np.exp(1j * rng.uniform(0, 2 * np.pi))
        G = ca.C @ np.linalg.solve(s * np.eye(ca.order) - ca.A, ca.B)
        T = target.C @ np.linalg.solve(s * np.eye(target.n) - target.A, target.B)
        worst = max(worst, np.linalg.norm(G - T) / np.linalg.norm(T))
    return worst


def split_eigenvalues(ca, target, time):
    """Remove eig(A_t) (as a multiset, nearest match) from eig(A_c); return the rest."""
    rest = list(np.linalg.eigvals(ca.A))
    for lam in np.linalg.eigvals(target.A):
        k = int(np.argmin([abs(r - lam) for r in rest]))
        assert abs(rest[k] - lam) < 1e-5 * max(1.0, abs(lam))
        rest.pop(k)
    return np.array(rest)


def strictly_stable(lam, time, margin=1e-6):
    lam = np.asarray(lam)
    return bool(np.all(np.abs(lam) < 1 - margin) if time == "discrete"
                else np.all(lam.real < -margin))


def check_exact(ca, target, n_agent, time, rng):
    assert markov_error(ca, target, n_agent) < TOL
    assert transfer_error(ca, target, rng, time) < 1e-9
    rest = split_eigenvalues(ca, target, time)
    assert strictly_stable(rest, time)
    assert rest.size == ca.order - target.n
    # the map to the target state of `sys_homo`: T B_c = B_t, and T A_c - A_t T lies in
    # the range of B_t (so xbar' = A_t xbar + B_t (v + psi))
    Tm = ca.to_target
    np.testing.assert_allclose(Tm @ ca.B, target.B, atol=1e-9)
    R = Tm @ ca.A - target.A @ Tm
    Pb = np.eye(target.n) - target.B @ np.linalg.pinv(target.B)
    assert np.linalg.norm(Pb @ R) < 1e-8 * max(1.0, np.linalg.norm(R))


@pytest.mark.parametrize("time", ["continuous"])
@pytest.mark.parametrize("name", ["a1", "a2", "a3"])
@pytest.mark.parametrize("observer", [False, True])
def test_paper_agents_exact(name, observer, time):
    A, B, C = AGENTS[name]
    # observer case: measure only y and one more state direction
    Cm = np.vstack([C, np.eye(A.shape[0])[-1:]]) if observer else None
    ag = make_system(A, B, C, Cm)
    tg = make_target(AT, BT, CT)
    ca = design_precompensator(ag, tg, time, name=name)
    check_exact(ca, tg, ag.n, time, np.random.default_rng(0))
    # precompensator order: the target copy, plus the observer when C^m != I
    assert ca.precompensator.order == 3 + (ag.n if observer else 0)
    assert ca.rank_reached == ca.structure.required_rank


def test_paper_agents_discrete_structure():
    """The paper's agent 3 has an invariant zero at -1: on the unit circle, so it must be
    refused in discrete time (docs/math.md section 4), while agents 1 and 2 are accepted."""
    orth = make_target(np.array([[0, 1, 0], [0, 0, 1], [1, 0, 0]], float), BT, CT)
    for name in ("a1", "a2"):
        ca = design_precompensator(make_system(*AGENTS[name]), orth, "discrete", name=name)
        check_exact(ca, orth, ca.n_agent, "discrete", np.random.default_rng(1))
    with pytest.raises(StructureError, match=r"invariant zero\(s\) \[-1\] outside the open "
                                             r"unit disc"):
        design_precompensator(make_system(*AGENTS["a3"]), orth, "discrete", name="a3")


def test_rank_deficient_decoupling_example():
    """The rank-deficient decoupling example of docs/math.md section 4 (D rank 1): exact,
    with the zero -2 as the only fixed mode, and no rank beyond the largest infinite-zero
    order (2)."""
    A = np.array([[0, 1, 0, 0], [0, -1, 0, -1], [0, 0, 0, 1], [0, 0, -1, 0]], float)
    B = np.array([[1, 0], [0, 0], [1, 0], [0, 1]], float)
    C = np.array([[1, 0, 0, 0], [0, 0, 1, 0]], float)
    ag = make_system(A, B, C)
    # target: two chains of 2 integrators
    At = np.kron(np.eye(2), np.array([[0, 1], [0, 0]], float))
    Bt = np.kron(np.eye(2), np.array([[0], [1]], float))
    Ct = np.kron(np.eye(2), np.array([[1, 0]], float))
    tg = make_target(At, Bt, Ct)
    ca = design_precompensator(ag, tg, "continuous")
    check_exact(ca, tg, ag.n, "continuous", np.random.default_rng(2))
    assert ca.rank_reached == 2
    sa = structure_algorithm(A, B, C)
    assert sa.ranks == (1, 2)
    assert np.min(np.abs(ca.stable_eigenvalues + 2.0)) < 1e-9


@pytest.mark.parametrize("time", ["continuous", "discrete"])
@pytest.mark.slow
def test_random_agents_exact(time):
    """200 random agents per time (400 in all): state dimension up to 8, p in {1, 2, 3},
    m >= p, prescribed infinite-zero orders <= n_q and prescribed stable zeros, about a
    third with C^m != I (observer). Each is exact and internally stable."""
    rng = np.random.default_rng(2024 if time == "continuous" else 2025)
    counts = {"observer": 0, "nonsquare": 0, "rank_deficient": 0, "zeros": 0}
    for _ in range(200):
        p, orders, nz, nc, mc, obs, nq = random_agent_spec(rng, time)
        ag = random_agent(rng, time, p, orders, nz, nc, mc, obs)
        tg = random_target(rng, p, nq, time)
        ca = design_precompensator(ag.system, tg, time)
        assert ca.structure.infinite_zero_orders == ag.orders
        assert ca.rank_reached == max(orders)
        check_exact(ca, tg, ag.system.n, time, rng)
        # the structure algorithm's own rank sequence gives the same infinite zeros
        sa = structure_algorithm(ag.system.A, ag.system.B, ag.system.C)
        assert sa.infinite_zero_orders == ag.orders
        if obs:
            counts["observer"] += 1
            # observer error dynamics A - L C^m on their own: the precompensator's first
            # block with the estimate set equal to the state
            pre = ca.precompensator
            n = ag.system.n
            L = pre.B_h[:n]
            assert strictly_stable(np.linalg.eigvals(ag.system.A - L @ ag.system.Cm), time)
        counts["nonsquare"] += mc > 0
        counts["zeros"] += nz > 0
        D = np.array([ag.system.C[k] @ np.linalg.matrix_power(ag.system.A, r - 1) @ ag.system.B
                      for k, r in enumerate(_relative_degrees(ag.system))])
        counts["rank_deficient"] += np.linalg.matrix_rank(D, tol=1e-9) < p
    # the population covers every structural case counted above, at least 15 times each
    assert all(v >= 15 for v in counts.values()), counts


def _relative_degrees(s):
    out = []
    for k in range(s.p):
        M = s.C[k]
        for r in range(1, s.n + 1):
            if np.linalg.norm(M @ s.B) > 1e-9:
                out.append(r)
                break
            M = M @ s.A
    return out


def test_observer_error_is_autonomous():
    """With C^m != I the compensated agent in (x, xhat, xbar) has an invariant subspace
    xhat = x: restricted to it the dynamics are those of the full-state design's closed
    loop, and the error e = x - xhat obeys e' = (A - L C^m) e alone."""
    A, B, C = AGENTS["a3"]
    Cm = np.vstack([C, np.eye(5)[:2]])
    ag = make_system(A, B, C, Cm)
    tg = make_target(AT, BT, CT)
    ca = design_precompensator(ag, tg, "continuous")
    n = 5
    pre = ca.precompensator
    L = pre.B_h[:n]
    # coordinates (x, e = x - xhat, xbar)
    T = np.block([[np.eye(n), np.zeros((n, n)), np.zeros((n, 3))],
                  [np.eye(n), -np.eye(n), np.zeros((n, 3))],
                  [np.zeros((3, 2 * n)), np.eye(3)]])
    Ae = T @ ca.A @ np.linalg.inv(T)
    Be = T @ ca.B
    np.testing.assert_allclose(Ae[n:2 * n, :n], 0, atol=1e-10)
    np.testing.assert_allclose(Ae[n:2 * n, 2 * n:], 0, atol=1e-10)
    np.testing.assert_allclose(Ae[n:2 * n, n:2 * n], A - L @ Cm, atol=1e-10)
    np.testing.assert_allclose(Be[n:2 * n], 0, atol=1e-12)
    assert strictly_stable(np.linalg.eigvals(A - L @ Cm), "continuous")
