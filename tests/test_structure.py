"""Structure analysis against independent facts: docs/math.md's reference numbers for the
paper's agents, prescribed structures of random agents (tests/factories.py), and rank
tests of the Rosenbrock matrix at the zeros."""

import numpy as np
import pytest

from jaxsync import StructureError, analyse, check_target, make_system, make_target
from jaxsync.design.structure import ab08nd, pbh_detectable, pbh_stabilizable, uniform_rank

from factories import max_root_mismatch, random_agent, random_agent_spec, random_target
from paper import AGENTS, AT, BT, CT


def test_paper_agents_structure_matches_math_md():
    """docs/math.md section 4: agent 1 one infinite zero of order 1, right Kronecker index
    3, no finite zeros; agents 2, 4 one infinite zero of order 3; agents 3, 5 order 2,
    invariant zero at -1, right Kronecker index 2; so n_bar_d = 3."""
    st = {k: analyse(make_system(*v)) for k, v in AGENTS.items()}
    assert st["a1"].infinite_zero_orders == (1,)
    assert st["a1"].right_kronecker == (3,)
    assert st["a1"].invariant_zeros.size == 0
    assert st["a2"].infinite_zero_orders == (3,)
    assert st["a2"].right_kronecker == ()
    assert st["a2"].invariant_zeros.size == 0
    assert st["a3"].infinite_zero_orders == (2,)
    assert st["a3"].right_kronecker == (2,)
    np.testing.assert_allclose(st["a3"].invariant_zeros, [-1.0], atol=1e-10)
    assert max(s.required_rank for s in st.values()) == 3
    for s in st.values():
        assert s.right_invertible and s.stabilizable and s.detectable


def test_dynamic_extension_example_of_math_md():
    """docs/math.md section 4 example: D = [[1, 0], [1, 0]] is rank 1; orders (1, 2), zero
    -2."""
    A = np.array([[0, 1, 0, 0], [0, -1, 0, -1], [0, 0, 0, 1], [0, 0, -1, 0]], float)
    B = np.array([[1, 0], [0, 0], [1, 0], [0, 1]], float)
    C = np.array([[1, 0, 0, 0], [0, 0, 1, 0]], float)
    st = analyse(make_system(A, B, C))
    assert st.infinite_zero_orders == (1, 2)
    np.testing.assert_allclose(st.invariant_zeros, [-2.0], atol=1e-10)


@pytest.mark.parametrize("time", ["continuous", "discrete"])
def test_random_agents_prescribed_structure(time):
    """AB08ND recovers the prescribed zeros, infinite-zero orders and the number of right
    Kronecker indices (m - p) of 150 random agents; each zero drops the rank of the
    Rosenbrock matrix [[A - z I, B], [C, 0]] (an independent check of the zeros)."""
    rng = np.random.default_rng(11 if time == "continuous" else 12)
    for _ in range(150):
        p, orders, nz, nc, mc, obs, _nq = random_agent_spec(rng, time)
        ag = random_agent(rng, time, p, orders, nz, nc, mc, obs)
        st = analyse(ag.system, time)
        assert st.infinite_zero_orders == ag.orders
        assert st.right_invertible
        assert len(st.right_kronecker) == mc
        assert sum(st.right_kronecker) == nc  # x_c is the Kronecker part
        assert st.invariant_zeros.size == ag.zeros.size
        assert max_root_mismatch(st.invariant_zeros, ag.zeros) < 1e-7
        S = ag.system
        for z in st.invariant_zeros:
            R = np.block([[S.A - z * np.eye(S.n), S.B], [S.C, np.zeros((S.p, S.m))]])
            sv = np.linalg.svd(R, compute_uv=False)
            assert sv[S.n + S.p - 1] < 1e-8 * sv[0]


