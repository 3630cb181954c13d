"""Collaborative protocol gains and the automatic choice of (rho, eps) (docs/math.md
section 5).

Continuous time (paper ``pscp-con``):  v_i = -rho B^T P_eps chi_i with

    A^T P + P A - P B B^T P + eps I = 0                                  (``arespecial-con``)

Discrete time (paper ``pscp3``):  v_i = -rho K_eps chi_i, K_eps = (I + B^T P B)^{-1} B^T P A,

    A^T P A - P - A^T P B (I + B^T P B)^{-1} B^T P A + eps I = 0         (``arespecial-dis``)

F is any observer gain with A - F C Hurwitz (Schur).  In this module the protocol gain
K = Kv is the p x n matrix with v = -K chi (rho included), and the single-delay loop that
decides synchronization (docs/math.md section 6) has loop matrix Kloop = B K:

    x' = A x - B K x(t - tau)       resp.   x(t+1) = A x(t) - B K x(t - tau).

:func:`design_protocol` computes everything, certifies it with
:func:`jaxsync.design.certificate.certify`, and, unless the user fixes them, picks (rho, eps)
with the fastest certified worst-case decay rate.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from typing import Callable, NamedTuple

import numpy as np

# scipy.linalg and slycot are imported inside the functions that use them, so that a cached
# design (jaxsync simulate, study) loads without them

from ..errors import DesignError, NumericalWarning
from ..models.time import Time, check_time
from .certificate import (
    Certificate,
    certify,
    decay_rate_discrete,
    delay_margin_continuous,
    margin_clears,
    omega_max,
)
from .certificate.continuous import _DelayLoop, _worst_case_continuous
from .care import solve_care
from .dense import cond, eigvals, norm2, solve
from .minimize import bounded_scalar, nelder_mead
from .stability import is_stable

__all__ = [
    "ProtocolDesign",
    "design_protocol",
    "feedback_gain",
    "loop_matrix",
    "low_gain_riccati",
    "observer_gain",
]

# Riccati acceptance thresholds (see low_gain_riccati).
_RESIDUAL_FAIL = 1e-8      # relative residual above which the solve counts as failed
_EPS_RESOLUTION = 1e-4     # ||residual|| / eps above which eps is not resolved: warn
_COND_WARN = 1e12          # cond(P) above which we warn

# Automatic search ranges (log-uniform). The lower end of eps is the smallest eps the
# Riccati solve still resolves (:func:`eps_floor`), at least _EPS_RANGE[0].
_RHO_RANGE = (1e-3, 1e3)
_EPS_RANGE = (1e-16, 1e2)
_RHO_GRID = np.geomspace(0.05, 50.0, 9)
_EPS_GRID = np.geomspace(1e-7, 10.0, 10)


def _mat(M, name: str) -> np.ndarray:
    M = np.asarray(M, dtype=float)
    if M.ndim != 2:
        raise ValueError(f"{name} must be a 2-D matrix, got shape {M.shape}")
    return M


def _one_line(exc) -> str:
    return " ".join(str(exc).split())


# ---------------------------------------------------------------------------------------
# gains
# ---------------------------------------------------------------------------------------


def _care_residual(A, B, P, eps):
    """(||residual||, its scale) of ``arespecial-con`` at P."""
    n = A.shape[0]
    R = A.T @ P + P @ A - P @ B @ B.T @ P + eps * np.eye(n)
    scale = 2.0 * norm2(A) * norm2(P) + norm2(P @ B) ** 2
    return norm2(R), float(scale + eps)


def _dare_residual(A, B, P, eps):
    """(||residual||, its scale) of ``arespecial-dis`` at P."""
    n = A.shape[0]
    S = np.eye(B.shape[1]) + B.T @ P @ B
    R = A.T @ P @ A - P - A.T @ P @ B @ solve(S, B.T @ P @ A) + eps * np.eye(n)
    scale = (norm2(A) ** 2 + 1.0) * norm2(P)
    return norm2(R), float(scale + eps)


def _solve_care(A, B, Q, R):
    """:func:`solve_care`, looked up when called (tests/test_blas.py watches it)."""
    return solve_care(A, B, Q, R)


def _solve_dare(A, B, Q, R):
    import scipy.linalg as sla
    return sla.solve_discrete_are(A, B, Q, R)


def _care_gain(A, B, P):
    """B^T P: the continuous protocol gain (``pscp-con``) without rho."""
    return B.T @ P


def _dare_gain(A, B, P):
    """K_eps = (I + B^T P B)^{-1} B^T P A: the discrete protocol gain (``pscp3``) without
    rho."""
    S = np.eye(B.shape[1]) + B.T @ P @ B
    return solve(S, B.T @ P @ A)


def _care_observer(A, C):
    """F = P C^T with A P + P A^T - P C^T C P + I = 0."""
    import scipy.linalg as sla
    n, p = A.shape[0], C.shape[0]
    P = sla.solve_continuous_are(A.T, C.T, np.eye(n), np.eye(p))
    return P @ C.T


def _dare_observer(A, C):
    """F = A P C^T (I + C P C^T)^{-1} with A P A^T - P - A P C^T (I + C P C^T)^{-1} C P A^T
    + I = 0."""
    import scipy.linalg as sla
    n, p = A.shape[0], C.shape[0]
    P = sla.solve_discrete_are(A.T, C.T, np.eye(n), np.eye(p))
    return A @ P @ C.T @ np.linalg.inv(np.eye(p) + C @ P @ C.T)


class _Riccati(NamedTuple):
    """What differs between the time domains in the gains: the low-gain Riccati solve
    (A, B, Q, R) -> P, its residual (A, B, P, eps) -> (||residual||, scale), the protocol
    gain without rho (A, B, P) -> Kv / rho, the observer gain (A, C) -> F, and the name of
    the stable matrices."""

    solve: Callable
    residual: Callable
    gain: Callable
    observer: Callable
    stable: str


_RICCATI = {
    Time.CONTINUOUS: _Riccati(_solve_care, _care_residual, _care_gain, _care_observer,
                              "Hurwitz"),
    Time.DISCRETE: _Riccati(_solve_dare, _dare_residual, _dare_gain, _dare_observer, "Schur"),
}


def low_gain_riccati(A, B, eps: float, time: Time | str) -> np.ndarray:
    """Low-gain Riccati solution P_eps > 0 (docs/math.md section 5).

    continuous (``arespecial-con``):  A^T P + P A - P B B^T P + eps I = 0,
    discrete   (``arespecial-dis``):  A^T P A - P - A^T P B (I + B^T P B)^{-1} B^T P A
                                      + eps I = 0,

    solved with Q = eps I, R = I by :func:`jaxsync.design.care.solve_care` (SciPy's
    solve_continuous_are step by step, without its argument checks) / by
    scipy.linalg.solve_discrete_are.
    The result is symmetrised and checked: positive definite and relative residual
    ||residual|| / (||A||-scaled ||P|| + eps) <= 1e-8, else :class:`DesignError`.  A
    :class:`NumericalWarning` is emitted when eps is so small that the solve no longer
    resolves it (||residual|| > 1e-4 eps) or cond(P) > 1e12.
    """
    riccati = _RICCATI[check_time(time)]
    A = _mat(A, "A")
    B = _mat(B, "B")
    eps = float(eps)
    if not eps > 0.0 or not math.isfinite(eps):
        raise DesignError(f"eps must be a positive finite number, got eps = {eps!r}")
    n, m = A.shape[0], B.shape[1]
    if A.shape != (n, n) or B.shape[0] != n or m == 0:
        raise DesignError(f"inconsistent shapes A {A.shape}, B {B.shape}: A must be square "
                          "with as many rows as B, and B needs at least one column")
    if not (np.all(np.isfinite(A)) and np.all(np.isfinite(B))):
        raise DesignError("A and B must be finite (NaN or inf entries)")
    try:
        P = riccati.solve(A, B, eps * np.eye(n), np.eye(m))
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise DesignError(
            f"the low-gain Riccati equation for eps = {eps:.3g} could not be solved "
            f"({_one_line(exc)}); "
            "check that (A, B) is stabilizable and try a larger eps") from None
    P = 0.5 * (P + P.T)
    if not np.all(np.isfinite(P)):
        raise DesignError(f"the low-gain Riccati solution for eps = {eps:.3g} is not finite; "
                          "try a larger eps")
    res, scale = riccati.residual(A, B, P, eps)
    rel = res / scale
    if rel > _RESIDUAL_FAIL:
        raise DesignError(
            f"the low-gain Riccati solve for eps = {eps:.3g} failed: relative residual "
            f"{rel:.2e} > {_RESIDUAL_FAIL:.0e}; try a larger eps")
    lam_min = float(np.linalg.eigvalsh(P)[0])
    if not lam_min > 0.0:
        raise DesignError(
            f"the low-gain Riccati solution for eps = {eps:.3g} is not positive definite "
            f"(smallest eigenvalue {lam_min:.2e}, residual {rel:.2e}); try a larger eps")
    kappa = cond(P)
    if res > _EPS_RESOLUTION * eps or kappa > _COND_WARN:
        warnings.warn(
            f"eps = {eps:.3g} is so small that the Riccati solve is ill-conditioned: residual "
            f"{res:.2e} is {res / eps:.1%} of eps and cond(P) = {kappa:.2e}; the gain does "
            "not "
            "really correspond to this eps, use a larger eps", NumericalWarning, stacklevel=2)
    return P


def feedback_gain(A, B, P, rho: float, time: Time | str) -> np.ndarray:
    """Protocol gain Kv (p x n) with v = -Kv chi (docs/math.md section 5).

    continuous (``pscp-con``):  Kv = rho B^T P;
    discrete   (``pscp3``):     Kv = rho K_eps = rho (I + B^T P B)^{-1} B^T P A.
    """
    riccati = _RICCATI[check_time(time)]
    A, B, P = _mat(A, "A"), _mat(B, "B"), _mat(P, "P")
    return float(rho) * riccati.gain(A, B, P)


def loop_matrix(B, Kv) -> np.ndarray:
    """Loop matrix Kloop = B Kv (n x n) of x' = A x - Kloop x(t - tau) (docs/math.md
    section 6)."""
    return _mat(B, "B") @ _mat(Kv, "Kv")


def observer_gain(A, C, time: Time | str, F=None) -> np.ndarray:
    """Observer gain F (n x p) with A - F C Hurwitz (continuous) or Schur (discrete).

    Default design by the dual Riccati equation with Q = I, R = I:
      continuous:  A P + P A^T - P C^T C P + I = 0,  F = P C^T;
      discrete:    A P A^T - P - A P C^T (I + C P C^T)^{-1} C P A^T + I = 0,
                   F = A P C^T (I + C P C^T)^{-1}.
    A user-given F is only checked.  Raises :class:`DesignError` (naming eig(A - F C)) when
    A - F C is not stable.
    """
    time = check_time(time)
    riccati = _RICCATI[time]
    A, C = _mat(A, "A"), _mat(C, "C")
    n, p = A.shape[0], C.shape[0]
    if F is None:
        try:
            F = riccati.observer(A, C)
        except (np.linalg.LinAlgError, ValueError) as exc:
            raise DesignError(f"no observer gain: the dual Riccati equation failed "
                              f"({_one_line(exc)}); "
                              "check that (C, A) is detectable") from None
        given = False
    else:
        F = np.asarray(F, dtype=float).reshape(n, p)
        given = True
    lam = eigvals(A - F @ C)
    if not is_stable(A - F @ C, time):
        what = riccati.stable
        src = "the given F" if given else "the designed F"
        raise DesignError(
            f"A - F C is not {what} for {src}: eig(A - F C) = "
            f"{np.array2string(lam, precision=4, separator=', ', max_line_width=10**6)}; "
            f"choose F with A - F C {what}")
    return F


# ---------------------------------------------------------------------------------------
# design
# ---------------------------------------------------------------------------------------


def _json_float(x):
    """Finite float (ints stay ints, e.g. discrete margins); inf/nan become None (null)."""
    if isinstance(x, (int, np.integer)) and not isinstance(x, bool):
        return int(x)
    x = float(x)
    return x if math.isfinite(x) else None


@dataclass(frozen=True, eq=False)
class ProtocolDesign:
    """A collaborative protocol (docs/math.md section 5) with its delay certificate
    (section 6).

    K is p x n with v = -K chi (rho included: K = rho B^T P continuous, rho K_eps discrete).
    delay_margin: continuous exact margin (``inf`` when delay-independent); discrete integer
    margin (a lower bound when ``margin_is_lower_bound``).  decay_rate: worst case over the
    admissible delays (continuous rightmost real part, discrete spectral radius).
    auto: True if rho and/or eps was chosen automatically.
    """

    time: Time
    rho: float
    eps: float
    F: np.ndarray
    P: np.ndarray
    K: np.ndarray
    delay_margin: float | int
    decay_rate: float
    tau_bar: float | int
    omega_max: float
    certified: bool
    reasons: tuple[str, ...]
    auto: bool
    margin_is_lower_bound: bool = False
    rate_tolerance: float = 0.0
    search_note: str = ""
    certificate: Certificate | None = field(default=None, repr=False, compare=False)

    def to_json(self) -> dict:
        """JSON-safe dict.  Matrices become nested lists of floats.  An infinite delay
        margin (delay-independent stability) is written as ``null`` with
        ``delay_margin_infinite: true``; every other float is finite."""
        margin = _json_float(self.delay_margin)
        return {
            "time": self.time,
            "rho": float(self.rho),
            "eps": float(self.eps),
            "F": np.asarray(self.F, dtype=float).tolist(),
            "K": np.asarray(self.K, dtype=float).tolist(),
            "P": np.asarray(self.P, dtype=float).tolist(),
            "delay_margin": margin,
            "delay_margin_infinite": margin is None,
            "delay_margin_is_lower_bound": bool(self.margin_is_lower_bound),
            "decay_rate": _json_float(self.decay_rate),
            "tau_bar": self.tau_bar if isinstance(self.tau_bar, int) else float(self.tau_bar),
            "omega_max": float(self.omega_max),
            "certified": bool(self.certified),
            "rate_tolerance": float(self.rate_tolerance),
            "search_note": self.search_note or None,
            "reasons": list(self.reasons),
            "auto": bool(self.auto),
        }


def _gains(A, B, rho, eps, time):
    P = low_gain_riccati(A, B, eps, time)
    Kv = feedback_gain(A, B, P, rho, time)
    return P, Kv


class _SearchObjective:
    """phi(log rho, log eps): coarse worst-case rate (smaller is better), penalised when the
    exact margin does not clear tau_bar, and inf when the Riccati solve fails or warns.

    continuous: exact margin (Chen-Gu-Nett) first; if it clears tau_bar, the worst
    rightmost real part on 9 delays in [0, tau_bar]; else 1 + (tau_bar - margin), which
    is at least 1 - 1e-6 tau_bar (margin_clears' resolution).
    discrete: max spectral radius over the delays 0..16 and 17 evenly spaced ones up to
    tau_bar (all of 0..tau_bar when tau_bar <= 32), to a relative 1e-4.

    The Riccati solution depends on eps alone, so it is solved once per eps (the grid's
    rows share it). :meth:`at_least` lets the grid skip what cannot win (continuous).
    """

    def __init__(self, A, B, time, tau_bar, progress=None):
        time = check_time(time)
        self.A, self.B, self.time, self.tau_bar = A, B, time, tau_bar
        self.progress = progress
        self.values: dict = {}          # exact phi by (log rho, log eps)
        self._riccati: dict = {}        # P by eps (None: failed or warned)
        self._loops: dict = {}          # the collocation loop (A, -B Kv) by (rho, eps)
        self.search_taus = None
        if time.discrete:
            T = int(tau_bar)
            self.search_taus = sorted(set(range(min(T, 16) + 1))
                                      | {int(round(v)) for v in np.linspace(0, T, 17)})

    @staticmethod
    def _key(lr, le):
        return (round(float(lr), 12), round(float(le), 12))

    def _loop_matrix(self, lr, le):
        """B Kv at (rho, eps) = exp(lr, le), or None when the Riccati solve fails or warns
        (ill-conditioned): then not a candidate."""
        rho, eps = math.exp(lr), math.exp(le)
        if eps not in self._riccati:
            try:
                with warnings.catch_warnings(record=True) as caught:
                    warnings.simplefilter("always")
                    P = low_gain_riccati(self.A, self.B, eps, self.time)
            except DesignError:
                caught = [None]
            self._riccati[eps] = None if caught else P
        P = self._riccati[eps]
        if P is None:
            return None
        return self.B @ feedback_gain(self.A, self.B, P, rho, self.time)

    def _loop(self, lr, le, Kl):
        key = self._key(lr, le)
        if key not in self._loops:
            self._loops[key] = _DelayLoop(self.A, -Kl)
        return self._loops[key]

    def __call__(self, lr, le) -> float:
        key = self._key(lr, le)
        if key in self.values:
            return self.values[key]
        if self.progress is not None and len(self.values) % 10 == 0:
            self.progress(f"design: (rho, eps) search, {len(self.values)} candidates "
                          "evaluated")
        Kl = self._loop_matrix(lr, le)
        val = math.inf if Kl is None else self._VALUE[self.time](self, lr, le, Kl)
        self.values[key] = float(val)
        return float(val)

    def _value_continuous(self, lr, le, Kl) -> float:
        margin = delay_margin_continuous(self.A, Kl)
        if margin_clears(margin, self.tau_bar):
            val, _ = _worst_case_continuous(self.A, Kl, self.tau_bar, n_grid=9,
                                            refine=False, loop=self._loop(lr, le, Kl))
            return val
        # infeasible: >= 1, larger the further the margin is from tau_bar
        return 1.0 + (self.tau_bar - margin)

    def _value_discrete(self, lr, le, Kl) -> float:
        # < 1 iff those delays are stable; the exact certificate checks all of them
        return decay_rate_discrete(self.A, Kl, int(self.tau_bar), taus=self.search_taus,
                                   rtol=1e-4)

    #: phi at a candidate with loop matrix Kl, in each time domain
    _VALUE = {Time.CONTINUOUS: _value_continuous, Time.DISCRETE: _value_discrete}

    def at_least(self, lr, le, best: float, strict: bool = False) -> float:
        """phi(lr, le), or, when the point cannot beat ``best``, a value >= best (> best
        with ``strict``) that shows phi(lr, le) >= best (> best). Continuous time, once
        some candidate is feasible (best < 0.5; infeasible values are above 0.5 for any
        tau_bar below 5e5): the rates at tau = 0 and at tau_bar are two of the nine the
        value is the maximum of, so either one at or above best settles it without the
        margin and the other seven delays."""
        key = self._key(lr, le)
        if key in self.values or not self.time.continuous or not best < 0.5:
            return self(lr, le)
        Kl = self._loop_matrix(lr, le)
        if Kl is None:
            return self(lr, le)
        loop = self._loop(lr, le, Kl)
        for tau in (0.0, float(self.tau_bar)):
            with np.errstate(all="ignore"):    # a candidate far from stable may overflow
                bound = loop.rightmost(tau).real
            if bound > best or (bound == best and not strict):
                return bound
        return self(lr, le)


def eps_floor(A, B, time: Time | str) -> float:
    """The smallest eps, in steps of a third of a decade from 1e-8 down to 1e-16, at which
    :func:`low_gain_riccati` still resolves eps (no failure and no ill-conditioning
    warning); 1e-8 if it already fails there. Below it the gain no longer corresponds to
    its eps, so the automatic search does not go there."""
    floor = 1e-8
    for k in range(1, 25):
        e = 10.0 ** (-8.0 - k / 3.0)
        try:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                low_gain_riccati(A, B, e, time)
        except DesignError:
            break
        if caught:
            break
        floor = e
    return max(floor, _EPS_RANGE[0])


def _choose(A, B, time, tau_bar, rho, eps, progress=None):
    """Fastest worst-case decay: coarse log grid over the free parameter(s), then local
    refinement (Nelder-Mead in (log rho, log eps), or bounded Brent in one variable), in the
    box rho in _RHO_RANGE, eps in [eps_floor, _EPS_RANGE[1]]. Returns (rho, eps, note): the
    note says when the optimum lies on the box's edge (empty when it is interior)."""
    phi = _SearchObjective(A, B, time, tau_bar, progress)
    lr_grid = [math.log(rho)] if rho is not None else list(np.log(_RHO_GRID))
    le_grid = [math.log(eps)] if eps is not None else list(np.log(_EPS_GRID))
    # the grid, in order: a point that cannot beat the best so far keeps a lower bound
    # (>= that best), which leaves the first smallest value where it is
    vals = np.empty((len(lr_grid), len(le_grid)))
    best = math.inf
    for i, a in enumerate(lr_grid):
        for j, b in enumerate(le_grid):
            vals[i, j] = phi.at_least(a, b, best)
            best = min(best, vals[i, j])
    i, j = np.unravel_index(int(np.argmin(vals)), vals.shape)
    lr0, le0 = lr_grid[i], le_grid[j]
    e_lo = eps_floor(A, B, time) if eps is None else _EPS_RANGE[0]
    lr_b = (math.log(_RHO_RANGE[0]), math.log(_RHO_RANGE[1]))
    le_b = (math.log(e_lo), math.log(_EPS_RANGE[1]))

    def neighbours(grid, k, bounds):
        lo = grid[k - 1] if k > 0 else bounds[0]
        hi = grid[k + 1] if k < len(grid) - 1 else bounds[1]
        return lo, hi

    if rho is None and eps is None:
        dr = lr_grid[1] - lr_grid[0]
        de = le_grid[1] - le_grid[0]
        simplex = np.array([[lr0, le0], [lr0 + 0.5 * dr, le0], [lr0, le0 + 0.5 * de]])
        res = nelder_mead(lambda x: phi(x[0], x[1]), np.array([lr0, le0]), [lr_b, le_b],
                          initial_simplex=simplex, xatol=1e-3, fatol=1e-5, maxfev=120,
                          above=lambda x, t: phi.at_least(x[0], x[1], t, strict=True))
        if res.fun < vals[i, j]:
            lr0, le0 = float(res.x[0]), float(res.x[1])
    elif rho is None:
        lo, hi = neighbours(lr_grid, i, lr_b)
        res = bounded_scalar(lambda a: phi(a, le0), lo, hi, xatol=1e-3)
        if res.fun < vals[i, j]:
            lr0 = float(res.x)
    elif eps is None:
        lo, hi = neighbours(le_grid, j, le_b)
        res = bounded_scalar(lambda b: phi(lr0, b), lo, hi, xatol=1e-3)
        if res.fun < vals[i, j]:
            le0 = float(res.x)
    notes = []
    edge = 0.05      # within 5 % (in log) of an end of the box
    if eps is None and le0 <= le_b[0] + edge:
        notes.append(f"eps is at the smallest value the Riccati solve resolves ({e_lo:.3g}): "
                     "smaller eps would not be resolved")
    if eps is None and le0 >= le_b[1] - edge:
        notes.append(f"eps is at the search's upper end {_EPS_RANGE[1]:g}")
    if rho is None and (lr0 <= lr_b[0] + edge or lr0 >= lr_b[1] - edge):
        notes.append(f"rho is at an end of the search range [{_RHO_RANGE[0]:g}, "
                     f"{_RHO_RANGE[1]:g}]")
    note = ("the optimum lies on the search box's edge: " + "; ".join(notes)) if notes else ""
    return ((rho if rho is not None else math.exp(lr0)),
            (eps if eps is not None else math.exp(le0)), note)


def _searched(A, B, time, rho, eps) -> str:
    """What :func:`_choose` searched, in words: the box of the free parameters (rho in
    _RHO_RANGE, eps from :func:`eps_floor` to _EPS_RANGE[1]) and the given values."""
    parts = [f"rho = {float(rho):.4g} (given)" if rho is not None
             else f"rho in [{_RHO_RANGE[0]:g}, {_RHO_RANGE[1]:g}]",
             f"eps = {float(eps):.4g} (given)" if eps is not None
             else f"eps in [{eps_floor(A, B, time):.3g}, {_EPS_RANGE[1]:g}]"]
    return " and ".join(parts)


#: The discrete certificate tests every delay up to tau_bar + 200 by the argument principle
#: at about 8 (n + p tau) samples of an (n+1) x (n+1)-term polynomial each (p = rank B K):
#: work about 4 p (n + 1)^2 (tau_bar + 200)^2, more where roots lie near the unit circle.
#: Above this many sample terms the request is refused up front.
_DISCRETE_WORK_LIMIT = 3e8


def _check_discrete_cost(A, B, tau_bar: int) -> None:
    n, p = A.shape[0], B.shape[1]
    work = lambda t: 4.0 * p * (n + 1) ** 2 * (t + 200) ** 2  # noqa: E731
    if work(tau_bar) > _DISCRETE_WORK_LIMIT:
        t_max = int(math.sqrt(_DISCRETE_WORK_LIMIT / (4.0 * p * (n + 1) ** 2)) - 200)
        raise DesignError(
            f"discrete tau_bar = {tau_bar} steps is too long to certify here: the certificate "
            f"tests every delay up to {tau_bar + 200}, work that grows like tau_bar^2 "
            f"(about {work(tau_bar) / _DISCRETE_WORK_LIMIT:.1f} times the limit of a few "
            f"minutes); use tau_bar <= {t_max} for this target, or a coarser time step")


def design_protocol(A, B, C, time: Time | str, tau_bar, rho=None, eps=None, F=None,
                    progress=None) -> ProtocolDesign:
    """Design and certify the collaborative protocol for the target (C, A, B).

    1. Refuse (DesignError) tau_bar < 0, a non-integer discrete tau_bar, a target with
       eigenvalues outside the closed left half plane (closed unit disc), and
       tau_bar * omega_max >= pi / 2 (paper's condition with ``omega-max``/``omega-max-d``).
    2. F: the given one checked, else the dual-Riccati observer gain (``observer_gain``).
    3. (rho, eps): given values are respected; free ones are chosen to minimise the
       worst-case decay rate over all delays in [0, tau_bar] (continuous: rightmost real
       part; discrete: spectral radius of the lifted matrix) subject to the exact delay
       margin clearing tau_bar.  Search: 9 x 10 log grid rho in [0.05, 50], eps in
       [1e-7, 10], then Nelder-Mead in (log rho, log eps) (Brent when one is fixed), all
       within rho in [1e-3, 1e3], eps from the smallest value the Riccati solve resolves
       (:func:`eps_floor`) to 1e2.  (For large tau_bar the optimum drifts to eps -> 0,
       rho -> inf along rho sqrt(eps) ~ const with an almost constant rate: it then lies
       on the box's edge, which ``search_note`` says.)
    4. Certify with :func:`jaxsync.design.certificate.certify` at full resolution.  An
       automatic choice that cannot be certified raises DesignError; user-given values that
       fail the certificate give certified=False, the reasons, and a UserWarning.
    ``progress``, if given, is called with a one-line status now and then (a long discrete
    tau_bar has every delay up to tau_bar + 200 to test).
    """
    time = check_time(time)
    A, B, C = _mat(A, "A"), _mat(B, "B"), _mat(C, "C")
    n = A.shape[0]
    if A.shape != (n, n) or B.shape[0] != n or C.shape[1] != n:
        raise DesignError(f"inconsistent target shapes A {A.shape}, B {B.shape}, C {C.shape}")
    tb = float(tau_bar)
    if not math.isfinite(tb) or tb < 0:
        raise DesignError(f"tau_bar must be a finite number >= 0, got tau_bar = {tau_bar!r}")
    if time.discrete:
        if tb != int(tb):
            raise DesignError(f"discrete-time tau_bar counts steps and must be an integer, "
                              f"got tau_bar = {tau_bar!r}")
        tb = int(tb)
    lam = eigvals(A)
    scale = max(1.0, norm2(A))
    if time.continuous and np.max(lam.real) > 1e-6 * scale:
        raise DesignError("the target A has eigenvalues in the open right half plane "
                          f"(max Re = {np.max(lam.real):.3g}); the low-gain protocol needs "
                          "eig(A) in the closed left half plane")
    if time.discrete and np.max(np.abs(lam)) > 1.0 + 1e-6 * scale:
        raise DesignError("the target A has eigenvalues outside the closed unit disc "
                          f"(max |lambda| = {np.max(np.abs(lam)):.3g}); the low-gain protocol "
                          "needs eig(A) in the closed unit disc")
    om = omega_max(A, time)
    if om > 0.0 and tb * om >= math.pi / 2:
        bound = math.pi / (2.0 * om)
        if time.continuous:
            adm = f"admissible: tau_bar < pi/(2 omega_max) = {bound:.6g} (exclusive)"
        else:
            adm = (f"admissible: tau_bar < pi/(2 omega_max) = {bound:.6g}, i.e. integer "
                   f"tau_bar <= {math.ceil(bound) - 1}")
        raise DesignError(f"tau_bar = {tb:g} is too large for this target: tau_bar * "
                          f"omega_max = {tb * om:.6g} >= pi/2 with omega_max = {om:.6g}; "
                          f"{adm}")
    if time.discrete:
        _check_discrete_cost(A, B, tb)
    for name, val in (("rho", rho), ("eps", eps)):
        if val is not None and not (float(val) > 0 and math.isfinite(float(val))):
            raise DesignError(f"{name} must be a positive finite number, got {name} = {val!r}")

    F = observer_gain(A, C, time, F)
    auto = rho is None or eps is None
    if auto:
        rho_c, eps_c, note = _choose(A, B, time, tb, None if rho is None else float(rho),
                                     None if eps is None else float(eps), progress)
    else:
        rho_c, eps_c, note = float(rho), float(eps), ""
    P, Kv = _gains(A, B, rho_c, eps_c, time)
    cert = certify(A, B @ Kv, tb, time, progress=progress)
    if not cert.certified:
        why = "; ".join(cert.reasons)
        if auto:
            raise DesignError(
                f"no certified (rho, eps) found for tau_bar = {tb:g}: searched "
                f"{_searched(A, B, time, rho, eps)}; the search's last candidate, rho = "
                f"{rho_c:.4g}, eps = {eps_c:.4g}, is not certified ({why}); try a smaller "
                "tau_bar or give rho and eps")
        warnings.warn(f"the protocol with rho = {rho_c:.4g}, eps = {eps_c:.4g} is NOT "
                      f"certified for delays up to tau_bar = {tb:g}: {why}", UserWarning,
                      stacklevel=2)
    return ProtocolDesign(
        time=time, rho=rho_c, eps=eps_c, F=F, P=P, K=Kv,
        delay_margin=cert.delay_margin, decay_rate=cert.decay_rate, tau_bar=cert.tau_bar,
        omega_max=om, certified=cert.certified, reasons=cert.reasons, auto=auto,
        margin_is_lower_bound=cert.margin_is_lower_bound, rate_tolerance=cert.rate_tolerance,
        search_note=note, certificate=cert)
