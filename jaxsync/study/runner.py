"""Monte-Carlo scale-free studies: sample networks, simulate them in batches, store every
result safely (SQLite, committed batch by batch), summarise and plot.

Sampling is deterministic from the study seed and each sample's coordinates
(family, N, delay scale, sample index), through ``numpy.random.SeedSequence``, so the
same seed gives the same results whatever the batching or an interruption in between.
An interrupted study rerun with the same command resumes: finished rows are kept, none is
computed twice (the primary key forbids duplicates).
"""

from __future__ import annotations

import hashlib
import json
import os
import sqlite3
import time
import dataclasses
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict
from pathlib import Path

import numpy as np

from ..design.cache import cached_design
from ..design.scenario_design import Design, design as design_scenario
from ..errors import ScenarioError
from ..models import (CONSTANT, Scenario, StudySpec, check_scenario, check_simulable,
                     check_study)
from ..models.checks import check_design_matches
from ..progress import Progress, as_progress
from .batches import (DrawnSample, batch_plan, draw_group, edge_count, group_layout,
                      simulate_chunk)
from ..io.outfiles import STUDY_FILES, check_out_dir, new_folder
from ..io.results import write_study_summary
from .keyspace import key_space
from .sampling import SampleKey, check_shard
from .store import (KEY_COLUMNS, done_keys, load_traces, lock_store, open_store,
                    store_chunk, study_meta)

