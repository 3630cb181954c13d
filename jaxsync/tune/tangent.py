"""The loss gradient at the compiled kernel's speed: the primal network and its two
tangents simulated as ONE network, the *tangent network*, by the same step (and so the
same C++ source) as any other closed loop.

Why it is exact.  The closed loop (docs/math.md sections 2 and 5) is linear in its states,
and theta = (log rho, log eps) enters only through the gain K(theta) of v = -K chi.  The
tangent along dtheta_d (d = 1, 2) of the state z = (x, xhat, chi) and of the history ring
is therefore the same closed loop, with the same graph, delays, delay tables and
histories, driven by dK_d chi: v = -K chi gives

    dv_d = -dK_d chi - K dchi_d,      dK_d = dK / dtheta_d            (forward mode)

and every other equation of the step (agents, observer, graph sums, the Hermite history
look-ups, the arrival and first-step treatments of integrate.rk4_step, the discrete
recursion) is linear with theta-independent coefficients, so its tangent is itself
applied to the tangents.  The primal with both tangents is one network whose agents have
block-diagonal per-type matrices (states [x, dx_1, dx_2]), a block-diagonal protocol
(A, B, C, F; states [xhat, dxhat_1, dxhat_2], [chi, dchi_1, dchi_2]) and the
block-lower-triangular gain

    K_aug = [[K, 0, 0], [s dK_1, K, 0], [s dK_2, 0, K]],

exchanged through the same Laplacian block by block and delayed identically
(:func:`tangent_models`).  Its outputs are [y, s dy_1, s dy_2]; the loss's value and
gradient follow from them by ``jax.jvp`` of the loss as a function of y
(:func:`loss_of_outputs`), which is the tangent the JAX step's ``jax.jvp`` computes, in
another order of floating-point operations (tests/test_tune_kernel.py: to 1e-9).

The tangents ride at s = 2^-20 of their size: a power of two, so every tangent the step
computes is exactly s times the unscaled one (its operations are sums of products of one
tangent quantity with a constant), and the divergence test, a bound on every state entry
against the primal's initial size, tests the primal alone (the tangents start at zero).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any, NamedTuple

import numpy as np

from ..design.blas import one_blas_thread

__all__ = ["SCALE", "TangentBatch", "augmented_gain", "gain_and_tangents",
           "kernel_ready", "loss_of_outputs", "tangent_models", "tangent_value_and_grad"]

#: the tangents' scale in the tangent network (module docstring): exact, a power of two
SCALE = 2.0 ** -20

#: the directions of theta = (log rho, log eps)
N_DIR = 2


def _bdiag(M: np.ndarray, k: int) -> np.ndarray:
    """blockdiag(M, ..., M), k blocks."""
    return np.kron(np.eye(k), np.asarray(M, float))


def _stack(v: np.ndarray, k: int, axis: int = -1) -> np.ndarray:
    """[v, 0, ..., 0] along ``axis`` (the tangents start at zero)."""
    v = np.asarray(v, float)
    return np.concatenate([v] + [np.zeros_like(v)] * (k - 1), axis=axis)


def tangent_models(models, n_dir: int = N_DIR) -> list:
    """The tangent network of each :class:`~jaxsync.sim.network.NetworkModel` (module
    docstring): per-type and protocol matrices block-diagonal with 1 + n_dir blocks,
    initial states [z(0), 0, ..., 0], graph, delays, delay law and schedule unchanged.
    Its gain is set per evaluation (:func:`augmented_gain`)."""
    k = 1 + n_dir
    out = []
    for m in models:
        tm = {name: tuple(_bdiag(M, k) for M in mats) for name, mats in m.type_models.items()}
        out.append(dataclasses.replace(
            m, type_models=tm, x0=tuple(_stack(x, k) for x in m.x0),
            A=_bdiag(m.A, k), B=_bdiag(m.B, k), C=_bdiag(m.C, k), F=_bdiag(m.F, k),
            K=_bdiag(m.K, k), xhat0=_stack(m.xhat0, k), chi0=_stack(m.chi0, k)))
    return out


def augmented_gain(K: np.ndarray, dK: np.ndarray, scale: float = SCALE) -> np.ndarray:
    """K_aug of the module docstring from K (q, n) and its tangents dK (n_dir, q, n)."""
    K = np.asarray(K, float)
    dK = np.asarray(dK, float)
    q, n = K.shape
    k = 1 + dK.shape[0]
    Ka = _bdiag(K, k)
    for d in range(dK.shape[0]):
        Ka[(d + 1) * q:(d + 2) * q, :n] = scale * dK[d]
    return Ka


@functools.lru_cache(maxsize=16)
def _gain_jvp(A_bytes, A_shape, B_bytes, B_shape, time):
    import jax
    import jax.numpy as jnp

    from ..sim.riccati import gain_K
    A = np.frombuffer(A_bytes, float).reshape(A_shape)
    B = np.frombuffer(B_bytes, float).reshape(B_shape)

    def f(theta):
        return gain_K(A, B, jnp.exp(theta[0]), jnp.exp(theta[1]), time)

    def kt(theta):
        basis = jnp.eye(2, dtype=theta.dtype)
        Ks, dKs = jax.vmap(lambda v: jax.jvp(f, (theta,), (v,)))(basis)
        return Ks[0], dKs

    return jax.jit(kt)


def gain_and_tangents(A, B, time, theta) -> tuple[np.ndarray, np.ndarray]:
    """K(theta) and dK / dtheta (2, q, n) at theta = (log rho, log eps), forward mode
    through the differentiable Riccati solve (:func:`jaxsync.sim.riccati.gain_K`)."""
    import jax.numpy as jnp
    A, B = np.asarray(A, float), np.asarray(B, float)
    f = _gain_jvp(A.tobytes(), A.shape, B.tobytes(), B.shape, time)
    with one_blas_thread():
        K, dK = f(jnp.asarray(theta, jnp.float64))
    return np.asarray(K, float), np.asarray(dK, float)


def errors_loss(e, e0, floor: float, width: float):
    """The tuning loss (loss.py's module docstring) from the sync errors e (S, K) at
    t_1..t_K and e0 (S,) at t = 0, in JAX: mean of phi(log(e / e0)), a diverged (NaN)
    entry counting as log(GROWTH) with zero derivative."""
    import jax.numpy as jnp

    from ..sim.scan import GROWTH
    lf, w = math.log(floor), float(width)
    x = jnp.log(e / e0[:, None])
    x = jnp.where(jnp.isfinite(x), x, math.log(GROWTH))
    return jnp.mean(lf + w * jnp.logaddexp(0.0, (x - lf) / w))


def loss_of_outputs(y, valid, floor: float, width: float):
    """The loss from the outputs y (S, K + 1, N, p) (t = 0 first; NaN where a sample has
    diverged) of the agents ``valid`` (S, N): the sync errors of metrics.sync_error, then
    :func:`errors_loss`."""
    import jax

    from ..sim.metrics import sync_error
    e = jax.vmap(jax.vmap(sync_error, in_axes=(0, None)))(y, valid)
    return errors_loss(e[:, 1:], e[:, 0], floor, width)


@functools.lru_cache(maxsize=16)
def _outputs_value_grad(floor: float, width: float, p: int, n_dir: int):
    import jax
    import jax.numpy as jnp

    def vg(y, valid):
        yp = y[..., :p]
        f = lambda yy: loss_of_outputs(yy, valid, floor, width)  # noqa: E731
        tans = [y[..., (d + 1) * p:(d + 2) * p] for d in range(n_dir)]
        vals, g = jax.vmap(lambda t: jax.jvp(f, (yp,), (t,)))(jnp.stack(tans))
        return vals[0], g

    return jax.jit(vg)


class TangentBatch(NamedTuple):
    """The training batch's tangent network, packed (its gain set per evaluation), and
    what the run needs: the horizon and output spacing of the training loss."""

    packed: Any          # sim.pack.Packed of tangent_models(...)
    valid: np.ndarray    # (S, N_max): each sample's own agents
    p: int               # outputs per agent of the primal


def tangent_batch(models, dt: float, **layout) -> TangentBatch:
    """Pack the tangent network of ``models`` with the primal batch's layout arguments
    (``tau_max``, ``type_slots``, ``n_edges``, ``type_names`` of network.pack)."""
    from ..sim.network import pack
    pk = pack(tangent_models(models), dt, **layout)
    n_max = max(pk.n_agents)
    valid = np.arange(n_max)[None, :] < np.asarray(pk.n_agents)[:, None]
    return TangentBatch(packed=pk, valid=valid, p=models[0].p)


def kernel_ready(tb: TangentBatch, dtype: str = "float64") -> tuple[bool, str]:
    """Does the compiled kernel run this tangent network here, in precision ``dtype``
    (kernel.supports, and it builds)? Builds it (cached) where it does, so a later run
    finds it."""
    import jax

    from ..errors import KernelBuildError
    from ..sim import kernel
    pk = tb.packed
    req = kernel.Request(time=pk.layout.time, platform=jax.default_backend(),
                         mode=kernel.mode())
    ok, why = kernel.supports(pk.layout, pk.params, req)
    if not ok:
        return False, why
    try:
        kernel.build(pk.params, dtype)
    except KernelBuildError as e:
        if req.mode == "c":          # the kernel asked for: a failed build is an error
            raise
        return False, str(e)
    return True, why


def tangent_value_and_grad(tb: TangentBatch, A, B, time, theta, T_loss: float, dt: float,
                           n_out: int, floor: float, width: float, dtype: str = "float64"
                           ) -> tuple[float, np.ndarray, Any]:
    """(loss, d loss / d theta, the run's BatchResult) at theta = (log rho, log eps): one
    run of the tangent network (``run_batch``, its steps n >= 2 by the compiled kernel
    where it runs) over the training horizon T_loss with ``n_out`` outputs, then
    ``jax.jvp`` of the loss as a function of the outputs (module docstring)."""
    import jax.numpy as jnp

    from ..sim.batch import run_batch
    K, dK = gain_and_tangents(A, B, time, theta)
    pk = tb.packed.with_gain(augmented_gain(K, dK))
    r = run_batch(pk, T_loss, dt, points=n_out + 1, record_y=True, dtype=dtype,
                  progress=False)
    vg = _outputs_value_grad(float(floor), float(width), tb.p, N_DIR)
    v, g = vg(jnp.asarray(r.y), jnp.asarray(tb.valid))
    return float(v), np.asarray(g, float) / SCALE, r
