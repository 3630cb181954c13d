"""One study sample's network, drawn from its key: the one definition that studies, shards,
Dask workers, the tuner and a scenario's drawn ``[network]`` (``family = ...``) share.

A sample is a pure function of its key (family, N, delay scale, delay variation, switch
period, index) and the study seed: ``numpy.random.SeedSequence([seed, family index, N,
scale index, sample])`` seeds the graph, the agent types, the delays and the initial
states. The same key gives the same network whatever the batching, the machine or an
interruption in between.

The variation and switch-period axes do not enter the seed: the samples of one (family,
N, scale, index) share their first graph, agent types and initial states across those
groups (common random numbers, so the groups' success rates differ by the variation, not
by the draw), and a sinusoid's nominal delays are the constant draw mapped into
[amplitude, scale tau_bar - amplitude].
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from ..graphs import generate
from .delays import DelayLaw
from .network import GraphSchedule, StudySpec


@dataclass(frozen=True)
class SampleKey:
    """The coordinates of one sample of a study."""

    family: str
    N: int
    delay_scale: float
    sample: int
    variation: str = "constant"      # variation_label of the study's delay_variation entry
    switch_period: float = 0.0       # 0: a fixed graph


def variation_label(v: DelayLaw) -> str:
    """The readable label of a delay law (the ``variation`` column of a study)."""
    return v.label()


def sample_seed(st: StudySpec, key: SampleKey) -> int:
    """The sample's seed, from SeedSequence([seed, family index, N, scale index, index])."""
    fam = st.families.index(key.family)
    sc = st.delay_scale.index(key.delay_scale)
    ss = np.random.SeedSequence([st.seed, fam, key.N, sc, key.sample])
    return int(ss.generate_state(1, dtype=np.uint64)[0] % (2 ** 62))


class DrawnNetwork(NamedTuple):
    """One sample's network: agent types, (first) graph, nominal delays, the seed of its
    initial states, and its delay variation and graph schedule (None: constant, fixed)."""

    types: list
    edges: np.ndarray
    delays: np.ndarray
    x0_seed: int
    variation: DelayLaw | None = None
    schedule: GraphSchedule | None = None


def study_variation(st: StudySpec, key: SampleKey) -> DelayLaw:
    """The study's delay_variation entry that the key's label names."""
    for v in st.delay_variation:
        if variation_label(v) == key.variation:
            return v
    raise ValueError(f"sample key {key} names a variation the study does not have")


def draw_sample(st: StudySpec, tau_bar: float, discrete: bool, key: SampleKey,
                seed: int) -> DrawnNetwork:
    """The network of one sample, from ``seed``: edges of the key's family on N agents,
    types uniform over the study's agent types, delays U[0, scale tau_bar] (continuous)
    or uniform integers 0..floor(scale tau_bar) (discrete), the initial states' seed.

    The key's delay law then maps the draws to its nominal delays and per-agent parameters
    (``DelayLaw.draw``): a sinusoid (amplitude a, period P) takes the same uniform draws u
    into nominal delays a + u (scale tau_bar - 2 a) (continuous; discrete: a + the integer
    draw scaled alike) and phases U[0, 2 pi) drawn after everything else, so tau_i(t)
    stays in [0, scale tau_bar]. A switch period P > 0 adds ceil(T / P) - 1 more graphs of
    the family (from a child seed), one for each later interval of the horizon T."""
    rng = np.random.default_rng(seed)
    edges = generate(key.family, key.N, rng, weights=st.weights)
    types = [st.agent_types[k] for k in rng.integers(0, len(st.agent_types), key.N)]
    hi = key.delay_scale * tau_bar
    if discrete:
        delays = rng.integers(0, int(math.floor(hi + 1e-9)) + 1, key.N).astype(float)
    else:
        delays = rng.uniform(0.0, hi, key.N)
    x0_seed = int(rng.integers(0, 2 ** 31))
    schedule = None
    delays, variation = study_variation(st, key).draw(delays, hi, rng)
    if variation is not None and variation.constant:
        variation = None
    if key.switch_period > 0:
        count = max(1, int(math.ceil(st.T / key.switch_period - 1e-9)))
        child = np.random.default_rng([seed, 1])
        graphs = [edges] + [generate(key.family, key.N, child, weights=st.weights)
                            for _ in range(count - 1)]
        schedule = GraphSchedule(graphs=tuple(graphs), switch_period=key.switch_period)
    return DrawnNetwork(types, edges, delays, x0_seed, variation, schedule)
