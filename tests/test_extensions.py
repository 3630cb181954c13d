"""The public extension points, used from this file alone (no edit of the package): a toy
delay law registered with ``jaxsync.models.register_law`` and a toy graph family
registered with ``jaxsync.graphs.register_family``, each used end to end and checked
against an independent reference, then unregistered.

* The law: a triangle wave tau_i(t) = delays[i] + amplitude tri(t / period + phase_i),
  tri(x) = 1 - 4 |frac(x + 1/4) - 1/2| (period 1, values in [-1, 1], tri(0) = 0 rising,
  like sin), phase_i = ``phases[i]`` in cycles or i / N; |d tau_i / dt| = 4 amplitude /
  period, its rate bound, < 1 so t - tau_i(t) increases. A scenario names it as
  ``delay_variation = { kind = "triangle", ... }``; ``jaxsync.simulate`` runs it on the
  JAX step (the compiled kernel is for constant delays), against tests/reference.py's
  method of steps given the same tau_i(t) as a callable.
* The family: a bidirectional path 0 <-> 1 <-> ... <-> N-1, drawn by a study's sampler
  (``jaxsync.study.sampling.draw_network``) and by a small ``run_study``.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass
from importlib import resources
from typing import Any, ClassVar, NamedTuple

import numpy as np
import pytest

import jaxsync
from jaxsync import ScenarioError
from jaxsync.graphs import (FAMILIES, generate, has_spanning_tree, register_family,
                            unregister_family)
from jaxsync.models import DelayLaw, LawError, law_class, register_law, unregister_law

from designs import shared_design
from reference import simulate_reference_continuous
from test_sim import rel_err

#: run beside the modules sharing Case 2's design and compiled programs (conftest.py)
pytestmark = pytest.mark.shares("paper-case-2")


# --------------------------------------------------------------------------- the toy law

def tri(x, xp=np):
    """The triangle wave of period 1: 0 at x = 0, 1 at 1/4, -1 at 3/4."""
    y = x + 0.25
    return 1.0 - 4.0 * xp.abs(y - xp.floor(y) - 0.5)


class TrianglePacked(NamedTuple):
    """The triangle in steps: nominal (..., N), amp (...,), period (...,; 1 where unused),
    phase (..., N) in cycles."""

    nominal: Any
    amp: Any
    period: Any
    phase: Any


@dataclass(frozen=True)
class Triangle(DelayLaw):
    """tau_i(t) = delays[i] + amplitude tri(t / period + phase_i), continuous time only;
    amplitude >= 0, period > 0, 4 amplitude / period < 1."""

    amplitude: float
    period: float
    phases: tuple[float, ...] | None = None

    kind: ClassVar[str] = "triangle"
    keys: ClassVar[frozenset[str]] = frozenset({"amplitude", "period", "phases"})
    optional: ClassVar[frozenset[str]] = frozenset({"phases"})

    def __post_init__(self):
        A, P = self.amplitude, self.period
        if not (A >= 0 and P > 0 and 4.0 * A / P < 1.0):
            raise LawError(f"triangle: amplitude {A!r}, period {P!r} need amplitude >= 0, "
                           f"period > 0 and 4 amplitude / period < 1",
                           f"has amplitude = {A!r}, period = {P!r}",
                           "give amplitude < period / 4")

    def phases_for(self, N: int) -> np.ndarray:
        return (np.asarray(self.phases, float) if self.phases is not None
                else np.arange(N) / N)

    def tau_at(self, delays, t, *, discrete: bool = False) -> np.ndarray:
        d = np.asarray(delays, float)
        t = np.asarray(t, float)
        return d + self.amplitude * tri(t[..., None] / self.period + self.phases_for(len(d)))

    def delay_range(self, delays, *, discrete: bool = False, horizon=None):
        """Exact: tri over [phase_i, phase_i + horizon / period] reaches 1 where it holds
        a point 1/4 + k, -1 where it holds 3/4 + k, else its values at the ends."""
        d = np.asarray(delays, float)
        x0 = self.phases_for(len(d))
        x1 = x0 + (math.inf if horizon is None else float(horizon) / self.period)
        ends = np.stack([tri(x0), tri(np.where(np.isfinite(x1), x1, x0))])
        top = np.where(np.ceil(x0 - 0.25) + 0.25 <= x1, 1.0, ends.max(axis=0))
        bottom = np.where(np.ceil(x0 - 0.75) + 0.75 <= x1, -1.0, ends.min(axis=0))
        A = self.amplitude
        return float((d + A * bottom).min()), float((d + A * top).max())

    @property
    def rate_bound(self) -> float:
        return 4.0 * self.amplitude / self.period

    @classmethod
    def from_table(cls, src, where, tbl, discrete, N):
        if discrete:
            raise LawError("triangle: continuous time only", "is a triangle in discrete "
                           "time", "use kind = \"sinusoid\" in discrete time")
        phases = tbl.get("phases")
        return cls(amplitude=float(tbl["amplitude"]), period=float(tbl["period"]),
                   phases=None if phases is None else tuple(float(x) for x in phases))

    @classmethod
    def from_json(cls, d):
        return cls(amplitude=float(d["amplitude"]), period=float(d["period"]),
                   phases=tuple(float(x) for x in d["phases"]))

    def for_network(self, delays, discrete):
        law = dataclasses.replace(self, phases=tuple(self.phases_for(len(delays)).tolist()))
        return DelayLaw.for_network(law, delays, discrete)

    @classmethod
    def pack(cls, samples, B, n_agents, h) -> TrianglePacked:
        nominal, phase = np.zeros((B, n_agents)), np.zeros((B, n_agents))
        amp, period = np.zeros(B), np.ones(B)
        for b, law, slot, delays in samples:
            nominal[b, slot] = delays / h
            amp[b], period[b] = law.amplitude / h, law.period / h
            phase[b, slot] = law.phases
        return TrianglePacked(nominal=nominal, amp=amp, period=period, phase=phase)

    @staticmethod
    def steps(p, n, c, xp):
        """nominal + amp tri((n + c) / period + phase), in steps."""
        x = (n + c)[None, :] / p.period + p.phase[:, None]
        return p.nominal[:, None] + p.amp * tri(x, xp)


@pytest.fixture
def triangle():
    register_law(Triangle)
    yield Triangle
    unregister_law(Triangle.kind)


def case2_dict(**network) -> dict:
    """The paper's Case 2 as a dict, its [network] updated with ``network``."""
    text = resources.files("jaxsync").joinpath("scenarios/paper_case2.toml").read_text()
    d = tomllib.loads(text)
    d["network"].update(network)
    return d


