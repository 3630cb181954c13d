"""jaxsync.design.minimize against SciPy: the same points visited, the same bits returned.

The design's searches must give the same (rho, eps) as with scipy.optimize, so each
minimiser is run beside SciPy's on functions that exercise every branch (expansion,
both contractions, shrinks, clipping at the box, infinite values, parabolic and golden
steps, the evaluation limit) and must agree exactly: every evaluated point, the answer,
its value and the number of evaluations.
"""

import math

import numpy as np
import pytest
from scipy.optimize import minimize, minimize_scalar

from jaxsync.design.minimize import bounded_scalar, nelder_mead


def _rosen(x):
    return float(100.0 * (x[1] - x[0] ** 2) ** 2 + (1 - x[0]) ** 2)


def _walled(x):
    # infeasible region (inf), as the design's objective has where the Riccati solve fails
    if x[0] + x[1] > 1.5:
        return math.inf
    return float((x[0] - 0.3) ** 2 + 3 * (x[1] + 0.2) ** 2 + 0.1 * math.sin(7 * x[0]))


def _plateau(x):
    # flat steps: equal values make NM shrink and compare ties
    return float(np.floor(4 * abs(x[0] - 0.4)) + np.floor(4 * abs(x[1] + 0.1)))


def _edge(x):
    # optimum outside the box: the clipped points decide
    return float((x[0] - 5.0) ** 2 + (x[1] + 4.0) ** 2)


CASES_2D = [
    (_rosen, [-1.2, 1.0], [(-2, 2), (-1, 3)], None, dict(xatol=1e-6, fatol=1e-8, maxfev=400)),
    (_rosen, [0.5, 0.5], [(-2, 2), (-1, 3)], [[0.5, 0.5], [0.7, 0.5], [0.5, 0.8]],
     dict(xatol=1e-3, fatol=1e-5, maxfev=120)),
    (_walled, [0.9, 0.5], [(-1, 1), (-1, 1)], [[0.9, 0.5], [1.0, 0.5], [0.9, 0.7]],
     dict(xatol=1e-3, fatol=1e-5, maxfev=120)),
    (_plateau, [1.5, 1.5], [(-2, 2), (-2, 2)], None, dict(xatol=1e-4, fatol=1e-4, maxfev=200)),
    (_edge, [0.0, 0.0], [(-1, 1), (-1, 1)], [[0.0, 0.0], [0.9, 0.0], [0.0, 1.4]],
     dict(xatol=1e-6, fatol=1e-6, maxfev=300)),
    (_rosen, [-1.2, 1.0], [(-2, 2), (-1, 3)], None, dict(xatol=1e-9, fatol=1e-12, maxfev=25)),
]


def _recording(fn):
    seen = []

    def f(x):
        seen.append(np.array(x, dtype=float, copy=True))
        return fn(x)
    return f, seen


@pytest.mark.parametrize("case", range(len(CASES_2D)))
def test_nelder_mead_is_scipys(case):
    fn, x0, bounds, simplex, opts = CASES_2D[case]
    f_ref, seen_ref = _recording(fn)
    extra = {} if simplex is None else {"initial_simplex": np.array(simplex, float)}
    ref = minimize(f_ref, np.array(x0, float), method="Nelder-Mead", bounds=bounds,
                   options={**opts, **extra})
    f_new, seen_new = _recording(fn)
    got = nelder_mead(f_new, np.array(x0, float), bounds,
                      initial_simplex=None if simplex is None else np.array(simplex, float),
                      **opts)
    assert len(seen_new) == len(seen_ref) == got.nfev == ref.nfev
    assert all(np.array_equal(a, b) for a, b in zip(seen_new, seen_ref))
    assert np.array_equal(got.x, ref.x)
    assert got.fun == ref.fun


@pytest.mark.parametrize("case", range(len(CASES_2D)))
def test_nelder_mead_with_bounds_visits_scipys_points(case):
    """With ``above`` (a cheap value that shows f(x) > t, here t + 1e-9 past t, else
    f(x) itself, as the design's search answers with one or two of its nine delays) the
    points asked about, the answer and the number of evaluations are SciPy's, while f
    itself is evaluated only at the points the comparisons needed exactly."""
    fn, x0, bounds, simplex, opts = CASES_2D[case]
    f_ref, seen_ref = _recording(fn)
    extra = {} if simplex is None else {"initial_simplex": np.array(simplex, float)}
    ref = minimize(f_ref, np.array(x0, float), method="Nelder-Mead", bounds=bounds,
                   options={**opts, **extra})
    asked, exact = [], []

    def f(x):
        asked.append(np.array(x, float))
        exact.append(True)
        return fn(x)

    def above(x, t):
        v = fn(x)
        if v > t:
            asked.append(np.array(x, float))
            exact.append(False)
            return t + 1e-9 * (1.0 + abs(t)) if math.isfinite(t) else v
        return f(x)

    got = nelder_mead(f, np.array(x0, float), bounds,
                      initial_simplex=None if simplex is None else np.array(simplex, float),
                      above=above, **opts)
    assert len(asked) == len(seen_ref) == got.nfev == ref.nfev
    assert all(np.array_equal(a, b) for a, b in zip(asked, seen_ref))
    assert np.array_equal(got.x, ref.x) and got.fun == ref.fun
    if case in (0, 1, 2):      # trial points dropped past a strict margin: bounds decide
        assert 0 < exact.count(False) < len(exact)


def _bumpy(t):
    return float(math.cos(3 * t) + 0.1 * t * t)


def _kink(t):
    return float(abs(t - 0.123456789))


def _inf_left(t):
    return math.inf if t < 0.2 else float((t - 0.25) ** 2)


def _edge_min(t):
    return float(t)      # minimum at the left end


def _flat(t):
    return float(max(0.0, abs(t - 0.3) - 0.2))   # a flat bottom: equal values


CASES_1D = [
    (_bumpy, -2.0, 3.0, dict(xatol=1e-5)),
    (_bumpy, -2.0, 3.0, dict(xatol=1e-9)),
    (_kink, -1.0, 1.0, dict(xatol=1e-7)),
    (_inf_left, 0.0, 1.0, dict(xatol=1e-6)),
    (_edge_min, 0.0, 0.6, dict(xatol=1e-7 * 0.6)),
    (_bumpy, -2.0, 3.0, dict(xatol=1e-12, maxiter=7)),
    (_flat, -1.0, 2.0, dict(xatol=1e-6)),
]


@pytest.mark.parametrize("case", range(len(CASES_1D)))
def test_bounded_scalar_is_scipys(case):
    fn, lo, hi, opts = CASES_1D[case]
    f_ref, seen_ref = _recording(fn)
    ref = minimize_scalar(f_ref, bounds=(lo, hi), method="bounded", options=opts)
    f_new, seen_new = _recording(fn)
    got = bounded_scalar(f_new, lo, hi, **opts)
    assert len(seen_new) == len(seen_ref) == got.nfev == ref.nfev
    assert all(np.array_equal(a, b) for a, b in zip(seen_new, seen_ref))
    assert got.x == ref.x and got.fun == ref.fun


def test_bad_bounds_are_refused():
    with pytest.raises(ValueError, match="lower bound"):
        bounded_scalar(_bumpy, 1.0, 0.0)
    with pytest.raises(ValueError, match="finite"):
        bounded_scalar(_bumpy, 0.0, math.inf)
    with pytest.raises(ValueError, match="lower bound"):
        nelder_mead(_rosen, [0.0, 0.0], [(1, 0), (0, 1)])
