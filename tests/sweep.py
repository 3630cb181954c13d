"""Independent references by dense frequency sweeps: delay margins (shared by
test_certificate.py and test_protocol.py; no Chen-Gu-Nett pencil) and H-infinity norms
(test_time_varying.py; no Hamiltonian, no AB13DD)."""

import math

import numpy as np


def sweep_margin(A, Bf, Kv, n_w=20000):
    """Delay margin of x' = A x - Bf Kv x(t - tau) by a dense frequency sweep.

    det(j w I - A + z Bf Kv) = det(j w I - A) det(I + z G(jw)), G = Kv (j w I - A)^{-1} Bf,
    so at frequency w the crossing values are z = -1/lambda, lambda in eig G(jw).  A root
    is on the imaginary axis at (w, tau) iff some |z| = 1 with z = e^{-j w tau}.  Since
    j w v = A v - z K v forces |w| <= ||A|| + ||K||, sweep w over (0, ||A|| + ||K||],
    count the z inside the unit disc, bisect every change of the count down to the
    crossing frequency, and take tau = ((-arg z) mod 2 pi) / w.  Returns the smallest tau
    (inf if no crossing).  Independent of the Kronecker pencil of Chen-Gu-Nett.
    """
    n = A.shape[0]
    W = np.linalg.norm(A, 2) + np.linalg.norm(Bf @ Kv, 2)

    def zvals(w):
        w = np.atleast_1d(w)
        M = 1j * w[:, None, None] * np.eye(n) - A
        G = Kv @ np.linalg.solve(M, np.broadcast_to(Bf, (len(w),) + Bf.shape))
        lam = np.linalg.eigvals(G)
        with np.errstate(divide="ignore"):
            return -1.0 / lam

    ws = np.linspace(W / n_w, W, n_w) * (1 + 1e-9 * np.pi)  # avoid hitting eig(A) exactly
    inside = (np.abs(zvals(ws)) < 1.0).sum(axis=1)
    taus = []
    for i in np.nonzero(np.diff(inside))[0]:
        lo, hi, c_lo = ws[i], ws[i + 1], inside[i]
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            if (np.abs(zvals(mid)) < 1.0).sum() == c_lo:
                lo = mid
            else:
                hi = mid
        w = 0.5 * (lo + hi)
        z = zvals(w)[0]
        k = int(np.argmin(np.abs(np.abs(z) - 1.0)))
        if abs(abs(z[k]) - 1.0) > 1e-6:  # a count change through z = 0 or inf, not |z| = 1
            continue
        taus.append(((-np.angle(z[k])) % (2 * np.pi)) / w)
    return min(taus) if taus else math.inf


def sweep_peak(sigma, time, scale=1.0, n_w=200001, n_refine=8):
    """max over the frequency axis of ``sigma(w)`` (vectorized, w >= 0, real) by a dense
    sweep plus a bounded Brent refinement around each of the ``n_refine`` largest local
    maxima of the sweep. Continuous time: w = 0, a log grid over scale * [1e-5, 1e5] and
    w = inf where ``sigma`` accepts it (its limit); discrete time: theta on [0, pi]
    linearly. Returns (peak, where). Independent of the Hamiltonian and of AB13DD."""
    from scipy.optimize import minimize_scalar
    if time == "discrete":
        w = np.linspace(0.0, np.pi, n_w)
    else:
        w = np.concatenate([[0.0], np.geomspace(1e-5 * scale, 1e5 * scale, n_w)])
    v = sigma(w)
    inner = np.nonzero((v[1:-1] >= v[:-2]) & (v[1:-1] >= v[2:]))[0] + 1
    tops = sorted(set(inner.tolist()) | {0, len(w) - 1}, key=lambda i: -v[i])[:n_refine]
    best, where = float(v.max()), float(w[v.argmax()])
    for i in tops:
        lo, hi = w[max(i - 1, 0)], w[min(i + 1, len(w) - 1)]
        if hi <= lo:
            continue
        res = minimize_scalar(lambda x: -sigma(np.array([x]))[0], bounds=(lo, hi),
                              method="bounded", options={"xatol": 1e-14 * max(hi, 1.0)})
        if -res.fun > best:
            best, where = float(-res.fun), float(res.x)
    if time != "discrete":
        top = sigma(np.array([np.inf]))[0]
        if top > best:
            best, where = float(top), np.inf
    return best, where


def state_space_sigma(A, B, C, D, time):
    """w -> sigma_max(C (x I - A)^{-1} B + D), x = j w (continuous; w = inf gives
    ||D||_2) or e^{j w} (discrete), evaluated by direct solves."""
    A, B, C, D = (np.atleast_2d(np.asarray(M, dtype=float)) for M in (A, B, C, D))
    n = A.shape[0]

    def sigma(w):
        w = np.asarray(w, dtype=float)
        out = np.full(w.shape, np.linalg.norm(D, 2))
        fin = np.isfinite(w)
        x = np.exp(1j * w[fin]) if time == "discrete" else 1j * w[fin]
        M = x[:, None, None] * np.eye(n) - A
        G = C @ np.linalg.solve(M, np.broadcast_to(B, (len(x),) + B.shape)) + D
        out[fin] = np.linalg.svd(G, compute_uv=False)[:, 0]
        return out
    return sigma


def sweep_hinf(A, B, C, D, time, n_w=200001):
    """(||C (x I - A)^{-1} B + D||_inf, peak frequency) by :func:`sweep_peak`, the log grid
    scaled by ||A||_2 + 1 in continuous time."""
    scale = np.linalg.norm(np.atleast_2d(A), 2) + 1.0
    return sweep_peak(state_space_sigma(A, B, C, D, time), time, scale, n_w)
