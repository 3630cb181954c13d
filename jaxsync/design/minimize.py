"""The two derivative-free minimisers of the design: bounded Nelder-Mead and bounded Brent.

Both are SciPy's algorithms (``scipy.optimize.minimize(method="Nelder-Mead", bounds=...)``
and ``scipy.optimize.minimize_scalar(method="bounded")``, SciPy 1.17, BSD licence),
operation for operation, so they visit the same points and return the same bits
(tests/test_minimize.py compares them with SciPy's). They live here so that the design
does not import ``scipy.optimize`` (an import as heavy as ``scipy.linalg`` and slycot
together) for these two alone.
"""

from __future__ import annotations

import math
from typing import Callable, NamedTuple

import numpy as np

__all__ = ["Minimum", "nelder_mead", "bounded_scalar"]


class Minimum(NamedTuple):
    """A minimiser's answer: the point, its value, and the number of evaluations."""

    x: np.ndarray | float
    fun: float
    nfev: int


class _TooManyCalls(Exception):
    pass


def nelder_mead(f: Callable[[np.ndarray], float], x0, bounds, initial_simplex=None,
                xatol: float = 1e-4, fatol: float = 1e-4, maxfev: int | None = None,
                above: Callable[[np.ndarray, float], float] | None = None) -> Minimum:
    """Minimise f over the box ``bounds`` (a (lo, hi) pair per coordinate) by Nelder-Mead
    with the standard coefficients (reflection 1, expansion 2, contraction 1/2, shrink 1/2),
    every trial point clipped to the box. Stops when the simplex is within ``xatol`` of its
    best vertex in every coordinate and its values within ``fatol`` of the best value, or
    after ``maxfev`` evaluations (default 200 per coordinate).

    ``above(x, t)``, where given, is asked instead of f for the trial points that are
    dropped when f(x) > t (the reflection against the worst vertex, the expansion against
    the reflection, either contraction against the point it must beat). It returns f(x),
    or a cheaper value v > t that proves f(x) > t. Such a v only decides that comparison,
    never enters the simplex, and counts as an evaluation, so the points visited and the
    answer are those of f alone."""
    x0 = np.asarray(np.atleast_1d(x0), dtype=float).flatten()
    lb = np.array([b[0] for b in bounds], dtype=float)
    ub = np.array([b[1] for b in bounds], dtype=float)
    if (lb > ub).any():
        raise ValueError("nelder_mead: a lower bound exceeds its upper bound")
    x0 = np.clip(x0, lb, ub)
    rho, chi, psi, sigma = 1, 2, 0.5, 0.5
    if initial_simplex is None:
        N = len(x0)
        sim = np.empty((N + 1, N), dtype=x0.dtype)
        sim[0] = x0
        for k in range(N):
            y = np.array(x0, copy=True)
            y[k] = (1 + 0.05) * y[k] if y[k] != 0 else 0.00025
            sim[k + 1] = y
    else:
        sim = np.asarray(np.atleast_2d(initial_simplex), dtype=float).copy()
        N = sim.shape[1]
        if sim.shape[0] != N + 1 or N != len(x0):
            raise ValueError("nelder_mead: initial_simplex must have shape (len(x0) + 1, "
                             "len(x0))")
    maxfun = N * 200 if maxfev is None else maxfev
    maxiter = N * 200 if maxfev is None else math.inf
    # vertices above the box are reflected into it, then everything is clipped to it
    sim = np.clip(np.where(sim > ub, 2 * ub - sim, sim), lb, ub)
    fsim = np.full((N + 1,), np.inf, dtype=float)
    calls = [0]

    def func(x):
        if calls[0] >= maxfun:
            raise _TooManyCalls
        calls[0] += 1
        return float(f(np.copy(x)))

    def func_above(x, t):
        """f(x), or a value > t that shows f(x) > t (``above``)."""
        if above is None:
            return func(x)
        if calls[0] >= maxfun:
            raise _TooManyCalls
        calls[0] += 1
        return float(above(np.copy(x), float(t)))

    try:
        for k in range(N + 1):
            fsim[k] = func(sim[k])
    except _TooManyCalls:
        pass
    ind = np.argsort(fsim)
    sim, fsim = np.take(sim, ind, 0), np.take(fsim, ind, 0)
    ind = np.argsort(fsim)
    fsim, sim = np.take(fsim, ind, 0), np.take(sim, ind, 0)
    iterations = 1
    while calls[0] < maxfun and iterations < maxiter:
        try:
            if (np.max(np.ravel(np.abs(sim[1:] - sim[0]))) <= xatol
                    and np.max(np.abs(fsim[0] - fsim[1:])) <= fatol):
                break
            xbar = np.add.reduce(sim[:-1], 0) / N
            xr = np.clip((1 + rho) * xbar - rho * sim[-1], lb, ub)       # reflection
            fxr = func_above(xr, fsim[-1])
            if fxr < fsim[0]:
                xe = np.clip((1 + rho * chi) * xbar - rho * chi * sim[-1], lb, ub)  # expansion
                fxe = func_above(xe, fxr)
                if fxe < fxr:
                    sim[-1], fsim[-1] = xe, fxe
                else:
                    sim[-1], fsim[-1] = xr, fxr
            elif fxr < fsim[-2]:
                sim[-1], fsim[-1] = xr, fxr
            else:
                shrink = False
                if fxr < fsim[-1]:                                       # outside contraction
                    xc = np.clip((1 + psi * rho) * xbar - psi * rho * sim[-1], lb, ub)
                    fxc = func_above(xc, fxr)
                    if fxc <= fxr:
                        sim[-1], fsim[-1] = xc, fxc
                    else:
                        shrink = True
                else:                                                    # inside contraction
                    xcc = np.clip((1 - psi) * xbar + psi * sim[-1], lb, ub)
                    fxcc = func_above(xcc, fsim[-1])
                    if fxcc < fsim[-1]:
                        sim[-1], fsim[-1] = xcc, fxcc
                    else:
                        shrink = True
                if shrink:
                    for j in range(1, N + 1):
                        sim[j] = np.clip(sim[0] + sigma * (sim[j] - sim[0]), lb, ub)
                        fsim[j] = func(sim[j])
            iterations += 1
        except _TooManyCalls:
            pass
        ind = np.argsort(fsim)
        sim, fsim = np.take(sim, ind, 0), np.take(fsim, ind, 0)
    return Minimum(x=sim[0], fun=float(np.min(fsim)), nfev=calls[0])


