"""Tests of jaxsync.design.protocol: Riccati gains, observer gains, automatic design.

References are independent of the module: Riccati residuals and Lyapunov identities
computed here, scipy's Riccati solvers called directly, a frequency sweep of the loop
transfer matrix for delay margins, simulation of the delayed recursion, and the
certificate of a grid of (rho, eps) pairs for the optimality of the automatic choice.
"""

import json
import math
import re
import time
import warnings

import numpy as np
import pytest
import scipy.linalg as sla

from jaxsync.design.care import solve_care
from jaxsync.design.certificate import certify, delay_margin_continuous, omega_max
from jaxsync.design.protocol import (
    ProtocolDesign,
    design_protocol,
    eps_floor,
    feedback_gain,
    loop_matrix,
    low_gain_riccati,
    observer_gain,
)
from jaxsync.errors import DesignError, NumericalWarning

from sweep import sweep_margin

A_PAPER = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
B_PAPER = np.array([[0.0], [0.0], [1.0]])
C_PAPER = np.array([[1.0, 0.0, 0.0]])
F_PAPER = np.array([[30.0], [30.0], [10.0]])

DECAY_RHO = [0.6, 1.0, 2.0, 4.0]
DECAY_EPS = [1.0, 0.3, 0.1, 0.03, 0.01]


def skew_chain(a):
    """Tridiagonal skew-symmetric n_q x n_q matrix; with B = e_nq, C = e_1 it is of
    uniform rank n_q (C A^k B = 0 for k < n_q - 1, C A^{n_q-1} B = prod a != 0)."""
    n = len(a) + 1
    S = np.zeros((n, n))
    for i, x in enumerate(a):
        S[i, i + 1], S[i + 1, i] = x, -x
    return S


def block_target(blocks):
    """p chains: A = blockdiag(blocks), B = last state, C = first state of every block."""
    A = sla.block_diag(*blocks)
    n, p = A.shape[0], len(blocks)
    B, C = np.zeros((n, p)), np.zeros((p, n))
    k = 0
    for i, blk in enumerate(blocks):
        C[i, k] = 1.0
        k += blk.shape[0]
        B[k - 1, i] = 1.0
    return A, B, C




def recursion_growth(A, Kl, tau, steps, seed=0):
    """log(max|x| over the last tau+1 states / max|x| of the random initial history) for
    x(t+1) = A x(t) - Kl x(t - tau), by direct recursion."""
    rng = np.random.default_rng(seed)
    n = A.shape[0]
    hist = [rng.standard_normal(n) for _ in range(tau + 1)]
    x0 = max(np.max(np.abs(h)) for h in hist)
    for _ in range(steps):
        hist.append(A @ hist[-1] - Kl @ hist[-1 - tau])
        hist.pop(0)
    return math.log(max(np.max(np.abs(h)) for h in hist) / x0)


def ct_residual(A, B, P, eps):
    R = A.T @ P + P @ A - P @ B @ B.T @ P + eps * np.eye(A.shape[0])
    return np.linalg.norm(R, 2) / (eps + np.linalg.norm(P, 2)
                                   * (1 + np.linalg.norm(A, 2)) ** 2)


def dt_residual(A, B, P, eps):
    S = np.eye(B.shape[1]) + B.T @ P @ B
    R = (A.T @ P @ A - P - A.T @ P @ B @ np.linalg.solve(S, B.T @ P @ A)
         + eps * np.eye(A.shape[0]))
    return np.linalg.norm(R, 2) / (eps + np.linalg.norm(P, 2)
                                   * (1 + np.linalg.norm(A, 2)) ** 2)


# ---------------------------------------------------------------------------------------
# Riccati and gains
# ---------------------------------------------------------------------------------------


def riccati_cases():
    rng = np.random.default_rng(31)
    A4 = rng.standard_normal((4, 4))
    A4 = A4 - A4.T  # skew: eigenvalues on the imaginary axis
    B4 = rng.standard_normal((4, 2))
    return [(A_PAPER, B_PAPER), (A4, B4)]