# --------------------------------------------------------------------------- the toy family

def bidirectional_path(N, rng, shortcut=1):
    """0 <-> 1 <-> ... <-> N-1, and with ``shortcut`` one more edge 0 -> j, j uniform in
    2..N-1 (a draw from ``rng``, so the sampler's seed decides it)."""
    j = np.arange(N - 1)
    senders, receivers = np.concatenate([j, j + 1]), np.concatenate([j + 1, j])
    if shortcut and N > 2:
        far = int(rng.integers(2, N))
        senders, receivers = np.append(senders, 0), np.append(receivers, far)
    return senders, receivers


@pytest.fixture
def double_path():
    register_family("double_path", bidirectional_path, params=("shortcut",))
    yield "double_path"
    unregister_family("double_path")


# --------------------------------------------------------------------------- the law's tests

def tri_reference(x):
    """The same triangle wave by another formula: (2 / pi) arcsin(sin(2 pi x))."""
    return 2.0 / math.pi * np.arcsin(np.sin(2.0 * math.pi * x))


@pytest.mark.slow
def test_a_registered_delay_law_simulates_like_the_reference(triangle, monkeypatch):
    """Case 2 with tau_i(t) = delays[i] + 0.07 tri(t / 1.9 + i / 5) (rate bound 0.147), from a
    scenario dict, through jaxsync.simulate on the compiled kernel (its per-step tables from
    the law's own ``steps``): within 1e-6 of the reference
    at dt = 0.01 (measured 1.54e-7; 1.65e-6 at dt = 0.02, order 3.4). The kinks of tau_i
    (where tri turns, t = 1.9 (1/4 + k/2 - i/5), inside the steps of dt = 0.01) are
    given to the reference as breakpoints (breakpoint_order 2: within 1e-14 of order 3)."""
    import jaxsync.sim.batch as batch
    A, P, T, dt = 0.07, 1.9, 1.5, 0.01
    sc = jaxsync.scenario_from_dict(case2_dict(delay_variation={
        "kind": "triangle", "amplitude": A, "period": P}) | {
        "simulation": {"T": T, "dt": dt, "seed": 3}})
    assert isinstance(sc.network.variation, Triangle) and sc.network.variation.amplitude == A
    backends = []
    run = batch.run_batch

    def spy(*args, **kw):
        res = run(*args, **kw)
        backends.append((res.backend, res.backend_reason))
        return res

    monkeypatch.setattr(batch, "run_batch", spy)
    r = jaxsync.simulate(sc, design=shared_design(sc), points=16)
    assert backends[0][0] == "kernel", backends     # the law's own steps, no C++ of it
    m = r.model
    delays, ph = np.asarray(m.delays, float), np.asarray(m.variation.phases, float)
    np.testing.assert_allclose(ph, np.arange(5) / 5)
    model = m.to_json()
    assert model["delay_variation"]["kind"] == "triangle"
    kinks = [P * (0.25 + k / 2 - p) for p in ph for k in range(-2, 6)]
    t = np.linspace(0.0, T, 16)
    yref = simulate_reference_continuous(
        model, T, t, tau=lambda s: delays + A * tri_reference(s / P + ph),
        tau_range=(delays - A, delays + A), tau_kinks=kinks, breakpoint_order=2)
    np.testing.assert_allclose(r.t, t)
    assert rel_err(r.y[:, :m.N], yref) < 1e-6


