"""A sufficient certificate for time-varying delays: the small-gain bound of Kao & Rantzer.

The exact certificate (:mod:`jaxsync.design.certificate`) is for *constant* delays. This
module certifies the same designed single-delay loop (docs/math.md section 6) when the delay
varies with time::

    continuous:  x'(t)  = A x(t) + B u(t - tau(t)),   u = -Kv x,   0 <= tau(t) <= tau_bar,
    discrete:    x(k+1) = A x(k) + B u(k - tau(k)),   u = -Kv x,   tau(k) in {0, ..., tau_bar},

i.e. x' = A x - K x(t - tau(t)) with the loop matrix K = B Kv of the constant-delay
certificate, and the delay acting where it sits in the protocol: on the p inputs v_i.

**Which loops.** The reduction of docs/math.md section 6 leaves one such loop per agent with
its own delay tau_i; it does not depend on the graph, so there is no Laplacian-eigenvalue
region to cover: the copy-error dynamics that carry the eigenvalues of the Laplacian
contain no delay (the delayed inputs B v_i(t - tau_i) enter the agent and its protocol copy
alike and cancel in their difference, whether tau_i is constant or not). The certificate
below therefore holds for every graph with a directed spanning tree, exactly as the
constant-delay one does. It says nothing about *switching* graphs, whose copy errors are a
switched system.

**Criterion (continuous time).** Write u(t - tau(t)) = u(t) + w(t), w = Delta u with the
operator Delta: u -> u(t - tau(t)) - u(t) of Kao & Rantzer (2007), "Stability analysis of
systems with uncertain time-varying delays", Automatica 43, 959-970. The nominal loop is
u = -T w with

    T(s) = Kv (s I - A + B Kv)^{-1} B          (p x p, the complementary sensitivity),

and A - B Kv must be Hurwitz. Two bounds on Delta are used, both as in Kao & Rantzer:

    (a) ||Delta u||_2 <= tau_bar ||u'||_2  for *every* measurable 0 <= tau(t) <= tau_bar,
        no bound on the rate (Delta composed with 1/s has L2 gain <= tau_bar). Proof:
        Delta u (t) = -int_{t-tau(t)}^t u', so by Cauchy-Schwarz
        |Delta u(t)|^2 <= tau_bar int_{t-tau_bar}^t |u'|^2, and integrating over t counts
        every instant tau_bar times.
    (b) ||Delta u||_2 <= k_d ||u||_2, k_d = 1 + 1/sqrt(1 - d), when |d tau/dt| <= d < 1
        (||u(t - tau(t))||_2 <= ||u||_2 / sqrt(1 - d) by the change of variables
        r = t - tau(t), dr/dt >= 1 - d).

With the weight W(s) = sqrt(theta) tau_bar s + sqrt(1 - theta) k_d, theta in [0, 1],
||W y||^2 = theta tau_bar^2 ||y'||^2 + (1 - theta) k_d^2 ||y||^2 for y(0) = 0, y in L2
(the cross term is y(inf)^2 = 0), so the conic combination of (a) and (b) gives
||Delta W^{-1}|| <= 1, and the small-gain theorem for the loop z = -W T Delta W^{-1} z
certifies (L2 stability, hence asymptotic stability of the delay loop) when

    (SG)  min over theta in [0, 1] of  || W_theta T ||_inf  <  1.

Without a rate bound only (a) holds: theta = 1 and (SG) reads

    (SG0) tau_bar * || s T(s) ||_inf < 1,  i.e.  tau_bar < 1 / sup_w ||j w T(j w)||_2

(the frequency-domain form "|T(j w)| < 1 / (tau_max w)" of Kao & Rantzer's criterion;
for a scalar loop x' = -k x(t - tau(t)) it gives tau_bar < 1 / k, against the exact
constant-delay margin pi / (2 k)). Its largest tau_bar is 1 / ||s T||_inf in closed form;
with a rate bound d the largest tau_bar is found by bisection on tau_bar, minimising
||W_theta T||_inf over theta (a convex function of theta: the sup over w of functions
affine in theta) for each.

**Discrete time** (the same argument with sums; it is not in Kao & Rantzer's paper, which
is continuous-time, and is proved here): Delta u (k) = u(k - tau(k)) - u(k) =
-sum_{j=k-tau(k)}^{k-1} (u(j+1) - u(j)), so by Cauchy-Schwarz ||Delta u||_2 <=
tau_bar ||u(. + 1) - u||_2 for every integer sequence tau(k) in {0..tau_bar}, and the loop
is certified when

    (SG0d) tau_bar * || (z - 1) T(z) ||_inf < 1,   T(z) = Kv (z I - A + B Kv)^{-1} B,

A - B Kv Schur, the norm over the unit circle. The largest certified integer tau_bar is the
largest integer below 1 / ||(z - 1) T||_inf. No rate-bounded version is offered in discrete
time (an integer delay that changes at all changes by at least one step).

**Numerics.** ||.||_inf is :func:`jaxsync.design.hinf.hinf_norm`: SLICOT's AB13DD
(slycot.ab13dd) with relative tolerance HINF_RTOL, whose answer (a gain attained, possibly
at a local peak only) is verified, and where it is exceeded refined, by the imaginary-axis
eigenvalues of the Hamiltonian (Boyd-Balakrishnan, Bruinsma-Steinbuch), so that the gain g
it returns is attained and ||.||_inf <= g (1 + VERIFY_RTOL), the discrete norm through
the bilinear map to continuous time. The certificate uses g enlarged by HINF_MARGIN >
VERIFY_RTOL (relative) as a strict upper bound: every reported tau_bar satisfies the strict
inequality with room to spare. A sufficient condition for time-varying delays also covers
constant ones, so the margins here never exceed the exact constant-delay margin; the
tests check it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..models.time import Time, check_time
from .hinf import HINF_RTOL, VERIFY_RTOL, hinf_norm, is_stable
from .minimize import bounded_scalar

__all__ = [
    "HINF_MARGIN",
    "HINF_RTOL",
    "RATE_BOUNDS",
    "TimeVaryingCertificate",
    "certify_time_varying",
    "derivative_gain",
    "hinf_norm",
    "small_gain_holds",
    "time_varying_margin",
]

#: the computed norm times (1 + HINF_MARGIN) is used as its upper bound (hinf.py verifies
#: ||G||_inf <= gain (1 + VERIFY_RTOL), so the bound is strict)
HINF_MARGIN = 1e-8
assert VERIFY_RTOL < HINF_MARGIN
#: the rate bounds |d tau / dt| <= d reported besides the unbounded case (continuous time)
RATE_BOUNDS = (0.1, 0.5, 0.9)
#: relative width to which the rate-bounded margins are bisected (the lower end is reported)
BISECTION_RTOL = 1e-9
#: a rate-bounded margin counts as larger than the unbounded one only when (SG) certifies
#: tau_bar = (1 + PROBE) times the unbounded margin; otherwise the unbounded one is reported
PROBE = 1e-6

_CRITERION = {
    Time.CONTINUOUS: "Kao-Rantzer small gain: tau_bar * ||s T(s)||_inf < 1 (any variation of "
                  "tau(t) in [0, tau_bar]); with |dtau/dt| <= d < 1: min over theta of "
                  "||(sqrt(theta) tau_bar s + sqrt(1 - theta) (1 + 1/sqrt(1 - d))) T(s)||_inf "
                  "< 1; T = Kv (s I - A + B Kv)^{-1} B",
    Time.DISCRETE: "discrete small gain (the Kao-Rantzer bound with sums): tau_bar * "
                "||(z - 1) T(z)||_inf < 1 (any integer variation of tau(k) in 0..tau_bar); "
                "T = Kv (z I - A + B Kv)^{-1} B",
}


def _mat(M, name: str) -> np.ndarray:
    M = np.atleast_2d(np.asarray(M, dtype=float))
    if M.ndim != 2 or not np.all(np.isfinite(M)):
        raise ValueError(f"{name} must be a finite 2-D matrix, got shape {M.shape}")
    return M


def _check(A, B, Kv, time):
    """(A, B, Kv) as float matrices of consistent shapes, and ``time`` as a Time."""
    time = check_time(time)
    A, B, Kv = _mat(A, "A"), _mat(B, "B"), _mat(Kv, "Kv")
    n = A.shape[0]
    if A.shape != (n, n) or B.shape[0] != n or Kv.shape != (B.shape[1], n):
        raise ValueError(f"inconsistent shapes A {A.shape}, B {B.shape}, Kv {Kv.shape}: "
                         f"need A n x n, B n x p, Kv p x n")
    return A, B, Kv, time


def _weighted(A, B, Kv, time: Time, a: float, b: float):
    """State space (Acl, B, C, D) of W T with W = a s + b (continuous) or a (z - 1) + b
    (discrete) and T = Kv (s I - Acl)^{-1} B, Acl = A - B Kv: s T = Kv Acl (sI - Acl)^{-1} B
    + Kv B, and (z - 1) T the same with Acl - I in place of Acl."""
    Acl = A - B @ Kv
    shift = 1.0 if time.discrete else 0.0
    C = a * (Kv @ (Acl - shift * np.eye(A.shape[0]))) + b * Kv
    D = a * (Kv @ B)
    return Acl, B, C, D


def derivative_gain(A, B, Kv, time: Time | str) -> tuple[float, float]:
    """(||s T||_inf, peak frequency) in continuous time, (||(z - 1) T||_inf, peak
    frequency) in discrete time, T = Kv (s I - A + B Kv)^{-1} B; (inf, nan) when A - B Kv
    is not Hurwitz (Schur). The gain of (SG0)/(SG0d) in the module docstring."""
    A, B, Kv, time = _check(A, B, Kv, time)
    if not is_stable(A - B @ Kv, time):
        return math.inf, math.nan
    return hinf_norm(*_weighted(A, B, Kv, time, 1.0, 0.0), time)


def _rate_gain(d: float) -> float:
    """k_d = 1 + 1/sqrt(1 - d): bound (b) on ||Delta|| for |dtau/dt| <= d < 1."""
    return 1.0 + 1.0 / math.sqrt(1.0 - d)


def _best_theta(A, B, Kv, tau_bar: float, d: float) -> tuple[float, float]:
    """(min over theta in [0, 1] of ||W_theta T||_inf, its theta), the norm an upper
    bound (times 1 + HINF_MARGIN). Convex in theta: bounded Brent plus the two ends."""
    k = _rate_gain(d)

    def f(theta):
        theta = min(max(theta, 0.0), 1.0)
        g, _ = hinf_norm(*_weighted(A, B, Kv, Time.CONTINUOUS, math.sqrt(theta) * tau_bar,
                                    math.sqrt(1.0 - theta) * k), Time.CONTINUOUS)
        return g * (1.0 + HINF_MARGIN)

    res = bounded_scalar(f, 0.0, 1.0, xatol=1e-10)
    cands = [(f(0.0), 0.0), (f(1.0), 1.0), (float(res.fun), float(res.x))]
    return min(cands)


def small_gain_holds(A, B, Kv, tau_bar, time: Time | str,
                     rate_bound: float | None = None) -> bool:
    """Whether the small-gain condition of the module docstring certifies every delay
    variation in [0, tau_bar] (with |dtau/dt| <= rate_bound < 1 when given; continuous
    time only) for x' = A x + B u(t - tau(t)), u = -Kv x."""
    A, B, Kv, time = _check(A, B, Kv, time)
    tau_bar = float(tau_bar)
    if tau_bar < 0 or not math.isfinite(tau_bar):
        raise ValueError(f"tau_bar must be finite and >= 0, got {tau_bar}")
    if not is_stable(A - B @ Kv, time):
        return False
    if tau_bar == 0.0:
        return True
    if rate_bound is None:
        g, _ = derivative_gain(A, B, Kv, time)
        return bool(tau_bar * g * (1.0 + HINF_MARGIN) < 1.0)
    _check_rate(rate_bound, time)
    return bool(_best_theta(A, B, Kv, tau_bar, float(rate_bound))[0] < 1.0)