@pytest.mark.parametrize("eps", [1.0, 0.1, 1e-3, 1e-6])
def test_low_gain_riccati_continuous(eps):
    for A, B in riccati_cases():
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            P = low_gain_riccati(A, B, eps, "continuous")
        assert np.array_equal(P, P.T)
        assert np.linalg.eigvalsh(P)[0] > 0
        assert ct_residual(A, B, P, eps) < 1e-12
        # the stabilising solution: A - B B^T P is Hurwitz
        assert np.max(np.linalg.eigvals(A - B @ B.T @ P).real) < 0
        # and it is scipy's solution
        ref = sla.solve_continuous_are(A, B, eps * np.eye(A.shape[0]), np.eye(B.shape[1]))
        assert np.allclose(P, ref, rtol=1e-10, atol=1e-14)


def test_solve_care_is_scipys_solve_continuous_are_to_the_bit():
    """solve_care, SciPy's CARE without its argument checks, on 400 random problems
    (n = 1..5, m = 1..2, q = eps I with eps from 1e-12 to 10, unstable and skew a among
    them): the same bits as scipy.linalg.solve_continuous_are, or the same LinAlgError
    where SciPy finds no solution (some of them do)."""
    rng = np.random.default_rng(12)
    failed = 0
    for k in range(400):
        n, m = int(rng.integers(1, 6)), int(rng.integers(1, 3))
        a = rng.standard_normal((n, n))
        if k % 4 == 1:
            a = a - a.T                      # eigenvalues on the imaginary axis
        b = rng.standard_normal((n, m)) if k % 7 else np.zeros((n, m))
        q, r = 10.0 ** rng.uniform(-12, 1) * np.eye(n), np.eye(m)
        try:
            want = sla.solve_continuous_are(a, b, q, r)
        except np.linalg.LinAlgError as e:
            with pytest.raises(np.linalg.LinAlgError, match=re.escape(str(e)[:30])):
                solve_care(a, b, q, r)
            failed += 1
            continue
        got = solve_care(a, b, q, r)
        assert got.dtype == want.dtype and np.array_equal(got, want), k
    assert 0 < failed < 100


@pytest.mark.parametrize("eps", [1.0, 0.1, 1e-3, 1e-6])
def test_low_gain_riccati_discrete(eps):
    for A, B in riccati_cases():
        Ad = sla.expm(0.4 * A)  # neutrally stable: eigenvalues on the unit circle
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            P = low_gain_riccati(Ad, B, eps, "discrete")
        assert np.array_equal(P, P.T)
        assert np.linalg.eigvalsh(P)[0] > 0
        assert dt_residual(Ad, B, P, eps) < 1e-12
        Keps = feedback_gain(Ad, B, P, 1.0, "discrete")
        assert np.max(np.abs(np.linalg.eigvals(Ad - B @ Keps))) < 1


@pytest.mark.parametrize("time_", ["continuous", "discrete"])
def test_riccati_ill_conditioning_warning(time_):
    A = A_PAPER if time_ == "continuous" else sla.expm(0.4 * A_PAPER)
    with pytest.warns(NumericalWarning, match="ill-conditioned"):
        P = low_gain_riccati(A, B_PAPER, 1e-14, time_)
    assert np.linalg.eigvalsh(P)[0] > 0  # still a usable (if inexact) answer


def test_riccati_failures():
    # an unstable mode that B cannot reach: no stabilising solution
    A = np.diag([1.0, -1.0])
    B = np.array([[0.0], [1.0]])
    with pytest.raises(DesignError, match="eps = 0.01"):
        low_gain_riccati(A, B, 0.01, "continuous")
    with pytest.raises(DesignError, match="eps"):
        low_gain_riccati(A_PAPER, B_PAPER, 0.0, "continuous")
    with pytest.raises(DesignError):
        low_gain_riccati(np.diag([2.0, 0.5]), B, 0.1, "discrete")
    with pytest.raises(DesignError, match="at least one column"):
        low_gain_riccati(-np.eye(2), np.zeros((2, 0)), 0.1, "continuous")


