"""Agent and target models as arrays: :class:`LinearSystem`, :class:`Target` and their
normalisation from arrays, dicts, tuples or python-control objects.

All NumPy input is normalised here, once, with named shape checks (the python-control
convention). Every problem raises :class:`~jaxsync.errors.ScenarioError` with one line that
names the source, the key and the fix, e.g.::

    paper.toml: [agents.a3] B has 4 rows but A is 5x5; give B one row per state
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from ..errors import ScenarioError
from .time import check_time
from .values import _check_keys, _fail

_SYSTEM_KEYS = {"A", "B", "C", "Cm"}


@dataclass(frozen=True, eq=False)
class LinearSystem:
    """An agent model ``s x = A x + B u, y = C x, z = Cm x`` (paper eqs. `hete_sys`, `local`).

    ``s`` is d/dt in continuous time and the forward shift in discrete time; ``Cm``
    defaults to the identity (the full state is measured).
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    Cm: np.ndarray

    @property
    def n(self) -> int:
        return self.A.shape[0]

    @property
    def m(self) -> int:
        return self.B.shape[1]

    @property
    def p(self) -> int:
        return self.C.shape[0]

    @property
    def q(self) -> int:
        return self.Cm.shape[0]

    @property
    def full_state(self) -> bool:
        """True when ``Cm`` is the identity (no observer needed)."""
        return self.q == self.n and np.array_equal(self.Cm, np.eye(self.n))