def test_pbh_tests_on_known_cases():
    A = np.diag([1.0, -1.0])
    assert not pbh_stabilizable(A, np.array([[0.0], [1.0]]), "continuous")
    assert pbh_stabilizable(A, np.array([[1.0], [0.0]]), "continuous")
    assert pbh_detectable(np.array([[1.0, 0.0]]), A, "continuous")
    assert not pbh_detectable(np.array([[0.0, 1.0]]), A, "continuous")
    # discrete: 0.5 is stable, 2 is not
    Ad = np.diag([2.0, 0.5])
    assert pbh_stabilizable(Ad, np.array([[1.0], [0.0]]), "discrete")
    assert not pbh_stabilizable(Ad, np.array([[0.0], [1.0]]), "discrete")


def test_paper_target_passes_and_uniform_rank():
    ts = check_target(make_target(AT, BT, CT), "continuous")
    assert ts.n_q == 3
    np.testing.assert_allclose(ts.observability, np.eye(3))
    rng = np.random.default_rng(3)
    for time in ("continuous", "discrete"):
        for _ in range(20):
            p, nq = int(rng.integers(1, 4)), int(rng.integers(1, 4))
            t = random_target(rng, p, nq, time)
            assert check_target(t, time).n_q == nq
            assert uniform_rank(t.A, t.B, t.C) == nq


@pytest.mark.parametrize("A,B,C,time,needle", [
    # chains of lengths 2 and 1: C B has rank 1
    (np.array([[0, 1, 0], [0, 0, 0], [0, 0, 0]], float),
     np.array([[0, 0], [1, 0], [0, 1]], float),
     np.array([[1, 0, 0], [0, 0, 1]], float), "continuous", "not of uniform rank"),
    # (s + 1) / s^3 chain: uniform rank 2 with n = 3 > p n_q: a zero at -1
    (np.array([[0, 1, 0], [0, 0, 1], [0, 0, 0]], float), BT,
     np.array([[1, 1, 0]], float), "continuous", "invariant zeros [-1]"),
    (np.array([[0, 1, 0], [0, 0, 1], [0, 1, 0]], float), BT, CT, "continuous",
     "outside the closed left half plane"),
    (1.1 * np.eye(1), np.eye(1), np.eye(1), "discrete", "outside the closed unit disc"),
])
def test_bad_targets_refused(A, B, C, time, needle):
    with pytest.raises(StructureError, match=None) as exc:
        check_target(make_target(A, B, C), time)
    msg = str(exc.value)
    assert needle in msg and "\n" not in msg


@pytest.mark.slow
def test_ab08nd_rank_failures_are_caught():
    """On 1000 random agents (seed 7; index 161 is a square (3, 3) agent on which plain
    AB08ND reports normal rank 1) every structure is recovered exactly."""
    rng = np.random.default_rng(7)
    for _ in range(1000):
        p, orders, nz, nc, mc, obs, _nq = random_agent_spec(rng, "continuous")
        ag = random_agent(rng, "continuous", p, orders, nz, nc, mc, obs)
        zeros, rank, found, kr, kl = ab08nd(ag.system.A, ag.system.B, ag.system.C)
        assert rank == p and found == ag.orders and kl == ()
        assert len(kr) == mc and sum(kr) == nc
        assert max_root_mismatch(zeros, ag.zeros) < 1e-7


def _chain_agent(rng, orders, n_zeros):
    """Chains of integrators of lengths ``orders`` (y_k the first state, u_k entering the
    last) with entries in halves, plus ``n_zeros`` stable zero-dynamics states driven by the
    outputs: infinite-zero orders ``orders``, zeros the diagonal of the zero block, square."""
    p, nd = len(orders), sum(orders)
    n = n_zeros + nd
    A, B, C = np.zeros((n, n)), np.zeros((n, p)), np.zeros((p, n))
    starts = n_zeros + np.concatenate([[0], np.cumsum(orders)[:-1]]).astype(int)
    zeros = -rng.integers(1, 5, n_zeros) / 2.0
    A[:n_zeros, :n_zeros] = np.diag(zeros)
    A[:n_zeros, starts] = np.round(2 * rng.standard_normal((n_zeros, p))) / 2
    for k in range(p):
        for j in range(orders[k] - 1):
            A[starts[k] + j, starts[k] + j + 1] = 1.0
        A[starts[k] + orders[k] - 1, :] += np.round(2 * rng.standard_normal(n)) / 2
        B[starts[k] + orders[k] - 1, k] = 1.0
        C[k, starts[k]] = 1.0
    return A, B, C, np.sort(zeros)


