"""The simulation's compiled programs: JAX's persistent compilation cache and jaxsync's
program cache (sim/programs.py) in jaxsync's cache folder (on for the CLI, off with
--no-cache), nothing compiled twice in a process for the same shapes, and a progress
rate that counts the stepping only."""

import json
import os
import re
import shutil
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
from jaxsync.sim.batch import TRACE_COUNT
rc = main(sys.argv[1:])
ev = {k.split("/")[-1]: v for k, v in ev.items() if "compilation_cache" in k}
ev["chunk_traces"] = TRACE_COUNT["chunk"]
print("EVENTS " + json.dumps(ev))
sys.exit(rc)
"""


def _simulate_cmd(tmp_path, cache, out, *extra):
    f = tmp_path / "s.toml"
    f.write_text(SCEN)
    env = dict(os.environ, JAXSYNC_CACHE=str(cache), JAXSYNC_KERNEL="jax",
               JAXSYNC_CPU_DEVICES="1")
    return ([sys.executable, "-c", EVENTS, "simulate", str(f), "--out", str(tmp_path / out),
             "--no-plot", "--quiet", *extra], env)


def _events(res):
    assert res.returncode == 0, res.stderr
    line = [ln for ln in res.stdout.splitlines() if ln.startswith("EVENTS ")][-1]
    return json.loads(line[len("EVENTS "):])


def _simulate(tmp_path, cache, out="out", *extra):
    cmd, env = _simulate_cmd(tmp_path, cache, out, *extra)
    return _events(subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300))


def _trajectories(path):
    with np.load(path / "trajectories.npz") as z:
        return {k: z[k] for k in z.files}


@pytest.mark.slow
def test_cli_compiles_once_then_reads_its_program_cache(tmp_path):
    """Two processes compile the simulation's programs into an empty cache at once and
    leave a valid one: a third traces and compiles nothing (jaxsync's program cache, then
    JAX's for anything else) and writes the same trajectories; with the program cache
    deleted alone, a fourth runs from JAX's cache and writes them too."""
    cache = tmp_path / "cache"
    procs = [subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True, env=env)
             for cmd, env in (_simulate_cmd(tmp_path, cache, f"out{k}") for k in (1, 2))]
    for p in procs:
        out, err = p.communicate(timeout=300)
        first = _events(subprocess.CompletedProcess(p.args, p.returncode, out, err))
        assert first.get("cache_misses", 0) > 0 and first["chunk_traces"] > 0, first
    assert any((cache / "xla").iterdir())
    assert len(list((cache / "programs").glob("*.bin"))) >= 3   # chunk, init, outputs
    assert not list((cache / "programs").glob("*.part"))
    third = _simulate(tmp_path, cache, "out3")
    assert third.get("cache_misses", 0) == 0 and third["chunk_traces"] == 0, third
    # with programs/ deleted alone, JAX's cache holds the programs: they are traced and
    # loaded from it, and not stored (what JAX loaded does not serialize whole: programs.py)
    shutil.rmtree(cache / "programs")
    fourth = _simulate(tmp_path, cache, "out4")
    assert fourth.get("cache_hits", 0) > 0 and fourth["chunk_traces"] > 0, fourth
    assert not list((cache / "programs").glob("*.bin"))
    a = _trajectories(tmp_path / "out1")
    for out in ("out3", "out4"):
        b = _trajectories(tmp_path / out)
        for k in a:
            np.testing.assert_array_equal(a[k], b[k])


def test_program_cache_key_changes_with_its_inputs(monkeypatch):
    """The key of a compiled program changes with a static argument, a dynamic
    argument's shape or dtype, the XLA options it is compiled with, the package's code and
    a JAX option, and only then."""
    import jax
    import jax.numpy as jnp
    from jaxsync.sim import programs
    f = jax.jit(lambda x, n: x * n, static_argnums=1)
    x = jnp.ones(3)
    k = programs.key(f, (x, 2), (1,))
    assert programs.key(f, (jnp.ones(3), 2), (1,)) == k
    others = [programs.key(f, (x, 3), (1,)), programs.key(f, (jnp.ones(4), 2), (1,)),
              programs.key(f, (jnp.ones(3, jnp.int32), 2), (1,)),
              programs.key(f, (x, 2), (1,), programs.KERNEL_OPTIONS)]
    assert programs.key(f, (x, 2), (1,), {}) == k       # no options: JAX's defaults
    with jax.numpy_rank_promotion("raise"):
        others.append(programs.key(f, (x, 2), (1,)))
    monkeypatch.setattr(programs, "_code_hash", lambda: "another version")
    others.append(programs.key(f, (x, 2), (1,)))
    assert len({k, *others}) == 1 + len(others)


def test_corrupt_program_file_is_compiled_again_with_a_warning(tmp_path, monkeypatch):
    """A stored program is read back as a new process would; a file that is not one is
    reported, compiled again and stored whole."""
    import jax
    import jax.numpy as jnp
    from jaxsync.sim import batch, programs  # noqa: F401 (float64, as the simulator)
    monkeypatch.setenv("JAXSYNC_CACHE", str(tmp_path))
    monkeypatch.setattr(programs, "stored", lambda: True)
    monkeypatch.setattr(programs, "_jax_hits", 0)   # no JAX cache load yet (a new process)
    c = float(np.random.default_rng().uniform(1, 2))   # a program no cache holds yet
    f = jax.jit(lambda x, n: jnp.sin(x) * n + c, static_argnums=1)
    x = jnp.linspace(0.0, 1.0, 5)
    want = np.sin(np.linspace(0.0, 1.0, 5)) * 3 + c
    np.testing.assert_allclose(programs.compiled(f, (x, 3), (1,))(x), want, rtol=1e-12)
    k = programs.key(f, (x, 3), (1,))
    path = tmp_path / "programs" / f"{k}.bin"
    assert path.exists()
    programs._MEMO.clear()                              # as a new process
    np.testing.assert_allclose(programs.compiled(f, (x, 3), (1,))(x), want, rtol=1e-12)
    path.write_bytes(b"not a program")
    programs._MEMO.clear()
    with pytest.warns(RuntimeWarning, match="could not be read"):
        got = programs.compiled(f, (x, 3), (1,))(x)
    np.testing.assert_allclose(got, want, rtol=1e-12)
    assert path.read_bytes() != b"not a program"       # stored whole again