def test_feedback_gain_identities():
    """rho = 1 gains satisfy the closed-loop Lyapunov identities of the LQ problem:
    continuous (A - B K)^T P + P (A - B K) + K^T K + eps I = 0 with K = B^T P;
    discrete   (A - B K)^T P (A - B K) - P + K^T K + eps I = 0 with K = K_eps."""
    for A, B in riccati_cases():
        n = A.shape[0]
        eps = 0.05
        P = low_gain_riccati(A, B, eps, "continuous")
        K = feedback_gain(A, B, P, 1.0, "continuous")
        assert np.allclose(K, B.T @ P, rtol=1e-15, atol=0)
        L = A - B @ K
        assert np.linalg.norm(L.T @ P + P @ L + K.T @ K + eps * np.eye(n)) < 1e-12
        assert np.allclose(feedback_gain(A, B, P, 2.5, "continuous"), 2.5 * K, rtol=1e-15)
        Ad = sla.expm(0.4 * A)
        P = low_gain_riccati(Ad, B, eps, "discrete")
        K = feedback_gain(Ad, B, P, 1.0, "discrete")
        L = Ad - B @ K
        assert np.linalg.norm(L.T @ P @ L - P + K.T @ K + eps * np.eye(n)) < 1e-12
        assert np.allclose(feedback_gain(Ad, B, P, 0.7, "discrete"), 0.7 * K, rtol=1e-14)
        assert np.allclose(loop_matrix(B, K), B @ K)


def test_observer_gain():
    F = observer_gain(A_PAPER, C_PAPER, "continuous")
    assert np.max(np.linalg.eigvals(A_PAPER - F @ C_PAPER).real) < 0
    # dual Riccati: F = P C^T with A P + P A^T - P C^T C P + I = 0
    Pd = sla.solve_continuous_are(A_PAPER.T, C_PAPER.T, np.eye(3), np.eye(1))
    assert np.allclose(F, Pd @ C_PAPER.T, rtol=1e-12)
    R = A_PAPER @ Pd + Pd @ A_PAPER.T - Pd @ C_PAPER.T @ C_PAPER @ Pd + np.eye(3)
    assert np.linalg.norm(R) < 1e-10
    Ad = sla.expm(0.4 * A_PAPER)
    Fd = observer_gain(Ad, C_PAPER, "discrete")
    assert np.max(np.abs(np.linalg.eigvals(Ad - Fd @ C_PAPER))) < 1
    # the paper's F = (30, 30, 10)^T is accepted and returned unchanged
    assert np.array_equal(observer_gain(A_PAPER, C_PAPER, "continuous", F_PAPER), F_PAPER)
    with pytest.raises(DesignError, match=r"eig\(A - F C\)"):
        observer_gain(A_PAPER, C_PAPER, "continuous", np.zeros((3, 1)))
    with pytest.raises(DesignError, match="Schur"):
        observer_gain(Ad, C_PAPER, "discrete", np.zeros((3, 1)))


# ---------------------------------------------------------------------------------------
# automatic design
# ---------------------------------------------------------------------------------------


def paper_certificates(tau_bar):
    """certify() for the grid of docs/math.md's section 6 tables, gains from scipy directly."""
    out = {}
    for rho in DECAY_RHO:
        for eps in DECAY_EPS:
            P = sla.solve_continuous_are(A_PAPER, B_PAPER, eps * np.eye(3), np.eye(1))
            out[rho, eps] = certify(A_PAPER, rho * B_PAPER @ B_PAPER.T @ P, tau_bar,
                                    "continuous")
    return out