@pytest.mark.parametrize("time", ["continuous", "discrete"])
@pytest.mark.slow
def test_structure_survives_similarities_of_exact_chains(time):
    """Chains of integrators with simple entries, rotated by random orthogonal or general
    similarities, keep their structure: none is refused as not right-invertible (the
    exact zero patterns of their Markov parameters are where AB08ND's own rank decision
    goes wrong), and their infinite-zero orders and zeros are the prescribed ones. The
    rank-deficient variants (two proportional outputs, or two equal input columns) still
    are refused."""
    rng = np.random.default_rng(19 if time == "continuous" else 20)
    structures = [(1, 2), (2, 1), (1, 1, 2), (2, 2), (1, 3), (3,)]
    refused = wrong = deficient_accepted = 0
    count = 0
    for orders in structures:
        for i in range(80):
            A, B, C, z = _chain_agent(rng, orders, i % 3)
            n = A.shape[0]
            T = (np.linalg.qr(rng.standard_normal((n, n)))[0] if i % 2
                 else rng.standard_normal((n, n)))
            Ti = np.linalg.inv(T)
            st = analyse(make_system(Ti @ A @ T, Ti @ B, C @ T), time)
            count += 1
            refused += not st.right_invertible
            wrong += (st.infinite_zero_orders != tuple(sorted(orders))
                      or max_root_mismatch(st.invariant_zeros, z) > 1e-6)
            if len(orders) > 1:
                Cd = C.copy()
                Cd[1] = 2.0 * Cd[0]
                Bd = B.copy()
                Bd[:, 1] = Bd[:, 0]
                for Bx, Cx in ((B, Cd), (Bd, C)):
                    sd = analyse(make_system(Ti @ A @ T, Ti @ Bx, Cx @ T), time)
                    deficient_accepted += sd.right_invertible
    assert count == 480
    assert (refused, wrong, deficient_accepted) == (0, 0, 0)


def test_issue_agent_with_relative_degrees_2_1_is_right_invertible():
    """The agent of the report: decoupling matrix [[C_1 A B], [C_2 B]] invertible, so normal
    rank 2, infinite-zero orders (1, 2) and, with n = 3 = 1 + 2, no finite zeros."""
    A = np.array([[0.8877677987244496, 0.8422941065344657, -0.6929838332352126],
                  [0.6153753831596819, 0.9498214081358731, 0.39136596313836797],
                  [1.5042185262506056, -0.260065023334859, -0.03758920686032262]])
    B = np.array([[0.7515365706329485, 0.4190785204553577],
                  [-0.32403617847821536, 0.8258455791531554],
                  [0.19106811828001516, -0.24781208415755404]])
    C = np.array([[-0.08120516167059519, 0.27907075249114477, 0.7926893834790306],
                  [0.45598674614784757, 0.8985777606770626, -0.26963688281694415]])
    D = np.vstack([C[0] @ A @ B, C[1] @ B])
    assert abs(np.linalg.det(D)) > 0.1
    st = analyse(make_system(A, B, C))
    assert st.right_invertible and st.normal_rank == 2
    assert st.infinite_zero_orders == (1, 2)
    assert st.invariant_zeros.size == 0


def test_output_reading_an_unreachable_state_is_rank_deficient():
    """y2 reads a state no input reaches: the transfer matrix's second row is zero (to
    rounding after a change of coordinates), normal rank 1 < p = 2: refused as not
    right-invertible, not scaled up into a spurious rank 2."""
    A = np.diag([-1.0, -2.0, -3.0])
    A[0, 1] = 1.0
    B = np.array([[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]])
    C = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    rng = np.random.default_rng(0)
    for trial in range(4):
        T = np.linalg.qr(rng.standard_normal((3, 3)))[0] if trial else np.eye(3)
        st = analyse(make_system(T.T @ A @ T, T.T @ B, C @ T))
        assert st.normal_rank == 1 and not st.right_invertible
