"""Independent reference for delay margins: a dense frequency sweep (shared by
test_certificate.py and test_protocol.py; it does not use the Chen-Gu-Nett pencil)."""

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