def test_a_stored_program_that_cannot_run_is_removed_and_compiled_again(tmp_path,
                                                                         monkeypatch):
    """A program read from the cache whose executable lacks a function (XLA's "Function
    ... not found" at its first call) is removed with a warning and compiled again: the
    run gives the right numbers. After a load from JAX's own persistent cache, a process
    stores no program (those were seen to serialize without shared functions)."""
    import jax
    import jax.numpy as jnp
    from jaxsync.sim import batch, programs  # noqa: F401 (float64, as the simulator)
    monkeypatch.setenv("JAXSYNC_CACHE", str(tmp_path))
    monkeypatch.setattr(programs, "stored", lambda: True)
    monkeypatch.setattr(programs, "_jax_hits", 0)
    c = float(np.random.default_rng().uniform(1, 2))
    f = jax.jit(lambda x, n: jnp.cos(x) * n + c, static_argnums=1)
    x = jnp.linspace(0.0, 1.0, 5)
    want = np.cos(np.linspace(0.0, 1.0, 5)) * 2 + c
    programs.compiled(f, (x, 2), (1,))
    path = tmp_path / "programs" / f"{programs.key(f, (x, 2), (1,))}.bin"
    assert path.exists()

    def broken(*args):
        raise jax.errors.JaxRuntimeError(
            "NOT_FOUND: Function bitcast_bitcast_fusion.2 not found (type id: 1)")

    monkeypatch.setattr(programs, "_load", lambda p: broken)
    programs._MEMO.clear()
    with pytest.warns(RuntimeWarning, match="could not run"):
        got = programs.compiled(f, (x, 2), (1,))(x)
    np.testing.assert_allclose(got, want, rtol=1e-12)
    assert not path.exists()                   # removed; and not stored again here
    monkeypatch.setattr(programs, "_jax_hits", 1)
    programs._MEMO.clear()
    monkeypatch.undo()
    monkeypatch.setenv("JAXSYNC_CACHE", str(tmp_path))
    monkeypatch.setattr(programs, "stored", lambda: True)
    monkeypatch.setattr(programs, "_jax_hits", 1)   # this process loaded from JAX's cache
    np.testing.assert_allclose(programs.compiled(f, (x, 2), (1,))(x), want, rtol=1e-12)
    assert not path.exists()


def test_the_command_line_turns_the_caches_on_before_jax_is_imported(tmp_path):
    """``jaxsync simulate`` in a fresh process turns the cache on before JAX is imported
    (the options wait in cache.py until the simulator imports JAX; that a refused command
    never imports it is test_cli's no-JAX test): JAX's cache and jaxsync's program cache,
    which is on only where JAX's cache is jaxsync's folder, are filled."""
    cmd, env = _simulate_cmd(tmp_path, tmp_path / "cache", "out")
    cmd = [sys.executable, "-m", "jaxsync", *cmd[3:]]
    res = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    assert res.returncode == 0, res.stderr
    assert any((tmp_path / "cache" / "xla").iterdir())
    assert len(list((tmp_path / "cache" / "programs").glob("*.bin"))) >= 3


AFTER_IMPORT = """
import os, subprocess, sys
from jaxsync.cache import enable_compilation_cache
d = enable_compilation_cache()
assert "jax" not in sys.modules
import jax
before = jax.config.jax_compilation_cache_dir       # JAX alone: not set
import jaxsync.sim.batch                            # the simulator sets it
c = jax.config
child = subprocess.run([sys.executable, "-c", "import jax; "
                        "print(jax.config.jax_compilation_cache_dir)"],
                       capture_output=True, text=True, check=True).stdout.strip()
print(before, c.jax_compilation_cache_dir == str(d),
      c.jax_persistent_cache_min_compile_time_secs,
      c.jax_persistent_cache_min_entry_size_bytes,
      any(k.startswith("JAX_") for k in os.environ), child)
"""


def test_enable_compilation_cache_sets_jax_options_either_way(tmp_path, monkeypatch):
    """With JAX imported (this process) the options go into JAX's config at once; before
    it is, they wait for the simulator's import of JAX and go there, never into the
    environment (a process started afterwards, say one run with --no-cache, has the
    cache off)."""
    import jax
    from jaxsync.cache import enable_compilation_cache
    monkeypatch.setenv("JAXSYNC_CACHE", str(tmp_path / "a"))
    old = {n: getattr(jax.config, n) for n in (
        "jax_compilation_cache_dir", "jax_persistent_cache_min_compile_time_secs",
        "jax_persistent_cache_min_entry_size_bytes")}
    try:
        d = enable_compilation_cache()
        assert jax.config.jax_compilation_cache_dir == str(d) == str(tmp_path / "a" / "xla")
        assert jax.config.jax_persistent_cache_min_compile_time_secs == 0.0
    finally:
        for n, v in old.items():
            jax.config.update(n, v)
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_")}
    env["JAXSYNC_CACHE"] = str(tmp_path / "b")
    out = subprocess.run([sys.executable, "-c", AFTER_IMPORT], capture_output=True,
                         text=True, env=env, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["None", "True", "0.0", "0", "False", "None"]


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