def test_auto_design_paper_target():
    t0 = time.perf_counter()
    d = design_protocol(A_PAPER, B_PAPER, C_PAPER, "continuous", 0.6)
    elapsed = time.perf_counter() - t0
    assert isinstance(d, ProtocolDesign)
    assert d.certified and d.reasons == () and d.auto
    assert elapsed < 10.0  # a few seconds on 2 cores
    assert d.omega_max == pytest.approx(1.0)
    # the gains are what they claim to be
    P = sla.solve_continuous_are(A_PAPER, B_PAPER, d.eps * np.eye(3), np.eye(1))
    assert np.allclose(d.P, P, rtol=1e-10)
    assert np.allclose(d.K, d.rho * B_PAPER.T @ P, rtol=1e-10)
    assert d.K.shape == (1, 3) and d.F.shape == (3, 1)
    # margin: the independent sweep agrees and clears tau_bar
    ref = sweep_margin(A_PAPER, B_PAPER, d.K)
    assert d.delay_margin == pytest.approx(ref, abs=1e-4)
    assert d.delay_margin > 0.6
    # at least as fast as every certified entry of docs/math.md's section 6 table
    table = paper_certificates(0.6)
    certified = [c.decay_rate for c in table.values() if c.certified]
    assert len(certified) == 14  # the negative entries of docs/math.md's section 6 table
    assert min(certified) == pytest.approx(-0.302, abs=1e-3)
    assert d.decay_rate <= min(certified)
    assert d.decay_rate < 0


def test_design_one_parameter_given():
    """rho given: eps optimised (and vice versa); at least as fast as the certified table
    entries of that row / column and as a 25-point grid over the free parameter."""
    table = paper_certificates(0.6)
    d = design_protocol(A_PAPER, B_PAPER, C_PAPER, "continuous", 0.6, rho=2.0)
    assert d.rho == 2.0 and d.certified and d.auto
    row = [c.decay_rate for (r, e), c in table.items() if r == 2.0 and c.certified]
    assert d.decay_rate <= min(row)
    grid = []
    for eps in np.geomspace(1e-3, 1.0, 25):
        P = sla.solve_continuous_are(A_PAPER, B_PAPER, eps * np.eye(3), np.eye(1))
        c = certify(A_PAPER, 2.0 * B_PAPER @ B_PAPER.T @ P, 0.6, "continuous")
        if c.certified:
            grid.append(c.decay_rate)
    assert d.decay_rate <= min(grid) + 1e-3  # search resolution: 1e-3 in log eps
    d = design_protocol(A_PAPER, B_PAPER, C_PAPER, "continuous", 0.6, eps=0.01)
    assert d.eps == 0.01 and d.certified
    col = [c.decay_rate for (r, e), c in table.items() if e == 0.01 and c.certified]
    assert d.decay_rate <= min(col)


def test_user_given_uncertified_design_is_flagged():
    with pytest.warns(UserWarning, match="NOT certified"):
        d = design_protocol(A_PAPER, B_PAPER, C_PAPER, "continuous", 0.5, rho=1.0, eps=3.0)
    assert not d.certified and not d.auto
    assert d.rho == 1.0 and d.eps == 3.0
    assert d.delay_margin == pytest.approx(0.397, abs=1e-3)
    assert d.delay_margin == pytest.approx(sweep_margin(A_PAPER, B_PAPER, d.K), abs=1e-4)
    assert any("delay margin" in r for r in d.reasons)
    assert d.decay_rate > 0
    # a certified user choice gives no warning
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ok = design_protocol(A_PAPER, B_PAPER, C_PAPER, "continuous", 0.5, rho=1.0, eps=0.1,
                             F=F_PAPER)
    assert ok.certified and np.array_equal(ok.F, F_PAPER)