def _check_rate(rate_bound, time: Time) -> None:
    if time.discrete:
        raise ValueError("a rate bound is only offered in continuous time")
    if not 0.0 <= float(rate_bound) < 1.0:
        raise ValueError(f"the rate bound d must satisfy 0 <= d < 1, got {rate_bound}")


def time_varying_margin(A, B, Kv, time: Time | str, rate_bound: float | None = None,
                        upper: float | None = None) -> float | int:
    """The largest tau_bar the small-gain condition certifies (module docstring) for
    x' = A x + B u(t - tau(t)), u = -Kv x (resp. the discrete loop).

    rate_bound None (no bound on the variation): continuous 1 / (||s T||_inf (1 +
    HINF_MARGIN)), the supremum of (SG0) made strict; discrete the largest integer tau_bar
    with tau_bar ||(z - 1) T||_inf (1 + HINF_MARGIN) < 1. rate_bound d in [0, 1)
    (continuous only): the unbounded margin (which (SG) with theta = 1 always certifies)
    when (SG) fails at (1 + PROBE) times it; else bisection on tau_bar between the two and
    ``upper`` (default twice that; doubled while (SG) still holds there), to the relative
    BISECTION_RTOL, reporting the lower (certified)
    end. 0 (0 steps: no delay certified) when A - B Kv is not Hurwitz (Schur); inf when
    the gain is 0 (the delay cannot act on the loop).
    """
    A, B, Kv, time = _check(A, B, Kv, time)
    g, _ = derivative_gain(A, B, Kv, time)
    return _MARGIN[time](A, B, Kv, g, rate_bound, upper)


