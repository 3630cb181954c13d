"""Random agents and targets with a *prescribed* structure, for tests.

Agents are built in the special coordinate basis of a strictly proper right-invertible
system (Sannuti & Saberi): states x_a (zero dynamics, eig = invariant zeros), x_c (the
right-invertibility part, driven by the extra inputs) and x_d (one integrator chain of
length q_k per output, q_k = the infinite-zero orders), with random couplings, output
injection and feedback terms, then hidden by random state, input and output
transformations. A random output transformation mixes chains of different lengths, so the
naive decoupling matrix is rank-deficient whenever the orders differ.

The structure (zeros, infinite-zero orders, number of right Kronecker indices) is
therefore known independently of the code under test.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from jaxsync.design.structure import pbh_detectable, pbh_stabilizable
from jaxsync.models import LinearSystem, Target, make_system, make_target


@dataclass
class RandomAgent:
    system: LinearSystem
    orders: tuple[int, ...]
    zeros: np.ndarray
    n_c: int


def _real_block(vals: list[complex]) -> np.ndarray:
    blocks = []
    for v in vals:
        if abs(v.imag) < 1e-14:
            blocks.append(np.array([[v.real]]))
        elif v.imag > 0:  # one real 2x2 block per conjugate pair
            blocks.append(np.array([[v.real, v.imag], [-v.imag, v.real]]))
    return sla.block_diag(*blocks) if blocks else np.zeros((0, 0))


def random_zeros(rng: np.random.Generator, k: int, time: str) -> list[complex]:
    """k stable zeros (conjugate pairs kept together), real parts in (-1.5, -0.2) or
    moduli in (0.1, 0.8) in discrete time."""
    out: list[complex] = []
    while len(out) < k:
        pair = k - len(out) >= 2 and rng.random() < 0.4
        if time == "discrete":
            r, th = rng.uniform(0.1, 0.8), rng.uniform(0.2, 2.8)
            out += [r * np.exp(1j * th), r * np.exp(-1j * th)] if pair else \
                [complex(rng.choice([-1, 1]) * r)]
        else:
            re, im = -rng.uniform(0.2, 1.5), rng.uniform(0.2, 1.5)
            out += [complex(re, im), complex(re, -im)] if pair else [complex(re)]
    return out


def random_agent(rng: np.random.Generator, time: str, p: int, orders: tuple[int, ...],
                 n_zeros: int, n_c: int, m_c: int, observer: bool,
                 coupling: float = 0.4) -> RandomAgent:
    """One agent with infinite-zero orders ``orders`` (one per output), ``n_zeros`` stable
    invariant zeros and an ``n_c``-dimensional right-invertibility part with ``m_c`` extra
    inputs (m = p + m_c). Retries until (A, B) stabilizable and (C, A), (C^m, A)
    detectable (the couplings are random)."""
    assert len(orders) == p and (m_c == 0) == (n_c == 0) and m_c <= max(n_c, 0)
    for _ in range(100):
        zeros = random_zeros(rng, n_zeros, time)
        Aaa = _real_block(zeros)
        na, nd = Aaa.shape[0], sum(orders)
        n, m = na + n_c + nd, p + m_c
        A = np.zeros((n, n))
        B = np.zeros((n, m))
        C = np.zeros((p, n))
        ia, ic = slice(0, na), slice(na, na + n_c)
        # chain positions
        starts = na + n_c + np.concatenate([[0], np.cumsum(orders)[:-1]]).astype(int)
        out_idx = starts                      # y_k = first state of chain k
        ends = starts + np.array(orders) - 1  # input u_k enters at the end
        A[ia, ia] = Aaa
        A[ia, out_idx] = coupling * rng.standard_normal((na, p))          # L_ad y_d
        if n_c:
            Acc = coupling * rng.standard_normal((n_c, n_c))
            Bc = rng.standard_normal((n_c, m_c))
            A[ic, ic] = Acc
            A[ic, ia] = Bc @ (coupling * rng.standard_normal((m_c, na)))  # B_c E_ca x_a
            A[ic, out_idx] = coupling * rng.standard_normal((n_c, p))    # L_cd y_d
            B[ic, p:] = Bc
        for k in range(p):
            for j in range(orders[k] - 1):
                A[starts[k] + j, starts[k] + j + 1] = 1.0
            # output injection into the chain (L_dd y_d) keeps the structure
            A[starts[k]:ends[k] + 1, out_idx] += coupling * rng.standard_normal((orders[k], p))
            A[ends[k], :] += coupling * rng.standard_normal(n)          # E_d x (feedback)
            B[ends[k], k] = 1.0
            C[k, out_idx[k]] = 1.0
        # hide the structure: orthogonal state change, well-conditioned input/output mixes
        S = sla.qr(rng.standard_normal((n, n)))[0]
        Ti = sla.qr(rng.standard_normal((m, m)))[0] @ np.diag(rng.uniform(0.5, 2.0, m))
        To = sla.qr(rng.standard_normal((p, p)))[0] @ np.diag(rng.uniform(0.5, 2.0, p))
        A2, B2, C2 = S @ A @ S.T, S @ B @ Ti, To @ C @ S.T
        Cm = None
        if observer:
            # an introspective agent measures at least its own output y, plus q - p random
            # combinations of its state, q < n where possible (n == p: Cm = C, invertible)
            q = int(rng.integers(p, n)) if n > p else p
            Cm = np.vstack([C2, rng.standard_normal((q - p, n))])
        sys_ = make_system(A2, B2, C2, Cm)
        if pbh_stabilizable(sys_.A, sys_.B, time) and pbh_detectable(sys_.C, sys_.A, time) \
                and pbh_detectable(sys_.Cm, sys_.A, time):
            return RandomAgent(sys_, tuple(sorted(orders)), np.array(zeros), n_c)
    raise RuntimeError("could not draw a stabilizable/detectable agent")


def random_agent_spec(rng: np.random.Generator, time: str, n_max: int = 8):
    """Random (p, orders, n_zeros, n_c, m_c, observer, n_q) with n <= n_max."""
    while True:
        p = int(rng.integers(1, 4))
        orders = tuple(int(v) for v in rng.integers(1, 4, size=p))
        nd = sum(orders)
        if nd > n_max:
            continue
        room = n_max - nd
        n_zeros = int(rng.integers(0, min(room, 3) + 1))
        room -= n_zeros
        m_c = int(rng.integers(0, 3)) if room >= 1 else 0
        n_c = 0 if m_c == 0 else int(rng.integers(m_c, max(m_c, min(room, 3)) + 1))
        if n_c > room:
            m_c, n_c = 0, 0
        observer = bool(rng.random() < 0.35)
        n_q = max(orders) + int(rng.integers(0, 2))
        return p, orders, n_zeros, n_c, m_c, observer, n_q


def random_target(rng: np.random.Generator, p: int, n_q: int, time: str) -> Target:
    """p chains of n_q integrators closed with feedback so that the eigenvalues lie on the
    imaginary axis / unit circle or inside, then input and output mixed by random
    invertible matrices (still uniform rank n_q, no invariant zeros)."""
    blocks_A, blocks_B, blocks_C = [], [], []
    for _ in range(p):
        # distinct roots: at most one at 0 (1), well separated pairs on the axis (circle),
        # the rest strictly stable, so that eigenvalues are well conditioned
        roots: list[complex] = []
        freqs = rng.permutation([0.4, 0.8, 1.2])
        while len(roots) < n_q:
            if n_q - len(roots) >= 2 and rng.random() < 0.5 and len(freqs):
                w, freqs = freqs[0], freqs[1:]
                roots += [1j * w, -1j * w] if time == "continuous" else \
                    [np.exp(1j * w), np.exp(-1j * w)]
            elif not any(r == (0.0 if time == "continuous" else 1.0) for r in roots):
                roots.append(0.0 if time == "continuous" else 1.0)
            else:
                roots.append(-0.5 * (1 + len(roots)) if time == "continuous"
                             else 0.2 * len(roots) - 0.5)
        coeffs = np.real(np.poly(roots))              # s^n + c1 s^{n-1} + ... + cn
        Ak = np.diag(np.ones(n_q - 1), 1)
        Ak[-1, :] = -coeffs[::-1][:n_q]
        Bk = np.zeros((n_q, 1))
        Bk[-1, 0] = 1.0
        Ck = np.zeros((1, n_q))
        Ck[0, 0] = 1.0
        blocks_A.append(Ak)
        blocks_B.append(Bk)
        blocks_C.append(Ck)
    R = sla.qr(rng.standard_normal((p, p)))[0]
    Q = sla.qr(rng.standard_normal((p, p)))[0]
    return make_target(sla.block_diag(*blocks_A), sla.block_diag(*blocks_B) @ R,
                       Q @ sla.block_diag(*blocks_C))


def markov(A: np.ndarray, B: np.ndarray, C: np.ndarray, k: int) -> np.ndarray:
    """The first k Markov parameters C A^j B, j = 0..k-1."""
    out, M = [], C
    for _ in range(k):
        out.append(M @ B)
        M = M @ A
    return np.array(out)


def max_root_mismatch(a, b) -> float:
    """Largest distance in a greedy nearest matching of two root multisets (inf if the
    counts differ)."""
    a, rest = list(np.asarray(a, complex)), list(np.asarray(b, complex))
    if len(a) != len(rest):
        return float("inf")
    worst = 0.0
    for z in a:
        k = int(np.argmin([abs(z - r) for r in rest]))
        worst = max(worst, abs(z - rest.pop(k)))
    return worst