def random_continuous_targets():
    rng = np.random.default_rng(41)
    targets = []
    for _ in range(2):  # one chain of 3, skew-symmetric
        targets.append(block_target([skew_chain(rng.uniform(0.5, 1.5, 2))]))
    # chain of 3 integrators with stable feedback (Hurwitz companion)
    c = np.poly(-rng.uniform(0.3, 2.0, 3))  # monic, roots in the open left half plane
    targets.append(block_target([np.array([[0, 1, 0], [0, 0, 1], -c[:0:-1]])]))
    # p = 2: a skew chain of 2 and a chain of 2 integrators with a rotation
    targets.append(block_target([skew_chain(rng.uniform(0.5, 1.5, 1)),
                                 np.array([[0.0, 1.0], [-rng.uniform(0.2, 1.0), 0.0]])]))
    out = []
    for A, B, C in targets:
        om = omega_max(A, "continuous")
        tb = rng.uniform(0.2, 0.8) * math.pi / (2 * om) if om > 0 else rng.uniform(0.5, 3.0)
        out.append((A, B, C, tb))
    return out


@pytest.mark.slow
def test_auto_design_random_continuous_targets():
    """Certified; the sweep margin agrees and exceeds tau_bar; at least as fast as every
    certified pair of a 4 x 4 (rho, eps) grid."""
    for A, B, C, tb in random_continuous_targets():
        d = design_protocol(A, B, C, "continuous", tb)
        assert d.certified, (tb, d.reasons)
        ref = sweep_margin(A, B, d.K)
        assert ref > tb
        assert d.delay_margin == ref or d.delay_margin == pytest.approx(ref, abs=1e-4)
        assert np.max(np.linalg.eigvals(A - d.F @ C).real) < 0
        best = math.inf
        for rho in (0.5, 1.0, 2.0, 4.0):
            for eps in (1.0, 0.1, 0.01, 0.001):
                P = sla.solve_continuous_are(A, B, eps * np.eye(A.shape[0]),
                                             np.eye(B.shape[1]))
                c = certify(A, rho * B @ B.T @ P, tb, "continuous")
                if c.certified:
                    best = min(best, c.decay_rate)
        assert d.decay_rate <= best


def random_discrete_targets():
    rng = np.random.default_rng(43)
    out = []
    for blocks, h in (([skew_chain(rng.uniform(0.5, 1.5, 2))], 0.15),
                      ([skew_chain(rng.uniform(0.5, 1.5, 1)), skew_chain([1.0])], 0.1),
                      ([skew_chain(rng.uniform(0.5, 1.5, 2))], 0.4)):
        A, B, C = block_target(blocks)
        Ad = sla.expm(h * A)  # orthogonal
        om = omega_max(Ad, "discrete")
        top = math.ceil(math.pi / (2 * om)) - 1
        out.append((Ad, B, C, int(rng.integers(1, min(top, 4) + 1))))
    # Schur-stable target: any delay bound is admissible
    A, B, C = block_target([skew_chain([1.0, 0.8])])
    out.append((0.95 * sla.expm(0.3 * A), B, C, 6))
    return out


def test_auto_design_random_discrete_targets():
    """Certified; direct recursion of the loop decays for every delay 0..tau_bar (growth
    < -3 over 6 / |log r| steps, r the certified worst-case spectral radius); at least as
    fast as every certified pair of a 4 x 4 (rho, eps) grid."""
    for A, B, C, tb in random_discrete_targets():
        assert (np.allclose(A @ A.T, np.eye(A.shape[0]))
                or np.max(np.abs(np.linalg.eigvals(A))) < 1)
        d = design_protocol(A, B, C, "discrete", tb)
        assert d.certified, (tb, d.reasons)
        assert d.delay_margin >= tb
        assert 0 < d.decay_rate < 1
        Kl = B @ d.K
        steps = int(6.0 / abs(math.log(d.decay_rate))) + 50 * (tb + 1)
        for tau in range(tb + 1):
            assert recursion_growth(A, Kl, tau, steps) < -3.0
        best = math.inf
        for rho in (0.5, 1.0, 2.0, 4.0):
            for eps in (1.0, 0.1, 0.01, 0.001):
                P = sla.solve_discrete_are(A, B, eps * np.eye(A.shape[0]), np.eye(B.shape[1]))
                Ke = np.linalg.solve(np.eye(B.shape[1]) + B.T @ P @ B, B.T @ P @ A)
                c = certify(A, rho * B @ Ke, tb, "discrete")
                if c.certified:
                    best = min(best, c.decay_rate)
        assert d.decay_rate <= best