def test_the_law_is_the_scenario_files_and_its_range_is_exact(triangle):
    """A TOML scenario names the law by its kind; its range over [0, T] and its rate
    bound are the law's own; the design report and the delay check read them."""
    text = resources.files("jaxsync").joinpath("scenarios/paper_case2.toml").read_text()
    text = text.replace("delays = [0.1, 0.2, 0.3, 0.4, 0.5]", "delays = [0.1, 0.2, 0.3, 0.4, "
                        "0.5]\ndelay_variation = { kind = \"triangle\", amplitude = 0.1, "
                        "period = 2.0, phases = [0.0, 0.5, 0.25, 0.75, 0.1] }")
    sc = jaxsync.scenario_from_dict(tomllib.loads(text))
    law = sc.network.variation
    assert law == Triangle(amplitude=0.1, period=2.0, phases=(0.0, 0.5, 0.25, 0.75, 0.1))
    assert law.rate_bound == pytest.approx(0.2)
    d = np.array([0.1, 0.2, 0.3, 0.4, 0.5])
    for horizon in (0.1, 0.4, 1.3, None):
        t = np.linspace(0.0, 4.0 if horizon is None else horizon, 20001)
        tau = d + 0.1 * tri_reference(t[:, None] / 2.0 + np.array(law.phases))
        lo, hi = law.delay_range(d, horizon=horizon)
        # the samples lie inside, and miss an extreme by at most the rate times a spacing
        gap = 0.2 * (t[1] - t[0])
        assert lo <= tau.min() <= lo + gap and hi - gap <= tau.max() <= hi, horizon
    np.testing.assert_allclose(law.tau_at(d, t), tau, atol=1e-15)


def test_an_unknown_or_bad_law_is_refused_in_one_line(triangle):
    for table, words in [({"kind": "triangel", "amplitude": 0.1, "period": 2.0},
                          ["'triangel'", "not known", "triangle"]),
                         ({"kind": "triangle", "amplitude": 0.6, "period": 2.0},
                          ["[network] delay_variation", "amplitude < period / 4"])]:
        with pytest.raises(ScenarioError) as exc:
            jaxsync.scenario_from_dict(case2_dict(delay_variation=table))
        msg = str(exc.value)
        assert "\n" not in msg and all(w in msg for w in words), msg


def test_unregistering_forgets_the_law():
    assert law_class("triangle") is None      # the fixture of the tests above removed it
    register_law(Triangle)
    assert law_class("triangle") is Triangle
    unregister_law("triangle")
    assert law_class("triangle") is None
    with pytest.raises(ValueError, match="built-in"):
        unregister_law("sinusoid")


