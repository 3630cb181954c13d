"""System structure through SLICOT (AB08ND) and the necessary conditions of docs/math.md
sections 3-4.

For an agent ``s x = A x + B u, y = C x`` (paper eq. `hete_sys`) the structure is read off
the system pencil ``[[A - lambda I, B], [C, 0]]``: invariant zeros (finite generalized
eigenvalues), infinite-zero orders, right and left Kronecker indices and the normal rank
of the transfer matrix, computed by ``slycot.ab08nd`` and accepted only where its normal rank
agrees with an independent one (the transfer matrix at generic points, :func:`normal_rank`).

Conditions checked (paper Assumption 1, plus docs/math.md section 4), in this order, the
cheap ones first (:func:`check_agent`):

* right-invertible: normal rank of ``C (sI - A)^{-1} B`` equals p;
* largest infinite-zero order <= n_q of the target;
* every invariant zero in the open left half plane (open unit disc): a zero z0 with
  Re z0 >= 0 would have to be cancelled, see docs/math.md section 4;
* ``(A, B)`` stabilizable, ``(C, A)`` and ``(C^m, A)`` detectable (PBH rank tests: one
  SVD of an n x (n + m) matrix per distinct eigenvalue that is not strictly stable, the
  costly part for a large n, computed only when asked for and announced on the design's
  progress meter when long).

The target ``(C, A, B)`` must have rank C = p, be square of uniform rank n_q
(``C A^k B = 0`` for k < n_q - 1, ``C A^{n_q-1} B`` invertible, n = p n_q), have no
invariant zeros and its eigenvalues in the closed left half plane (closed unit disc).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np

# scipy.linalg and slycot are imported inside the functions that use them, so that a cached
# design (jaxsync simulate, study) loads without them

from ..errors import StructureError
from ..models import LinearSystem, Target, Time, as_system, as_target, check_time
from .dense import eigvals, solve, svdvals
from .stability import outside_closed_mask, unstable_mask

# Relative tolerances. Stability margins are decided against `_STAB_TOL`: a zero at
# -1e-12 is treated as being on the axis (it cannot be cancelled robustly either).
_RANK_TOL = 1e-9
_STAB_TOL = 1e-9
# agents with more states than this get precheck_agent's cheap refusals before analyse
_PRECHECK_N = 100
# AB08ND's rank tolerance (reciprocal condition number). Its default (tol = 0, about
# n * machine eps) misjudges ranks of random fat systems: prescribed zeros were seen
# absorbed into a spurious right Kronecker index. 1e-10 recovers them (tests/test_structure).
_AB08ND_TOL = 1e-10
# orthogonally transformed realizations tried when AB08ND disagrees with the normal rank
_ORTHO_TRIES = 8
#: floating-point operations per second assumed when a long PBH test is announced (one
#: BLAS thread, conservative)
_FLOPS = 2e9
#: the estimated seconds from which the PBH tests are announced before they run
_ANNOUNCE = 5.0
#: AB08ND with the independent normal rank, in floating-point operations over n^3
_AB08ND_FLOPS = 40.0


@dataclass(frozen=True, eq=False)
class Structure:
    """Structure of ``(C, A, B)`` (and ``C^m``), as computed by AB08ND and PBH tests (the
    PBH tests of ``system`` on first use of :attr:`stabilizable`, :attr:`detectable`,
    :attr:`detectable_measurement`)."""

    n: int
    m: int
    p: int
    normal_rank: int
    invariant_zeros: np.ndarray          # complex, sorted by real part
    infinite_zero_orders: tuple[int, ...]  # ascending, one entry per infinite zero
    right_kronecker: tuple[int, ...]
    left_kronecker: tuple[int, ...]
    system: LinearSystem = field(repr=False)
    time: Time = Time.CONTINUOUS
    #: the agent's name and a progress meter (a callable of one line) told of long tests
    name: str = field(default="", repr=False)
    progress: Any = field(default=None, repr=False, compare=False)

    @cached_property
    def stabilizable(self) -> bool:
        self._announce("(A, B) stabilizable", self.system.A, self.m)
        return pbh_stabilizable(self.system.A, self.system.B, self.time)

    @cached_property
    def detectable(self) -> bool:
        self._announce("(C, A) detectable", self.system.A, self.p)
        return pbh_detectable(self.system.C, self.system.A, self.time)

    @cached_property
    def detectable_measurement(self) -> bool:
        Cm = self.system.Cm
        if Cm.shape == self.system.C.shape and (Cm == self.system.C).all():
            return self.detectable          # the same test
        self._announce("(Cm, A) detectable", self.system.A, Cm.shape[0])
        return pbh_detectable(Cm, self.system.A, self.time)

    def __getstate__(self) -> dict:
        # the meter stays in this process (a design is pickled to its cache and to workers)
        return {k: v for k, v in self.__dict__.items() if k != "progress"} | {
            "progress": None}

    def _announce(self, what: str, A: np.ndarray, extra: int) -> None:
        """Tell the progress meter what runs where the PBH test of ``what`` is long."""
        if self.progress is None:
            return
        k = len(_unstable_eigenvalues(A, self.time))
        n = A.shape[0]
        seconds = k * 4.0 * n * n * (n + extra) / _FLOPS
        if seconds >= _ANNOUNCE:
            who = f"agent '{self.name}'" if self.name else "agent"
            self.progress(f"design: {who} (n = {n} states): PBH test {what}, {k} "
                          f"SVD{'s' if k != 1 else ''} of {n} x {n + extra}, about "
                          f"{_duration(seconds)}",
                          force=True)

    @property
    def right_invertible(self) -> bool:
        return self.normal_rank == self.p

    @property
    def required_rank(self) -> int:
        """The smallest target n_q this agent can be homogenised to: its largest
        infinite-zero order (docs/math.md section 4; the paper's n_bar_d)."""
        return max(self.infinite_zero_orders, default=0)


def _duration(seconds: float) -> str:
    if seconds >= 7200:
        return f"{seconds / 3600:.2g} h"
    return f"{seconds / 60:.2g} min" if seconds >= 120 else f"{seconds:.0f} s"


def _unstable_eigenvalues(A: np.ndarray, time: Time | str) -> list:
    """The distinct eigenvalues of A that are not strictly stable, in LAPACK's order (a
    value repeated exactly gives the same PBH matrix, so it is tested once)."""
    out = []
    for lam in dict.fromkeys(eigvals(A).tolist()):
        if unstable_mask(lam, time, _STAB_TOL):
            out.append(lam)
    return out


def pbh_stabilizable(A: np.ndarray, B: np.ndarray, time: Time | str) -> bool:
    """PBH test: rank [A - lambda I, B] = n for every eigenvalue lambda that is not
    strictly stable (each distinct value once)."""
    return _reachable_at(A, B, _unstable_eigenvalues(A, time))


def _reachable_at(A: np.ndarray, B: np.ndarray, lams) -> bool:
    """rank [A - lambda I, B] = n at each lambda of ``lams`` (one SVD each)."""
    n = A.shape[0]
    scale = max(1.0, np.linalg.norm(A, 2), np.linalg.norm(B, 2))
    for lam in lams:
        s = svdvals(np.hstack([A - lam * np.eye(n), B]))
        if s[-1] <= _RANK_TOL * scale * 1e2:
            return False
    return True


def _modes_at(A: np.ndarray, zeros: np.ndarray) -> list:
    """The eigenvalues of A that coincide with one of ``zeros`` (to 1e-6 relative): where
    an invariant zero may be a decoupling zero, an unstable mode an input cannot reach or
    the output cannot see."""
    eig = np.linalg.eigvals(A)
    out = []
    for z in zeros:
        k = int(np.argmin(np.abs(eig - z)))
        if abs(eig[k] - z) <= 1e-6 * max(1.0, abs(z)):
            out.append(eig[k])
    return out


def pbh_detectable(C: np.ndarray, A: np.ndarray, time: Time | str) -> bool:
    """Detectability of (C, A), by duality with :func:`pbh_stabilizable`."""
    return pbh_stabilizable(A.T, C.T, time)


def normal_rank(A: np.ndarray, B: np.ndarray, C: np.ndarray) -> int:
    """Normal rank of G(s) = C (sI - A)^{-1} B, from G at generic points.

    rank G(s) equals the normal rank for all but finitely many s. G is evaluated at six
    fixed pseudo-random points of modulus 0.5 to 2 times max(1, spectral radius of A) (a
    similarity invariant, unlike ||A||), its rows and then its columns are scaled to unit
    norm (which changes no rank, and evens out outputs of different relative degrees; one
    at rounding level, 1e-12 of the largest, is set to zero instead), and a singular value
    counts when it exceeds ``_RANK_TOL`` times the largest. The result is
    the largest rank over the points: a point near a pole or a zero can only lower the rank
    found there.
    """
    n = A.shape[0]
    if not (np.any(B) and np.any(C)):
        return 0
    scale = max(1.0, float(np.max(np.abs(eigvals(A))))) if n else 1.0
    rng = np.random.default_rng(20190101)
    radii = rng.uniform(0.5, 2.0, 6)
    angles = rng.uniform(0.15, np.pi - 0.15, 6) * rng.choice([-1.0, 1.0], 6)
    best = 0
    for r, phi in zip(radii, angles):
        s = scale * r * np.exp(1j * phi)
        try:
            G = C @ solve(s * np.eye(n) - A, B)
        except np.linalg.LinAlgError:
            continue
        for axis in (1, 0):
            # a row (column) at rounding level is zero, not scaled up to norm 1
            nrm = np.linalg.norm(G, axis=axis, keepdims=True)
            live = nrm > 1e-12 * max(float(nrm.max()), 1e-300)
            G = np.where(live, G / np.where(live, nrm, 1.0), 0.0)
        sv = svdvals(G)
        if sv.size and sv[0] > 0:
            best = max(best, int(np.sum(sv > _RANK_TOL * sv[0])))
    return best


def _consistent(res, n: int, rank: int) -> bool:
    """AB08ND's result agrees with the independent normal rank and with the degree identity
    of the system pencil: n = #finite zeros + sum of infinite-zero orders + sum of right and
    left Kronecker indices, with as many infinite zeros as the normal rank (D = 0)."""
    zeros, r, orders, kr, kl = res
    return (r == rank and len(orders) == rank
            and zeros.size + sum(orders) + sum(kr) + sum(kl) == n)


def ab08nd(A: np.ndarray, B: np.ndarray, C: np.ndarray):
    """Structure of ``(A, B, C, 0)``: (zeros, normal rank, infinite-zero orders, right
    Kronecker indices, left Kronecker indices), by SLICOT AB08ND, checked.

    AB08ND misjudges the normal rank of some systems whose Markov parameters have exact
    zero patterns (chains of integrators with simple entries, rotated by an orthogonal
    state change: about one in five of them), for every tolerance and equilibration. The
    normal rank is therefore computed independently (:func:`normal_rank`) and AB08ND's
    answer is used only where it agrees with it and with the pencil's degree identity
    (:func:`_consistent`). Otherwise the dual system (same zeros and infinite structure,
    Kronecker indices swapped) and then realizations changed by orthogonal state, input and
    output transformations (which leave zeros, infinite-zero orders and Kronecker indices
    unchanged but break the zero patterns) are tried. If none agrees a
    :class:`StructureError` says so: the structure is not guessed.
    """
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    rank = normal_rank(A, B, C)

    def attempts():
        yield A, B, C, False
        yield A.T, C.T, B.T, True
        rng = np.random.default_rng(0)
        for _ in range(_ORTHO_TRIES):
            Q = np.linalg.qr(rng.standard_normal((n, n)))[0] if n else np.eye(0)
            Ti = np.linalg.qr(rng.standard_normal((m, m)))[0]
            To = np.linalg.qr(rng.standard_normal((p, p)))[0]
            yield Q.T @ A @ Q, Q.T @ B @ Ti, To @ C @ Q, False

    for A_, B_, C_, dual in attempts():
        res = _ab08nd_raw(A_, B_, C_)
        if dual:
            zeros, r, orders, kr, kl = res
            res = (zeros, r, orders, kl, kr)
        if _consistent(res, n, rank):
            return res
    raise StructureError(
        f"the system structure could not be computed reliably: SLICOT AB08ND's normal rank "
        f"disagrees with the rank {rank} of the transfer matrix at generic points on "
        f"{2 + _ORTHO_TRIES} equivalent realizations; rescale the model (states of similar "
        f"size) or report the model")


def _ab08nd_raw(A: np.ndarray, B: np.ndarray, C: np.ndarray):
    import scipy.linalg as sla
    import slycot
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    D = np.zeros((p, m))
    nu, rank, dinfz, nkror, nkrol, infz, kronr, kronl, Af, Bf = slycot.ab08nd(
        n, m, p, A.copy(), B.copy(), C.copy(), D, equil="S", tol=_AB08ND_TOL)
    if nu:
        zeros = sla.eigvals(Af[:nu, :nu], Bf[:nu, :nu])
        zeros = zeros[np.argsort(zeros.real, kind="stable")]
    else:
        zeros = np.zeros(0, dtype=complex)
    # infz[k] = number of infinite zeros of order k + 1 (infinite elementary divisors of
    # degree k + 1 of the system pencil), see the AB08ND documentation.
    orders = tuple(sorted(k + 1 for k in range(dinfz) for _ in range(int(infz[k]))))
    return (zeros, int(rank), orders, tuple(int(k) for k in kronr[:nkror]),
            tuple(int(k) for k in kronl[:nkrol]))


def analyse(system: LinearSystem, time: Time | str = Time.CONTINUOUS, *, name: str = "",
            progress=None) -> Structure:
    """Structure of an agent model (zeros, infinite zeros, Kronecker indices; the PBH tests
    when first asked for).

    ``system``: anything :func:`~jaxsync.models.as_system` accepts; ``name`` and
    ``progress`` (a :class:`~jaxsync.progress.Progress` or a callable of one line) name the
    agent in the line that announces a long PBH test."""
    time = check_time(time)
    system = as_system(system, time=time)
    A, B, C = system.A, system.B, system.C
    if progress is not None:
        from ..progress import as_progress
        progress = as_progress(progress)
        seconds = _AB08ND_FLOPS * system.n ** 3 / _FLOPS
        if seconds >= _ANNOUNCE:
            who = f"agent '{name}'" if name else "agent"
            progress(f"design: {who} (n = {system.n} states): zeros and infinite-zero "
                     f"structure (SLICOT AB08ND and the normal rank), about "
                     f"{_duration(seconds)}", force=True)
    zeros, rank, orders, kr, kl = ab08nd(A, B, C)
    return Structure(
        n=system.n, m=system.m, p=system.p, normal_rank=rank, invariant_zeros=zeros,
        infinite_zero_orders=orders, right_kronecker=kr, left_kronecker=kl, system=system,
        time=time, name=name, progress=progress)


def _fmt_zeros(z: np.ndarray) -> str:
    out = []
    for v in z:
        if abs(v.imag) < 1e-9 * max(1.0, abs(v)):
            out.append(f"{v.real:.6g}")
        else:
            out.append(f"{v.real:.6g}{v.imag:+.6g}j")
    return "[" + ", ".join(out) + "]"


def precheck_agent(name: str, system: LinearSystem, n_q: int) -> None:
    """The refusals of :func:`check_agent` that need no structure computation, run before
    it (:func:`analyse` costs O(n^3) and more): fewer inputs than outputs (the normal rank
    is at most m < p), or Markov parameters ``C A^k B`` exactly zero for every k < n_q (every
    infinite zero then has order above n_q); each in O(n^2 m n_q). Only for agents of more
    than ``_PRECHECK_N`` states: for smaller ones analyse costs as little, and
    :func:`check_agent`'s refusals name the exact normal rank and infinite-zero orders."""
    A, B, C = system.A, system.B, system.C
    if system.n <= _PRECHECK_N:
        return      # analyse is as cheap here, and its refusals name the exact orders
    if system.m < system.p:
        raise StructureError(
            f"agent '{name}' is not right-invertible (m = {system.m} inputs < p = "
            f"{system.p} outputs, so its normal rank is below p); it cannot track p "
            f"independent outputs: add inputs or drop outputs")
    M = B
    for _ in range(n_q):
        if np.any(C @ M):
            return
        M = A @ M
    if np.any(B) and np.any(C):
        raise StructureError(
            f"agent '{name}' needs rank above {n_q} (C A^k B = 0 for every k < {n_q}, so "
            f"its infinite zeros have orders above {n_q}) but the target has uniform rank "
            f"n_q = {n_q}: choose a target with a larger n_q")


def check_agent(name: str, st: Structure, n_q: int, time: Time | str) -> None:
    """Raise :class:`StructureError` (one line) if the agent cannot be homogenised to a
    target of uniform rank ``n_q`` (docs/math.md section 4)."""
    time = check_time(time)
    region = "outside the open unit disc" if time.discrete else \
        "in the closed right half plane"
    # the conditions read off AB08ND's structure first, the PBH tests (an SVD per unstable
    # eigenvalue, costly for a large agent) last
    if not st.right_invertible:
        raise StructureError(
            f"agent '{name}' is not right-invertible (normal rank {st.normal_rank} < p = "
            f"{st.p} outputs); it cannot track p independent outputs: add inputs or drop "
            f"outputs")
    if st.required_rank > n_q:
        raise StructureError(
            f"agent '{name}' needs rank {st.required_rank} (its largest infinite-zero order; "
            f"orders {list(st.infinite_zero_orders)}) but the target has uniform rank n_q = "
            f"{n_q}: choose a target with n_q >= {st.required_rank}")
    bad = st.invariant_zeros[unstable_mask(st.invariant_zeros, time, _STAB_TOL)]
    if bad.size:
        # an unstable mode that no input reaches, or that y does not show, is an invariant
        # zero too (a decoupling zero): name that cause, from PBH tests at those modes only
        A, sys_ = st.system.A, st.system
        modes = _modes_at(A, bad)
        if not _reachable_at(A, sys_.B, modes):
            raise StructureError(f"agent '{name}': (A, B) is not stabilizable; every agent "
                                 f"needs its unstable modes reachable from its inputs")
        if not _reachable_at(A.T, sys_.C.T, modes):
            raise StructureError(f"agent '{name}': (C, A) is not detectable; an unstable mode "
                                 f"is invisible in the output y")
        raise StructureError(
            f"agent '{name}' has invariant zero(s) {_fmt_zeros(bad)} {region} (all zeros: "
            f"{_fmt_zeros(st.invariant_zeros)}); a non-minimum-phase agent cannot be "
            f"homogenized (docs/math.md section 4): change the agent's inputs or outputs")
    if not st.stabilizable:
        raise StructureError(f"agent '{name}': (A, B) is not stabilizable; every agent needs "
                             f"its unstable modes reachable from its inputs")
    if not st.detectable:
        raise StructureError(f"agent '{name}': (C, A) is not detectable; an unstable mode is "
                             f"invisible in the output y")
    if not st.detectable_measurement:
        raise StructureError(f"agent '{name}': (Cm, A) is not detectable; measure more of the "
                             f"state in Cm")


@dataclass(frozen=True, eq=False)
class TargetStructure:
    """Facts about the target model used by the precompensator and the protocol."""

    n_q: int
    p: int
    observability: np.ndarray    # O = [C; CA; ...; C A^{n_q-1}] (n x n, invertible)
    eigenvalues: np.ndarray


def uniform_rank(A: np.ndarray, B: np.ndarray, C: np.ndarray) -> int | None:
    """n_q with C A^k B = 0 for k < n_q - 1 and C A^{n_q-1} B invertible, else None."""
    n, p = A.shape[0], C.shape[0]
    if B.shape[1] != p:
        return None
    M = C.copy()
    for k in range(1, n + 1):
        G = M @ B
        scale = max(1.0, np.linalg.norm(M, 2) * np.linalg.norm(B, 2))
        s = svdvals(G)
        if s[0] > _RANK_TOL * scale:
            return k if s[-1] > _RANK_TOL * scale else None
        M = M @ A
    return None


def check_target(target: Target, time: Time | str) -> TargetStructure:
    """Check the target conditions of docs/math.md section 3; raise StructureError if one
    fails.

    ``target``: a Target or anything :func:`~jaxsync.models.as_system` accepts."""
    time = check_time(time)
    target = as_target(target, time=time)
    A, B, C = target.A, target.B, target.C
    n, p = target.n, target.p
    if np.linalg.matrix_rank(C) != p:
        raise StructureError(f"target: rank C = {np.linalg.matrix_rank(C)} < p = {p}; give C "
                             f"linearly independent rows")
    if B.shape[1] != p:
        raise StructureError(f"target: B has {B.shape[1]} columns but C has {p} rows; the "
                             f"target must be square (as many inputs as outputs)")
    n_q = uniform_rank(A, B, C)
    if n_q is None:
        raise StructureError(
            "target: (C, A, B) is not of uniform rank (need C A^k B = 0 for k < n_q - 1 and "
            "C A^(n_q-1) B invertible); use p chains of n_q integrators, e.g. "
            "A = [[0,1,0],[0,0,1],[0,-1,0]], B = [[0],[0],[1]], C = [[1,0,0]]")
    # uniform rank n_q with n > p n_q means n - p n_q finite invariant zeros
    zeros, rank, orders, kr, kl = ab08nd(A, B, C)
    if zeros.size:
        raise StructureError(f"target has invariant zeros {_fmt_zeros(zeros)}; a target must "
                             f"have none: use p chains of n_q integrators with state feedback "
                             f"(n = p n_q)")
    if n != p * n_q:
        raise StructureError(f"target: n = {n} but p n_q = {p * n_q} (uniform rank {n_q}) "
                             f"and no finite zeros were found; the target is not minimal: "
                             f"remove its uncontrollable or unobservable states")
    eig = eigvals(A)
    # eigenvalues of a Jordan block on the axis are perturbed like eps^(1/k): allow 1e-7
    bad = eig[outside_closed_mask(eig, time, tol=1e-7 * max(1.0, np.linalg.norm(A, 2)))]
    if bad.size:
        region = "the closed unit disc" if time.discrete else "the closed left half plane"
        raise StructureError(f"target eigenvalues {_fmt_zeros(bad)} lie outside {region}; "
                             f"choose A with A^T + A = 0 (continuous) or A^T A = I (discrete)")
    O = np.vstack([C @ np.linalg.matrix_power(A, k) for k in range(n_q)])
    return TargetStructure(n_q=n_q, p=p, observability=O, eigenvalues=eig)