def _margin_discrete(A, B, Kv, g: float, rate_bound, upper) -> int | float:
    """(SG0d): the largest integer tau_bar with tau_bar g (1 + HINF_MARGIN) < 1, g =
    ||(z - 1) T||_inf; 0 when g is not finite, inf when it is 0. ``upper`` is not used."""
    if not math.isfinite(g):
        return 0
    g_up = g * (1.0 + HINF_MARGIN)
    if g_up == 0.0:
        return math.inf
    if rate_bound is not None:
        _check_rate(rate_bound, Time.DISCRETE)
    m = math.floor(1.0 / g_up)
    return int(m - 1 if m * g_up >= 1.0 else m)


def _margin_continuous(A, B, Kv, g: float, rate_bound, upper) -> float:
    """(SG0) with no rate bound: 1 / (g (1 + HINF_MARGIN)), g = ||s T||_inf; with the rate
    bound d, (SG) bisected on tau_bar (see :func:`time_varying_margin`). 0.0 when g is not
    finite, inf when it is 0."""
    if not math.isfinite(g):
        return 0.0
    g_up = g * (1.0 + HINF_MARGIN)
    if g_up == 0.0:
        return math.inf
    base = 1.0 / g_up
    if rate_bound is None:
        return base
    _check_rate(rate_bound, Time.CONTINUOUS)
    d = float(rate_bound)
    # theta = 1 is (SG0): base is certified; where a slightly larger tau_bar is not, the
    # rate bound adds nothing (the peak of w |T| lies where bound (a) is the smaller one)
    lo = base
    if not _best_theta(A, B, Kv, base * (1.0 + PROBE), d)[0] < 1.0:
        return base
    hi = max(float(upper), base) if upper is not None else 2.0 * base
    while _best_theta(A, B, Kv, hi, d)[0] < 1.0:
        lo, hi = hi, 2.0 * hi
        if hi > 1e12 * base:
            return math.inf
    while hi - lo > BISECTION_RTOL * hi:
        mid = 0.5 * (lo + hi)
        if _best_theta(A, B, Kv, mid, d)[0] < 1.0:
            lo = mid
        else:
            hi = mid
    return lo


