"""Shared helpers of the benchmark suite: the paper's model at any N, the tight
reference solve, error measures, machine description and JSON records.

Every timing in the records comes with ``os.getloadavg()`` taken next to it (the machine
may be shared); compare ratios measured side by side in one run.
"""

from __future__ import annotations

import functools
import importlib.util
import json
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
RESULTS = HERE / "results"
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(ROOT))

import jaxsync  # noqa: E402
import records  # noqa: E402
from jaxsync.design.scenario_design import design  # noqa: E402
from jaxsync.sim.network import assemble  # noqa: E402

PAPER = ROOT / "jaxsync" / "scenarios" / "paper_case2.toml"


def ensure_cpu_devices(n: int) -> None:
    """Re-run this script with ``n`` XLA CPU devices (one per core: run_batch shards a batch
    over them) unless XLA_FLAGS already sets a device count. Call before importing jax."""
    flag = f"--xla_force_host_platform_device_count={n}"
    flags = os.environ.get("XLA_FLAGS", "")
    if n > 1 and "xla_force_host_platform_device_count" not in flags:
        env = dict(os.environ, XLA_FLAGS=f"{flags} {flag}".strip())
        sys.exit(subprocess.call([sys.executable, *sys.argv], env=env))


def ensure_one_core(cpu: int) -> None:
    """Re-run this script confined to CPU ``cpu`` (its affinity, which the threads of NumPy's
    BLAS, XLA and the kernel inherit) with one BLAS and one kernel thread, unless already
    done: a per-core measurement whose dense-matmul roof is that core's alone. Call before
    importing jax."""
    if cpu not in os.sched_getaffinity(0):
        sys.exit(f"--pin {cpu}: this process may run on CPUs "
                 f"{sorted(os.sched_getaffinity(0))}")
    if os.environ.get("JAXSYNC_BENCH_CPU") != str(cpu):
        os.sched_setaffinity(0, {cpu})
        env = dict(os.environ, JAXSYNC_BENCH_CPU=str(cpu), OPENBLAS_NUM_THREADS="1",
                   OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", JAXSYNC_THREADS="1")
        sys.exit(subprocess.call([sys.executable, *sys.argv], env=env))


def load() -> list[float]:
    """1, 5 and 15 minute load averages (recorded next to every timing)."""
    return [round(v, 2) for v in os.getloadavg()]


def timed(fn, *a, **kw):
    """(result, seconds, load average right after)."""
    t0 = time.perf_counter()
    r = fn(*a, **kw)
    return r, time.perf_counter() - t0, load()


@functools.lru_cache(maxsize=None)
def paper_design():
    """The paper's Case 2 design (agents a1, a2, a3, protocol F = (30, 30, 10))."""
    return design(jaxsync.load_scenario(PAPER))


def random_edges(N: int, rng) -> np.ndarray:
    """(E, 3) rows (j, i, a_ij): a random spanning tree rooted at 0 (weights 1) plus N
    random extra edges (weights U[0.5, 1.5])."""
    edges = {(int(rng.integers(0, i)), i): 1.0 for i in range(1, N)}
    for _ in range(N):
        j, i = (int(v) for v in rng.integers(0, N, 2))
        if i != j:
            edges[(j, i)] = float(rng.uniform(0.5, 1.5))
    return np.array([[j, i, w] for (j, i), w in edges.items()])


def paper_mix_network(d, N: int, seed: int = 0):
    """The paper's agent mix (types a1, a2, a3, a2, a3 repeated) on :func:`random_edges`,
    delays U[0, tau_bar]."""
    rng = np.random.default_rng(seed)
    types = [("a1", "a2", "a3", "a2", "a3")[k % 5] for k in range(N)]
    e = random_edges(N, rng)
    return assemble(d, types, e, rng.uniform(0, d.tau_bar, N), seed=seed)


def scan_steps(step, steps: int):
    """``jit(run)(state, buf)``: ``steps`` calls of ``step(state, buf, n)`` in one
    ``lax.scan``, returning the final state (the bare simulator loop, without run_batch's
    output recording)."""
    import jax
    import jax.numpy as jnp

    def run(st, buf):
        def body(c, _):
            s_, bu, n = c
            s_, bu = step(s_, bu, n)
            return (s_, bu, n + 1), None
        return jax.lax.scan(body, (st, buf, jnp.int32(0)), None, length=steps)[0][0]
    return jax.jit(run)


def time_median(fn, repeats: int = 5) -> float:
    """Median wall time of ``fn()`` over ``repeats`` calls after one warm-up call (fn must
    block until its result is ready)."""
    fn()
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return median(ts)


def paper_model(N: int, seed: int = 0):
    """The paper's agent mix at N agents with the paper's design."""
    return paper_mix_network(paper_design(), N, seed=seed)


@functools.lru_cache(maxsize=None)
def reference_module():
    """tests/reference.py (independent of jaxsync), imported by path."""
    spec = importlib.util.spec_from_file_location("jaxsync_test_reference",
                                                  ROOT / "tests" / "reference.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


def reference_solve(model_json: dict, T: float, t_out, rtol: float = 1e-11,
                    atol: float = 1e-13, breakpoint_order: int = 1) -> np.ndarray:
    """y at t_out, (K, N, p), from the adaptive method-of-steps solver of tests/."""
    ref = reference_module()
    return ref.simulate_reference_continuous(model_json, T, t_out, rtol=rtol, atol=atol,
                                             breakpoint_order=breakpoint_order)


def errors(y, yref) -> dict:
    """Max abs error of y over all output times, agents and components, and relative to
    max |y_ref|."""
    d = float(np.max(np.abs(np.asarray(y, float) - np.asarray(yref, float))))
    return {"max_abs_error": d, "rel_error": d / float(np.max(np.abs(yref)))}


def machine() -> dict:
    import jax
    import scipy
    info = {"cpu": records.cpu_model(), "cores": os.cpu_count(),
            "platform": platform.platform(),
            "python": platform.python_version(), "jax": jax.__version__,
            "numpy": np.__version__, "scipy": scipy.__version__,
            "devices": [str(d) for d in jax.devices()], "load_at_start": load(),
            "cpu_affinity": sorted(os.sched_getaffinity(0))}
    try:
        import jitcdde
        info["jitcdde"] = getattr(jitcdde, "__version__", None) or _dist_version("jitcdde")
    except ImportError:
        pass
    return info


def _dist_version(name: str):
    from importlib.metadata import version
    try:
        return version(name)
    except Exception:
        return None


def max_rss_mb() -> float:
    """Peak resident set size of this process so far (MiB; Linux reports KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def write(name: str, rec: dict) -> Path:
    RESULTS.mkdir(parents=True, exist_ok=True)
    out = RESULTS / name
    out.write_text(json.dumps(rec, indent=2, default=_jsonable) + "\n")
    return out


def _jsonable(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(type(o))


def median(v):
    return float(np.median(np.asarray(v, float)))
