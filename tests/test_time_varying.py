"""Tests of jaxsync.design.time_varying (the small-gain certificate for time-varying delays)
and of its H-infinity norm (jaxsync.design.hinf) against closed forms, dense frequency
sweeps (tests/sweep.py), the exact constant-delay margins, and simulations with switching
delays."""

import math
from importlib import resources
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg as sla

from jaxsync.design.certificate import delay_margin_continuous, delay_margin_discrete
from jaxsync.design.hinf import VERIFY_RTOL, hinf_norm
from jaxsync.design.time_varying import (
    certify_time_varying,
    derivative_gain,
    small_gain_holds,
    time_varying_margin,
)
from paper import DISCRETE_HEAD
from sweep import state_space_sigma, sweep_hinf, sweep_peak

A_PAPER = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
B_PAPER = np.array([[0.0], [0.0], [1.0]])


def paper_gain(rho, eps):
    """Kv = rho B^T P_eps (arespecial-con, scipy directly)."""
    P = sla.solve_continuous_are(A_PAPER, B_PAPER, eps * np.eye(3), np.eye(1))
    return rho * B_PAPER.T @ P


def grid_gain(A, B, Kv, time, n=200001):
    """max over a dense grid of sigma_max(W(w) T(w)), W = j w (continuous, w up to 1e4
    on a log grid) or e^{jw} - 1 (discrete, w in [0, pi]); T = Kv (s I - A + B Kv)^{-1} B."""
    Acl = A - B @ Kv
    if time == "continuous":
        w = np.concatenate([[0.0], np.geomspace(1e-4, 1e4, n)])
        s = 1j * w
        weight = s
    else:
        w = np.linspace(0.0, math.pi, n)
        s = np.exp(1j * w)
        weight = s - 1.0
    M = s[:, None, None] * np.eye(A.shape[0]) - Acl
    T = Kv @ np.linalg.solve(M, np.broadcast_to(B, (len(w),) + B.shape))
    sv = np.linalg.svd(weight[:, None, None] * T, compute_uv=False)[:, 0]
    return float(sv.max())


@pytest.mark.parametrize("k", [0.3, 1.0, 4.0])
def test_scalar_loop_closed_form(k):
    """x' = -k x(t - tau(t)): T = k / (s + k), ||s T||_inf = k (at w -> inf), so the rate-free
    margin is 1 / k; with |dtau/dt| <= d the weighted norm is max(theta tau^2 k^2,
    (1 - theta) k_d^2) (squared), so the margin is 1 / (k sqrt(1 - 1 / k_d^2)),
    k_d = 1 + 1/sqrt(1 - d). Both below the exact constant-delay margin pi / (2 k)."""
    A, B, Kv = np.zeros((1, 1)), np.ones((1, 1)), np.array([[k]])
    assert derivative_gain(A, B, Kv, "continuous")[0] == pytest.approx(k, rel=1e-9)
    m0 = time_varying_margin(A, B, Kv, "continuous")
    assert m0 == pytest.approx(1.0 / k, rel=1e-6) and m0 < 1.0 / k
    for d in (0.0, 0.5, 0.9):
        kd = 1.0 + 1.0 / math.sqrt(1.0 - d)
        exact = 1.0 / (k * math.sqrt(1.0 - 1.0 / kd ** 2))
        md = time_varying_margin(A, B, Kv, "continuous", rate_bound=d)
        assert md == pytest.approx(exact, rel=1e-6) and md <= exact
        assert md < math.pi / (2 * k)
    assert small_gain_holds(A, B, Kv, 0.999 / k, "continuous")
    assert not small_gain_holds(A, B, Kv, 1.001 / k, "continuous")


@pytest.mark.parametrize("rho,eps", [(1.0, 0.1), (2.0, 0.03), (0.6, 1.0)])
def test_hinf_norm_agrees_with_a_dense_grid_and_stays_below_the_constant_margin(rho, eps):
    """AB13DD's ||s T||_inf against a dense frequency grid (from below, within 1e-6 relative),
    and the margins against the exact constant-delay margin (Chen-Gu-Nett)."""
    Kv = paper_gain(rho, eps)
    g, _ = derivative_gain(A_PAPER, B_PAPER, Kv, "continuous")
    gg = grid_gain(A_PAPER, B_PAPER, Kv, "continuous")
    assert gg <= g * (1 + 1e-12) and gg == pytest.approx(g, rel=1e-6)
    margin = delay_margin_continuous(A_PAPER, B_PAPER @ Kv)
    cert = certify_time_varying(A_PAPER, B_PAPER, Kv, "continuous", 0.5, margin)
    assert cert.margin == pytest.approx(1.0 / g, rel=1e-7)
    assert all(0.0 < m < margin for _, m in cert.margins)
    assert all(m >= cert.margin for _, m in cert.margins)   # a rate bound never loses