def test_discrete_margin_and_instability_beyond():
    """A user-given discrete design: the reported margin is the last stable delay; the
    recursion decays at the margin and grows one step beyond it."""
    A, B, C, _ = random_discrete_targets()[0]
    d = design_protocol(A, B, C, "discrete", 1, rho=1.0, eps=0.1)
    m = int(d.delay_margin)
    assert m == 3 and not d.margin_is_lower_bound
    Kl = B @ d.K
    assert recursion_growth(A, Kl, m, 4000) < -3.0
    assert recursion_growth(A, Kl, m + 1, 4000) > 3.0


# ---------------------------------------------------------------------------------------
# refusals and JSON
# ---------------------------------------------------------------------------------------


def test_refuse_tau_bar_times_omega_max():
    for tb in (1.6, math.pi / 2):
        with pytest.raises(DesignError) as exc:
            design_protocol(A_PAPER, B_PAPER, C_PAPER, "continuous", tb)
        msg = str(exc.value)
        assert f"tau_bar = {tb:g}" in msg and "omega_max = 1" in msg and "1.5708" in msg
        assert "\n" not in msg
    with pytest.raises(DesignError, match="tau_bar"):
        design_protocol(A_PAPER, B_PAPER, C_PAPER, "continuous", -0.1)
    # discrete: omega_max = 0.4 rad/step -> pi/(2 omega) = 3.93, integer tau_bar <= 3
    R = np.array([[math.cos(0.4), -math.sin(0.4)], [math.sin(0.4), math.cos(0.4)]])
    B = np.array([[0.0], [1.0]])
    C = np.array([[1.0, 0.0]])
    with pytest.raises(DesignError) as exc:
        design_protocol(R, B, C, "discrete", 4)
    msg = str(exc.value)
    assert "tau_bar = 4" in msg and "omega_max = 0.4" in msg and "3.92699" in msg
    assert "tau_bar <= 3" in msg
    assert design_protocol(R, B, C, "discrete", 3).certified
    with pytest.raises(DesignError, match="integer"):
        design_protocol(R, B, C, "discrete", 1.5)


@pytest.mark.slow
def test_refusal_says_what_was_searched():
    """An automatic design that certifies nothing (a discrete target with eigenvalues 1 and
    e^{+-0.004j}, tau_bar = 300) names the box it searched, rho over [1e-3, 1e3] and eps
    from the Riccati floor up to 1e2, and calls the point it ended at the last candidate,
    not a best rho: no rho was certified."""
    c = 1 + 2 * math.cos(0.004)
    A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, -c, c]])
    B = np.array([[0.0], [0.0], [1.0]])
    C = np.array([[1.0, 0.0, 0.0]])
    with pytest.raises(DesignError) as exc:
        design_protocol(A, B, C, "discrete", 300)
    msg = str(exc.value)
    floor = eps_floor(A, B, "discrete")
    assert "best rho" not in msg and "\n" not in msg
    assert f"searched rho in [0.001, 1000] and eps in [{floor:.3g}, 100]" in msg
    assert "last candidate" in msg and "not certified" in msg


def test_to_json_contract():
    d = design_protocol(A_PAPER, B_PAPER, C_PAPER, "continuous", 0.5, rho=1.0, eps=0.1)
    js = d.to_json()
    for key in ("rho", "eps", "F", "delay_margin", "decay_rate", "tau_bar", "omega_max",
                "certified"):
        assert key in js
    text = json.dumps(js, allow_nan=False)
    back = json.loads(text)
    assert back["rho"] == 1.0 and back["eps"] == 0.1 and back["certified"] is True
    assert np.allclose(back["F"], d.F)
    assert back["delay_margin"] == pytest.approx(0.9219, abs=1e-4)
    assert back["delay_margin_infinite"] is False
    # delay-independent stability: the margin is infinite and written as null
    A = np.array([[-1.0, 1.0], [0.0, -1.0]])
    B = np.array([[0.0], [1.0]])
    C = np.array([[1.0, 0.0]])
    d = design_protocol(A, B, C, "continuous", 2.0, rho=0.1, eps=0.01)
    assert d.delay_margin == math.inf and sweep_margin(A, B, d.K) == math.inf
    assert delay_margin_continuous(A, B @ d.K) == math.inf
    back = json.loads(json.dumps(d.to_json(), allow_nan=False))
    assert back["delay_margin"] is None and back["delay_margin_infinite"] is True
    assert back["certified"] is True