# ------------------------------------------------------------------------ the family's tests

def study_dict(families, **study) -> dict:
    text = resources.files("jaxsync").joinpath("scenarios/paper_study.toml").read_text()
    d = tomllib.loads(text)
    d["study"].update(families=families, **study)
    return d


def test_a_registered_family_is_drawn_by_the_study_sampler(double_path):
    """Every sample of N = 4 and 6: a spanning tree, and exactly the generator's edges for
    the sample's seed (its shortcut drawn first from the seed's stream, the weights next,
    in receiver-major order), as the Family contract says."""
    from jaxsync.study.sampling import all_keys, draw_network, sample_seed
    sc = jaxsync.scenario_from_dict(study_dict([double_path], sizes=[4, 6], samples=3))
    st = sc.study
    keys = all_keys(st)
    assert {k.N for k in keys} == {4, 6} and len(keys) == 6
    for key in keys:
        seed = sample_seed(st, key)
        edges = draw_network(sc, key, seed).edges
        N = key.N
        assert has_spanning_tree(edges, N)
        rng = np.random.default_rng(seed)
        far = int(rng.integers(2, N))
        pairs = sorted({(k, k + 1) for k in range(N - 1)} | {(k + 1, k) for k in range(N - 1)}
                       | {(0, far)}, key=lambda e: (e[1], e[0]))
        np.testing.assert_array_equal(edges[:, :2], np.array(pairs, float))
        np.testing.assert_array_equal(edges[:, 2], rng.uniform(*st.weights, len(pairs)))
    assert "double_path" in FAMILIES and FAMILIES["double_path"].params == ("shortcut",)
    no_shortcut = generate(double_path, 5, 0, shortcut=0)
    assert len(no_shortcut) == 8


def test_a_study_of_the_registered_family_synchronises(double_path, tmp_path):
    """A tiny run_study (N = 4 and 6, 2 samples each) of the toy family: every sample
    synchronises (to 1e-2) within T = 30 (measured median t_sync 18 and 21)."""
    from jaxsync.study.runner import run_study
    sc = jaxsync.scenario_from_dict(study_dict([double_path], sizes=[4, 6], samples=2,
                                               T=30.0, dt=0.02, tol=1e-2, points=16))
    summary = run_study(sc, tmp_path / "o", progress=False, design=shared_design(sc))
    groups = summary["groups"]
    assert [(g["family"], g["N"]) for g in groups] == [(double_path, 4), (double_path, 6)]
    assert all(g["success_rate"] == 1.0 for g in groups), groups


def test_an_unknown_or_broken_family_is_refused_in_one_line(tmp_path):
    """An unknown family, in generate and in a study (closest name suggested), and a
    registered generator that gives no spanning tree or a bad edge list."""
    from jaxsync.study.runner import run_study
    with pytest.raises(ScenarioError) as exc:
        generate("double_pth", 4, 0)
    assert "'double_pth'" in str(exc.value) and "\n" not in str(exc.value)
    sc = jaxsync.scenario_from_dict(study_dict(["strr"]))
    with pytest.raises(ScenarioError) as exc:
        run_study(sc, tmp_path / "o", progress=False)
    msg = str(exc.value)
    assert "['strr']" in msg and "did you mean 'star'?" in msg and "\n" not in msg
    broken = {"two_halves": lambda N, rng: (np.array([0, 2]), np.array([1, 3])),
              "self_loop": lambda N, rng: (np.arange(N), np.arange(N)),
              "floats": lambda N, rng: (np.array([0.5]), np.array([1.0]))}
    try:
        for name, gen in broken.items():
            register_family(name, gen)
            with pytest.raises(ScenarioError) as exc:
                generate(name, 4, 0)
            msg = str(exc.value)
            assert f"graph family '{name}'" in msg and "\n" not in msg, msg
        assert "spanning tree" in str(pytest.raises(
            ScenarioError, generate, "two_halves", 4, 0).value)
    finally:
        for name in broken:
            unregister_family(name)
    assert not set(broken) & set(FAMILIES)
    with pytest.raises(ValueError, match="built-in"):
        unregister_family("ring")