def test_discrete_scalar_loop_against_grid_margin_and_switching_simulation():
    """x(k+1) = x(k) - k x(k - tau(k)): ||(z - 1) T||_inf against a dense grid of the unit
    circle, the margin against the exact constant-delay one, and random switching delays
    in 0..margin decaying in simulation."""
    A, B = np.ones((1, 1)), np.ones((1, 1))
    for k in (0.1, 0.3, 0.5):
        Kv = np.array([[k]])
        g, _ = derivative_gain(A, B, Kv, "discrete")
        gg = grid_gain(A, B, Kv, "discrete")
        assert gg <= g * (1 + 1e-12) and gg == pytest.approx(g, rel=1e-6)
        m = time_varying_margin(A, B, Kv, "discrete")
        assert isinstance(m, int) and m * g < 1.0 <= (m + 1) * g
        assert 0 <= m <= delay_margin_discrete(A, B @ Kv, 60)
        if m > 0:
            rng = np.random.default_rng(0)
            x = np.ones(3000 + m + 1)
            for t in range(m, len(x) - 1):
                x[t + 1] = x[t] - k * x[t - rng.integers(0, m + 1)]
            assert abs(x[-1]) < 1e-6


def test_paper_case2_time_varying_margin():
    """The paper's Case 2 design: a time-varying margin > 0 and below the constant-delay
    margin 0.808269 (recorded: 0.743613 with no rate bound; the rate bounds add nothing for
    this loop, whose peak of w |T(jw)| is at w = 1.76)."""
    from jaxsync.design.scenario_design import design
    from jaxsync.models import load_scenario
    with resources.as_file(resources.files("jaxsync") / "scenarios" / "paper_case2.toml") as f:
        d = design(load_scenario(f))
    tv, pr = d.time_varying, d.protocol
    assert pr.delay_margin == pytest.approx(0.808269, abs=1e-6)
    assert 0.0 < tv.margin < pr.delay_margin
    assert tv.margin == pytest.approx(0.743613, abs=1e-6)
    assert tv.rate_bound is None and tv.covers_tau_bar
    js = d.to_json()
    assert js["time_varying_margin"] == tv.margin and js["time_varying_rate_bound"] is None
    assert [e["rate_bound"] for e in js["time_varying_margins"]] == [None, 0.1, 0.5, 0.9]


def test_unstable_loop_has_no_certificate():
    A, B, Kv = np.zeros((1, 1)), np.ones((1, 1)), np.array([[-1.0]])
    cert = certify_time_varying(A, B, Kv, "continuous", 0.1)
    assert cert.margin is None and "Hurwitz" in cert.reason
    assert cert.to_json()["time_varying_margin"] is None
    assert time_varying_margin(A, B, Kv, "continuous") == 0.0
    assert not small_gain_holds(A, B, Kv, 0.0, "continuous")
    with pytest.raises(ValueError, match="continuous time"):
        time_varying_margin(np.ones((1, 1)), B, np.array([[0.5]]), "discrete", rate_bound=0.5)


# A design where AB13DD misses (paper_case2.toml with the target's omega_max = sqrt 2,
# tau_bar = 0.5):
# its loop gain Kv; AB13DD returned a local peak of tau s T at tau = 0.6525
A_SQRT2 = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, -2.0, 0.0]])
K_SQRT2 = np.array([[0.8332588981049159, 0.05821648468438161, 1.5181584342270058]])
# a seeded search over random discrete systems with two lightly damped resonances
# (numpy default_rng(1), trial 477): AB13DD stops at 466.798 (theta = 0.9315)
AD_MISS = np.array([
    [336.10015581957964, 149.09717653461922, -170.95165086780176, 383.98740445231977],
    [-2073.2110618439506, -919.8357031200027, 1056.1221980328405, -2386.315870330129],
    [-1492.4980413168937, -662.5034155651803, 761.1801053303326, -1723.3760098572013],
    [-152.36576485412036, -67.72119220196845, 77.7791860165525, -175.30431437880043]])
