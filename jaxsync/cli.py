"""Command line: a thin layer over the public API (its options and files: docs/formats.md).

Bad input and refused designs exit with status 2 and one line ``error: ...`` on stderr,
never a traceback.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import warnings

from .errors import JaxsyncError
from .progress import Progress
from .cpus import cores    # os alone: the device count is set before JAX starts


def _cmd_design(args: argparse.Namespace) -> int:
    from .design.cache import cached_design
    from .design.report import format_report, variation_lines
    from .models import load_scenario
    from .io.outfiles import check_out_file, write_text

    out = check_out_file(args.json, "--json") if args.json is not None else None
    # silent for short work; then the latest message in place on a terminal (at most every
    # 0.2 s), or a line at most every 10 s in a log, with the seconds elapsed
    status = Progress(quiet_for=2.0, every=0.2, every_log=10.0, elapsed=True)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        scenario = load_scenario(args.file)   # may warn (a switching graph without a tree)
        d = cached_design(scenario, use_cache=not args.no_cache, progress=status)
    status.close()
    print("\n".join([format_report(d)] + variation_lines(scenario, d)))
    _print_warnings(caught)
    if out is not None:
        write_text(out, json.dumps(d.to_json(), indent=2, allow_nan=False) + "\n")
        print(f"wrote {out}")
    return 0


def _print_warnings(caught) -> None:
    for w in caught:
        print(f"warning: {w.message}", file=sys.stderr)


def _load_runnable(path: str, command: str):
    """The scenario at ``path`` once ``command`` can run it (a ``[network]`` to simulate,
    a ``[study]`` to study or tune, nothing :func:`~jaxsync.models.check_simulable`
    refuses), checked before JAX is imported; warnings of the loading are printed only
    then (a refused file gives its one error line alone)."""
    from .models import check_network, check_simulable, check_study, load_scenario
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        scenario = load_scenario(path)
    check_simulable(scenario, command)
    if command == "simulate":
        check_network(scenario, command)
    else:
        check_study(scenario, command)
    _print_warnings(caught)
    return scenario


def _compilation_cache(args: argparse.Namespace) -> None:
    """JAX's persistent compilation cache in jaxsync's cache folder (cache.py), unless
    ``--no-cache``; called once the input is checked. It does not import JAX (the option
    waits for the simulator's import of it), so a request refused later, after its design,
    is refused without JAX too."""
    if not args.no_cache:
        from .cache import enable_compilation_cache
        enable_compilation_cache()


def _cmd_simulate(args: argparse.Namespace) -> int:
    from .io.outfiles import check_out_dir, result_files

    plot = not (args.no_plot or args.no_traces)
    check_out_dir(args.out, files=result_files(plot))
    scenario = _load_runnable(args.file, "simulate")
    # the figure is drawn by a second process, which imports matplotlib meanwhile
    from .io.plotter import Plotter
    with contextlib.ExitStack() as stack:
        plotter = Plotter.start() if plot else None
        if plotter is not None:
            stack.callback(plotter.close)
        _compilation_cache(args)
        from .sim.api import simulate
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            res = simulate(scenario, progress=not args.quiet, traces=not args.no_traces,
                           design_cache=not args.no_cache)
        _print_warnings(caught)
        from .io.results import save_simulation
        files = save_simulation(res, args.out, plot=plot, plotter=plotter)
    r = res.result_json()
    # t_sync is a whole number of steps: six digits show it without the float's last-bit
    # noise (23.330000000000002)
    t_sync = "never" if r["t_sync"] is None else f"{r['t_sync']:.6g}"
    print(f"{scenario.name}: N = {r['N']}, sync error {r['sync_error_initial']:.3g} -> "
          f"{r['sync_error_final'] if r['sync_error_final'] is not None else float('nan'):.3g}"
          f", t_sync = {t_sync}, {res.outcome}")
    print("wrote " + ", ".join(str(f) for f in files))
    return 0


def _cmd_tune(args: argparse.Namespace) -> int:
    from .io.outfiles import check_out_dir

    check_out_dir(args.out, files=("tuning.json",))
    scenario = _load_runnable(args.file, "tune")
    _compilation_cache(args)
    from .tune import run_tuning
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = run_tuning(scenario, args.out, progress=not args.quiet)
    _print_warnings(caught)
    for key in ("initial", "final", "paper_rule", "grid_best"):
        r = res.get(key) or {}
        if r:
            ts = r.get("t_sync_median")
            print(f"{key:>10}: rho = {r.get('rho'):.4g}, eps = {r.get('eps'):.4g}, "
                  f"t_sync median = {'never' if ts is None else f'{ts:.4g}'}, "
                  f"certified = {r.get('certified')}")
    print(f"wrote {args.out}/tuning.json and plots")
    return 0


def _cmd_reproduce(args: argparse.Namespace) -> int:
    from .io.outfiles import check_out_dir

    check_out_dir(args.out, files=("report.md", "paper_cases.png"))
    _compilation_cache(args)
    from .reproduce import reproduce
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        report = reproduce(args.out, progress=not args.quiet)
    _print_warnings(caught)
    print(report)
    return 0


def _cmd_study(args: argparse.Namespace) -> int:
    from .io.outfiles import STUDY_FILES, check_out_dir
    from .study.sampling import parse_shard

    if args.batch_size is not None and args.batch_size < 1:
        raise JaxsyncError(f"--batch-size {args.batch_size}: give a whole number >= 1 (the "
                           f"samples per compiled batch), or leave it out for the default")
    shard = parse_shard(args.shard) if args.shard is not None else None
    if args.dask is not None:
        from .study.dask_runner import check_address
        check_address(args.dask)
    check_out_dir(args.out, files=STUDY_FILES)
    scenario = _load_runnable(args.file, "study")
    from .io.plotter import Plotter
    plotter = Plotter.start()         # imports matplotlib while the study runs
    try:
        return _run_study_command(args, scenario, shard, plotter)
    finally:
        if plotter is not None:
            plotter.close()


def _run_study_command(args: argparse.Namespace, scenario, shard, plotter) -> int:
    if args.dask is not None:
        from .study.dask_runner import connect
    _compilation_cache(args)
    from .study.runner import run_study
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            with (contextlib.nullcontext() if args.dask is None
                  else connect(args.dask)) as client:
                summary = run_study(scenario, args.out, batch_size=args.batch_size,
                                    progress=not args.quiet, shard=shard,
                                    design_cache=not args.no_cache, dask=client,
                                    plotter=plotter)
        except KeyboardInterrupt:
            print(f"error: interrupted; finished batches are saved in {args.out}/"
                  f"results.sqlite: rerun the same command to resume", file=sys.stderr)
            return 130
    _print_warnings(caught)
    n = sum(g["samples"] for g in summary["groups"])
    ok = sum(g["samples"] * g["success_rate"] for g in summary["groups"])
    certified = _number(summary["certified_delay_scale"], "none (not certified)")
    empirical = _number(summary["empirical_delay_scale"],
                        "not measured (no tested delay scale synchronised every sample)")
    print(f"{scenario.name}: {n} samples, {ok:.0f} synchronised; certified delay scale "
          f"{certified}, empirical {empirical}")
    _export(args.export, args.out)
    print(f"wrote {args.out}/results.sqlite, {args.out}/summary.json and plots")
    return 0


def _number(v, none: str) -> str:
    """A number of a summary line to four digits (1.347, 0.0125, 2.5e+06), or ``none``."""
    return none if v is None else f"{v:.4g}"


def _export(kind: str | None, out: str) -> None:
    if kind is not None:
        from .io.export import export
        print(f"wrote {export(kind, out)}")


def _cmd_merge(args: argparse.Namespace) -> int:
    from .study.shards import merge_studies

    summary = merge_studies(args.out, args.dirs, partial=args.partial)
    n = sum(g["samples"] for g in summary["groups"])
    if summary.get("complete", True):
        print(f"merged {len(args.dirs)} shards: {n} samples")
    else:
        gone = summary["shards_missing"]
        print(f"merged {len(args.dirs)} shards: {n} of the study's "
              f"{summary['expected_samples']} samples, INCOMPLETE (--partial: "
              f"{summary['missing_samples']} missing"
              + (f", shards {', '.join(gone)} not given" if gone else "")
              + "; summary.json says complete: false)")
    _export(args.export, args.out)
    print(f"wrote {args.out}/results.sqlite, {args.out}/summary.json and plots")
    return 0


def _cmd_status(args: argparse.Namespace) -> int:
    from .study.coverage import status_lines

    print("\n".join(status_lines(args.dirs)))
    return 0


def build_parser() -> argparse.ArgumentParser:
    from .version import __version__
    parser = argparse.ArgumentParser(
        prog="jaxsync",
        description="Scale-free output synchronization with unknown non-uniform input delays.")
    parser.add_argument("--version", action="version", version=f"jaxsync {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    from .io.export import EXPORTS
    export = dict(choices=sorted(EXPORTS), help="also write " + " or ".join(
        EXPORTS[k].file for k in sorted(EXPORTS)))
    no_cache = dict(action="store_true",
                    help="neither read nor write jaxsync's caches of designs and compiled "
                         "JAX programs ($JAXSYNC_CACHE, default ~/.cache/jaxsync)")
    p = sub.add_parser("design", help="check the agents, build precompensators, design and "
                                      "certify the protocol")
    p.add_argument("file", help="scenario or study TOML file")
    p.add_argument("--json", metavar="OUT", help="also write the design as JSON")
    p.add_argument("--no-cache", **no_cache)
    p.set_defaults(func=_cmd_design)
    p = sub.add_parser("simulate", help="simulate a scenario's network")
    p.add_argument("file", help="scenario TOML file with [network] and [simulation]")
    p.add_argument("--out", required=True, metavar="DIR", help="folder for the results")
    p.add_argument("--no-plot", action="store_true", help="skip outputs.png")
    p.add_argument("--no-traces", action="store_true",
                   help="do not record the outputs y (a large network): trajectories.npz "
                        "holds t and sync_error only, no outputs.png")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--no-cache", **no_cache)
    p.set_defaults(func=_cmd_simulate)
    p = sub.add_parser("study", help="Monte-Carlo study over graph families, sizes, delays")
    p.add_argument("file", help="study TOML file with a [study] table")
    p.add_argument("--out", required=True, metavar="DIR",
                   help="folder for results (resumable)")
    p.add_argument("--export", **export)
    p.add_argument("--batch-size", type=int, default=None, help="samples per compiled batch")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--shard", metavar="i/n", default=None,
                   help="run only shard i of n of the samples (job arrays; join with merge)")
    p.add_argument("--dask", metavar="ADDRESS", default=None,
                   help="run the batches on a dask.distributed cluster: a scheduler "
                        "(tcp://HOST:8786) or local:K (K worker processes here); this "
                        "process writes the results (pip install 'jaxsync[dask]')")
    p.add_argument("--no-cache", **no_cache)
    p.set_defaults(func=_cmd_study)
    p = sub.add_parser("merge", help="join the shards of one study (jaxsync study --shard)")
    p.add_argument("out", metavar="OUT", help="folder for the merged results")
    p.add_argument("dirs", metavar="DIR", nargs="+", help="the shards' --out folders")
    p.add_argument("--export", **export)
    p.add_argument("--partial", action="store_true",
                   help="merge even when shards or samples are missing (the summary says "
                        "complete: false and what is missing)")
    p.set_defaults(func=_cmd_merge)
    p = sub.add_parser("status", help="how far a study, or the shards of one, has got")
    p.add_argument("dirs", metavar="DIR", nargs="+",
                   help="study --out folders (a study's, or its shards')")
    p.set_defaults(func=_cmd_status)
    p = sub.add_parser("tune", help="tune eps and rho by gradient descent, staying certified")
    p.add_argument("file", help="TOML file with a [study] table (the sample distribution)")
    p.add_argument("--out", required=True, metavar="DIR",
                   help="folder for tuning.json and plots")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.add_argument("--no-cache", **no_cache)
    p.set_defaults(func=_cmd_tune)
    p = sub.add_parser("reproduce", help="the paper's Case 1 and Case 2: figure and report")
    p.add_argument("--out", required=True, metavar="DIR", help="folder for the results")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--no-cache", **no_cache)
    p.set_defaults(func=_cmd_reproduce)
    return parser


def cpu_devices() -> str | None:
    """One XLA CPU device per core, set before JAX starts; returns an error message for a
    bad ``JAXSYNC_CPU_DEVICES``, else None.

    An XLA CPU device runs its kernels on (about) one thread, so the JAX step spreads a
    batch over the cores only when it is sharded over several devices (sim/batch.py shards
    over ``jax.devices()``, BENCHMARKS.md measures the gain; the compiled kernel's threads
    do the same on one device). Nothing is changed when JAX is already
    imported or XLA_FLAGS already sets the count; ``JAXSYNC_CPU_DEVICES=1`` turns it off.
    GPUs are not affected."""
    flags = os.environ.get("XLA_FLAGS", "")
    if "jax" in sys.modules or "xla_force_host_platform_device_count" in flags:
        return None
    raw = os.environ.get("JAXSYNC_CPU_DEVICES", "")
    try:
        n = int(raw) if raw else cores()
    except ValueError:
        n = 0
    if n < 1:
        return (f"JAXSYNC_CPU_DEVICES={raw!r} is not a positive integer; set it to the "
                f"number of CPU devices (1 turns sharding off) or unset it")
    if n > 1:
        os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={n}".strip()
    return None


def _shard_values(argv: list[str]) -> list[str]:
    """``--shard VALUE`` as ``--shard=VALUE``, so that a value that starts with '-' (a
    negative shard, ``--shard -1/2``) reaches parse_shard's one-line refusal instead of
    argparse taking it for an option."""
    out, i = [], 0
    while i < len(argv):
        if argv[i] == "--shard" and i + 1 < len(argv) and argv[i + 1].startswith("-"):
            out.append(f"--shard={argv[i + 1]}")
            i += 2
        else:
            out.append(argv[i])
            i += 1
    return out


def main(argv: list[str] | None = None) -> int:
    problem = cpu_devices()
    if problem:
        print(f"error: {problem}", file=sys.stderr)
        return 2
    parser = build_parser()
    args = parser.parse_args(_shard_values(sys.argv[1:] if argv is None else list(argv)))
    try:
        return args.func(args)
    except JaxsyncError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        return 130


def entry() -> None:
    """The ``jaxsync`` command (and ``python -m jaxsync``): :func:`main`, then the process
    ends without the interpreter's teardown, which frees JAX's modules and backends one by
    one. Every file is written and closed by then; the streams and
    log handlers are flushed here. An uncaught exception takes the normal path (its
    traceback printed by the interpreter). A reader that closes standard output early
    (``jaxsync simulate ... | head -1``) ends the command quietly with status 1: standard
    output goes to the null device, so nothing more is written to the closed pipe (the
    Python documentation's note on SIGPIPE)."""
    try:
        rc = main()
        sys.stdout.flush()
    except BrokenPipeError:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        rc = 1
    if "logging" in sys.modules:
        sys.modules["logging"].shutdown()
    with contextlib.suppress(BrokenPipeError):
        sys.stdout.flush()
    sys.stderr.flush()
    os._exit(rc)


if __name__ == "__main__":  # pragma: no cover
    entry()
