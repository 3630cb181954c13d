"""Tuning of (rho, eps): differentiable Riccati, loss gradients, certified
iterates, determinism, the tuning.json contract.

References are independent of the code under test: derivatives against central finite
differences of the SciPy/NumPy design code (``low_gain_riccati``, ``feedback_gain``) or of
the primal loss; certificates against ``jaxsync.design.certificate.certify`` (exact
Chen-Gu-Nett margin plus the Chebyshev-collocation decay rate, resp. lifted Schur tests).
"""

import json
import math
import textwrap
import tomllib
from importlib import resources

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxsync
from jaxsync.design.certificate import certify, delay_margin_continuous, delay_margin_discrete
from jaxsync.design.protocol import feedback_gain, low_gain_riccati
from jaxsync.sim.riccati import P_eps, gain_K
from jaxsync import tune as tn
from jaxsync.design import certified_set as cs

from designs import shared_design
from paper import DISCRETE_HEAD, _c

A_C = np.array([[0.0, 1, 0], [0, 0, 1], [0, -1, 0]])          # the paper's target
B_C = np.array([[0.0], [0], [1]])
A_D = np.array([[0.0, 1, 0], [0, 0, 1], [1, -_c, _c]])        # eig 1, exp(+-0.3j)
B_D = np.array([[0.0], [0], [1]])
CASES = [("continuous", A_C, B_C, 0.6), ("discrete", A_D, B_D, 3)]