BD_MISS = np.array([[0.340342055010045], [-0.6506069241656111], [0.6172892210510001],
                    [0.21386258518673149]])
CD_MISS = np.array([[-0.9421950722224771, -1.11182248043623, 0.30641275626069675,
                     0.0246328600727577]])
DD_MISS = np.array([[0.6362248547129943]])


def _ab13dd(A, B, C, D, time):
    from slycot import ab13dd
    n = A.shape[0]
    return float(ab13dd("D" if time == "discrete" else "C", "I", "N", "D", n, B.shape[1],
                        C.shape[0], A, np.eye(n), B, C, D, 1e-10)[0])


def _tau_s_t(A, B, Kv, tau):
    """tau s T(s) = tau (Kv Acl (s I - Acl)^{-1} B + Kv B), Acl = A - B Kv, formed as the
    certificate forms it (AB13DD's miss depends on the last bits of C and D)."""
    Acl = A - B @ Kv
    return Acl, B, tau * (Kv @ Acl) + 0.0 * Kv, tau * (Kv @ B)


@pytest.mark.parametrize("name", ["continuous: tau s T, sqrt 2 design", "discrete: seeded"])
def test_hinf_norm_where_ab13dd_misses_the_global_peak(name):
    """Loops where AB13DD returns a local peak: (a) its answer is below a dense sweep's
    maximum; (b) hinf_norm's gain is attained (not above the sweep) and its bound gain
    (1 + VERIFY_RTOL) is not below it (attained: up to the rounding of sigma_max near a
    sharp peak, VERIFY_RTOL here)."""
    if name.startswith("continuous"):
        time, sys_ = "continuous", _tau_s_t(A_SQRT2, B_PAPER, K_SQRT2, 0.6525)
    else:
        time, sys_ = "discrete", (AD_MISS, BD_MISS, CD_MISS, DD_MISS)
    peak, _ = sweep_hinf(*sys_, time)
    assert _ab13dd(*sys_, time) < peak * (1 - 5e-4)            # (a): 0.9906 < 1.0487
    g, _ = hinf_norm(*sys_, time)
    assert peak <= g * (1 + VERIFY_RTOL) and g <= peak * (1 + VERIFY_RTOL)   # (b)


def test_hinf_norm_discrete_matches_a_sweep_and_its_bilinear_image():
    """Random stable discrete systems (2 x 2, with D): hinf_norm against a dense sweep of
    the unit circle, and against the continuous norm of the bilinear image (the map
    preserves it)."""
    rng = np.random.default_rng(3)
    for _ in range(4):
        n = 4
        A = rng.normal(size=(n, n))
        A *= 0.97 / np.max(np.abs(np.linalg.eigvals(A)))
        B, C, D = rng.normal(size=(n, 2)), rng.normal(size=(2, n)), rng.normal(size=(2, 2))
        peak, _ = sweep_hinf(A, B, C, D, "discrete", n_w=50001)
        g, theta = hinf_norm(A, B, C, D, "discrete")
        assert peak <= g * (1 + VERIFY_RTOL) and g <= peak * (1 + 1e-12)
        assert 0.0 <= theta <= math.pi
        M = np.linalg.inv(np.eye(n) + A)        # z = (1 + s) / (1 - s)
        gc, _ = hinf_norm((A - np.eye(n)) @ M, B, 2 * C @ M @ M, D - C @ M @ B,
                          "continuous")
        assert gc == pytest.approx(g, rel=1e-8)


