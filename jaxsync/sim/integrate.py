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

*Breakpoints* (a layout that ``jumps``: switching graphs, piecewise delays). These change
at whole steps t_k, where v_i' jumps. The ring then holds a third block per slot,
h v_i'(t_k^-), the left derivative (stage 4 of the step ending at t_k, written into the
next slot at the end of the step; equal to h v_i'(t_k^+) where nothing jumps at t_k), and
each interval's Hermite cubic ends with it: both cubics at t_k are built from their own
side. A later step whose query t - tau_i crosses such a t_k (tau_i >= h) has a kink in its
input; its w_2, w_3, w_4 match the three moments of the two cubics (:func:`_crossing`),
as an arrival step's do, and in a sample that itself switches or has jumping delays so
does a crossing of t = 0 (the arrival of a delay that varies, which has no packed arrival
step). Measured order 4 (tests/test_breakpoints.py).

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


def _end_slope(g1, u, p: int):
    """h v' at the end of a history interval whose end slot is ``g1``: the left
    derivative where the ring keeps both (3p columns, a layout that ``jumps``), but where
    the query lies past the end (u > 1, extrapolation into the current step) the right
    one; else the one derivative kept."""
    if g1.shape[1] == 2 * p:
        return g1[:, p:2 * p]
    return jnp.where(u[:, None] > 1, g1[:, p:2 * p], g1[:, 2 * p:])


def _interp(tab, buf, n, ci: int, p: int):
    """Hermite value of the history at stage abscissa index ci (0: c=0, 1: c=1/2, 2: c=1),
    the slot data g0 of the interval start, and the mask of queries before t = 0 (at
    c = 1 also at t = 0: the left limit).

    ``buf[i, k % L] = (v_i(t_k), h v_i'(t_k))`` (agent-major: one agent's history is
    contiguous), and where the layout ``jumps`` a third block, h v_i'(t_k^-): one gather
    per interval end.
    """
    L = buf.shape[1]
    idx = jnp.arange(buf.shape[0])
    base, u = tab.base[:, ci], tab.u[:, ci]
    k0 = n + base
    g0, g1 = buf[idx, k0 % L], buf[idx, (k0 + 1) % L]
    w = _hermite(u, g0[:, :p], g0[:, p:2 * p], g1[:, :p], _end_slope(g1, u, p))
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
    S = (buf[:, 0, :p], buf[:, 0, p:2 * p], buf[:, 1, :p], buf[:, 1, p:2 * p])
    c = tab.arrive_w
    W = [sum(c[:, j, l][:, None] * S[l] for l in range(4)) for j in range(3)]
    return (n == tab.arrive)[:, None], W


#: 3-point Gauss-Legendre nodes and weights on [0, 1] (exact to degree 5)
_GAUSS = ((0.5 - 0.5 * 0.6 ** 0.5, 5 / 18), (0.5, 8 / 18), (0.5 + 0.5 * 0.6 ** 0.5, 5 / 18))