@dataclass(frozen=True, eq=False)
class Target:
    """The common target model ``s xbar = A xbar + B v, y = C xbar`` (docs/math.md
    section 3)."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray

    @property
    def n(self) -> int:
        return self.A.shape[0]

    @property
    def p(self) -> int:
        return self.C.shape[0]



#: largest entry magnitude of a model: the design forms Markov parameters C A^k B and
#: Riccati/Gramian products (squares of these), which overflow double precision (1.8e308)
#: for entries much beyond the square root of it
MAX_ENTRY = 1e150


def _entries_numeric(value: Any) -> bool:
    """True when ``value`` is a (nested) sequence or array of real numbers only: strings,
    booleans, None and complex numbers are not matrix entries (NumPy would coerce them)."""
    if isinstance(value, np.ndarray):
        return value.dtype.kind in "iuf"
    if isinstance(value, (list, tuple)):
        return all(_entries_numeric(v) for v in value)
    if isinstance(value, (bool, np.bool_)):
        return False
    return isinstance(value, (int, float, np.integer, np.floating))


def _matrix(src: str, where: str, key: str, value: Any) -> np.ndarray:
    """A finite 2-D float matrix of real numbers (no strings, booleans or complex
    entries); scalars and flat lists are refused (shapes matter)."""
    if isinstance(value, np.ndarray) and value.dtype.kind == "c":
        if np.any(np.imag(value) != 0):
            raise _fail(src, where, f"{key} has complex entries",
                        "give a real matrix (jaxsync models are real)")
        value = np.real(value)
    if isinstance(value, np.ndarray) and value.dtype == object:
        value = value.tolist()
    if not _entries_numeric(value):
        raise _fail(src, where, f"{key} is not a numeric matrix (it has entries that are "
                    f"not real numbers: strings, booleans or complex)",
                    "write it as a list of equally long rows of numbers")
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise _fail(src, where, f"{key} is not a numeric matrix",
                    "write it as a list of equally long rows of numbers") from None
    if arr.ndim != 2 or arr.size == 0:
        raise _fail(src, where,
                    f"{key} must be a non-empty 2-D matrix (got shape {arr.shape})",
                    "write it as a list of rows, e.g. [[0], [1]] for a column")
    if not np.all(np.isfinite(arr)):
        raise _fail(src, where, f"{key} has non-finite entries (nan or inf)",
                    "replace them with finite numbers")
    big = float(np.max(np.abs(arr)))
    if big > MAX_ENTRY:
        raise _fail(src, where, f"{key} has an entry of magnitude {big:.3g}, beyond the "
                    f"{MAX_ENTRY:.0e} that the design's products of matrices can hold in "
                    f"double precision", "rescale the model (units of time, states or "
                    "outputs) so its entries are smaller")
    return arr


def make_system(A: Any, B: Any, C: Any, Cm: Any = None, *, src: str = "<model>",
                where: str = "agent") -> LinearSystem:
    """Normalise and shape-check an agent model given as arrays."""
    A = _matrix(src, where, "A", A)
    n = A.shape[0]
    if A.shape != (n, n):
        raise _fail(src, where, f"A must be square (got {A.shape[0]}x{A.shape[1]})",
                    "give an n x n matrix")
    B = _matrix(src, where, "B", B)
    if B.shape[0] != n:
        raise _fail(src, where, f"B has {B.shape[0]} rows but A is {n}x{n}",
                    "give B one row per state")
    C = _matrix(src, where, "C", C)
    if C.shape[1] != n:
        raise _fail(src, where, f"C has {C.shape[1]} columns but A is {n}x{n}",
                    "give C one column per state")
    if Cm is None:
        Cm = np.eye(n)
    else:
        Cm = _matrix(src, where, "Cm", Cm)
        if Cm.shape[1] != n:
            raise _fail(src, where, f"Cm has {Cm.shape[1]} columns but A is {n}x{n}",
                        "give Cm one column per state")
    return LinearSystem(A, B, C, Cm)


def _is_transfer_function(model: Any) -> bool:
    return (hasattr(model, "num") and hasattr(model, "den") and not hasattr(model, "A")
            and type(model).__module__.split(".")[0] == "control")


def _from_transfer_function(model: Any, where: str) -> Any:
    """A python-control ``TransferFunction`` as a minimal ``StateSpace`` (control.tf2ss:
    a realization of the same transfer matrix), or a ScenarioError when it is improper."""
    import control
    try:
        return control.tf2ss(model)
    except Exception as exc:   # control raises ValueError / slycot errors for improper TFs
        raise _fail("<model>", where, f"is a TransferFunction that has no state-space "
                    f"realization ({type(exc).__name__}: {str(exc).splitlines()[0]})",
                    "give a proper transfer function or a StateSpace") from None


def as_system(model: Any, *, name: str = "agent", time: str | None = None) -> LinearSystem:
    """Accept an agent model as a :class:`LinearSystem`, a tuple ``(A, B, C[, Cm])``, a dict
    with keys A, B, C[, Cm], a python-control ``StateSpace`` (D must be zero) or
    ``TransferFunction`` (realised by ``control.tf2ss``; strictly proper).
    """
    where = f"agent '{name}'"
    if time is not None:
        time = check_time(time)
    if isinstance(model, LinearSystem):
        return model
    if isinstance(model, Target):
        return make_system(model.A, model.B, model.C, where=where)
    if _is_transfer_function(model):
        model = _from_transfer_function(model, where)
    if isinstance(model, Mapping):
        _check_keys("<model>", where, model, _SYSTEM_KEYS)
        for k in ("A", "B", "C"):
            if k not in model:
                raise _fail("<model>", where, f"is missing {k}", f"give {k}")
        return make_system(model["A"], model["B"], model["C"], model.get("Cm"), where=where)
    if isinstance(model, (tuple, list)) and len(model) in (3, 4):
        return make_system(*model, where=where)
    if all(hasattr(model, k) for k in ("A", "B", "C", "D")):  # python-control StateSpace
        D = np.asarray(model.D, dtype=float)
        if D.size and np.any(D != 0):
            raise _fail("<model>", where, "has a nonzero feedthrough D",
                        "jaxsync handles strictly proper agents (D = 0) only")
        dt = getattr(model, "dt", 0)
        if time is not None:
            is_discrete = dt not in (0, None)
            if is_discrete != check_time(time).discrete:
                raise _fail("<model>", where,
                            f"is a {'discrete' if is_discrete else 'continuous'}"
                            f"-time StateSpace but the scenario is {time}",
                            "convert it (e.g. control.c2d) or change 'time'")
        return make_system(model.A, model.B, model.C, where=where)
    raise _fail("<model>", where, f"has unsupported type {type(model).__name__}",
                "give arrays (A, B, C[, Cm]), a dict, a LinearSystem or a control.StateSpace")


def make_target(A: Any, B: Any, C: Any, *, src: str = "<model>",
                where: str = "[target]") -> Target:
    """Normalise and shape-check the target model."""
    s = make_system(A, B, C, None, src=src, where=where)
    return Target(s.A, s.B, s.C)


def as_target(model: Any, *, time: str | None = None) -> Target:
    """The target model from a :class:`Target` or anything :func:`as_system` accepts
    (a ``Cm`` other than the identity is refused: the target has no measurement)."""
    if isinstance(model, Target):
        return model
    s = as_system(model, name="target", time=time)
    if not s.full_state:
        raise ScenarioError("target: has a measurement matrix Cm; the target model is "
                            "(A, B, C) only, leave Cm out")
    return Target(s.A, s.B, s.C)