def _tv_criterion(A, B, Kv, time, tau, rate_bound):
    """The small-gain criterion at tau by dense sweeps (tests/sweep.py), independent of
    the package's norms: continuous min over theta of sup_w |sqrt(theta) tau j w +
    sqrt(1 - theta) k_d| sigma_max(T(j w)) (theta = 1 without a rate bound; the weight is
    scalar, so it multiplies sigma_max), discrete tau sup |e^{jw} - 1| sigma_max(T)."""
    from scipy.optimize import minimize_scalar
    Acl = A - B @ Kv
    sig_t = state_space_sigma(Acl, B, Kv, np.zeros((Kv.shape[0], B.shape[1])), time)
    if time == "discrete":
        return sweep_peak(lambda w: tau * np.abs(np.exp(1j * w) - 1.0) * sig_t(w), time)[0]
    kd = 1.0 + 1.0 / math.sqrt(1.0 - rate_bound) if rate_bound is not None else 0.0
    top = np.linalg.norm(Kv @ B, 2)            # w sigma_max(T(j w)) as w -> inf
    scale = np.linalg.norm(Acl, 2) + 1.0

    def sigma(theta):
        def f(w):
            w = np.asarray(w, dtype=float)
            out = np.full(w.shape, math.sqrt(theta) * tau * top)
            fin = np.isfinite(w)
            out[fin] = np.hypot(math.sqrt(theta) * tau * w[fin],
                                math.sqrt(1.0 - theta) * kd) * sig_t(w[fin])
            return out
        return f

    if rate_bound is None:
        return sweep_peak(sigma(1.0), time, scale)[0]
    grid = np.concatenate([[0.0], np.geomspace(1e-5 * scale, 1e5 * scale, 200001)])
    st = sig_t(grid)

    def coarse(theta):
        theta = min(max(theta, 0.0), 1.0)
        return max(float(np.max(np.hypot(math.sqrt(theta) * tau * grid,
                                          math.sqrt(1.0 - theta) * kd) * st)),
                   math.sqrt(theta) * tau * top)
    res = minimize_scalar(coarse, bounds=(0.0, 1.0), method="bounded",
                          options={"xatol": 1e-12})
    return min(sweep_peak(sigma(t), time, scale)[0] for t in (float(res.x), 1.0))


def _scenarios():
    """Every scenario of jaxsync/scenarios/, the sqrt 2 design (Case 2 with omega_max =
    sqrt 2, tau_bar = 0.5) and a discrete one, as TOML texts."""
    import jaxsync
    root = Path(jaxsync.__file__).parent / "scenarios"
    out = {p.stem: p.read_text() for p in sorted(root.glob("*.toml"))}
    case2 = out["paper_case2"]
    out["case2_sqrt2"] = case2.replace("[0, -1, 0]]", "[0, -2, 0]]").replace(
        "tau_bar = 0.6", "tau_bar = 0.5")
    out["discrete"] = DISCRETE_TOML
    return out


#: the tests' discrete problem measured through C alone (its a2 without Cm), on a ring of four
DISCRETE_TOML = DISCRETE_HEAD.replace("Cm = [[1, 0, 0], [0, 0, 1]]\n", "") + """[network]
agents = ["a1", "a2", "a2", "a1"]
edges = [[3, 0, 1.0], [0, 1, 1.0], [1, 2, 0.5], [2, 3, 1.0]]
delays = [0, 1, 2, 3]
[simulation]
T = 200
"""


def _distinct_designs():
    """One scenario per design (jaxsync.design.cache.design_key: the studies share Case 2's
    base design), named by all the scenarios that have it."""
    import tempfile
    from jaxsync.design.cache import design_key
    from jaxsync.models import load_scenario
    groups: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, text in _scenarios().items():
            f = Path(tmp) / f"{name}.toml"
            f.write_text(text)
            sc = load_scenario(f)
            groups.setdefault(design_key(sc), []).append((name, sc))
    return {"+".join(n for n, _ in g): g[0][1] for g in groups.values()}


DESIGNS = _distinct_designs()


@pytest.mark.slow
@pytest.mark.parametrize("names", sorted(DESIGNS), ids=lambda n: n.replace("+", ","))
def test_reported_time_varying_margins_meet_their_criterion_by_a_dense_sweep(names):
    """The headline and rate-bounded time-varying margins of every scenario meet their
    small-gain criterion (< 1) by an independent dense sweep. On the sqrt 2 design the d = 0.1
    margin that AB13DD's local peak gives, 0.6222102739779649, fails it."""
    from jaxsync.design.scenario_design import design
    d = design(DESIGNS[names])
    A, B, Kv, time = d.target.A, d.target.B, d.protocol.K, str(d.time)
    tv = d.time_varying
    assert tv.margin is not None and tv.margins
    for rate, m in tv.margins:
        assert 0.0 < m < math.inf
        assert _tv_criterion(A, B, Kv, time, float(m), rate) < 1.0, (rate, m)
    if names == "case2_sqrt2":
        assert _tv_criterion(A, B, Kv, time, 0.6222102739779649, 0.1) > 1.0
