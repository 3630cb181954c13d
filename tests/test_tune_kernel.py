"""The tuner's gradients through the tangent network (jaxsync/tune/tangent.py): the primal
and both tangents as one closed loop, run forward by the compiled kernel.

The reference is independent of the tangent network: ``jax.jvp`` of the training loss
through the JAX step (``loss_functions(prob).value_grad``, itself checked against central
differences in test_tune.py).  Continuous time with constant delays runs the tangent
network on the compiled kernel; a discrete-time problem and time-varying delays run it on
the JAX step wherever the kernel does not support them (the same tangent network, the
construction checked all the same), and the tuner's own gradients there are the JAX
step's ``jax.jvp``.  A tune and its grid compile nothing after their first step and first
grid point (the chunk programs' trace counter and the kernel calls traced).
"""

import textwrap
import tomllib

import jax.numpy as jnp
import numpy as np
import pytest

import jaxsync
from jaxsync import tune as tn
from jaxsync.sim import kernel
from jaxsync.sim.scan import TRACE_COUNT
from jaxsync.tune import tangent as tg

from designs import shared_design
from test_tune import PAPER_HEAD, small_scenario

TOL = 1e-9


def rel(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


def jvp_reference(prob, theta):
    """Value and gradient by jax.jvp through the JAX step (the tuner's reference)."""
    tr = prob.train
    v, g = tn.loss_functions(prob).value_grad(jnp.asarray(theta, jnp.float64), tr.params,
                                              tr.b, tr.carry)
    return float(v), np.asarray(g, float)


def tangent_run(prob, theta, kernel_mode=None):
    """Value and gradient from one run of the tangent network (and the run's backend)."""
    import os
    old = os.environ.get("JAXSYNC_KERNEL")
    if kernel_mode is not None:
        os.environ["JAXSYNC_KERNEL"] = kernel_mode
    try:
        o = prob.options
        v, g, r = tg.tangent_value_and_grad(prob.tangent, prob.A, prob.B, prob.time, theta,
                                            prob.T_loss, prob.dt, prob.n_out, o.floor,
                                            o.floor_width)
    finally:
        if kernel_mode is not None:
            if old is None:
                del os.environ["JAXSYNC_KERNEL"]
            else:
                os.environ["JAXSYNC_KERNEL"] = old
    return v, g, r.backend


def _check(prob, thetas, backend):
    for th in thetas:
        v_ref, g_ref = jvp_reference(prob, th)
        v, g, ran = tangent_run(prob, th)
        assert ran == backend
        assert abs(v - v_ref) <= TOL * abs(v_ref), (v, v_ref)
        assert rel(g, g_ref) <= TOL, (g, g_ref)


# --------------------------------------------------------------------------- the model

def test_tangent_models_are_block_diagonal():
    """The tangent network's matrices (module docstring) and K_aug's blocks."""
    K = np.array([[1.0, 2.0, 3.0]])
    dK = np.array([[[4.0, 5.0, 6.0]], [[7.0, 8.0, 9.0]]])
    Ka = tg.augmented_gain(K, dK, scale=1.0)
    assert Ka.shape == (3, 9)
    np.testing.assert_array_equal(Ka[0], [1, 2, 3, 0, 0, 0, 0, 0, 0])
    np.testing.assert_array_equal(Ka[1], [4, 5, 6, 1, 2, 3, 0, 0, 0])
    np.testing.assert_array_equal(Ka[2], [7, 8, 9, 0, 0, 0, 1, 2, 3])
    # v_aug = -K_aug chi_aug = (v, dv_1, dv_2) of v = -K chi
    chi, d1, d2 = np.array([1.0, -2, 0.5]), np.array([0.3, 0.1, -1]), np.array([2.0, 0, 1])
    va = -Ka @ np.concatenate([chi, d1, d2])
    ref = np.concatenate([-K @ chi, -dK[0] @ chi - K @ d1, -dK[1] @ chi - K @ d2])
    np.testing.assert_allclose(va, ref, rtol=1e-15)


# --------------------------------------------------------------------------- the gradient

@pytest.fixture(scope="module")
def cont_problem():
    s = small_scenario("continuous", 8.0)
    return tn.build_problem(s, tn.TuneOptions(T_loss=8.0, steps=3, learning_rate=1.0,
                                              start=(1.0, 0.01)), design=shared_design(s))


@pytest.mark.slow
def test_kernel_gradient_equals_jvp_paper(cont_problem):
    """The paper's agents and target: value and gradient of the kernel's tangent run
    against jax.jvp through the JAX step, to 1e-9 relative; the tuner uses the kernel."""
    assert tn.gradient_backend(cont_problem) == "kernel"
    _check(cont_problem, np.log([[2.17, 0.054], [1.0, 0.2]]), "kernel")
    th = np.log([1.3, 0.08])
    v, g = tn.value_and_grad(cont_problem, th)
    v_ref, g_ref = jvp_reference(cont_problem, th)
    assert abs(v - v_ref) <= TOL * abs(v_ref) and rel(g, g_ref) <= TOL
    # the same run on the JAX step (the tangent network itself, not the kernel's speed)
    v2, g2, ran = tangent_run(cont_problem, th, kernel_mode="jax")
    assert ran == "jax"
    assert abs(v2 - v_ref) <= TOL * abs(v_ref) and rel(g2, g_ref) <= TOL


@pytest.mark.slow
def test_diverged_samples_as_in_the_jax_step(cont_problem):
    """An uncertified (rho, eps) whose samples all diverge (the divergence test fires in
    the run): the tangent network's loss and gradient are the JAX step's (a diverged
    sample counts as log(GROWTH) with zero gradient in both)."""
    rho, eps = 30.0, 1.0
    ev = tn.evaluate(cont_problem, rho, eps, batch=cont_problem.train, full=False)
    assert np.all(np.isnan(ev.sync_error[:, -1]))          # diverged (primal alone)
    _check(cont_problem, [np.log([rho, eps])], "kernel")


@pytest.mark.slow
def test_tangent_gradient_discrete():
    """Discrete time: the kernel does not run it, so the tuner's gradient is jax.jvp; the
    tangent network on the JAX step's recursion equals it all the same."""
    s = small_scenario("discrete", 60, points=31)
    prob = tn.build_problem(s, tn.TuneOptions(T_loss=60, steps=3))
    assert tn.gradient_backend(prob) == "jax"
    _check(prob, np.log([[1.0, 1e-5], [2.0, 3e-6]]), "jax")


def _varying_scenario():
    text = PAPER_HEAD + textwrap.dedent("""
    [study]
    families = ["erdos_renyi", "star"]
    sizes = [5]
    samples = 1
    delay_scale = [1.0]
    delay_variation = [{ kind = "sinusoid", amplitude = 0.1, period = 2.0 }]
    agent_types = ["a1", "a2", "a3"]
    weights = [0.5, 1.5]
    seed = 3
    T = 8.0
    dt = 0.02
    points = 21
    """)
    return jaxsync.scenario_from_dict(tomllib.loads(text))


@pytest.mark.slow
def test_tangent_gradient_time_varying_delays():
    """Sinusoidal delays: the tangent network (on the kernel where it supports them, else
    the JAX step) against jax.jvp through the JAX step."""
    s = _varying_scenario()
    prob = tn.build_problem(s, tn.TuneOptions(T_loss=8.0, steps=1), design=shared_design(s))
    assert prob.train.layout.varying
    ran = tn.gradient_backend(prob)
    _check(prob, np.log([[2.17, 0.054], [1.0, 0.2]]), ran)


# --------------------------------------------------------------------------- compilations

@pytest.mark.slow
def test_no_recompilation_between_steps_and_grid_points(cont_problem):
    """After the first step nothing is traced again for the later steps, and after the
    first grid point nothing for the others nor for the final evaluations (the chunk
    programs' trace counter; the kernel calls traced); each step reports its progress."""
    opts = tn.TuneOptions(T_loss=8.0, steps=2, learning_rate=1.0, start=(1.0, 0.01),
                          grid_rho=(1.5, 2.5), grid_eps=(0.03, 0.07))
    prob = tn.build_problem(cont_problem.scenario, opts,
                            design=shared_design(cont_problem.scenario))
    tn.value_and_grad(prob, np.log([1.0, 0.01]))          # the first step compiles
    counts = (TRACE_COUNT["chunk"], kernel.CALLS["traced"])
    lines = []
    h = tn.tune(prob, progress=lines.append)
    assert len(h) == 3
    # one progress line per step: step, loss, gradient norm, certified margin, time
    assert len(lines) == 3
    for k, (line, st) in enumerate(zip(lines, h)):
        assert line.startswith(f"tune: step {k}/2: loss {st.loss:.6g}, |grad| "
                               f"{float(np.hypot(*st.grad)):.3g},")
        assert f"margin {st.delay_margin:.4g} (certified > 0.6)" in line
        assert "s/step (kernel gradient)" in line
    assert (TRACE_COUNT["chunk"], kernel.CALLS["traced"]) == counts
    tn.evaluate(prob, 2.0, 0.05, full=False)              # the first grid point
    counts = (TRACE_COUNT["chunk"], kernel.CALLS["traced"])
    g = tn.grid_search(prob)
    assert sum(map(sum, g.certified)) >= 2
    tn.evaluate(prob, h[-1].rho, h[-1].eps)
    assert (TRACE_COUNT["chunk"], kernel.CALLS["traced"]) == counts
