"""The benchmark suite's own contenders are what BENCHMARKS.md says they are.

The NumPy RK4 loop of bench/throughput.py is the denominator of the "x NumPy" ratios: it
must be the same algorithm as jaxsync (same step, same Hermite history), so on the same
model the two agree to rounding, with and without recording outputs. The error measure
of bench/common.py is checked against a hand computation. (The jitcdde and ddeint
contenders need the optional ``bench`` extra and are checked inside every benchmark run,
each against the tight reference solve.)
"""

import dataclasses
import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

from jaxsync.sim.batch import run_batch
from jaxsync.sim.network import pack

BENCH = Path(__file__).resolve().parent.parent / "bench"


def _module(name):
    if str(BENCH) not in sys.path:
        sys.path.insert(0, str(BENCH))     # the scripts import their helpers as `common`
    spec = importlib.util.spec_from_file_location(f"jaxsync_bench_{name}",
                                                  BENCH / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def bench():
    return _module("common"), _module("throughput")


def test_numpy_contender_is_the_same_algorithm(bench):
    common, throughput = bench
    m = common.paper_model(30, seed=3)
    # every branch of the step: tau = 0, arrivals inside the first step (before and
    # after its midpoint), on a step's end, and inside later steps (the rest)
    # (non-zero protocol initial states, so that the left limit at an on-grid arrival
    # differs from v(0))
    d = m.delays.copy()
    d[:4] = (0.0, 0.0031, 0.0077, 0.05)
    rng = np.random.default_rng(5)
    m = dataclasses.replace(m, delays=d, xhat0=rng.uniform(-1, 1, m.xhat0.shape),
                            chi0=rng.uniform(-1, 1, m.chi0.shape))
    h, steps, stride = 0.01, 120, 20
    sim = throughput.NumpyRK4(m, h)
    y_rec = sim.run(steps, stride)
    y_end = sim.run(steps)
    assert y_rec.shape == (steps // stride + 1, 30, 1)
    np.testing.assert_array_equal(y_rec[-1], y_end)
    r = run_batch(pack([m], h), steps * h, h, points=steps // stride + 1, record_y=True)
    scale = np.max(np.abs(r.y[0]))
    assert np.max(np.abs(r.y[0] - y_rec)) <= 1e-12 * scale
    # and it is not trivially equal: the outputs move over the horizon
    assert np.max(np.abs(y_rec[-1] - y_rec[0])) > 1e-2 * scale


def test_error_measure(bench):
    common, _ = bench
    yref = np.array([[[1.0], [-4.0]], [[2.0], [0.5]]])
    y = yref + np.array([[[0.0], [0.3]], [[-0.1], [0.0]]])
    e = common.errors(y, yref)
    assert e["max_abs_error"] == pytest.approx(0.3)
    assert e["rel_error"] == pytest.approx(0.3 / 4.0)


@pytest.mark.slow
def test_gpu_script_runs_unchanged_on_two_cpu_devices(tmp_path):
    """bench/gpu_all.py (the whole GPU measurement; no GPU in CI) in its smoke mode on two
    XLA CPU devices: it runs through every part, and its multi-device part finds the
    sharded batch equal to the one-device batch."""
    import json
    import os
    import subprocess
    out = tmp_path / "gpu.json"
    flags = f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count=2"
    env = dict(os.environ, XLA_FLAGS=flags.strip())   # the session's flags and 2 devices
    r = subprocess.run([sys.executable, str(BENCH / "gpu_all.py"), "--smoke", "--dtypes",
                        "float64", "--repeats", "1", "--out", str(out)],
                       capture_output=True, text=True, env=env, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    rec = json.loads(out.read_text())
    assert len(rec["devices"]) == 2
    assert rec["size"] and rec["batch"] and rec["paper_N100_T20"]
    md = rec["multi_device"]
    assert {m["shard"] for m in md} == {True, False}
    assert md[-1]["sharded_vs_one_device_rel_difference"] <= 1e-12
    assert all(m["agent_steps_per_s"] > 0 for m in md)
