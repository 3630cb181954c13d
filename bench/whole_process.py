"""Whole-process timings: what a user waits for, from the shell prompt back to the prompt.

Each row is the median wall time of a fresh process (``python -m jaxsync ...``), run
``--repeats`` times, with the machine's load average beside it:

* ``bare_jax``: ``python -c "import jax; jax.numpy.ones(1) + 1"`` (what cannot be ours);
* ``bare_scipy``: ``python -c "import scipy.linalg, slycot"`` (the design's floor);
* ``design``: ``jaxsync design paper_case2.toml`` with ``--no-cache`` and with the design
  cache filled;
* ``simulate_case2``: ``jaxsync simulate paper_case2.toml`` (N = 5, T = 100, plot
  included), cold (an empty ``$JAXSYNC_CACHE``: the C++ kernel built, nothing cached) and
  warm;
* ``simulate_N<N>_T<T>``: the paper's agents (bench/common.paper_mix_network) at N agents,
  dt = 0.01, T = 10 and 100 (1,000 and 10,000 steps), ``--no-plot``, cold and warm;
* ``numpy_N<N>_T<T>``: the vectorised NumPy RK4 loop (bench/throughput.NumpyRK4) on the
  very model.json that ``jaxsync simulate`` wrote, as a whole process too (loading the
  model included); ``loop_s`` is its stepping alone;
* ``jitcdde_N<N>_T<T>``: jitcdde's whole process (symbolic build, C compile, solve at
  rtol 1e-6, atol 1e-8, 100 outputs: its dense output cannot give a time behind its
  integrator, which steps past 1,001 outputs), where jitcdde is installed.

Ratios are taken between medians of the same run; the design's rows and the bare SciPy
import, and Case 2's warm run and the bare JAX import, are timed interleaved round by round
(the VM's speed drifts within minutes), and their ``_paired`` ratios are the medians of
the rounds' own ratios (differences). Writes bench/results/whole_process.json
(``--append``: one more run of the record there, bench/records.py).

    python bench/whole_process.py [--repeats 3] [--sizes 100 2000] [--horizons 10 100]
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from statistics import median

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
RESULTS = HERE / "results"
PAPER = ROOT / "jaxsync" / "scenarios" / "paper_case2.toml"
sys.path.insert(0, str(HERE))
import records  # noqa: E402  (no JAX in this process)


def load() -> list[float]:
    return [round(v, 2) for v in os.getloadavg()]


def run(argv, env, check=True) -> float:
    t0 = time.perf_counter()
    r = subprocess.run(argv, env=env, capture_output=True, text=True)
    dt = time.perf_counter() - t0
    if check and r.returncode != 0:
        raise RuntimeError(f"{' '.join(map(str, argv))} failed ({r.returncode}): "
                           f"{r.stderr.strip()[-800:]}")
    return dt, r


def _shown(argv) -> str:
    """The command as recorded: no paths of this machine (python, the repository, the
    temporary folder); the worker scripts by name."""
    out = []
    for a in argv:
        a = str(a)
        if a == sys.executable:
            a = "python"
        elif a in (NUMPY_WORKER, JITCDDE_WORKER):
            a = "<numpy worker>" if a == NUMPY_WORKER else "<jitcdde worker>"
        a = a.replace(str(ROOT) + "/", "").replace(str(WORK.get("dir", "\0")), "$TMP")
        out.append(a)
    return " ".join(out)


WORK: dict = {}


def timed(name, argv, env, repeats, before=None, rows=None, note=""):
    """Median of ``repeats`` fresh processes (``before()`` runs before each: e.g. emptying
    the caches for a cold run)."""
    ts, loads, out = [], [], None
    for _ in range(repeats):
        if before:
            before()
        dt, out = run(argv, env)
        ts.append(dt)
        loads.append(load())
    row = {"median_s": median(ts), "runs_s": ts, "load": loads, "command": _shown(argv)}
    if note:
        row["note"] = note
    print(f"{name:28s} {row['median_s']:7.2f} s  (runs {', '.join(f'{t:.2f}' for t in ts)};"
          f" load {loads[-1][0]})", flush=True)
    if rows is not None:
        rows[name] = row
    return row, out


def interleaved(commands: dict, env, repeats, rows):
    """``repeats`` rounds of every command of ``commands`` ({name: argv}), one fresh
    process each, the order rotated round by round: the VM's speed drifts by up to 2x
    within minutes, and commands timed one after the other would each see another phase.
    Each command's row as :func:`timed`'s, with the round of every run; the last outputs.
    """
    names = list(commands)
    ts = {n: [] for n in names}
    loads = {n: [] for n in names}
    outs = {}
    for i in range(repeats):
        for n in names[i % len(names):] + names[:i % len(names)]:
            dt, outs[n] = run(commands[n], env)
            ts[n].append(dt)
            loads[n].append(load())
    for n in names:
        rows[n] = {"median_s": median(ts[n]), "runs_s": ts[n], "load": loads[n],
                   "command": _shown(commands[n]), "note": f"interleaved with "
                   f"{', '.join(x for x in names if x != n)}, round by round"}
        print(f"{n:28s} {rows[n]['median_s']:7.2f} s  (runs "
              f"{', '.join(f'{t:.2f}' for t in ts[n])}; load {loads[n][-1][0]})", flush=True)
    return outs


def paired(rows, a: str, b: str, minus: bool = False) -> float:
    """The median over the rounds of an :func:`interleaved` run of a / b (or a - b)."""
    pairs = zip(rows[a]["runs_s"], rows[b]["runs_s"])
    return median([x - y if minus else x / y for x, y in pairs])


def paper_scenario(N: int, T: float, path: Path, seed: int = 0) -> Path:
    """paper_case2.toml's target, design and agents with the network of
    bench/common.paper_mix_network(N, seed) (the same types, edges, delays and, through
    [simulation] seed, initial states) and T, dt = 0.01."""
    sys.path.insert(0, str(HERE))
    import numpy as np
    from common import random_edges
    rng = np.random.default_rng(seed)
    types = [("a1", "a2", "a3", "a2", "a3")[k % 5] for k in range(N)]
    e = random_edges(N, rng)
    delays = rng.uniform(0, 0.6, N)
    head = PAPER.read_text().split("[network]")[0]
    net = ("[network]\nagents = [" + ", ".join(f'"{t}"' for t in types) + "]\n"
           "edges = [" + ", ".join(f"[{int(j)}, {int(i)}, {float(w)!r}]" for j, i, w in e)
           + "]\ndelays = [" + ", ".join(repr(float(d)) for d in delays) + "]\n\n"
           f"[simulation]\nT = {float(T)!r}\ndt = 0.01\nseed = {seed}\n")
    path.write_text(head + net)
    return path


NUMPY_WORKER = """
import json, sys, time
sys.path.insert(0, sys.argv[1])
from throughput import NumpyRK4
from jaxsync.sim.network import NetworkModel
m = NetworkModel.from_json(json.loads(open(sys.argv[2]).read()))
steps, stride = int(sys.argv[3]), int(sys.argv[4])
t0 = time.perf_counter()
NumpyRK4(m, 0.01).run(steps, stride)
print("LOOP", time.perf_counter() - t0)
"""

JITCDDE_WORKER = """
import json, sys, time
import numpy as np
sys.path.insert(0, sys.argv[1])
from contenders import JitcddeModel
model = json.loads(open(sys.argv[2]).read())
T = float(sys.argv[3])
t0 = time.perf_counter()
jm = JitcddeModel(model, module_location=None).compile()
t1 = time.perf_counter()
jm.solve(T, np.linspace(0.0, T, 101)[1:], rtol=1e-6, atol=1e-8)
print("COMPILE", t1 - t0, "SOLVE", time.perf_counter() - t1)
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--cold-repeats", type=int, default=1)
    ap.add_argument("--sizes", type=int, nargs="*", default=[100, 2000],
                    help="(none: only the bare imports, design and Case 2 rows)")
    ap.add_argument("--horizons", type=float, nargs="+", default=[10.0, 100.0])
    ap.add_argument("--numpy-max-steps", type=int, default=1000,
                    help="longer NumPy runs are extrapolated from this many steps (their "
                         "per-step time is constant): recorded as such")
    ap.add_argument("--jitcdde-max-N", type=int, default=100)
    ap.add_argument("--jitcdde-max-T", type=float, default=10.0,
                    help="jitcdde's adaptive solve of T = 100 at N = 100 takes minutes")
    ap.add_argument("--out", default=str(RESULTS / "whole_process.json"))
    ap.add_argument("--append", action="store_true",
                    help="add this run to the record at --out (one record, its runs and "
                         "their median: bench/records.py) instead of replacing it")
    args = ap.parse_args()

    py = sys.executable
    work = Path(tempfile.mkdtemp(prefix="jaxsync_whole_"))
    WORK["dir"] = str(work)
    cache = work / "cache"
    env = dict(os.environ, JAXSYNC_CACHE=str(cache), PYTHONPATH=str(ROOT) + (
        os.pathsep + os.environ["PYTHONPATH"] if os.environ.get("PYTHONPATH") else ""))
    # as on a user's machine, the package's modules load from compiled bytecode (an
    # installed package has it; PYTHONDONTWRITEBYTECODE, set in some sandboxes, would
    # recompile every module in every process, about 0.1 s)
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    subprocess.run([sys.executable, "-m", "compileall", "-q", str(ROOT / "jaxsync")],
                   check=True)

    def empty_cache():
        shutil.rmtree(cache, ignore_errors=True)

    rows: dict = {}
    rec = {"machine": {"cores": os.cpu_count(), "load_at_start": load(),
                       "python": sys.version.split()[0], "bytecode": "compiled",
                       "cpu": records.cpu_model(), "versions": records.versions()},
           "rows": rows}
    jx = [py, "-m", "jaxsync"]
    R = args.repeats

    bare_jax = [py, "-c", "import jax; jax.numpy.ones(1) + 1"]

    # design: afresh (--no-cache) and from the cache, interleaved with the bare SciPy import
    run([*jx, "design", PAPER], env)           # fills the design cache
    outs = interleaved({"bare_scipy": [py, "-c", "import scipy.linalg, slycot"],
                        "design_no_cache": [*jx, "design", PAPER, "--no-cache"],
                        "design_cached": [*jx, "design", PAPER]}, env, R, rows)
    for k in ("design_no_cache", "design_cached"):
        rows[k]["report"] = [ln.strip() for ln in outs[k].stdout.splitlines()
                             if "rho =" in ln or "delay margin" in ln]

    # simulate the paper's Case 2 (N = 5, plot included): cold, then warm interleaved with
    # the bare JAX import
    case2 = [*jx, "simulate", PAPER, "--out", work / "case2", "--quiet"]
    timed("simulate_case2_cold", case2, env, args.cold_repeats, before=empty_cache,
          rows=rows, note="empty $JAXSYNC_CACHE: kernel built, design and XLA compiled")
    interleaved({"bare_jax": bare_jax, "simulate_case2_warm": case2}, env, R, rows)

    for N in args.sizes:
        for T in args.horizons:
            tag = f"N{N}_T{T:g}"
            sc = paper_scenario(N, T, work / f"paper_{tag}.toml")
            cmd = [*jx, "simulate", sc, "--out", work / tag, "--quiet", "--no-plot"]
            timed(f"simulate_{tag}_cold", cmd, env, args.cold_repeats, before=empty_cache,
                  rows=rows, note="empty $JAXSYNC_CACHE, --no-plot")
            timed(f"simulate_{tag}_warm", cmd, env, R, rows=rows, note="--no-plot")
            steps = int(round(T / 0.01))
            stride = max(1, steps // 1000)
            model = work / tag / "model.json"
            n_np = min(steps, args.numpy_max_steps)
            row, out = timed(f"numpy_{tag}", [py, "-c", NUMPY_WORKER, HERE, model,
                                              str(n_np), str(stride)], env, 1, rows=rows)
            loop = float(out.stdout.split("LOOP")[1])
            row["loop_s"], row["steps_run"] = loop, n_np
            if n_np < steps:
                row["extrapolated_s"] = row["median_s"] + loop * (steps / n_np - 1)
                row["note"] = (f"{n_np} of {steps} steps run; extrapolated_s = process + "
                               f"loop x {steps / n_np - 1:g}")
            if N <= args.jitcdde_max_N and T <= args.jitcdde_max_T:
                try:
                    import jitcdde  # noqa: F401
                except ImportError:
                    rows[f"jitcdde_{tag}"] = {"note": "jitcdde is not installed"}
                    continue
                row, out = timed(f"jitcdde_{tag}", [py, "-c", JITCDDE_WORKER, HERE, model,
                                                    str(T)], env, 1, rows=rows,
                                 note="rtol 1e-6, atol 1e-8, 100 outputs; compile included")
                parts = out.stdout.split()
                row["compile_s"], row["solve_s"] = float(parts[1]), float(parts[3])

    def m(k):
        r = rows.get(k, {})
        return r.get("extrapolated_s", r.get("median_s"))

    ratios = {"design_no_cache_over_bare_scipy": m("design_no_cache") / m("bare_scipy"),
              "design_cached_over_bare_scipy": m("design_cached") / m("bare_scipy"),
              "design_no_cache_over_bare_scipy_paired":
                  paired(rows, "design_no_cache", "bare_scipy"),
              "design_cached_over_bare_scipy_paired":
                  paired(rows, "design_cached", "bare_scipy"),
              "simulate_case2_warm_minus_bare_jax_s": m("simulate_case2_warm") - m("bare_jax"),
              "simulate_case2_warm_minus_bare_jax_s_paired":
                  paired(rows, "simulate_case2_warm", "bare_jax", minus=True),
              "simulate_case2_cold_minus_bare_jax_s": m("simulate_case2_cold") - m("bare_jax")}
    for N in args.sizes:
        for T in args.horizons:
            tag = f"N{N}_T{T:g}"
            for state in ("warm", "cold"):
                s = m(f"simulate_{tag}_{state}")
                ratios[f"numpy_over_simulate_{tag}_{state}"] = m(f"numpy_{tag}") / s
                ratios[f"simulate_{tag}_{state}_minus_bare_jax_s"] = s - m("bare_jax")
                if m(f"jitcdde_{tag}"):
                    ratios[f"jitcdde_over_simulate_{tag}_{state}"] = m(f"jitcdde_{tag}") / s
    rec["ratios"] = ratios
    rec["machine"]["load_at_end"] = load()
    for k, v in ratios.items():
        print(f"{k:48s} {v:8.3g}")
    records.write(args.out, rec, records.whole_process, append=args.append)
    print(f"wrote {args.out}")
    shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
