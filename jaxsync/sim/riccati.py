"""Differentiable low-gain Riccati solutions P_eps and protocol gains for tuning.

The one place where ``sim/`` calls SciPy (docs/where-things-live.md, "Import rules"): the
Riccati solve is a ``jax.pure_callback`` into ``scipy.linalg.solve_continuous_are`` /
``solve_discrete_are`` with a hand-written derivative (``jax.custom_jvp``), so P_eps works
under ``jit``, ``vmap`` and forward- and reverse-mode differentiation.

Equations (docs/math.md section 5; A, B constants, eps > 0 the only variable):

continuous (``arespecial-con``)::

    A^T P + P A - P B B^T P + eps I = 0.

Differentiating, the terms in dP combine into the closed loop A_c = A - B B^T P:

    A_c^T dP + dP A_c + deps I = 0                                  (Lyapunov equation)

discrete (``arespecial-dis``), S = I + B^T P B, K_eps = S^{-1} B^T P A, A_c = A - B K_eps::

    A^T P A - P - A^T P B S^{-1} B^T P A + eps I = 0
    <=>  P = A_c^T P A_c + K_eps^T K_eps + eps I                    (Joseph form, R = I)

Differentiating the Joseph form, the terms in dK_eps are
dK^T (K - B^T P A_c) + (K - B^T P A_c)^T dK, and K - B^T P A_c = K - B^T P A + B^T P B K
= S K - B^T P A = 0 (the stationarity of the optimal gain), so

    A_c^T dP A_c - dP + deps I = 0                                  (Stein equation)

Both are linear in dP with the right-hand side deps I, so dP = deps X with X the
solution for deps = 1.  X is solved in JAX by vectorisation (row-major vec:
vec(M X N) = (M kron N^T) vec X), an n^2 x n^2 system, fine for the small target orders
here.  The tangent rule is written in terms of the primal P (itself differentiable), so
higher derivatives follow by the same rule.

The protocol gain (``pscp-con`` / ``pscp3``; v = -K chi, p x n)::

    continuous:  K = rho B^T P_eps,     discrete:  K = rho (I + B^T P B)^{-1} B^T P A.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg as sla

from ..cache import apply_jax_options
from ..models.time import Time, check_time

jax.config.update("jax_enable_x64", True)
apply_jax_options()     # the compilation cache, if asked for before JAX was imported

__all__ = ["P_eps", "gain_K", "riccati_tangent"]


def _constant(M, name: str) -> np.ndarray:
    if isinstance(M, jax.core.Tracer):
        raise TypeError(f"P_eps: {name} must be a concrete (NumPy) matrix, not a traced "
                        "value; only eps (and rho in gain_K) may be traced")
    M = np.asarray(M, dtype=float)
    if M.ndim != 2:
        raise ValueError(f"{name} must be a 2-D matrix, got shape {M.shape}")
    return M


def _scipy_solve(A: np.ndarray, B: np.ndarray, time: Time, eps: np.ndarray) -> np.ndarray:
    """Host side: P for every entry of eps (any shape), symmetrised; NaN where SciPy
    fails or eps <= 0 (a NaN is safer inside a trace than an exception)."""
    eps = np.asarray(eps, dtype=float)
    n, m = A.shape[0], B.shape[1]
    out = np.full(eps.shape + (n, n), np.nan)
    for idx in np.ndindex(eps.shape):
        e = float(eps[idx])
        if not (e > 0.0 and np.isfinite(e)):
            continue
        try:
            if time.continuous:
                P = sla.solve_continuous_are(A, B, e * np.eye(n), np.eye(m))
            else:
                P = sla.solve_discrete_are(A, B, e * np.eye(n), np.eye(m))
        except (np.linalg.LinAlgError, ValueError):
            continue
        out[idx] = 0.5 * (P + P.T)
    return out


def riccati_tangent(A, B, P, time: str):
    """X = dP/deps at P: the solution of A_c^T X + X A_c + I = 0 (continuous) or
    A_c^T X A_c - X + I = 0 (discrete), A_c the closed loop (module docstring), in JAX."""
    time = check_time(time)
    n = A.shape[0]
    eye = jnp.eye(n, dtype=P.dtype)
    if time.continuous:
        Ac = A - B @ (B.T @ P)
        M = jnp.kron(Ac.T, eye) + jnp.kron(eye, Ac.T)
    else:
        S = jnp.eye(B.shape[1], dtype=P.dtype) + B.T @ P @ B
        Ac = A - B @ jnp.linalg.solve(S, B.T @ P @ A)
        M = jnp.kron(Ac.T, Ac.T) - jnp.eye(n * n, dtype=P.dtype)
    X = jnp.linalg.solve(M, -eye.reshape(n * n)).reshape(n, n)
    return 0.5 * (X + X.T)


@functools.lru_cache(maxsize=64)
def _solver(A_bytes: bytes, B_bytes: bytes, n: int, m: int, time: Time):
    """The custom_jvp function eps -> P_eps for one (A, B, time) (cached by value)."""
    A = np.frombuffer(A_bytes, dtype=float).reshape(n, n).copy()
    B = np.frombuffer(B_bytes, dtype=float).reshape(n, m).copy()
    # A, B stay NumPy: converting them here would capture tracers of the first trace

    @jax.custom_jvp
    def solve(eps):
        eps = jnp.asarray(eps, jnp.float64)
        shape = jax.ShapeDtypeStruct(eps.shape + (n, n), jnp.float64)
        # expand_dims: a vmapped eps arrives with its batch axes; the host loops over them
        return jax.pure_callback(functools.partial(_scipy_solve, A, B, time), shape, eps,
                                 vmap_method="expand_dims")

    @solve.defjvp
    def solve_jvp(primals, tangents):
        (eps,), (deps,) = primals, tangents
        P = solve(eps)
        X = riccati_tangent(A, B, P, time)
        deps = jnp.asarray(deps, P.dtype)
        return P, X * deps[..., None, None]

    return solve


def P_eps(A, B, eps, time: str):
    """Low-gain Riccati solution P_eps (n x n) as a differentiable JAX function of eps.

    continuous (``arespecial-con``): A^T P + P A - P B B^T P + eps I = 0;
    discrete   (``arespecial-dis``): A^T P A - P - A^T P B (I + B^T P B)^{-1} B^T P A
                                     + eps I = 0.

    A, B are concrete matrices (NumPy), eps a (traceable) positive scalar.  The solve is a
    SciPy callback; the derivative dP/deps = X solves the Lyapunov / Stein equation of
    the module docstring.  Works under jit, vmap (the callback loops over the batch on the
    host), jvp / jacfwd and grad.  A failed solve gives NaN.
    """
    time = check_time(time)
    A = _constant(A, "A")
    B = _constant(B, "B")
    n, m = A.shape[0], B.shape[1]
    if A.shape != (n, n) or B.shape[0] != n:
        raise ValueError(f"inconsistent shapes A {A.shape}, B {B.shape}")
    return _solver(np.ascontiguousarray(A).tobytes(), np.ascontiguousarray(B).tobytes(),
                   n, m, time)(eps)


def gain_K(A, B, rho, eps, time: str):
    """Protocol gain K (p x n, v = -K chi) as a differentiable function of (rho, eps).

    continuous (``pscp-con``): K = rho B^T P_eps;
    discrete   (``pscp3``):    K = rho (I + B^T P_eps B)^{-1} B^T P_eps A.
    Same value as :func:`jaxsync.design.protocol.feedback_gain` (NumPy).
    """
    time = check_time(time)
    P = P_eps(A, B, eps, time)
    Bj = _constant(B, "B")
    rho = jnp.asarray(rho, P.dtype)
    if time.continuous:
        return rho * (Bj.T @ P)
    Aj = _constant(A, "A")
    S = jnp.eye(Bj.shape[1], dtype=P.dtype) + Bj.T @ P @ Bj
    return rho * jnp.linalg.solve(S, Bj.T @ P @ Aj)
