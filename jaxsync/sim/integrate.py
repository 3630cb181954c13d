"""One time step of the network, as pure functions for ``lax.scan`` (one sample; the batch
axis is added by ``vmap`` in batch.py).

Continuous time: classical RK4 on `pscp-con` + compensated agents. The delayed inputs
``w_i(t) = v_i(t - tau_i)``, ``v_i = -K chi_i``, come from a ring buffer holding v and v' at
the step grid t_k = k h; between grid points they are cubic Hermite interpolants (so RK4
keeps its order: linear interpolation would limit it to 2, docs/math.md section 7). Where a
stage needs history inside the current step (delays below one step) the Hermite cubic
of the last step is extrapolated (an O(h^4) approximation); at stage 1 with
0 < tau <= h, where v'(t_n) is not known yet, the cubic through v(t_{n-2}), v(t_{n-1}),
v'(t_{n-1}), v(t_n) is used instead. A delay of exactly 0 uses the stage's own value.
Never is a slot read that the current step has not written. ``w_i = 0`` before the first
arrival ``t < tau_i``.

The history is not smooth at s = 0 (zero before, the solution after), and each input
w_i is not smooth at its arrival t = tau_i. Where an RK4 step would straddle either point
it is treated apart (bench/arrival_order.py measures what each costs; tests/test_sim.py
the order):

- *Arrival inside a step* (t_n < tau_i < t_{n+1}, tau_i off the grid): with zero
  protocol initial states w_i's second derivative jumps there, which costs RK4 an O(h^3)
  local error per agent (with non-zero ones w_i itself jumps: O(h)). For n >= 1 the
  stage inputs w_2, w_3, w_4 (w_1 = 0) are set so that RK4 integrates the first three
  moments of the piecewise input (0, then the Hermite cubic of v_i on [0, h]) exactly,
  weights in pack._arrival_weights; for the linear closed loop the kink then adds
  O(h^6) to the step's usual O(h^5) error, a jump O(h^4) (the fourth moment is not
  matched). For
  n = 0 (0 < tau < h) v_i on the step is not known yet: w_2 is its Taylor line
  v(0) + s h v'(0) (s = 1/2 - tau/h; 0 for tau >= h/2, whose query precedes the arrival),
  w_3 and w_4 match the moments mu_1, mu_0 of the quadratic through v(0), v'(0) and the
  estimate d of v'(h/2) from the earlier stages (d_2 at stage 3, (d_2 + d_3)/2 at stage 4;
  their O(h^2) errors cancel in the mean), so the extrapolation of the zero prehistory is
  never used. At n = 1 stage 1's cubic drops v(t_{-1}) (prehistory) for the quadratic
  through v(t_0), v'(t_0), v(t_1).
- *Arrival on a step's end*: stage 4 takes the left limit (0).

With zero protocol initial states (the default) this keeps order 4. With non-zero ones
v_i(0) != 0 and w_i jumps at tau_i, so v_i' jumps there too and w_i has a kink at
2 tau_i inside some step: order 2 (measured in tests/test_sim.py).

Discrete time (`pscp3`): the exact recursion with integer delays, weights d_ij of
`hodt-LDa` (applied in network.pack).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from .pack import Layout


class StepState(NamedTuple):
    """The state of one sample at t_n (or its derivative, an RK4 stage's increment): per
    agent type the compensated agents' states x (a tuple, (slots_k, n_k) each), and the
    protocol's xhat and chi (N, n) of `pscp-con` / `pscp3`."""

    x: tuple
    xhat: Any
    chi: Any


class Stepped(NamedTuple):
    """A step's result: the state at t_{n+1} and the history ring with t_n's slot
    written."""

    state: StepState
    buf: Any


def graph_diff(X, g):
    """``sum_j a_ij (X_i - X_j)`` for every agent i of the :class:`~.pack.Graph` g, as a
    segment sum over its edge list."""
    agg = jax.ops.segment_sum(g.w[:, None] * X[g.src], g.dst,
                              num_segments=X.shape[0], indices_are_sorted=True)
    return g.deg[:, None] * X - agg


def outputs(layout: Layout, params, x):
    """y (N, p) from the per-type compensated agent states."""
    return jnp.concatenate([xk @ Ck.T for xk, Ck in zip(x, params.Ck)], axis=0)


def _split(layout: Layout, w):
    offs = layout.offsets
    return [w[o:o + s] for o, s in zip(offs, layout.type_slots)]


def rhs(layout: Layout, params, b, state, w):
    """Right-hand side of `pscp-con` and the compensated agents for delayed inputs w:
    x_i' = A_i x_i + B_i w_i, xhat' = A xhat + B zh2 + F (zeta - C xhat),
    chi' = A chi + B w + xhat - zh1, with (zeta, zh1, zh2) the graph sums of (y, chi, w)."""
    x, xhat, chi = state
    p, n = params.C.shape
    y = outputs(layout, params, x)
    Z = graph_diff(jnp.concatenate([y, chi, w], axis=1), b.graph)
    zeta, zh1, zh2 = Z[:, :p], Z[:, p:p + n], Z[:, p + n:]
    A, B, C, F = params.A, params.B, params.C, params.F
    dxhat = xhat @ A.T + zh2 @ B.T + (zeta - xhat @ C.T) @ F.T
    dchi = chi @ A.T + w @ B.T + xhat - zh1
    dx = tuple(xk @ Ak.T + wk @ Bk.T
               for xk, wk, Ak, Bk in zip(x, _split(layout, w), params.Ak, params.Bk))
    return StepState(x=dx, xhat=dxhat, chi=dchi)


def _hermite(u, v0, m0, v1, m1):
    """Cubic Hermite on [0, 1] (u may exceed 1: extrapolation); m = h v'."""
    u = u[:, None]
    u2, u3 = u * u, u * u * u
    return ((2 * u3 - 3 * u2 + 1) * v0 + (u3 - 2 * u2 + u) * m0 + (-2 * u3 + 3 * u2) * v1
            + (u3 - u2) * m1)


def _interp(tab, buf, n, ci: int, p: int):
    """Hermite value of the history at stage abscissa index ci (0: c=0, 1: c=1/2, 2: c=1),
    the slot data g0 of the interval start, and the mask of queries before t = 0 (at
    c = 1 also at t = 0: the left limit).

    ``buf[i, k % L] = (v_i(t_k), h v_i'(t_k))`` (agent-major: one agent's history is
    contiguous): one gather per interval end.
    """
    L = buf.shape[1]
    idx = jnp.arange(buf.shape[0])
    base, u = tab.base[:, ci], tab.u[:, ci]
    k0 = n + base
    g0, g1 = buf[idx, k0 % L], buf[idx, (k0 + 1) % L]
    w = _hermite(u, g0[:, :p], g0[:, p:], g1[:, :p], g1[:, p:])
    # query before 0: nothing has arrived; at c = 1 a query at exactly 0 (an arrival on
    # the step's end) takes the left limit, 0, as the step ends before the jump
    before = (k0 + u) <= 0 if ci == 2 else (k0 + u) < 0
    return w, g0, before


def _finish(tab, w, v_now, before):
    w = jnp.where(tab.exact[:, None], v_now, w)
    return jnp.where(before[:, None], 0.0, w)


def _axpy(a, X, Y):
    return jax.tree_util.tree_map(lambda x, y: y + a * x, X, Y)


def _first_moments(beta, v0, m0, q):
    """Moments mu_0, mu_1 (as in pack._arrival_weights) of the first step's input for an
    arrival at t = (1 - beta) h, with v(phi h) ~ v0 + m0 phi + q phi^2 on the step."""
    mu0 = v0 * beta + m0 * beta ** 2 / 2 + q * beta ** 3 / 3
    mu1 = v0 * beta ** 2 / 2 + m0 * beta ** 3 / 6 + q * beta ** 4 / 12
    return mu0, mu1


def _arrival(tab, buf, n, p: int):
    """(mask, [w_2, w_3, w_4]) of the agents whose input arrives inside step n (module doc):
    linear in v and h v' at t = 0 and t = h (buffer slots 0 and 1)."""
    S = (buf[:, 0, :p], buf[:, 0, p:], buf[:, 1, :p], buf[:, 1, p:])
    c = tab.arrive_w
    W = [sum(c[:, j, l][:, None] * S[l] for l in range(4)) for j in range(3)]
    return (n == tab.arrive)[:, None], W


def rk4_step(layout: Layout, params, b, state, buf, n, h):
    """One RK4 step t_n -> t_n + h: :class:`Stepped` (new state, new buffer).

    Stage 1 (c = 0) reads intervals ending at t_n at the latest; for 0 < tau <= h, whose
    interval [t_{n-1}, t_n] still lacks v'(t_n), the cubic through v(t_{n-2}), v(t_{n-1}),
    v'(t_{n-1}), v(t_n) is used. Then (v_n, h v'_n) is written, and stages 2-4 may read
    the interval [t_{n-1}, t_n] or extrapolate its Hermite cubic (delays below one step).
    Stages 2 and 3 share abscissa c = 1/2, hence one history look-up. The first step and
    the arrival steps are treated as in the module docstring.
    """
    K, tab = params.K, b.delays
    p = K.shape[0]
    L = buf.shape[1]
    v_n = -state.chi @ K.T
    w1, g0, before = _interp(tab, buf, n, 0, p)
    idx = jnp.arange(buf.shape[0])
    vm = buf[idx, (n + tab.base[:, 0] - 1) % L, :p]
    a, g = g0[:, :p], g0[:, p:]
    # at n = 1, v(t_{-1}) is prehistory: this vm turns the cubic into the quadratic
    vm = jnp.where(n == 1, v_n - 2 * g, vm)
    uu = tab.u[:, 0][:, None]
    wb = a + g * uu + (0.5 * (v_n + vm) - a) * uu ** 2 + (0.5 * (v_n - vm) - g) * uu ** 3
    w1 = _finish(tab, jnp.where(tab.birk[:, None], wb, w1), v_n, before)
    k1 = rhs(layout, params, b, state, w1)
    m_n = -h * (k1.chi @ K.T)
    buf = buf.at[:, n % L].set(jnp.concatenate([v_n, m_n], axis=1))
    arrive, (W2, W3, W4) = _arrival(tab, buf, n, p)
    # first step, 0 < tau < h (module doc): beta = 1 - tau / h, s2 = 1/2 - tau / h
    beta, s2q = tab.ahead[:, 2][:, None], tab.ahead[:, 1][:, None]
    first = (n == 0) & (beta > 0)
    w23, _, before = _interp(tab, buf, n, 1, p)
    s2 = _axpy(h / 2, k1, state)
    v2 = -s2.chi @ K.T
    w2 = _finish(tab, jnp.where((n == 0) & (s2q > 0), v_n + s2q * m_n, w23), v2, before)
    w2 = jnp.where(arrive, W2, w2)
    k2 = rhs(layout, params, b, s2, w2)
    s3 = _axpy(h / 2, k2, state)
    v3 = -s3.chi @ K.T
    d2 = 2 * (v3 - v_n)                 # h v'(s2) = -h K k2_chi
    w3 = _finish(tab, w23, v3, before)
    w3 = jnp.where(arrive, W3, jnp.where(first, 6 * _first_moments(beta, v_n, m_n, d2 - m_n)[1]
                                         - w2, w3))
    k3 = rhs(layout, params, b, s3, w3)
    s4 = _axpy(h, k3, state)
    v4 = -s4.chi @ K.T
    d3 = v4 - v_n                       # h v'(s3) = -h K k3_chi
    w4, _, before = _interp(tab, buf, n, 2, p)
    w4 = _finish(tab, w4, v4, before)
    mu0 = _first_moments(beta, v_n, m_n, 0.5 * (d2 + d3) - m_n)[0]
    w4 = jnp.where(arrive, W4, jnp.where(first, 6 * mu0 - 2 * w2 - 2 * w3, w4))
    k4 = rhs(layout, params, b, s4, w4)
    new = jax.tree_util.tree_map(lambda y, a, bb, c, d: y + (h / 6) * (a + 2 * bb + 2 * c + d),
                                 state, k1, k2, k3, k4)
    return Stepped(state=new, buf=buf)


def discrete_step(layout: Layout, params, b, state, buf, n):
    """`pscp3` and the compensated agents, t -> t + 1, integer delays;
    ``buf[:, k % L] = v(k)``:
    x_i(t+1) = A_i x_i + B_i w_i, xhat(t+1) = A xhat + B zh2 + F (zeta - C xhat),
    chi(t+1) = A chi + B w + A xhat - A zh1, w_i(t) = v_i(t - tau_i) (0 before t = tau_i)."""
    x, xhat, chi = state
    A, B, C, F, K = params.A, params.B, params.C, params.F, params.K
    p, nn = C.shape
    L = buf.shape[1]
    v = -chi @ K.T
    buf = buf.at[:, n % L].set(v)
    idx = jnp.arange(v.shape[0])
    k = n - b.tau_steps
    w = jnp.where((k >= 0)[:, None], buf[idx, k % L], 0.0)
    y = outputs(layout, params, x)
    Z = graph_diff(jnp.concatenate([y, chi, w], axis=1), b.graph)
    zeta, zh1, zh2 = Z[:, :p], Z[:, p:p + nn], Z[:, p + nn:]
    new = StepState(x=tuple(xk @ Ak.T + wk @ Bk.T for xk, wk, Ak, Bk in
                            zip(x, _split(layout, w), params.Ak, params.Bk)),
                    xhat=xhat @ A.T + zh2 @ B.T + (zeta - xhat @ C.T) @ F.T,
                    chi=chi @ A.T + w @ B.T + xhat @ A.T - zh1 @ A.T)
    return Stepped(state=new, buf=buf)