#: the largest certified tau_bar in each time domain, from the gain of (SG0) / (SG0d)
_MARGIN = {Time.CONTINUOUS: _margin_continuous, Time.DISCRETE: _margin_discrete}


@dataclass(frozen=True)
class TimeVaryingCertificate:
    """:func:`certify_time_varying`: the largest tau_bar the small-gain criterion certifies
    for time-varying delays (module docstring).

    margin: the headline, with no bound on the rate of variation (``rate_bound`` None):
        seconds (continuous) or whole steps (discrete); None when not available
        (``reason`` says why).
    rate_bound: the bound on |dtau/dt| that ``margin`` assumes: always None (none).
    margins: (rate bound d or None, margin) for each rate bound reported.
    gain: ||s T||_inf (continuous) or ||(z - 1) T||_inf (discrete); peak_frequency where.
    covers_tau_bar: whether ``margin`` reaches the design's tau_bar (every variation in
        [0, tau_bar] certified), None when not available.
    """

    time: Time
    margin: float | int | None
    rate_bound: float | None
    margins: tuple[tuple[float | None, float | int], ...]
    gain: float
    peak_frequency: float
    criterion: str
    tau_bar: float | int
    covers_tau_bar: bool | None
    reason: str | None = None

    def to_json(self) -> dict:
        """The ``jaxsync design --json`` keys: ``time_varying_margin`` (null when not
        available, with ``time_varying_reason``), ``time_varying_rate_bound`` (the bound on
        |dtau/dt| the margin assumes; null: none, any variation), the rate-bounded ones in
        ``time_varying_margins``, and the criterion."""
        def num(x):
            if x is None:
                return None
            if isinstance(x, (int, np.integer)) and not isinstance(x, bool):
                return int(x)
            return float(x) if math.isfinite(float(x)) else None

        return {
            "time_varying_margin": num(self.margin),
            "time_varying_rate_bound": self.rate_bound,
            "time_varying_margins": [{"rate_bound": d, "margin": num(m)}
                                     for d, m in self.margins],
            "time_varying_covers_tau_bar": self.covers_tau_bar,
            "time_varying_gain": num(self.gain),
            "time_varying_criterion": self.criterion,
            "time_varying_reason": self.reason,
        }

    def report_lines(self) -> list[str]:
        """The lines ``jaxsync design`` prints."""
        time = check_time(self.time)
        unit = " steps" if time.discrete else ""
        if self.margin is None:
            return [f"  time-varying delays: not available ({self.reason})"]
        cover = ("covers" if self.covers_tau_bar else "does NOT cover") + \
            f" tau_bar = {self.tau_bar}"
        if time.discrete:
            what, tau, rate = "small gain, Kao-Rantzer's bound with sums", "tau(k)", \
                "its steps"
        else:
            what, tau, rate = "Kao-Rantzer small gain", "tau(t)", "|dtau/dt|"
        lines = [f"  time-varying delays (sufficient, {what}): certified for every variation "
                 f"of {tau} in [0, {_fmt(self.margin)}{unit}] with no bound on {rate} "
                 f"({cover})"]
        rated = [(d, m) for d, m in self.margins if d is not None]
        if rated:
            lines.append("    with |dtau/dt| <= d: " + ", ".join(
                f"d = {d:g}: {_fmt(m)}" for d, m in rated))
        return lines