def bounded_scalar(f: Callable[[float], float], lo: float, hi: float, xatol: float = 1e-5,
                   maxiter: int = 500) -> Minimum:
    """Minimise f on [lo, hi] by Brent's method (golden-section steps and parabolic
    interpolation; Forsythe, Malcolm & Moler's fmin), to an absolute tolerance ``xatol``
    in x, at most ``maxiter`` evaluations."""
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise ValueError("bounded_scalar: the bounds must be finite")
    if lo > hi:
        raise ValueError("bounded_scalar: the lower bound exceeds the upper bound")
    sqrt_eps = math.sqrt(2.2e-16)
    golden_mean = 0.5 * (3.0 - math.sqrt(5.0))
    a, b = lo, hi
    fulc = a + golden_mean * (b - a)
    nfc, xf = fulc, fulc
    rat = e = 0.0
    fx = f(xf)
    num = 1
    ffulc = fnfc = fx
    xm = 0.5 * (a + b)
    tol1 = sqrt_eps * abs(xf) + xatol / 3.0
    tol2 = 2.0 * tol1
    while abs(xf - xm) > (tol2 - 0.5 * (b - a)):
        golden = True
        if abs(e) > tol1:                       # try a parabola through the three points
            golden = False
            r = (xf - nfc) * (fx - ffulc)
            q = (xf - fulc) * (fx - fnfc)
            p = (xf - fulc) * q - (xf - nfc) * r
            q = 2.0 * (q - r)
            if q > 0.0:
                p = -p
            q = abs(q)
            r = e
            e = rat
            if abs(p) < abs(0.5 * q * r) and p > q * (a - xf) and p < q * (b - xf):
                rat = (p + 0.0) / q
                x = xf + rat
                if (x - a) < tol2 or (b - x) < tol2:
                    rat = tol1 * (1.0 if xm - xf >= 0 else -1.0)
            else:
                golden = True
        if golden:                              # golden-section step into the larger part
            e = (a - xf) if xf >= xm else (b - xf)
            rat = golden_mean * e
        x = xf + (1.0 if rat >= 0 else -1.0) * max(abs(rat), tol1)
        fu = f(x)
        num += 1
        if fu <= fx:
            if x >= xf:
                a = xf
            else:
                b = xf
            fulc, ffulc = nfc, fnfc
            nfc, fnfc = xf, fx
            xf, fx = x, fu
        else:
            if x < xf:
                a = x
            else:
                b = x
            if fu <= fnfc or nfc == xf:
                fulc, ffulc = nfc, fnfc
                nfc, fnfc = x, fu
            elif fu <= ffulc or fulc == xf or fulc == nfc:
                fulc, ffulc = x, fu
        xm = 0.5 * (a + b)
        tol1 = sqrt_eps * abs(xf) + xatol / 3.0
        tol2 = 2.0 * tol1
        if num >= maxiter:
            break
    return Minimum(x=xf, fun=fx, nfev=num)
