"""The delay laws tau_i(t) of ``[network] delay_variation`` (docs/formats.md), as types.

Each law is a frozen dataclass, validated once, in its constructor, and carries everything
the rest of the package asks of it: its value :meth:`~DelayLaw.tau_at`, its range over
[0, T] (:meth:`~DelayLaw.delay_range`), its rate bound sup |d tau_i / dt|, its table in a
scenario file (:meth:`~DelayLaw.from_table`) and in ``model.json``, its draw in a study,
and its packing for the simulator with the pure function of the step that reads it
(:meth:`~DelayLaw.pack`, :meth:`~DelayLaw.steps`).

* :class:`Constant`: tau_i(t) = delays[i].
* :class:`Sinusoid`: tau_i(t) = delays[i] + amplitude sin(2 pi t / period + phase_i),
  phase_i = ``phases[i]``, or 2 pi i / N when ``phases`` is None; discrete time:
  tau_i(k) = round(delays[i] + amplitude sin(2 pi k / period + phase_i)), rounding half up
  (floor(x + 1/2)). 2 pi amplitude / period < 1, so t - tau_i(t) increases.
* :class:`Piecewise`: the delay vector is ``delays[r]`` on [r period, (r + 1) period),
  cycling through the rows (``period`` a whole number of steps).

A new law is a subclass with a ``kind``, passed to :func:`register_law`: the file parser,
the study sampler, the packer and the step find it by its kind (:func:`law_class`).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, ClassVar, Mapping, NamedTuple

import numpy as np

from ..errors import ScenarioError
from .values import _fail, _list, _number, check_whole_delays, grid_steps

#: the steps between switches of a sample that never switches (beyond any horizon)
NEVER = 2 ** 30


class LawError(ScenarioError):
    """A delay law's parameters refused by its constructor: ``problem`` and ``fix`` are the
    two halves of the one-line message, so the file parser can name the file and table."""

    def __init__(self, message: str, problem: str, fix: str):
        super().__init__(message)
        self.problem, self.fix = problem, fix


class DelayLaw:
    """The base of the delay laws (a frozen dataclass each; instances are values).

    A subclass sets ``kind`` (its name in files) and ``keys`` (its table's keys besides
    ``kind``), validates its parameters in ``__post_init__`` (raising :class:`LawError`),
    and implements :meth:`tau_at`, :meth:`delay_range`, :attr:`rate_bound`,
    :meth:`from_table`, :meth:`pack` and :meth:`steps`; the other methods have defaults.
    """

    kind: ClassVar[str] = ""
    #: the keys of its ``delay_variation`` table besides ``kind``
    keys: ClassVar[frozenset[str]] = frozenset()
    #: the keys that may be left out
    optional: ClassVar[frozenset[str]] = frozenset()
    #: constant in time (the simulator's packed delay table serves as it is)
    constant: ClassVar[bool] = False
    #: in discrete time, the nominal ``delays`` must be whole steps (a sinusoid's are
    #: rounded per step, so they need not be)
    whole_delays: ClassVar[bool] = True
    #: the table gives the nominal delays (``[network] delays`` may then be left out)
    gives_delays: ClassVar[bool] = False

    # ------------------------------------------------------------------ the law's maths

    def tau_at(self, delays, t, *, discrete: bool = False) -> np.ndarray:
        """tau_i(t) for nominal ``delays`` (N,) at the time(s) ``t`` (steps in discrete
        time): shape ``np.shape(t) + (N,)``, vectorised; whole numbers in discrete time."""
        raise NotImplementedError

    def delay_range(self, delays, *, discrete: bool = False,
                    horizon: float | None = None) -> tuple[float, float]:
        """(smallest, largest) delay over all agents and all t in [0, horizon] (every
        t >= 0 when ``horizon`` is None)."""
        raise NotImplementedError

    @property
    def rate_bound(self) -> float:
        """sup |d tau_i / dt| of the continuous-time law (inf where the delays jump)."""
        raise NotImplementedError

    def label(self) -> str:
        """The readable label of the law (a study's ``variation`` column)."""
        args = ", ".join(f"{f.name}={getattr(self, f.name):g}"
                         for f in dataclasses.fields(self)
                         if isinstance(getattr(self, f.name), (int, float)))
        return f"{self.kind}({args})"

    def record(self) -> list:
        """The law as the study fingerprint hashes it: ``[kind, amplitude, period, phases,
        delays]`` (the fields every law had when the fingerprint was defined; a law
        without one of them gives its default, 0.0 or None), then its other fields."""
        fields = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        head = [self.kind, fields.pop("amplitude", 0.0), fields.pop("period", 0.0),
                fields.pop("phases", None), fields.pop("delays", None)]
        return head + list(fields.values())

    # ------------------------------------------------------------------ files

    @classmethod
    def from_table(cls, src: str, where: str, tbl: Mapping[str, Any], discrete: bool,
                   N: int | None) -> "DelayLaw":
        """The law of a ``delay_variation`` table (its keys checked already; ``N`` None in
        a study, where N varies)."""
        raise NotImplementedError

    def check_delays(self, src: str, where: str, delays: np.ndarray, discrete: bool) -> None:
        """Refuse nominal ``delays`` of a scenario file's table ``where`` ([network]) that
        the law cannot use (a negative tau_i(t), a first row that is not ``delays``)."""
        lo = self.delay_range(delays, discrete=discrete)[0]
        if lo < 0:
            raise _fail(src, f"{where} delay_variation", f"makes a delay {lo:g} < 0",
                        "give larger delays")

    def initial_delays(self) -> np.ndarray:
        """The delays at t = 0 (for a law that ``gives_delays``)."""
        raise NotImplementedError

    def on_grid(self) -> tuple[tuple[str, float], ...]:
        """(key, value) of each of its times that must be a whole number of steps."""
        return ()

    def check_in_study(self, src: str, where: str, scale: float, tau_bar: float) -> None:
        """Refuse the law in a study whose smallest delay_scale is ``scale``."""

    def to_json(self) -> dict | None:
        """Its ``delay_variation`` entry of ``model.json`` (None: the constant delays)."""
        return {"kind": self.kind, **{f.name: getattr(self, f.name)
                                      for f in dataclasses.fields(self)}}

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> "DelayLaw":
        """Inverse of :meth:`to_json`."""
        return cls(**{f.name: d[f.name] for f in dataclasses.fields(cls) if f.name in d})

    # ------------------------------------------------------------------ networks, studies

    def for_network(self, delays: np.ndarray, discrete: bool) -> "DelayLaw":
        """The law of one network with nominal ``delays`` (N,), its per-agent parameters
        written out (``assemble``); a ScenarioError where it does not fit the network."""
        lo = self.delay_range(delays, discrete=discrete)[0]
        if lo < 0:
            raise ScenarioError(f"assemble: the {self.kind} variation makes a delay "
                                f"{lo:g} < 0; input delays are non-negative")
        return self

    def draw(self, delays: np.ndarray, hi: float, rng: np.random.Generator
             ) -> tuple[np.ndarray, "DelayLaw | None"]:
        """A study sample's nominal delays and law from its draw ``delays`` in [0, hi]
        (``rng`` continues the sample's stream). The default takes both as they are."""
        return delays, self

    # ------------------------------------------------------------------ the simulator

    @classmethod
    def pack(cls, samples: list, B: int, n_agents: int, h: float) -> NamedTuple:
        """The arrays the step reads, leading axis the batch's B samples: ``samples``
        lists (b, law, slot, delays) for those of this kind (slot: each agent's place
        among ``n_agents``; delays: the nominal ones); the others get harmless values
        (the step does not use them). Times in steps of ``h``."""
        raise NotImplementedError

    @staticmethod
    def steps(packed: Any, n, c, xp) -> Any:
        """(N, len(c)) delays in steps at t_n + c h of one sample (``packed``: its slice
        of :meth:`pack`), a pure function of ``xp`` (numpy or jax.numpy) arrays."""
        raise NotImplementedError


_LAWS: dict[str, type[DelayLaw]] = {}


def register_law(cls: type[DelayLaw]) -> type[DelayLaw]:
    """Make the law ``cls`` known by its ``kind`` to files, studies and the simulator
    (usable as a class decorator); a kind is registered once."""
    if not (isinstance(cls, type) and issubclass(cls, DelayLaw)) or not cls.kind:
        raise TypeError("register_law takes a DelayLaw subclass with a kind")
    if cls.kind in _LAWS and _LAWS[cls.kind] is not cls:
        raise ValueError(f"a delay law of kind {cls.kind!r} is registered already")
    _LAWS[cls.kind] = cls
    return cls


def unregister_law(kind: str) -> None:
    """Forget the law ``kind`` (the built-in laws stay)."""
    if kind in _BUILTIN:
        raise ValueError(f"the built-in delay law {kind!r} cannot be unregistered")
    _LAWS.pop(kind, None)


def law_kinds() -> tuple[str, ...]:
    """The kinds of the registered laws, in registration order."""
    return tuple(_LAWS)


def law_class(kind: str) -> type[DelayLaw] | None:
    """The law registered as ``kind`` (None: none)."""
    return _LAWS.get(kind) if isinstance(kind, str) else None


# ---------------------------------------------------------------------------- the laws

def _real(x: Any) -> bool:
    """A finite real number (not a bool)."""
    return (isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(x, bool)
            and math.isfinite(x))


def _round_half_up(x):
    return np.floor(np.asarray(x, dtype=float) + 0.5)


class ConstantPacked(NamedTuple):
    """Nothing: constant delays keep the packed delay table."""


@register_law
@dataclass(frozen=True)
class Constant(DelayLaw):
    """tau_i(t) = delays[i]."""

    kind: ClassVar[str] = "constant"
    constant: ClassVar[bool] = True

    def tau_at(self, delays, t, *, discrete: bool = False) -> np.ndarray:
        d = np.asarray(delays, dtype=float)
        t = np.asarray(t, dtype=float)
        return np.broadcast_to(d, t.shape + d.shape).copy()

    def delay_range(self, delays, *, discrete: bool = False,
                    horizon: float | None = None) -> tuple[float, float]:
        d = np.asarray(delays, dtype=float)
        return float(d.min()), float(d.max())

    @property
    def rate_bound(self) -> float:
        return 0.0

    def label(self) -> str:
        return "constant"

    @classmethod
    def from_table(cls, src, where, tbl, discrete, N) -> "Constant":
        return CONSTANT

    def to_json(self) -> None:
        return None

    @classmethod
    def pack(cls, samples, B, n_agents, h) -> ConstantPacked:
        return ConstantPacked()


#: the variation of constant delays (a study's default axis)
CONSTANT = Constant()


class SinusoidPacked(NamedTuple):
    """A sinusoid in steps: nominal (..., N), amp (...,), period (..., ; 1 where unused),
    phase (..., N)."""

    nominal: Any
    amp: Any
    period: Any
    phase: Any


@register_law
@dataclass(frozen=True)
class Sinusoid(DelayLaw):
    """tau_i(t) = delays[i] + amplitude sin(2 pi t / period + phase_i) (phases None:
    phase_i = 2 pi i / N), rounded half up per step in discrete time. Needs amplitude >= 0,
    period > 0 and 2 pi amplitude / period < 1 (t - tau_i(t) increases)."""

    amplitude: float
    period: float
    phases: tuple[float, ...] | None = None

    kind: ClassVar[str] = "sinusoid"
    keys: ClassVar[frozenset[str]] = frozenset({"amplitude", "period", "phases"})
    optional: ClassVar[frozenset[str]] = frozenset({"phases"})
    whole_delays: ClassVar[bool] = False

    def __post_init__(self):
        A, P = self.amplitude, self.period
        if not (_real(A) and _real(P) and A >= 0 and P > 0):
            raise LawError(f"sinusoid: amplitude = {A!r} and period = {P!r} need to be "
                           f"finite numbers, amplitude >= 0 and period > 0",
                           f"has amplitude = {A!r}, period = {P!r}",
                           "give a finite amplitude >= 0 and period > 0")
        if 2.0 * math.pi * A / P >= 1.0:
            raise LawError(
                f"sinusoid: amplitude {A:g} and period {P:g} give 2 pi amplitude / period = "
                f"{2.0 * math.pi * A / P:.6g}; it needs 2 pi amplitude / period < 1 "
                f"(t - tau(t) must increase)",
                f"has 2 pi amplitude / period = {2.0 * math.pi * A / P:.6g} >= 1, so "
                f"t - tau(t) does not always increase (a delayed input would run backwards)",
                f"give amplitude < period / (2 pi) = {P / (2.0 * math.pi):.6g} or a longer "
                f"period")

    def phases_for(self, N: int) -> np.ndarray:
        """The phases: ``phases`` when given, else 2 pi i / N, i = 0..N-1."""
        if self.phases is not None:
            return np.asarray(self.phases, dtype=float)
        return 2.0 * math.pi * np.arange(N) / N

    def tau_at(self, delays, t, *, discrete: bool = False) -> np.ndarray:
        d = np.asarray(delays, dtype=float)
        t = np.asarray(t, dtype=float)
        ph = self.phases_for(len(d))
        tau = d + self.amplitude * np.sin(2.0 * math.pi * t[..., None] / self.period + ph)
        return _round_half_up(tau) if discrete else tau

    def delay_range(self, delays, *, discrete: bool = False,
                    horizon: float | None = None) -> tuple[float, float]:
        """Exact, except a discrete sinusoid without a horizon: then the bounds
        round(delays[i] -+ amplitude) (what rounding can reach; the steps need not hit the
        sine's extremes)."""
        d = np.asarray(delays, dtype=float)
        A, ph = self.amplitude, self.phases_for(len(d))
        if discrete:
            if horizon is None:
                return float(_round_half_up(d - A).min()), float(_round_half_up(d + A).max())
            tau = self.tau_at(d, np.arange(int(horizon) + 1), discrete=True)
            return float(tau.min()), float(tau.max())
        length = math.inf if horizon is None else 2.0 * math.pi * float(horizon) / self.period
        lo, hi = _sin_range(ph, length)
        return float((d + A * lo).min()), float((d + A * hi).max())

    @property
    def rate_bound(self) -> float:
        """2 pi amplitude / period (< 1 by construction)."""
        return 2.0 * math.pi * self.amplitude / self.period

    def label(self) -> str:
        return f"sinusoid(amplitude={self.amplitude:g}, period={self.period:g})"

    @classmethod
    def from_table(cls, src, where, tbl, discrete, N) -> "Sinusoid":
        A = _number(src, where, "amplitude", tbl["amplitude"], nonneg=True)
        P = _number(src, where, "period", tbl["period"], positive=True)
        law = cls(amplitude=A, period=P)
        if "phases" in tbl:
            if N is None:
                raise _fail(src, where, "gives phases, but a study's N varies",
                            "leave phases out (phase_i = 2 pi i / N)")
            raw = _list(src, where, "phases", tbl["phases"])
            if len(raw) != N:
                raise _fail(src, where, f"phases has {len(raw)} entries for N = {N} agents",
                            "give one phase (radians) per agent")
            law = dataclasses.replace(law, phases=tuple(
                _number(src, where, f"phases[{k}]", v) for k, v in enumerate(raw)))
        return law

    def check_delays(self, src, where, delays, discrete) -> None:
        low = self.delay_range(delays, discrete=discrete)[0]
        if low < 0:
            i = int(np.argmin(delays))
            raise _fail(src, f"{where} delay_variation", f"makes agent {i}'s delay "
                        f"negative (delays[{i}] = {delays[i]:g} minus amplitude "
                        f"{self.amplitude:g}{' rounds to' if discrete else ' is'} "
                        f"{low:g})", (f"give amplitude < {float(delays.min()) + 0.5:g} (the "
                        f"smallest delay + 1/2)" if discrete else f"give amplitude <= "
                        f"{float(delays.min()):g} (the smallest delay)") + " or larger delays")

    def check_in_study(self, src, where, scale, tau_bar) -> None:
        """A study's sinusoid draws its nominal delays from U[amplitude, scale tau_bar -
        amplitude] (so tau_i(t) stays in [0, scale tau_bar]): every scale needs
        scale tau_bar >= 2 amplitude."""
        low = scale * tau_bar
        if low < 2.0 * self.amplitude:
            raise _fail(src, where,
                        f"amplitude = {self.amplitude:g} needs nominal delays in [amplitude, "
                        f"scale * tau_bar - amplitude], empty for delay_scale "
                        f"{scale:g} (scale * tau_bar = {low:g})",
                        f"give an amplitude of at most {low / 2:g} or larger delay_scale")

    def to_json(self) -> dict:
        """Its ``delay_variation`` entry: ``model.json``'s sinusoid has its phases written
        out (``for_network``); a law without them writes ``"phases": null`` (the default
        2 pi i / N), which :meth:`from_json` reads back as None."""
        phases = None if self.phases is None else [float(x) for x in self.phases]
        return {"kind": "sinusoid", "amplitude": float(self.amplitude),
                "period": float(self.period), "phases": phases}

    @classmethod
    def from_json(cls, d) -> "Sinusoid":
        phases = d.get("phases")
        return cls(amplitude=float(d["amplitude"]), period=float(d["period"]),
                   phases=None if phases is None else tuple(float(x) for x in phases))

    def for_network(self, delays, discrete) -> "Sinusoid":
        N = len(delays)
        ph = self.phases_for(N)
        if ph.shape != (N,) or not np.all(np.isfinite(ph)):
            raise ScenarioError(f"assemble: the sinusoid has {ph.size} phases for {N} "
                                f"agents; give one per agent")
        law = dataclasses.replace(self, phases=tuple(float(x) for x in ph))
        return DelayLaw.for_network(law, delays, discrete)

    def draw(self, delays, hi, rng):
        """Nominal delays a + u (hi - 2 a) from the draws u in [0, hi] (so tau_i(t) stays
        in [0, hi]) and phases U[0, 2 pi), drawn after everything else."""
        a = self.amplitude
        delays = a + delays * (hi - 2.0 * a) / hi if hi > 0 else np.full(len(delays), a)
        return delays, dataclasses.replace(
            self, phases=tuple(rng.uniform(0.0, 2.0 * math.pi, len(delays))))

    @classmethod
    def pack(cls, samples, B, n_agents, h) -> SinusoidPacked:
        nominal = np.zeros((B, n_agents))
        amp = np.zeros(B)
        period = np.ones(B)
        phase = np.zeros((B, n_agents))
        for b, law, slot, delays in samples:
            nominal[b, slot] = delays / h
            amp[b] = law.amplitude / h
            period[b] = law.period / h
            phase[b, slot] = law.phases
        return SinusoidPacked(nominal=nominal, amp=amp, period=period, phase=phase)

    @staticmethod
    def steps(p, n, c, xp):
        """nominal + amp sin(2 pi (n + c) / period + phase), in steps."""
        wave = p.amp * xp.sin(2.0 * xp.pi * (n + c)[None, :] / p.period + p.phase[:, None])
        return p.nominal[:, None] + wave


def _sin_range(phi: np.ndarray, length: float) -> tuple[np.ndarray, np.ndarray]:
    """(min, max) of sin over [phi, phi + length] per entry of phi (length >= 0)."""
    if length >= 2.0 * math.pi:
        return -np.ones_like(phi), np.ones_like(phi)
    ends = np.stack([np.sin(phi), np.sin(phi + length)])
    lo, hi = ends.min(axis=0), ends.max(axis=0)
    two = 2.0 * math.pi
    peak = np.ceil((phi - math.pi / 2) / two) * two + math.pi / 2     # first peak >= phi
    trough = np.ceil((phi + math.pi / 2) / two) * two - math.pi / 2
    hi = np.where(peak <= phi + length, 1.0, hi)
    lo = np.where(trough <= phi + length, -1.0, lo)
    return lo, hi


class PiecewisePacked(NamedTuple):
    """Piecewise-constant delays in steps: rows (..., R, N), n_rows (...,) rows in use,
    piece_steps (...,) steps per row."""

    rows: Any
    n_rows: Any
    piece_steps: Any


@register_law
@dataclass(frozen=True)
class Piecewise(DelayLaw):
    """The delay vector ``delays[r]`` on [r period, (r + 1) period), cycling through the
    rows: a non-empty tuple of equally long rows of finite delays >= 0, period > 0."""

    period: float
    delays: tuple[tuple[float, ...], ...]

    kind: ClassVar[str] = "piecewise"
    keys: ClassVar[frozenset[str]] = frozenset({"period", "delays"})
    gives_delays: ClassVar[bool] = True

    def __post_init__(self):
        P = self.period
        if not (_real(P) and P > 0):
            raise LawError(f"piecewise: period = {P!r} is not a finite number > 0",
                           f"has period = {P!r}", "give a period > 0")
        try:
            rows = np.asarray(self.delays, dtype=float)
        except (TypeError, ValueError):
            rows = np.zeros((0, 0))
        if rows.ndim != 2 or rows.size == 0 or not np.all(np.isfinite(rows)) \
                or np.any(rows < 0):
            raise LawError("piecewise: delays must be a non-empty list of equally long rows "
                           "of finite delays >= 0", "has delays that are not rows of finite "
                           "delays >= 0", "give delays = [[...], ...], one delay per agent")

    def tau_at(self, delays, t, *, discrete: bool = False) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        rows = np.asarray(self.delays, dtype=float)
        r = np.floor(t / self.period + 1e-9).astype(np.int64) % len(rows)
        return rows[r]

    def delay_range(self, delays, *, discrete: bool = False,
                    horizon: float | None = None) -> tuple[float, float]:
        rows = np.asarray(self.delays, dtype=float)
        if horizon is not None:
            rows = rows[:min(len(rows), int(math.floor(horizon / self.period + 1e-9)) + 1)]
        return float(rows.min()), float(rows.max())

    @property
    def rate_bound(self) -> float:
        """inf: the delays jump."""
        return math.inf

    def label(self) -> str:
        return f"piecewise(period={self.period:g}, rows={len(self.delays)})"

    @classmethod
    def from_table(cls, src, where, tbl, discrete, N) -> "Piecewise":
        if N is None:
            raise _fail(src, where, "is piecewise, whose rows give one delay per agent, but "
                        "a study's N varies", "use kind = \"sinusoid\" or \"constant\" in a "
                        "study")
        P = _number(src, where, "period", tbl["period"], positive=True, integer=discrete)
        rows = []
        for r, row in enumerate(_list(src, where, "delays", tbl["delays"])):
            if not isinstance(row, (list, tuple)) or len(row) != N:
                got = f"{len(row)} entries" if isinstance(row, (list, tuple)) else repr(row)
                raise _fail(src, where, f"delays[{r}] has {got} for N = {N} agents",
                            "give each row one delay per agent")
            rows.append(tuple(_number(src, where, f"delays[{r}][{i}]", v, nonneg=True,
                                      integer=discrete) for i, v in enumerate(row)))
        return cls(period=P, delays=tuple(rows))

    def initial_delays(self) -> np.ndarray:
        return np.asarray(self.delays[0], dtype=float)

    def check_delays(self, src, where, delays, discrete) -> None:
        if not np.array_equal(delays, self.initial_delays()):
            raise _fail(src, where, "delays differs from "
                        "the first row of the piecewise delay_variation (the delays at "
                        "t = 0)", "leave delays out (the rows give the delays) or make it "
                        "the first row")

    def on_grid(self) -> tuple[tuple[str, float], ...]:
        return (("period", self.period),)

    def to_json(self) -> dict:
        return {"kind": "piecewise", "period": float(self.period),
                "delays": [[float(x) for x in r] for r in self.delays]}

    @classmethod
    def from_json(cls, d) -> "Piecewise":
        return cls(period=float(d["period"]),
                   delays=tuple(tuple(float(x) for x in r) for r in d["delays"]))

    def for_network(self, delays, discrete) -> "Piecewise":
        N = len(delays)
        rows = np.asarray(self.delays, float)
        if rows.shape[1] != N:
            raise ScenarioError(f"assemble: piecewise delays need rows of {N} delays and a "
                                f"period > 0")
        if discrete:
            check_whole_delays(rows, N)
        if not np.array_equal(rows[0], delays):
            raise ScenarioError("assemble: the piecewise variation's first row must equal "
                                "the delays (those at t = 0)")
        return DelayLaw.for_network(self, delays, discrete)

    @classmethod
    def pack(cls, samples, B, n_agents, h) -> PiecewisePacked:
        R = max(len(law.delays) for _, law, _, _ in samples)
        rows = np.zeros((B, R, n_agents))
        n_rows = np.ones(B, np.int32)
        piece_steps = np.full(B, NEVER, np.int32)
        for b, law, slot, _ in samples:
            rows[b, :len(law.delays)][:, slot] = np.asarray(law.delays, float) / h
            n_rows[b] = len(law.delays)
            piece_steps[b] = grid_steps(law.period, h, "the piecewise period")
        return PiecewisePacked(rows=rows, n_rows=n_rows, piece_steps=piece_steps)

    @staticmethod
    def steps(p, n, c, xp):
        """rows[(n // piece_steps) % n_rows]: a row is chosen at the step's start, so a
        piecewise delay is constant over a step."""
        nominal = xp.take(p.rows, (n // p.piece_steps) % p.n_rows, axis=0)
        return xp.broadcast_to(nominal[:, None], nominal.shape + c.shape)


_BUILTIN = frozenset(_LAWS)


# ------------------------------------------------- functions of a law or None (constant)

def DelayVariation(kind: str, **params: Any) -> DelayLaw:
    """The law of ``kind`` with ``params`` (``DelayVariation("sinusoid", amplitude=0.1,
    period=2.0)``): the registered law's constructor, found by its kind."""
    cls = law_class(kind)
    if cls is None:
        raise ScenarioError(f"delay variation kind {kind!r} is not known; use one of "
                            f"{', '.join(law_kinds())}")
    return CONSTANT if cls is Constant and not params else cls(**params)


def _law(variation: DelayLaw | None) -> DelayLaw:
    return CONSTANT if variation is None else variation


def tau_at(variation: DelayLaw | None, delays, t, *, discrete: bool = False) -> np.ndarray:
    """The delays tau_i(t) of a delay law (None: constant) for base delays ``delays``
    (N,) at the time(s) ``t`` (steps in discrete time): shape ``np.shape(t) + (N,)``,
    vectorised. Discrete values are whole numbers (as floats)."""
    return _law(variation).tau_at(delays, t, discrete=discrete)


def delay_range(variation: DelayLaw | None, delays, *, discrete: bool = False,
                horizon: float | None = None) -> tuple[float, float]:
    """(smallest, largest) delay over all agents and all times t in [0, horizon] (every
    t >= 0 when ``horizon`` is None), for the same arguments as :func:`tau_at`.

    The simulator's certificate check uses the largest (the warning "outside the
    certificate" when it exceeds tau_bar); a negative smallest one is refused at load.
    """
    return _law(variation).delay_range(delays, discrete=discrete, horizon=horizon)


def max_delay(variation: DelayLaw | None, delays, *, discrete: bool = False,
              horizon: float | None = None) -> float:
    """The largest delay of any agent at any time in [0, horizon]: :func:`delay_range`'s
    upper end (what ``certificate_warnings`` compares with tau_bar and the margins)."""
    return delay_range(variation, delays, discrete=discrete, horizon=horizon)[1]
