"""One batch of a study: its padded layout, its simulation, and its rows stored.

The in-process study (:mod:`jaxsync.study.runner`) and the Dask runner
(:mod:`jaxsync.study.dask_runner`) run the same batches through these functions: every
batch of one size has the same layout (:func:`group_layout`) and sample count
(:func:`batch_plan`), hence one compiled program;
:func:`simulate_chunk` turns a batch into rows of the ``samples`` and ``traces`` tables and
:func:`store_chunk` writes them in one transaction.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..design.scenario_design import Design
from ..models import Scenario, StudySpec, max_delay
from .sampling import SampleKey, draw_network, round_up, sample_seed
from ..sim.network import NetworkModel, assemble, pack

__all__ = ["BATCH_AGENTS", "DrawnSample", "MAX_BATCH", "batch_plan", "draw_group",
           "edge_count", "group_layout", "simulate_chunk"]


@dataclass(frozen=True)
class DrawnSample:
    """One sample's key, seed, assembled network and largest delay."""

    key: SampleKey
    seed: int
    model: NetworkModel
    max_delay: float


def draw_group(scenario: Scenario, d: Design, keys: list[SampleKey]) -> list[DrawnSample]:
    """The samples of ``keys``: seed, network (:func:`jaxsync.study.sampling.draw_network`) and
    its assembled closed loop."""
    out = []
    for k in keys:
        seed = sample_seed(scenario.study, k)
        net = draw_network(scenario, k, seed)
        # generate() returned the graph with a spanning tree, so assemble need not check it
        model = assemble(d, net.types, net.edges, net.delays, seed=net.x0_seed,
                         variation=net.variation, schedule=net.schedule, graph_checked=True)
        out.append(DrawnSample(k, seed, model,
                               max_delay(net.variation, net.delays,
                                         discrete=scenario.discrete,
                                         horizon=float(scenario.study.T))))
    return out


#: agents per batch (samples x N) by default: large enough that a batch's kernel calls
#: outweigh its fixed costs, small enough for the history buffers (tens of MB)
BATCH_AGENTS = 50_000
MAX_BATCH = 400


def batch_plan(n: int, N: int, batch_size: int | None) -> tuple[int, int]:
    """``(batches, size)`` for ``n`` samples of N agents: at most ``batch_size`` (default
    BATCH_AGENTS // N, at most MAX_BATCH) samples per batch, split evenly, so every batch of
    a size has the same number of samples (the last one padded): one compiled program."""
    bs = batch_size or max(1, min(MAX_BATCH, BATCH_AGENTS // N))
    batches = -(-n // bs)
    return batches, -(-n // batches)


def edge_count(edges, schedule) -> int:
    """The most edges of a sample's graphs (its schedule's, or its one graph)."""
    return max(len(g) for g in (schedule.graphs if schedule is not None else (edges,)))


def group_layout(st: StudySpec, types: list, n_edges: list[int]) -> tuple[tuple, int]:
    """The padded layout every batch of one size shares: type slots (the most agents of
    each type in one sample, rounded up to 8) and edges (the most, rounded up to 64), from
    the samples' agent types and edge counts."""
    slots = tuple(round_up(max(1, max(sum(1 for t in ty if t == name) for ty in types)), 8)
                  for name in st.agent_types)
    return slots, round_up(max(n_edges), 64)


def simulate_chunk(st: StudySpec, chunk: list[DrawnSample], size: int, slots: tuple,
                   n_edges: int, dt: float, points: int, tau_max: float):
    """Simulate one batch (padded to ``size`` samples with copies of its last, which are
    not returned): ``(rows, traces, t grid)`` of the ``samples`` and ``traces`` tables."""
    batch = [s.model for s in chunk]
    batch += [batch[-1]] * (size - len(batch))     # padding rows, not stored
    pk = pack(batch, dt, tau_max=tau_max, type_slots=slots, n_edges=n_edges,
              type_names=st.agent_types)
    from ..sim.batch import run_batch    # JAX: imported by the first batch, so a study
    # refused after its design (a size too large for memory) never imports it
    r = run_batch(pk, st.T, dt, tol=st.tol, points=points, record_y=False,
                  dtype=st.dtype, progress=False)
    rows, traces = [], []
    for b, s in enumerate(chunk):
        k = s.key
        ts = r.t_sync[b]
        conv = bool(np.isfinite(ts)) and not bool(r.diverged[b])
        ef = r.sync_error_final[b]
        rows.append((k.family, k.N, k.sample, s.seed, k.delay_scale, s.max_delay,
                     float(r.sync_error_initial[b]),
                     float(ef) if np.isfinite(ef) else None,
                     float(ts) if conv else None, int(conv), int(r.diverged[b]),
                     k.variation, float(k.switch_period)))
        traces.append((k.family, k.N, k.sample, k.delay_scale,
                       r.sync_error[b].astype(np.float32).tobytes(), k.variation,
                       float(k.switch_period)))
    return rows, traces, r.t.tolist()