def study_fingerprint(scenario: Scenario) -> str:
    """Hash of everything that determines the results (so a changed file is not resumed)."""
    st = scenario.study
    spec = asdict(st)
    # the axes beyond the theorem enter only where a study uses them, so a study file
    # without them has the same fingerprint with every jaxsync version that knows them
    if tuple(st.delay_variation) == (CONSTANT,):
        spec.pop("delay_variation")
    else:       # each law as the fingerprint has always hashed it (DelayLaw.record)
        spec["delay_variation"] = [v.record() for v in st.delay_variation]
    if tuple(st.switch_period) == (0.0,):
        spec.pop("switch_period")
    blob = json.dumps({"study": spec, "time": scenario.time, "tau_bar": scenario.tau_bar,
                       "target": [scenario.target.A.tolist(), scenario.target.B.tolist(),
                                  scenario.target.C.tolist()],
                       "agents": {k: [a.A.tolist(), a.B.tolist(), a.C.tolist(), a.Cm.tolist()]
                                  for k, a in scenario.agents.items()},
                       "design": [scenario.design.rho, scenario.design.eps,
                                  None if scenario.design.F is None
                                  else scenario.design.F.tolist()]}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


class _SampleCount:
    """The samples done of a study, shown on a progress meter as one status line
    (``study: done/total samples, rate, ETA``)."""

    def __init__(self, total: int, done: int, meter: Progress, eta: str | None = None):
        self.total, self.start_done, self.done = total, done, done
        self.t0 = time.perf_counter()
        self.meter = meter
        if eta is not None:     # a long study says so before its first batch ends
            meter(eta, force=True)

    def update(self, k: int) -> None:
        self.done += k
        if not self.meter.enabled:
            return
        dt = time.perf_counter() - self.t0
        rate = (self.done - self.start_done) / max(dt, 1e-9)
        left = (self.total - self.done) / rate if rate > 0 else float("inf")
        # the last count is shown whatever the meter's timers say
        self.meter(f"study: {self.done}/{self.total} samples, {rate:.3g} samples/s, "
                   f"ETA {left:.0f} s", force=self.done >= self.total)

    def close(self) -> None:
        self.meter.close()


def _meter(progress) -> Progress:
    """The study's meter: ``True`` a status line on standard error (rewritten in place on
    a terminal, a line at most every 10 s in a log), else as :func:`as_progress` reads it."""
    return Progress(every_log=10.0) if progress is True else as_progress(progress)


#: edges per agent assumed by the memory estimate (the families' mean in-degree is below)
_EDGES_PER_AGENT = 8


def study_work(scenario: Scenario, shard: tuple[int, int] | None = None):
    """:class:`~jaxsync.sim.memory.WorkEstimate` of the study's samples (of shard ``(i, n)``:
    a fraction 1/n), each of its N agents stepped T / dt times; at the compiled kernel's
    rate for the groups it steps (continuous time, constant delays, a fixed graph)."""
    from ..sim.memory import WorkEstimate, sizes_work
    st = scenario.study
    dt = 1.0 if scenario.discrete else st.dt
    part = 1.0 / shard[1] if shard is not None else 1.0
    est = WorkEstimate(0.0, 0.0, 0.0, 0.0)
    per = len(st.families) * len(st.delay_scale) * float(st.samples) * part
    for v in st.delay_variation:
        for sw in st.switch_period:
            kernel = not scenario.discrete and v.constant and not sw
            est = est + sizes_work(per, st.sizes, st.T, dt, kernel)
    return est


def _check_work(scenario: Scenario, shard: tuple[int, int] | None):
    """Refuse, before the design, a study beyond reason (sim/memory.py: check_work);
    return its estimate."""
    from ..sim.memory import check_work
    st = scenario.study
    sh = "" if shard is None else f" (shard {shard[0]}/{shard[1]})"
    now = f"T = {st.T:g}" + ("" if scenario.discrete else f", dt = {st.dt:g}")
    return check_work(study_work(scenario, shard), f"{scenario.source}: the study{sh}",
                      "give [study] a shorter T" + ("" if scenario.discrete else
                                                    " or a larger dt") + f" (now {now})",
                      f"give fewer samples, sizes, families or delay scales, a shorter T "
                      f"or a larger dt (now samples = {st.samples:,}, {now}), or split it "
                      f"into shards (--shard i/n)")


#: bytes per drawn sample held while its size runs, beside PY_BYTES_PER_AGENT per agent:
#: the sample's key, its NetworkModel and arrays (edge list, delays, initial states)
DRAWN_BYTES_PER_SAMPLE = 4000


def _check_memory(scenario: Scenario, d: Design, N: int, bs: int, drawn: float) -> None:
    """Refuse, before the first batch, a size whose batch, with the ``drawn`` samples of
    its group held on the host, does not fit in memory."""
    from ..sim.memory import PY_BYTES_PER_AGENT, check_fits, estimate
    from ..sim.pack import ring_slots
    st = scenario.study
    dt = 1.0 if scenario.discrete else st.dt
    tau_max = max(st.delay_scale) * scenario.tau_bar
    slots = ring_slots(tau_max, dt)
    order = max(d.agents[t].order for t in st.agent_types)
    est = estimate(bs, N, order, d.target.n, d.target.p, slots, _EDGES_PER_AGENT * N,
                   st.points or 201, record_y=False, dtype=st.dtype,
                   discrete=scenario.discrete,
                   moving=any(law != CONSTANT for law in st.delay_variation)
                   or any(st.switch_period))
    est = dataclasses.replace(est, python=est.python + drawn * (
        PY_BYTES_PER_AGENT * N + DRAWN_BYTES_PER_SAMPLE))
    smaller = f"a smaller --batch-size (now {bs}), " if bs > 1 else ""
    check_fits(est, f"{scenario.source}: a batch of {bs} sample{'s' if bs > 1 else ''} of "
               f"N = {N} agents (of {drawn:.0f} drawn)", f"give {smaller}smaller sizes, "
               f"fewer samples or shards (--shard i/n), or a larger dt or smaller "
               f"delay_scale (the history ring holds {slots} steps per agent)")


def _run_group(con, st: StudySpec, drawn: list[DrawnSample], dt: float, points: int,
               tau_max: float, batch_size: int | None, bar: _SampleCount) -> None:
    """Simulate and store one size's samples, batch by batch. Every batch has the same
    padded layout (type slots and edges rounded up from the largest of the whole group,
    the same number of samples): nothing is compiled twice."""
    slots, E = group_layout(st, [s.model.types for s in drawn],
                            [edge_count(s.model.edges, s.model.schedule) for s in drawn])
    n_b, size = batch_plan(len(drawn), drawn[0].key.N, batch_size)
    for b0 in range(0, len(drawn), size):
        chunk = drawn[b0:b0 + size]
        store_chunk(con, *simulate_chunk(st, chunk, size, slots, E, dt, points, tau_max))
        bar.update(len(chunk))


def run_study(scenario: Scenario, out: str | Path, *, batch_size: int | None = None,
              progress: bool | Progress = True, design: Design | None = None,
              shard: tuple[int, int] | None = None, design_cache: bool = False,
              dask=None, plotter=None) -> dict:
    """Run (or resume) the study of ``scenario.study`` into ``out``; return the summary.
    The design is ``design``, else computed (read from the design cache, design/cache.py,
    with ``design_cache``). ``shard = (i, n)`` runs only shard i of n of the sample keys
    (:mod:`jaxsync.study.shards`); its summary covers that shard, and ``jaxsync merge`` joins
    the shards. ``dask`` (a ``distributed.Client``, a scheduler address or ``'local:K'``)
    runs the batches on a Dask cluster (:mod:`jaxsync.study.dask_runner`); this process still
    writes every row. ``plotter``: a started :class:`jaxsync.io.plotter.Plotter` draws the
    figures (the command line's, whose matplotlib is imported while the study runs).
    ``progress``: True shows the samples done on standard error, False nothing; a
    :class:`~jaxsync.progress.Progress` or a callable of one string is given the status
    lines."""
    check_scenario(scenario, "run_study")
    check_simulable(scenario, "run_study")
    st = check_study(scenario, "run_study")
    shard = check_shard(shard)
    if not isinstance(out, (str, os.PathLike)):
        raise ScenarioError(f"run_study: out = {out!r} is not a folder name; give the folder "
                            f"for results.sqlite and summary.json (a str or Path)")
    if batch_size is not None and (isinstance(batch_size, bool) or not isinstance(
            batch_size, (int, np.integer)) or batch_size < 1):
        raise ScenarioError(f"batch size {batch_size!r} is not a whole number >= 1; give "
                            f"the samples per compiled batch, or leave it out for the "
                            f"default")
    out = check_out_dir(out, files=STUDY_FILES)
    work = _check_work(scenario, shard)
    if design is not None and not isinstance(design, Design):
        raise ScenarioError(f"run_study: design is a {type(design).__name__}; give "
                            f"jaxsync.design(scenario) or leave it out")
    if design is not None:
        check_design_matches(scenario, design, "run_study")
    d = design or cached_design(scenario, use_cache=design_cache)
    # the samples of one size, delay variation and switch period are drawn (and held)
    # together, one batch of them simulated at a time
    per_size = len(st.families) * len(st.delay_scale) * st.samples
    held = per_size / (shard[1] if shard is not None else 1)
    for N in st.sizes:
        _check_memory(scenario, d, N, batch_plan(per_size, N, batch_size or st.batch_size)[1],
                      held)
    with new_folder(out):
        lock = lock_store(out / "results.sqlite")
        try:
            con = open_store(out / "results.sqlite", study_fingerprint(scenario), shard,
                             key_space(st))
        except BaseException:
            lock.close()
            raise
    try:
        if scenario.data is not None:
            from ..version import __version__
            with con:
                con.executemany("INSERT OR REPLACE INTO meta VALUES (?, ?)",
                                study_meta(scenario, __version__).items())
        return _run_study(scenario, st, out, con, d, batch_size, progress, shard, dask,
                          plotter, work)
    finally:
        con.close()
        lock.close()


def _run_study(scenario: Scenario, st: StudySpec, out: Path, con: sqlite3.Connection,
               d: Design, batch_size: int | None, progress: bool | Progress,
               shard: tuple[int, int] | None, dask=None, plotter=None,
               work=None) -> dict:
    from ..sim.memory import long_work
    keys = key_space(st, shard)
    have = done_keys(con)
    done = sum(1 for c in have if c in keys)
    left = work if work is None or not keys else dataclasses.replace(
        work, agent_steps=work.agent_steps * (1 - done / len(keys)),
        seconds=work.seconds * (1 - done / len(keys)), samples=len(keys) - done)
    eta = None if left is None or done == len(keys) else long_work(
        left, f"study: {done}/{len(keys)} samples done")
    bar = _SampleCount(len(keys), done, _meter(progress), eta)
    dt = 1.0 if scenario.discrete else st.dt
    points = st.points or 201
    tau_max = max(st.delay_scale) * scenario.tau_bar
    # one group per size, delay variation and switch period: the batches of a group share
    # one padded layout (one compiled program), whatever the batching; a group's keys are
    # listed only when it comes up (keyspace.py)
    groups = keys.groups(have)
    try:
        if dask is not None:    # the same batches on a Dask cluster, stored here
            from .dask_runner import run_groups
            run_groups(dask, scenario, d, con, groups, bar, dt=dt, points=points,
                       tau_max=tau_max, batch_size=batch_size or st.batch_size)
        else:
            _run_local(scenario, st, d, con, groups, bar, dt, points, tau_max,
                       batch_size or st.batch_size)
    finally:
        bar.close()
    return write_summary(con, scenario, out, design=d, plotter=plotter)


def _run_local(scenario: Scenario, st: StudySpec, d: Design, con: sqlite3.Connection,
               groups: Iterator[list[SampleKey]], bar: _SampleCount, dt: float, points: int,
               tau_max: float, batch_size: int | None) -> None:
    # The networks of the next size are drawn (graphs, delays, assembly) on a second
    # thread while this size's batches run: the compiled kernel releases the GIL.
    groups = iter(groups)
    with ThreadPoolExecutor(max_workers=1) as pool:
        group = next(groups, None)
        nxt = pool.submit(draw_group, scenario, d, group) if group is not None else None
        while nxt is not None:
            drawn = nxt.result()
            group = next(groups, None)
            nxt = pool.submit(draw_group, scenario, d, group) if group is not None else None
            _run_group(con, st, drawn, dt, points, tau_max, batch_size, bar)


def write_summary(con: sqlite3.Connection, scenario: Scenario, out: Path, *,
                  design: Design | None = None, plots: bool = True, plotter=None,
                  extra: dict | None = None) -> dict:
    """``summary.json`` (and the plots, by ``plotter`` where given) of the rows in
    ``con``, written into ``out``; ``extra``: entries added to the summary (a partial
    merge's coverage)."""
    d = design or design_scenario(scenario)
    summary = summarise(con, scenario, d) | (extra or {})
    t, traces = load_traces(con) if plots else (None, {})
    t_sync: dict = {}
    for fam, ts in con.execute("SELECT family, t_sync FROM samples WHERE t_sync IS NOT NULL "
                               f"ORDER BY {KEY_COLUMNS}"):
        t_sync.setdefault(fam, []).append(ts)
    write_study_summary(out, summary, t, traces, t_sync, plots=plots, plotter=plotter)
    return summary


def _q(v: np.ndarray, q: float):
    return float(np.quantile(v, q)) if v.size else None


def has_axes(st: StudySpec) -> bool:
    """The study has a delay-variation or switch-period axis beyond the default (constant
    delays, a fixed graph)."""
    return (tuple(st.delay_variation) != (CONSTANT,)) or (tuple(st.switch_period) != (0.0,))


def summarise(con: sqlite3.Connection, scenario: Scenario, d: Design) -> dict:
    """Per (family, N, delay_scale, and where the study has those axes, variation and
    switch_period): samples, success rate, t_sync median and quartiles, final error
    quantiles; plus the certified and empirical delay bounds (the empirical one from the
    constant-delay, fixed-graph groups: the theorem's setting)."""
    axes = has_axes(scenario.study)
    rows = con.execute("SELECT family, N, delay_scale, variation, switch_period, t_sync, "
                       "converged, diverged, sync_error_initial, sync_error_final "
                       "FROM samples").fetchall()
    groups = {}
    for f, N, s, v, sw, ts, conv, div, e0, e1 in rows:
        groups.setdefault((f, int(N), float(s), v, float(sw)), []).append(
            (ts, conv, div, e0, e1))
    out = []
    for (f, N, s, v, sw), g in sorted(groups.items()):
        ts = np.array([r[0] for r in g if r[0] is not None], float)
        conv = np.array([r[1] for r in g])
        ratio = np.array([(r[4] / r[3]) if (r[4] is not None and r[3]) else np.inf for r in g])
        fin = ratio[np.isfinite(ratio)]
        grp = {"family": f, "N": N, "delay_scale": s}
        if axes:
            grp.update({"variation": v, "switch_period": sw})
        grp.update({"samples": len(g), "success_rate": float(conv.mean()),
                    "diverged": int(sum(r[2] for r in g)),
                    "t_sync_median": _q(ts, 0.5), "t_sync_q25": _q(ts, 0.25),
                    "t_sync_q75": _q(ts, 0.75),
                    "final_error_ratio_median": _q(fin, 0.5),
                    "final_error_ratio_q90": _q(fin, 0.9),
                    "final_error_ratio_max": float(fin.max()) if fin.size else None})
        out.append(grp)
    theory = [g for g in out if g.get("variation", "constant") == "constant"
              and g.get("switch_period", 0.0) == 0.0]
    pr = d.protocol
    margin = pr.to_json()["delay_margin"]
    scales = sorted({g["delay_scale"] for g in theory})
    ok = [s for s in scales if all(g["success_rate"] == 1.0 for g in theory
                                   if g["delay_scale"] == s)]
    # the largest scale up to which every tested scale succeeded
    emp = None
    for s in scales:
        if s in ok:
            emp = s
        else:
            break
    summary = {"groups": out, "tau_bar": scenario.tau_bar, "delay_margin": margin,
               "certified_delay_scale": (margin / scenario.tau_bar) if margin and
               scenario.tau_bar else None,
               "empirical_delay_scale": emp,
               "empirical_max_delay": emp * scenario.tau_bar if emp is not None else None,
               "rho": pr.rho, "eps": pr.eps, "certified": pr.certified,
               # every t_sync is decided after each step: exact to one step
               "t_sync_resolution": 1.0 if scenario.discrete else scenario.study.dt}
    if axes and d.time_varying is not None:
        tv = d.time_varying.to_json()
        summary["time_varying_margin"] = tv.get("time_varying_margin")
        summary["time_varying_rate_bound"] = tv.get("time_varying_rate_bound")
    return summary
