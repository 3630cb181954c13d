"""One time step of the network, as pure functions for ``lax.scan`` (one sample; the batch
axis is added by ``vmap`` in batch.py).

Continuous time: classical RK4 on `pscp-con` + compensated agents. The delayed inputs
``w_i(t) = v_i(t - tau_i)``, ``v_i = -K chi_i``, come from a ring buffer holding v and v' at
the step grid t_k = k h; between grid points they are cubic Hermite interpolants (so RK4
keeps its order: linear interpolation would limit it to 2, MATH.md section 7). Where a
stage needs history inside the current step (delays below one step) the Hermite cubic
of the last step is extrapolated (an O(h^4) approximation); at stage 1 with
0 < tau <= h, where v'(t_n) is not known yet, the cubic through v(t_{n-2}), v(t_{n-1}),
v'(t_{n-1}), v(t_n) is used instead. A delay of exactly 0 uses the stage's own value.
Never is a slot read that the current step has not written. ``w_i = 0`` before the first
arrival ``t < tau_i``.

Discrete time (`pscp3`): the exact recursion with integer delays, weights d_ij of
`hodt-LDa` (applied in network.pack).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .network import Layout


def graph_diff(X, b):
    """``sum_j a_ij (X_i - X_j)`` for every agent i, as a segment sum over the edge list."""
    agg = jax.ops.segment_sum(b["w"][:, None] * X[b["src"]], b["dst"],
                              num_segments=X.shape[0], indices_are_sorted=True)
    return b["deg"][:, None] * X - agg


def outputs(layout: Layout, params, x):
    """y (N, p) from the per-type compensated agent states."""
    return jnp.concatenate([xk @ Ck.T for xk, Ck in zip(x, params["Ck"])], axis=0)


def _split(layout: Layout, w):
    offs = layout.offsets
    return [w[o:o + s] for o, s in zip(offs, layout.type_slots)]


def rhs(layout: Layout, params, b, state, w):
    """Right-hand side of `pscp-con` and the compensated agents for delayed inputs w."""
    x, xhat, chi = state["x"], state["xhat"], state["chi"]
    p, n = params["C"].shape
    y = outputs(layout, params, x)
    Z = graph_diff(jnp.concatenate([y, chi, w], axis=1), b)
    zeta, zh1, zh2 = Z[:, :p], Z[:, p:p + n], Z[:, p + n:]
    A, B, C, F = params["A"], params["B"], params["C"], params["F"]
    dxhat = xhat @ A.T + zh2 @ B.T + (zeta - xhat @ C.T) @ F.T
    dchi = chi @ A.T + w @ B.T + xhat - zh1
    dx = tuple(xk @ Ak.T + wk @ Bk.T
               for xk, wk, Ak, Bk in zip(x, _split(layout, w), params["Ak"], params["Bk"]))
    return {"x": dx, "xhat": dxhat, "chi": dchi}


def _hermite(u, v0, m0, v1, m1):
    """Cubic Hermite on [0, 1] (u may exceed 1: extrapolation); m = h v'."""
    u = u[:, None]
    u2, u3 = u * u, u * u * u
    return ((2 * u3 - 3 * u2 + 1) * v0 + (u3 - 2 * u2 + u) * m0 + (-2 * u3 + 3 * u2) * v1
            + (u3 - u2) * m1)


def delayed(layout: Layout, b, buf, n, ci: int, v_now, h):
    """w_i = v_i(t_n + c h - tau_i) for RK4 stage abscissa index ci (0: c=0, 1: c=1/2, 2: c=1)."""
    L = layout.buffer_len
    vb, dvb = buf
    idx = jnp.arange(v_now.shape[0])
    base, u = b["base"][:, ci], b["u"][:, ci]
    k0 = n + base
    v0, m0 = vb[k0 % L, idx], h * dvb[k0 % L, idx]
    v1, m1 = vb[(k0 + 1) % L, idx], h * dvb[(k0 + 1) % L, idx]
    w = _hermite(u, v0, m0, v1, m1)
    if ci == 0:
        # 0 < tau <= h: interval [n-1, n] lacks v'(t_n); use v(n-2), v(n-1), v'(n-1), v(n)
        vm = vb[(k0 - 1) % L, idx]
        a, g = v0, m0
        c2 = 0.5 * (v_now + vm) - a
        d3 = 0.5 * (v_now - vm) - g
        uu = u[:, None]
        wb = a + g * uu + c2 * uu ** 2 + d3 * uu ** 3
        w = jnp.where(b["birk"][:, None], wb, w)
    w = jnp.where(b["exact"][:, None], v_now, w)
    before = (n + base + u) < 0            # query time before 0: nothing has arrived
    return jnp.where(before[:, None], 0.0, w)


def _axpy(a, X, Y):
    return jax.tree_util.tree_map(lambda x, y: y + a * x, X, Y)


def rk4_step(layout: Layout, params, b, state, buf, n, h):
    """One RK4 step t_n -> t_n + h; returns (new state, new buffer)."""
    K = params["K"]
    v_n = -state["chi"] @ K.T
    k1 = rhs(layout, params, b, state, delayed(layout, b, buf, n, 0, v_n, h))
    L = layout.buffer_len
    vb, dvb = buf
    buf = (vb.at[n % L].set(v_n), dvb.at[n % L].set(-k1["chi"] @ K.T))
    s2 = _axpy(h / 2, k1, state)
    k2 = rhs(layout, params, b, s2, delayed(layout, b, buf, n, 1, -s2["chi"] @ K.T, h))
    s3 = _axpy(h / 2, k2, state)
    k3 = rhs(layout, params, b, s3, delayed(layout, b, buf, n, 1, -s3["chi"] @ K.T, h))
    s4 = _axpy(h, k3, state)
    k4 = rhs(layout, params, b, s4, delayed(layout, b, buf, n, 2, -s4["chi"] @ K.T, h))
    new = jax.tree_util.tree_map(lambda y, a, bb, c, d: y + (h / 6) * (a + 2 * bb + 2 * c + d),
                                 state, k1, k2, k3, k4)
    return new, buf


def discrete_step(layout: Layout, params, b, state, buf, n):
    """`pscp3` and the compensated agents, t -> t + 1, integer delays."""
    x, xhat, chi = state["x"], state["xhat"], state["chi"]
    A, B, C, F, K = params["A"], params["B"], params["C"], params["F"], params["K"]
    p, nn = C.shape
    L = layout.buffer_len
    vb, dvb = buf
    v = -chi @ K.T
    vb = vb.at[n % L].set(v)
    idx = jnp.arange(v.shape[0])
    k = n - b["tau_steps"]
    w = jnp.where((k >= 0)[:, None], vb[k % L, idx], 0.0)
    y = outputs(layout, params, x)
    Z = graph_diff(jnp.concatenate([y, chi, w], axis=1), b)
    zeta, zh1, zh2 = Z[:, :p], Z[:, p:p + nn], Z[:, p + nn:]
    new = {"x": tuple(xk @ Ak.T + wk @ Bk.T for xk, wk, Ak, Bk in
                      zip(x, _split(layout, w), params["Ak"], params["Bk"])),
           "xhat": xhat @ A.T + zh2 @ B.T + (zeta - xhat @ C.T) @ F.T,
           "chi": chi @ A.T + w @ B.T + xhat @ A.T - zh1 @ A.T}
    return new, (vb, dvb)