def test_auto_design_near_the_admissible_bound_is_on_a_resolved_edge():
    """A target with omega_max = sqrt(3) admits tau_bar < pi / (2 sqrt 3) = 0.906900. At
    tau_bar = 0.9068 the certified gains are tiny: the automatic design finds them (rho,
    eps both searched down to the smallest eps the Riccati solve resolves), its exact
    margin clears tau_bar, the Riccati solve at its eps is resolved (no warning), and the
    design says that the optimum lies on the search box's edge. The paper's Case 2 design
    is interior: no note."""
    A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, -3.0, 0.0]])
    assert math.pi / (2 * omega_max(A, "continuous")) == pytest.approx(0.906900, abs=1e-6)
    d = design_protocol(A, B_PAPER, C_PAPER, "continuous", 0.9068)
    assert d.certified and d.delay_margin > 0.9068
    assert delay_margin_continuous(A, B_PAPER @ d.K) == pytest.approx(d.delay_margin, rel=1e-9)
    assert d.eps >= eps_floor(A, B_PAPER, "continuous") * (1 - 1e-12)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        low_gain_riccati(A, B_PAPER, d.eps, "continuous")
    assert "edge" in d.search_note and "eps" in d.search_note
    assert d.to_json()["search_note"] == d.search_note
    paper = design_protocol(A_PAPER, B_PAPER, C_PAPER, "continuous", 0.6)
    assert paper.search_note == "" and paper.to_json()["search_note"] is None


def test_discrete_design_too_long_to_certify_is_refused_up_front():
    """A discrete tau_bar whose certificate (every delay up to tau_bar + 200) would take
    far too long is refused at once with the largest tau_bar that would not be."""
    with pytest.raises(DesignError, match=r"too long to certify.*use tau_bar <= (\d+)") as e:
        design_protocol(np.eye(1), np.eye(1), np.eye(1), "discrete", 100_000)
    t_max = int(e.value.args[0].split("use tau_bar <= ")[1].split()[0])
    assert 1000 <= t_max < 100_000


@pytest.mark.parametrize("tau_bar", [0.3, 0.6, 1.2])
def test_search_grid_skips_only_what_cannot_win(tau_bar):
    """The (rho, eps) grid keeps a lower bound where a point cannot beat the best so far;
    against every point evaluated exactly (a second objective, nothing shared): the same
    first smallest point and value, each bound below its point's exact value and not
    below the best value before it."""
    from jaxsync.design import protocol as P
    lr = list(np.log(P._RHO_GRID))
    le = list(np.log(P._EPS_GRID))
    exact = P._SearchObjective(A_PAPER, B_PAPER, "continuous", tau_bar)
    full = np.array([[exact(a, b) for b in le] for a in lr])
    lazy = P._SearchObjective(A_PAPER, B_PAPER, "continuous", tau_bar)
    best, skipped = math.inf, 0
    got = np.empty_like(full)
    for i, a in enumerate(lr):
        for j, b in enumerate(le):
            got[i, j] = lazy.at_least(a, b, best)
            if got[i, j] != full[i, j]:
                skipped += 1
                assert got[i, j] >= best and full[i, j] >= best
                if full[i, j] < 0.5:
                    assert got[i, j] <= full[i, j]
            best = min(best, got[i, j])
    assert skipped > 0
    assert np.argmin(got) == np.argmin(full)
    assert got.min() == full.min()
