"""Where a study's time goes: ``jaxsync study FILE --out DIR`` run as the command runs it
(``jaxsync.cli.main``), with the study's steps timed from outside (their functions wrapped
in jaxsync.study's namespace, nothing else changed):

* design (``design_scenario`` / ``cached_design``), graph generation (``draw_network``),
  assembly (``assemble``), packing (``pack``), the simulation (``run_batch``) split into
  compilation (``sim.programs.compiled``: a program compiled, or loaded from jaxsync's
  program cache or JAX's persistent cache; and JAX's own compile events outside it:
  tracing, lowering, XLA compilation or a persistent-cache load) and stepping (the rest of
  run_batch), the summary
  (``summarise``), the plots (``plot_study``); "rest" is what is left of the wall time
  (imports, SQLite storage, the loop). Where the study overlaps steps (graphs drawn
  while a batch runs), their times add to more than the wall.

    python bench/study_breakdown.py jaxsync/scenarios/paper_study.toml --out DIR \\
        [--record bench/results/study_breakdown.json --label after]

The output folder must be new or empty (a resumed study skips finished samples).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections import defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import records  # noqa: E402  (no JAX in it)

T: dict = defaultdict(float)
COUNT: dict = defaultdict(int)


def _wrap(mod, name: str, key: str) -> None:
    fn = getattr(mod, name)      # a renamed function must fail here, not time nothing

    def timed(*a, **kw):
        t0 = time.perf_counter()
        try:
            return fn(*a, **kw)
        finally:
            T[key] += time.perf_counter() - t0
            COUNT[key] += 1

    setattr(mod, name, timed)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("file")
    ap.add_argument("--out", required=True)
    ap.add_argument("--record", help="append the breakdown to this JSON file")
    ap.add_argument("--label", default="run")
    ap.add_argument("extra", nargs="*", help="more arguments of 'jaxsync study'")
    args = ap.parse_args()
    out = Path(args.out)
    if out.exists() and any(out.iterdir()):
        sys.exit(f"{out} is not empty: a resumed study would skip finished samples")
    t_start = time.perf_counter()
    from jaxsync import cli
    problem = cli.cpu_devices()
    if problem:
        sys.exit(problem)
    import jax.monitoring
    import jaxsync.study.batches as batches
    import jaxsync.io.plots as plots
    import jaxsync.study.runner as study
    from jaxsync.sim import batch as sim_batch, programs

    # time spent compiling: tracing, lowering to MLIR, XLA's compilation and persistent
    # cache reads (not "compile_time_saved", which is time not spent)
    spent = ("/jax/core/compile/jaxpr_trace_duration",
             "/jax/core/compile/jaxpr_to_mlir_module_duration",
             "/jax/core/compile/backend_compile_duration",
             "/jax/compilation_cache/cache_retrieval_time_sec")

    inside = [0]                 # > 0 while programs.compiled runs (its time is counted whole)

    def on_duration(name, secs, **kw):
        if name in spent:
            COUNT[name.rsplit("/", 1)[-1]] += 1
            if not inside[0]:
                T["compile (JAX events)"] += secs

    jax.monitoring.register_event_duration_secs_listener(on_duration)
    compiled = programs.compiled

    def timed_compiled(*a, **kw):
        inside[0] += 1
        t0 = time.perf_counter()
        try:
            return compiled(*a, **kw)
        finally:
            inside[0] -= 1
            T["compile (JAX events)"] += time.perf_counter() - t0
            COUNT["programs.compiled"] += 1

    programs.compiled = timed_compiled
    for name in ("design_scenario", "cached_design"):
        _wrap(study, name, "design")
    _wrap(batches, "draw_network", "graph generation")
    _wrap(batches, "assemble", "assembly")
    _wrap(batches, "pack", "packing")
    # batches.py imports run_batch with each batch: wrapped where it is defined
    _wrap(sim_batch, "run_batch", "run_batch (compile + stepping)")
    _wrap(study, "summarise", "summary")
    _wrap(plots, "plot_study", "plots")
    rc = cli.main(["study", args.file, "--out", str(out), *args.extra])
    wall = time.perf_counter() - t_start
    if rc != 0:
        sys.exit(rc)
    rb = T.pop("run_batch (compile + stepping)", 0.0)
    comp = T.get("compile (JAX events)", 0.0)
    rec = {"label": args.label, "wall_s": wall, "load_at_end": list(os.getloadavg()),
           "cpu": records.cpu_model(), "versions": records.versions(),
           "seconds": {**{k: v for k, v in T.items() if k != "compile (JAX events)"},
                       "compilation (inside run_batch)": comp,
                       "stepping (run_batch less compilation)": rb - comp},
           "calls": dict(COUNT), "args": args.extra}
    rec["seconds"]["rest (imports, storage, loop)"] = wall - sum(
        v for k, v in rec["seconds"].items())
    print(json.dumps(rec, indent=2))
    if args.record:
        p = Path(args.record)
        old = json.loads(p.read_text()) if p.exists() else []
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(json.dumps(old + [rec], indent=2) + "\n")


if __name__ == "__main__":
    main()