def _fmt(x) -> str:
    return "inf" if not math.isfinite(float(x)) else f"{x:.6g}"


def certify_time_varying(A, B, Kv, time: Time | str, tau_bar, delay_margin=None,
                         rate_bounds=RATE_BOUNDS) -> TimeVaryingCertificate:
    """The time-varying-delay certificate of the designed loop x' = A x + B u(t - tau(t)),
    u = -Kv x (module docstring): the largest certified tau_bar with no rate bound, and
    (continuous time) with each bound in ``rate_bounds``. ``delay_margin``, the exact
    constant-delay margin, bounds the bisections (a time-varying certificate covers
    constant delays, so it cannot exceed it)."""
    A, B, Kv, time = _check(A, B, Kv, time)
    g, w = derivative_gain(A, B, Kv, time)
    crit = _CRITERION[time]
    if not math.isfinite(g):
        what = "Schur" if time.discrete else "Hurwitz"
        return TimeVaryingCertificate(time, None, None, (), g, w, crit, tau_bar, None,
                                      reason=f"A - B Kv is not {what}: no delay is certified")
    m0 = time_varying_margin(A, B, Kv, time)
    margins: list[tuple[float | None, float | int]] = [(None, m0)]
    if time.continuous:
        upper = None
        if delay_margin is not None and math.isfinite(float(delay_margin)):
            upper = float(delay_margin)
        for d in rate_bounds:
            margins.append((float(d), time_varying_margin(A, B, Kv, time, rate_bound=d,
                                                           upper=upper)))
    covers = bool(float(m0) >= float(tau_bar))
    return TimeVaryingCertificate(time, m0, None, tuple(margins), g, w, crit, tau_bar, covers)