def _crossing(tab, buf, n, p: int, w1, own: bool):
    """(mask, [w_2, w_3, w_4]) of the agents whose query t - tau_i crosses a breakpoint of
    their history inside step n (a layout that ``jumps``): a slot t_k where v_i' jumps
    (its two one-sided derivatives differ) or, where the sample's own v' may jump
    (``own``: BatchArrays.kinks), t_k = 0 (the arrival, the history zero before). There
    the input on the step is two cubics, the Hermite of the interval before t_k (ending
    with v'(t_k^-)) and of the one after (starting with v'(t_k^+)), with a kink between;
    w_2, w_3, w_4 are set so that RK4 integrates its moments
    mu_j = int_0^1 (1 - theta)^j / j! w dtheta (j = 0, 1, 2) exactly, given w_1:
    (w_1 + w_2) / 12 = mu_2, (w_1 + w_2 + w_3) / 6 = mu_1,
    (w_1 + 2 w_2 + 2 w_3 + w_4) / 6 = mu_0 (pack._arrival_weights). The moments are
    Gauss sums on each cubic, the query linear in theta between its values at c = 0, 1.
    Only delays of at least one step (base <= -2 at c = 0) cross a slot already written.
    """
    L = buf.shape[1]
    idx = jnp.arange(buf.shape[0])
    b0, u0 = tab.base[:, 0], tab.u[:, 0]
    ks = b0 + 1                                   # the slot crossed, from t_n
    inside = (b0 <= -2) & (u0 > 0) & (tab.base[:, 2] == ks) & (tab.u[:, 2] > 0)
    ga, gk, gb = (buf[idx, (n + k) % L] for k in (b0, ks, ks + 1))
    kink = jnp.any(gk[:, p:2 * p] != gk[:, 2 * p:], axis=1) | ((n + ks == 0) & own)
    rate = (tab.base[:, 2] + tab.u[:, 2]) - (b0 + u0)       # d(query) / d(theta), ~1
    cut = jnp.clip((1.0 - u0) / rate, 0.0, 1.0)             # theta of the crossing
    a_on = (n + b0 >= 0)[:, None]                           # else before 0: nothing
    mu = [jnp.zeros_like(w1) for _ in range(3)]
    for lo, width, on, g0, g1, shift in ((0.0, cut, a_on, ga, gk, 0.0),
                                         (cut, 1.0 - cut, True, gk, gb, 1.0)):
        for x, wt in _GAUSS:
            th = lo + width * x
            val = _hermite(u0 + th * rate - shift, g0[:, :p], g0[:, p:2 * p], g1[:, :p],
                           g1[:, 2 * p:])
            val = jnp.where(on, val, 0.0) * (width * wt)[:, None]
            om = (1.0 - th)[:, None]
            mu = [mu[0] + val, mu[1] + om * val, mu[2] + 0.5 * om * om * val]
    w2 = 12 * mu[2] - w1
    w3 = 6 * mu[1] - w1 - w2
    w4 = 6 * mu[0] - w1 - 2 * w2 - 2 * w3
    return (inside & kink & (n + ks >= 0))[:, None], (w2, w3, w4)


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
    a, g = g0[:, :p], g0[:, p:2 * p]
    # at n = 1, v(t_{-1}) is prehistory: this vm turns the cubic into the quadratic
    vm = jnp.where(n == 1, v_n - 2 * g, vm)
    uu = tab.u[:, 0][:, None]
    wb = a + g * uu + (0.5 * (v_n + vm) - a) * uu ** 2 + (0.5 * (v_n - vm) - g) * uu ** 3
    w1 = _finish(tab, jnp.where(tab.birk[:, None], wb, w1), v_n, before)
    k1 = rhs(layout, params, b, state, w1)
    m_n = -h * (k1.chi @ K.T)
    row = [v_n, m_n]
    if layout.jumps:
        # h v'(t_n^-): the value the last step left in the slot (its k4), where v' may jump
        row.append(jnp.where(b.breaks[:, None], buf[:, n % L, 2 * p:], m_n))
    buf = buf.at[:, n % L].set(jnp.concatenate(row, axis=1))
    arrive, (W2, W3, W4) = _arrival(tab, buf, n, p)
    if layout.jumps:
        cross, (C2, C3, C4) = _crossing(tab, buf, n, p, w1, b.kinks)
        cross = cross & ~arrive
    # first step, 0 < tau < h (module doc): beta = 1 - tau / h, s2 = 1/2 - tau / h
    beta, s2q = tab.ahead[:, 2][:, None], tab.ahead[:, 1][:, None]
    first = (n == 0) & (beta > 0)
    w23, _, before = _interp(tab, buf, n, 1, p)
    s2 = _axpy(h / 2, k1, state)
    v2 = -s2.chi @ K.T
    w2 = _finish(tab, jnp.where((n == 0) & (s2q > 0), v_n + s2q * m_n, w23), v2, before)
    w2 = jnp.where(arrive, W2, w2)
    if layout.jumps:
        w2 = jnp.where(cross, C2, w2)
    k2 = rhs(layout, params, b, s2, w2)
    s3 = _axpy(h / 2, k2, state)
    v3 = -s3.chi @ K.T
    d2 = 2 * (v3 - v_n)                 # h v'(s2) = -h K k2_chi
    w3 = _finish(tab, w23, v3, before)
    w3 = jnp.where(arrive, W3, jnp.where(first, 6 * _first_moments(beta, v_n, m_n, d2 - m_n)[1]
                                         - w2, w3))
    if layout.jumps:
        w3 = jnp.where(cross, C3, w3)
    k3 = rhs(layout, params, b, s3, w3)
    s4 = _axpy(h, k3, state)
    v4 = -s4.chi @ K.T
    d3 = v4 - v_n                       # h v'(s3) = -h K k3_chi
    w4, _, before = _interp(tab, buf, n, 2, p)
    w4 = _finish(tab, w4, v4, before)
    mu0 = _first_moments(beta, v_n, m_n, 0.5 * (d2 + d3) - m_n)[0]
    w4 = jnp.where(arrive, W4, jnp.where(first, 6 * mu0 - 2 * w2 - 2 * w3, w4))
    if layout.jumps:
        w4 = jnp.where(cross, C4, w4)
    k4 = rhs(layout, params, b, s4, w4)
    new = jax.tree_util.tree_map(lambda y, a, bb, c, d: y + (h / 6) * (a + 2 * bb + 2 * c + d),
                                 state, k1, k2, k3, k4)
    if layout.jumps:
        # h v'(t_{n+1}^-) from stage 4 (the step's graph and delays, the input's left
        # limit; O(h^4) from the exact one), into the next slot's third block: no query of
        # this step is left to read that slot, and the next step keeps it only where v'
        # may jump at t_{n+1}
        buf = buf.at[:, (n + 1) % L, 2 * p:].set(-h * (k4.chi @ K.T))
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
