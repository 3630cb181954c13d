"""The simulation's compiled programs: JAX's persistent compilation cache in jaxsync's
cache folder (on for the CLI, off with --no-cache), nothing compiled twice in a process
for the same shapes, and a progress rate that counts the stepping only."""

import json
import os
import re
import subprocess
import sys

import numpy as np
import pytest

from paper import SMALL_SCENARIO

# the small scenario with fixed gains (no search) and a short horizon
SCEN = (SMALL_SCENARIO.replace("C = [[1, 0, 0]]\n[agents.a2]",
                               "C = [[1, 0, 0]]\n[design]\nrho = 2.0\neps = 0.05\n"
                               "F = [[30], [30], [10]]\n[agents.a2]", 1)
        .replace("T = 10.0", "T = 1.0\ndt = 0.01"))

EVENTS = """
import json, sys
from jax import monitoring
ev = {}
monitoring.register_event_listener(
    lambda name, **kw: ev.__setitem__(name, ev.get(name, 0) + 1))
from jaxsync.cli import main
rc = main(sys.argv[1:])
print("EVENTS " + json.dumps({k.split("/")[-1]: v for k, v in ev.items()
                              if "compilation_cache" in k}))
sys.exit(rc)
"""


def _simulate(tmp_path, cache, *extra):
    f = tmp_path / "s.toml"
    f.write_text(SCEN)
    env = dict(os.environ, JAXSYNC_CACHE=str(cache), JAXSYNC_KERNEL="jax",
               JAXSYNC_CPU_DEVICES="1")
    res = subprocess.run([sys.executable, "-c", EVENTS, "simulate", str(f), "--out",
                          str(tmp_path / "out"), "--no-plot", "--quiet", *extra],
                         capture_output=True, text=True, env=env, timeout=300)
    assert res.returncode == 0, res.stderr
    line = [ln for ln in res.stdout.splitlines() if ln.startswith("EVENTS ")][-1]
    return json.loads(line[len("EVENTS "):])


def test_cli_compiles_once_then_reads_jaxs_persistent_cache(tmp_path):
    cache = tmp_path / "cache"
    first = _simulate(tmp_path, cache)
    assert first.get("cache_misses", 0) > 0 and first.get("cache_hits", 0) == 0, first
    assert any((cache / "xla").iterdir())
    second = _simulate(tmp_path, cache)
    assert second.get("cache_misses", 0) == 0 and second.get("cache_hits", 0) > 0, second


def test_no_cache_leaves_jaxs_compilation_cache_off(tmp_path, monkeypatch):
    import argparse
    import jax
    from jaxsync import cli
    monkeypatch.setenv("JAXSYNC_CACHE", str(tmp_path))
    before = jax.config.jax_compilation_cache_dir
    cli._compilation_cache(argparse.Namespace(no_cache=True))
    assert jax.config.jax_compilation_cache_dir == before and not (tmp_path / "xla").exists()


@pytest.fixture
def small_batch():
    from jaxsync.models import scenario_from_dict
    import tomllib
    from jaxsync.design.scenario_design import design
    from jaxsync.sim.network import assemble, pack
    sc = scenario_from_dict(tomllib.loads(SCEN))
    d = design(sc)
    # an odd size and horizon of its own: its programs are compiled in this test
    models = [assemble(d, ["a2"] * 7, np.array([[i, i + 1, 1.0] for i in range(6)]),
                       np.linspace(0.0, 0.5, 7), seed=k) for k in range(3)]
    return pack(models, 0.01)


def test_same_shapes_compile_nothing_again_and_the_rate_counts_stepping(small_batch,
                                                                         capsys):
    from jax import monitoring
    from jaxsync.sim.batch import run_batch
    compiles = []
    monitoring.register_event_duration_secs_listener(
        lambda name, secs, **kw: compiles.append(name) if "backend_compile" in name else None)
    r1 = run_batch(small_batch, 0.37, 0.01, points=38, progress=True, label="t")
    err = capsys.readouterr().err
    assert compiles and r1.compile > 0
    n0 = len(compiles)
    r2 = run_batch(small_batch, 0.37, 0.01, points=38, progress=True, label="t")
    assert len(compiles) == n0            # same shapes: no XLA compilation at all
    np.testing.assert_array_equal(r1.sync_error, r2.sync_error)
    # the printed rate is the agent-steps over the stepping time alone (wall), which
    # excludes the compilation measured before the first chunk
    rate = float(re.findall(r"([0-9.e+]+) agent-steps/s", err)[-1])
    steps = 3 * small_batch.layout.n_agents * r1.steps
    assert rate == pytest.approx(float(f"{steps / r1.wall:.3g}"), rel=1e-9)
    assert "compiling" in err