def rel(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


def fd(f, x, h):
    """Central difference with one Richardson step: O(h^4)."""
    d1 = (f(x + h) - f(x - h)) / (2 * h)
    d2 = (f(x + 2 * h) - f(x - 2 * h)) / (4 * h)
    return (4 * d1 - d2) / 3


def K_ref(A, B, rho, eps, time):
    return feedback_gain(A, B, low_gain_riccati(A, B, eps, time), rho, time)


# --------------------------------------------------------------------------- Riccati

@pytest.mark.parametrize("time,A,B,_tb", CASES)
def test_P_eps_value_and_derivative(time, A, B, _tb):
    eps_list = [1e-3, 0.05, 0.7]
    for eps in eps_list:
        np.testing.assert_allclose(np.asarray(P_eps(A, B, eps, time)),
                                   low_gain_riccati(A, B, eps, time), rtol=1e-12, atol=0)
    dP = jax.jit(jax.vmap(jax.jacfwd(lambda e: P_eps(A, B, e, time))))(jnp.array(eps_list))
    dPr = jax.vmap(jax.jacrev(lambda e: P_eps(A, B, e, time)))(jnp.array(eps_list))
    for k, eps in enumerate(eps_list):
        ref = fd(lambda e: low_gain_riccati(A, B, e, time), eps, 1e-3 * eps)
        assert rel(dP[k], ref) < 1e-5
        assert rel(dPr[k], ref) < 1e-5
        # the tangent solves the Lyapunov / Stein equation of the module docstring
        P = low_gain_riccati(A, B, eps, time)
        X = np.asarray(dP[k])
        if time == "continuous":
            Ac = A - B @ B.T @ P
            res = Ac.T @ X + X @ Ac + np.eye(3)
        else:
            Ac = A - B @ np.linalg.solve(np.eye(1) + B.T @ P @ B, B.T @ P @ A)
            res = Ac.T @ X @ Ac - X + np.eye(3)
        assert np.max(np.abs(res)) < 1e-9 * max(1.0, np.max(np.abs(X)))


@pytest.mark.parametrize("time,A,B,_tb", CASES)
def test_gain_K_derivatives(time, A, B, _tb):
    rho, eps = 1.7, 0.04
    np.testing.assert_allclose(np.asarray(gain_K(A, B, rho, eps, time)),
                               K_ref(A, B, rho, eps, time), rtol=1e-12)
    f = jax.jit(jax.vmap(jax.jacfwd(lambda r, e: gain_K(A, B, r, e, time), argnums=(0, 1))))
    rhos, epss = jnp.array([0.8, 1.7, 5.0]), jnp.array([0.3, 0.04, 1e-3])
    dr, de = f(rhos, epss)
    for k in range(3):
        r, e = float(rhos[k]), float(epss[k])
        assert rel(dr[k], fd(lambda x: K_ref(A, B, x, e, time), r, 1e-3 * r)) < 1e-5
        assert rel(de[k], fd(lambda x: K_ref(A, B, r, x, time), e, 1e-3 * e)) < 1e-5


# --------------------------------------------------------------------------- problems

PAPER = resources.files("jaxsync").joinpath("scenarios/paper_tune.toml").read_text()
PAPER_HEAD = PAPER[:PAPER.index("[study]")]



def small_scenario(time: str, T, points: int = 21):
    if time == "continuous":
        text = PAPER_HEAD + textwrap.dedent(f"""
        [study]
        families = ["erdos_renyi", "star"]
        sizes = [5]
        samples = 1
        delay_scale = [1.0]
        agent_types = ["a1", "a2", "a3"]
        weights = [0.5, 1.5]
        seed = 3
        T = {T}
        dt = 0.02
        points = {points}
        """)
    else:
        text = textwrap.dedent(DISCRETE_HEAD) + textwrap.dedent(f"""
        [study]
        families = ["erdos_renyi", "star"]
        sizes = [5]
        samples = 1
        delay_scale = [1.0]
        agent_types = ["a1", "a2"]
        seed = 3
        T = {T}
        points = {points}
        """)
    return jaxsync.scenario_from_dict(tomllib.loads(text))


@pytest.fixture(scope="module")
def cont_problem():
    s = small_scenario("continuous", 8.0)
    return tn.build_problem(s, tn.TuneOptions(T_loss=8.0, steps=3, learning_rate=1.0,
                                              start=(1.0, 0.01)), design=shared_design(s))


@pytest.fixture(scope="module")
def disc_problem():
    s = small_scenario("discrete", 60, points=31)
    return tn.build_problem(s, tn.TuneOptions(T_loss=60, steps=3))


# --------------------------------------------------------------------------- loss gradient

def _check_loss_gradient(prob, thetas):
    """Forward-mode gradient (also vmapped over several thetas) against central
    differences of the primal loss in (log rho, log eps)."""
    tr = prob.train
    vg = jax.jit(jax.vmap(lambda th: jax.jvp(
        lambda t: tn.loss_functions(prob).loss(t, tr.params, tr.b, tr.carry), (th,),
        (jnp.array([1.0, 0.0]),)),
        in_axes=0))
    _, d_rho_v = vg(jnp.asarray(thetas))
    for k, th in enumerate(thetas):
        v, g = tn.value_and_grad(prob, th)
        assert abs(v - tn.train_loss(prob, th)) <= 1e-12 * abs(v)
        for i in range(2):
            e = np.eye(2)[i]
            ref = fd(lambda x: tn.train_loss(prob, th + x * e), 0.0, 1e-4)
            assert abs(g[i] - ref) <= 1e-5 * abs(ref), (k, i, g[i], ref)
        assert abs(float(d_rho_v[k]) - g[0]) <= 1e-10 * abs(g[0])


@pytest.mark.slow
def test_loss_gradient_continuous(cont_problem):
    thetas = np.log(np.array([[2.17, 0.054], [1.0, 0.2]]))
    _check_loss_gradient(cont_problem, thetas)


@pytest.mark.slow
def test_loss_gradient_discrete(disc_problem):
    # (the automatic design sits at eps = 1e-8, where the Riccati solve itself no longer
    # resolves eps: finite differences of it are noise there, so test at moderate eps)
    thetas = np.log(np.array([[1.0, 1e-5], [2.0, 3e-6]]))
    _check_loss_gradient(disc_problem, thetas)


def test_jax_loss_equals_numpy_loss_on_run_batch(disc_problem):
    """The differentiable loss (advance) and the reported one (run_batch + NumPy) agree."""
    p = disc_problem.design.protocol
    ev = tn.evaluate(disc_problem, p.rho, p.eps, batch=disc_problem.train, full=False)
    v = tn.train_loss(disc_problem, np.log([p.rho, p.eps]))
    assert abs(ev.loss - v) <= 1e-12 * abs(v)


# --------------------------------------------------------------------------- certificate

def _independent_certified(A, B, rho, eps, time, tau_bar) -> bool:
    c = certify(A, B @ K_ref(A, B, rho, eps, time), tau_bar, time)
    return c.certified


@pytest.mark.parametrize("time,A,B,tau_bar", CASES)
def test_margin_monotone_in_eps_and_eps_max(time, A, B, tau_bar):
    """Numerically the margin does not increase with eps (documented in certified_set.py),
    and eps_max is the certified boundary: certified there, not 0.1 % above."""
    epss = np.geomspace(1e-5, 5.0, 25)
    for rho in (0.5, 1.0, 3.0, 10.0):
        if time == "continuous":
            m = [delay_margin_continuous(A, B @ K_ref(A, B, rho, e, time)) for e in epss]
        else:
            m = [delay_margin_discrete(A, B @ K_ref(A, B, rho, e, time), 40) for e in epss]
        assert np.all(np.diff(m) <= 1e-9), (rho, m)
        em = cs.eps_max(A, B, rho, time, tau_bar, upper=10.0, lower=1e-6)
        if em is None:
            continue
        assert _independent_certified(A, B, rho, em, time, tau_bar)
        if em < 10.0:
            assert not _independent_certified(A, B, rho, em * 1.001, time, tau_bar)


def test_paper_rule_point():
    rho, eps = cs.paper_rule(A_C, B_C, "continuous", 0.6, 1.05, tn.TuneOptions().eps_box)
    assert rho == pytest.approx(1.05 / (2 * math.cos(0.6)), rel=1e-12)
    assert _independent_certified(A_C, B_C, rho, eps, "continuous", 0.6)
    assert not _independent_certified(A_C, B_C, rho, eps * 1.001, "continuous", 0.6)


def test_projection_certifies():
    opts = tn.TuneOptions()
    prev = np.log([1.0, 0.01])
    for theta in (np.log([5.0, 0.5]), np.log([1e3, 1e-9]), np.log([50.0, 1.0])):
        th, moved = cs.project(A_C, B_C, "continuous", 0.6, theta, prev, opts.rho_box,
                               opts.eps_box)
        rho, eps = np.exp(th)
        assert moved
        lo, hi = np.log([opts.rho_box[0], opts.eps_box[0]]), np.log([opts.rho_box[1],
                                                                     opts.eps_box[1]])
        assert np.all(th >= lo - 1e-12) and np.all(th <= hi + 1e-12)
        assert _independent_certified(A_C, B_C, rho, eps, "continuous", 0.6)


def test_project_certified_transformation():
    """optax.chain(sgd, project_certified): the step lands on the certified projection of
    theta + the sgd step (the state's point, which params + update reproduces to rounding);
    a step that stays certified is left as the optimiser made it."""
    import optax

    opts = tn.TuneOptions()
    tx = optax.chain(optax.sgd(1.0), tn.project_certified(A_C, B_C, "continuous", 0.6,
                                                          opts.rho_box, opts.eps_box))
    theta = np.log([1.0, 0.01])
    state = tx.init(theta)
    for grad, moved in (([-2.0, -4.0], True), ([0.01, 0.02], False)):
        updates, state = tx.update(np.array(grad), state, theta)
        ps = state[-1]
        assert isinstance(ps, tn.ProjectState) and ps.projected is moved
        np.testing.assert_allclose(np.asarray(optax.apply_updates(theta, updates)), ps.theta,
                                   rtol=0, atol=1e-14)
        ref, ref_moved = cs.project(A_C, B_C, "continuous", 0.6, theta - np.array(grad),
                                    theta, opts.rho_box, opts.eps_box)
        assert ref_moved is moved and np.array_equal(ps.theta, ref)
        if not moved:
            np.testing.assert_allclose(ps.theta, theta - np.array(grad), rtol=0, atol=1e-15)
        assert _independent_certified(A_C, B_C, *np.exp(ps.theta), "continuous", 0.6)
        theta = ps.theta


# --------------------------------------------------------------------------- the loop

@pytest.mark.slow
def test_tuning_certified_and_deterministic(cont_problem):
    """Big steps from (1, 0.01) leave the certified set: every iterate must have been
    projected back (independent certificate), and a rerun (also of a rebuilt problem)
    gives bitwise the same history."""
    h1 = tn.tune(cont_problem)
    assert len(h1) == cont_problem.options.steps + 1
    assert any(h.projected for h in h1)
    for h in h1:
        assert h.certified
        assert _independent_certified(cont_problem.A, cont_problem.B, h.rho, h.eps,
                                      "continuous", 0.6)
        assert h.delay_margin > 0.6
    h2 = tn.tune(cont_problem)
    again = tn.build_problem(cont_problem.scenario, cont_problem.options)
    h3 = tn.tune(again)
    for a, b, c in zip(h1, h2, h3):
        for key in ("rho", "eps", "loss", "grad"):
            assert getattr(a, key) == getattr(b, key) == getattr(c, key)


@pytest.mark.slow
def test_run_tuning_contract(tmp_path):
    s = small_scenario("continuous", 40.0, points=81)
    opts = tn.TuneOptions(T_loss=8.0, steps=2, grid_rho=(1.5, 2.5), grid_eps=(0.03, 0.07, 1.0))
    tn.run_tuning(s, tmp_path, progress=False, options=opts)
    data = json.loads((tmp_path / "tuning.json").read_text())
    for name in ("initial", "final", "paper_rule", "grid_best"):
        d = data[name]
        for key in ("rho", "eps", "t_sync_median", "loss", "delay_margin", "certified"):
            assert key in d, (name, key)
        assert d["certified"] is True
        assert d["delay_margin"] > 0.6
        assert len(d["t_sync"]) == 2
    auto = shared_design(s).protocol       # design(s): the same key as cont_problem's
    assert data["initial"]["rho"] == pytest.approx(auto.rho)
    assert data["initial"]["eps"] == pytest.approx(auto.eps)
    assert len(data["history"]) == 3
    for h in data["history"]:
        assert {"rho", "eps", "loss", "grad"} <= set(h) and len(h["grad"]) == 2
    # grid_best is the best simulated grid point
    g = data["grid"]
    vals = [(v, i, j) for i, row in enumerate(g["t_sync_median"]) for j, v in enumerate(row)
            if v is not None]
    best = min(vals)
    assert data["grid_best"]["t_sync_median"] == best[0]
    for i, row in enumerate(g["certified"]):
        for j, ok in enumerate(row):
            assert ok == _independent_certified(A_C, B_C, g["rho"][i], g["eps"][j],
                                                "continuous", 0.6)
    for f in ("tune_loss.png", "tune_sync_error.png", "tune_grid.png"):
        assert (tmp_path / f).stat().st_size > 1000
