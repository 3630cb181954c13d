"""The compiled CPU kernel (the package jaxsync/sim/kernel/) against the JAX step it
accelerates (integrate.rk4_step, itself checked against independent DDE solves in
test_sim.py): the same trajectories to rounding, for every kind of delay, padded batches,
float32 and sharded batches; its history weights; which backend a run reports and why;
its generated C++; what happens without a compiler; and processes building one kernel at
once."""

import logging
import subprocess
import sys
import time
import warnings

import numpy as np
import pytest

import jaxsync

from jaxsync.design.scenario_design import design
from jaxsync.errors import KernelBuildError, ScenarioError
from jaxsync.sim import kernel
from jaxsync.sim.kernel import policy
from jaxsync.sim.batch import run_batch
from jaxsync.sim.network import assemble, pack
from jaxsync.sim.pack import delay_table

from designs import shared_design
from devices import run_on_cpu_devices
from test_sim import discrete_scenario, paper

#: run beside the modules sharing Case 2's design and compiled programs (conftest.py)
pytestmark = pytest.mark.shares("paper-case-2")

# the module of kernel.build (the package's attribute ``build`` is the function)
kbuild = sys.modules["jaxsync.sim.kernel.build"]


@pytest.fixture(scope="module")
def case2():
    s = paper(2)
    return s, shared_design(s)


def _random_models(s, d, sizes, seed=0):
    """Networks of the paper's agent types with random spanning-tree graphs and delays
    of every kind the step treats apart: 0, below one step, on the grid, off the grid."""
    rng = np.random.default_rng(seed)
    types = list(s.network.agents)
    out = []
    for k, N in enumerate(sizes):
        ag = [types[i % len(types)] for i in range(N)]
        parent = [rng.integers(0, i) for i in range(1, N)]
        edges = [[p, i, rng.uniform(0.5, 1.5)] for i, p in zip(range(1, N), parent)]
        edges += [[int(rng.integers(N)), int(rng.integers(N)), 1.0] for _ in range(N)]
        # no self loops and each (j, i) once, as assemble requires (the loader's rules)
        kept = {}
        for e in edges:
            if e[0] != e[1]:
                kept.setdefault((int(e[0]), int(e[1])), e)
        edges = np.array(list(kept.values()))
        tau = rng.uniform(0, 0.6, N)
        tau[:4] = [0.0, 0.003, 0.3, 0.6][:min(4, N)]
        tau[4:6] = [0.0071, 0.01]
        out.append(assemble(d, ag, edges, tau, seed=k))
    return out


def _assert_kernel_equals_jax(pk, T, points):
    """Run the packed batch with the JAX step and with the kernel: the kernel was used,
    and its outputs equal the JAX step's to 1e-12 of their scale (and the sync errors)."""
    a = run_batch(pk, T, 0.01, points=points, kernel_mode="jax")
    calls = kernel.CALLS["traced"]
    b = run_batch(pk, T, 0.01, points=points, kernel_mode="c")
    assert kernel.CALLS["traced"] > calls          # the kernel was really used
    assert (a.backend, b.backend) == ("jax", "kernel")
    scale = np.nanmax(np.abs(a.y))
    assert scale > 0.1
    assert np.nanmax(np.abs(a.y - b.y)) <= 1e-12 * scale
    np.testing.assert_allclose(b.sync_error, a.sync_error, rtol=1e-10, atol=1e-14)


@pytest.mark.slow
def test_kernel_builds_here():
    """The test machine has a C++ compiler: the kernel must build (else the other tests
    would compare the JAX step with itself)."""
    s = paper(2)
    m = assemble(shared_design(s), s.network.agents, s.network.edges, s.network.delays)
    assert kernel.build(pack([m], 0.01).params).name.startswith("jaxsync_rk4_")


@pytest.mark.slow
def test_kernel_equals_jax_step(case2):
    """A padded batch of three networks (N = 7, 23, 40; delays 0, 0.003, 0.0071, 0.01,
    0.3, 0.6 and random), T = 6: the kernel's trajectories equal the JAX step's to 1e-12
    of their scale (measured about 1e-14)."""
    s, d = case2
    ms = _random_models(s, d, [7, 23, 40])
    pk = pack(ms, 0.01, tau_max=0.6)
    _assert_kernel_equals_jax(pk, 6.0, 61)


@pytest.mark.slow
def test_kernel_equals_jax_step_nonzero_protocol_states(case2):
    """Non-zero protocol initial states (w_i jumps at its arrival, inside the kernel's
    steps for tau > 2 h): still the JAX step's trajectories to 1e-12 of their scale."""
    s, d = case2
    rng = np.random.default_rng(5)
    m = _random_models(s, d, [25], seed=2)[0]
    m = assemble(d, m.types, m.edges, m.delays, seed=4,
                 xhat0=rng.uniform(-1, 1, (m.N, m.n)), chi0=rng.uniform(-1, 1, (m.N, m.n)))
    pk = pack([m], 0.01)
    a = run_batch(pk, 4.0, 0.01, points=41, kernel_mode="jax")
    b = run_batch(pk, 4.0, 0.01, points=41, kernel_mode="c")
    scale = np.nanmax(np.abs(a.y))
    assert np.nanmax(np.abs(a.y - b.y)) <= 1e-12 * scale



# Targets of relative degree 1 (two outputs, two inputs) and 2: their compensated agents
# have C B != 0 or C A B != 0, the input terms b_j w of the kernel's stages 1 to 3
# (type_stage in csrc/rk4_stages.h) that the paper's agents (relative degree 3) do not have.
_OTHER_TARGETS = {
    "rd1": """[target]
A = [[0, 1], [-1, 0]]
B = [[1, 0], [0, 1]]
C = [[1, 0], [0, 1]]
[agents.t]
A = [[0, 1], [-1, 0]]
B = [[1, 0], [0, 1]]
C = [[1, 0], [0, 1]]
[agents.b]
A = [[0, 1, 0], [-1, 0, 1], [0, 0, -2]]
B = [[1, 0], [0, 1], [0, 0]]
C = [[1, 0, 0], [0, 1, 0]]
""",
    "rd2": """[target]
A = [[0, 1], [0, 0]]
B = [[0], [1]]
C = [[1, 0]]
[agents.t]
A = [[0, 1], [0, 0]]
B = [[0], [1]]
C = [[1, 0]]
[agents.c]
A = [[0, 1, 0], [0, 0, 1], [-1, -2, -3]]
B = [[0], [0], [1]]
C = [[1, 1, 0]]
"""}


@pytest.mark.parametrize("name,markov", [("rd1", 0), ("rd2", 1)])
@pytest.mark.slow
def test_kernel_equals_jax_step_other_relative_degrees(name, markov, tmp_path):
    """Compensated agents of relative degree 1 (p = q = 2) and 2: the kernel's outputs
    equal the JAX step's to 1e-12 of their scale, for every kind of delay."""
    f = tmp_path / f"{name}.toml"
    other = "b" if name == "rd1" else "c"
    f.write_text(f'name = "{name}"\ntime = "continuous"\ntau_bar = 0.6\n'
                 + _OTHER_TARGETS[name] + f'[network]\nagents = ["t", "{other}"]\n'
                 'edges = [[0, 1, 1.0]]\ndelays = [0.1, 0.2]\n[simulation]\nT = 4.0\n')
    s = jaxsync.load_scenario(f)
    d = design(s)
    ms = _random_models(s, d, [9, 20], seed=7)
    pk = pack(ms, 0.01, tau_max=0.6)
    for Ak, Bk, Ck in zip(pk.params.Ak, pk.params.Bk, pk.params.Ck):
        # the first non-zero Markov parameter C A^j B is j = markov (the terms tested)
        Ck, Ak, Bk = (np.asarray(v) for v in (Ck, Ak, Bk))
        mk = [Ck @ np.linalg.matrix_power(Ak, j) @ Bk for j in range(3)]
        assert all(np.abs(m).max() < 1e-12 for m in mk[:markov])
        assert np.abs(mk[markov]).max() > 0.1
    _assert_kernel_equals_jax(pk, 4.0, 41)


@pytest.mark.parametrize("points", [101, 34])
@pytest.mark.slow
def test_kernel_any_stride(case2, points):
    """Output strides of 1 and 3 steps (the JAX steps 0, 1 and the kernel split inside a
    stride, or the kernel called for 0 steps): the JAX step's outputs to 1e-12."""
    s, d = case2
    pk = pack(_random_models(s, d, [12], seed=6), 0.01, tau_max=0.6)
    T = 1.0 if points == 101 else 0.99
    a = run_batch(pk, T, 0.01, points=points, kernel_mode="jax")
    b = run_batch(pk, T, 0.01, points=points, kernel_mode="c")
    assert len(a.t) == points
    assert np.nanmax(np.abs(a.y - b.y)) <= 1e-12 * np.nanmax(np.abs(a.y))


@pytest.mark.slow
def test_kernel_float32(case2):
    """float32: the kernel and the JAX step agree to 1e-4 of the scale (both round at
    about 6e-8 per operation; measured 2e-6)."""
    s, d = case2
    pk = pack(_random_models(s, d, [30], seed=3), 0.01, tau_max=0.6)
    a = run_batch(pk, 5.0, 0.01, points=51, kernel_mode="jax", dtype="float32")
    b = run_batch(pk, 5.0, 0.01, points=51, kernel_mode="c", dtype="float32")
    assert b.y.dtype == np.float32
    scale = np.nanmax(np.abs(a.y))
    assert np.nanmax(np.abs(a.y - b.y)) <= 1e-4 * scale


def test_kernel_history_weights():
    """The kernel's history weights (kernel.tables ``hw``): cubic Hermite weights
    at the closed-form points u = 0, 1/2, 1 and the weights of stage 1's cubic for
    0 < tau <= h, both exact for constants and for v(t) = t."""
    tab = delay_table(np.array([[0.0, 0.003, 0.3456, 0.6]]), 0.01, np.ones((1, 4), bool))
    hw, u, birk = kernel.tables(tab).hw[0], tab.u[0], tab.birk[0]
    np.testing.assert_array_equal(birk, [False, True, False, False])
    # (h00, h10, h01, h11) at u = 0, 1/2, 1
    ref = {0.0: [1, 0, 0, 0], 0.5: [0.5, 0.125, 0.5, -0.125], 1.0: [0, 0, 1, 0]}
    for i in (2, 3):
        for ci in range(3):
            uu = u[i, ci]
            if uu in ref:
                np.testing.assert_allclose(hw[i, ci], ref[uu], atol=1e-15)
    # Hermite rows interpolate v(t) = a + b t: value slots sum to 1, slope slots to 1
    # (h v' = h b over an interval of length h: h10 + h11 + h01 = u)
    for i in (0, 2, 3):
        for ci in range(3):
            c = hw[i, ci]
            assert abs(c[0] + c[2] - 1) < 1e-14 and abs(c[1] + c[2] + c[3] - u[i, ci]) < 1e-14
    # stage 1 of the sub-step delay: weights of (v(t_{n-1}), h v'(t_{n-1}), v(t_n),
    # v(t_{n-2})), with v(t) = t (in steps, t_{n-1} = 0): exact value u - 1 + 1 = u
    c, uu = hw[1, 0], u[1, 0]
    assert abs(c[0] + c[2] + c[3] - 1) < 1e-14
    assert abs(c[1] * 1 + c[2] * 1 + c[3] * (-1) - uu) < 1e-14


def test_stage4_and_next_stage1_share_their_lookup():
    """c = 1 of step n and c = 0 of step n + 1 query the same point t_{n+1} - tau; where
    that point is in the next step's interval (base one more; delays above one step) the
    table gives both the same u and weights, bit for bit (the kernel then reuses stage
    4's input), and that u is the closed form: (n + 1) + base_0 + u = n + 1 - tau / h."""
    dt = 0.01
    tau = np.concatenate([np.random.default_rng(3).uniform(0, 0.6, 2000),
                          [0.0, 0.005, 0.01, 0.0150001, 0.02, 0.3, 0.6]])
    tab = delay_table(tau[None], dt, np.ones((1, tau.size), bool))
    base, u, hw = tab.base[0], tab.u[0], kernel.tables(tab).hw[0]
    nxt = base[:, 2] == base[:, 0] + 1
    assert nxt.sum() > 0.9 * tau.size and np.all(nxt == (tau / dt > 1 + 1e-9))
    np.testing.assert_array_equal(u[nxt, 2], u[nxt, 0])
    np.testing.assert_array_equal(hw[nxt, 2], hw[nxt, 0])
    np.testing.assert_allclose((base[nxt, 0] + u[nxt, 0]), -tau[nxt] / dt, atol=1e-12)
    assert np.all((u[nxt, 0] >= 0) & (u[nxt, 0] < 1))


@pytest.mark.slow
def test_kernel_sharded_equals_jax(tmp_path):
    """Over 2 XLA CPU devices (shard_map around the kernel) the batch equals the JAX
    step's, unsharded, to 1e-12 (3 samples: padded to 4)."""
    res = run_on_cpu_devices(2, """
        rng = np.random.default_rng(1)
        ms = [assemble(d, s.network.agents, s.network.edges, rng.uniform(0, 0.6, 5), seed=k)
              for k in range(3)]
        pk = pack(ms, 0.01, tau_max=0.6)
        a = run_batch(pk, 3.0, 0.01, points=31, shard=False, kernel_mode="jax")
        b = run_batch(pk, 3.0, 0.01, points=31, shard=True, kernel_mode="c")
        print(json.dumps({"diff": float(np.max(np.abs(a.y - b.y))),
                          "scale": float(np.max(np.abs(a.y)))}))
    """, tmp_path)
    assert res["scale"] > 0.1
    assert res["diff"] <= 1e-12 * res["scale"]


def test_no_compiler_falls_back_or_fails_clearly(case2, monkeypatch, tmp_path):
    """Without a compiler ``auto`` warns once and gives the JAX step's result, reporting
    backend "jax" and the build's failure as the reason; ``c`` is a one-line
    KernelBuildError naming the compiler; a bad mode is refused."""
    s, d = case2
    m = assemble(d, s.network.agents, s.network.edges, s.network.delays)
    pk = pack([m], 0.01)
    monkeypatch.setenv("CXX", "no-such-compiler-jaxsync")
    monkeypatch.setenv("JAXSYNC_CACHE", str(tmp_path))
    monkeypatch.setitem(kernel._WARNED, "done", False)
    with pytest.warns(RuntimeWarning, match="no C\\+\\+ compiler 'no-such-compiler-jaxsync'"):
        a = run_batch(pk, 1.0, 0.01, points=11, kernel_mode="auto")
    b = run_batch(pk, 1.0, 0.01, points=11, kernel_mode="jax")
    np.testing.assert_array_equal(a.y, b.y)
    assert a.backend == "jax" and "no C++ compiler 'no-such-compiler-jaxsync'" in \
        a.backend_reason
    with pytest.raises(KernelBuildError, match="did not build: no C\\+\\+ compiler"):
        run_batch(pk, 1.0, 0.01, points=11, kernel_mode="c")
    monkeypatch.setenv("JAXSYNC_KERNEL", "fast")
    with pytest.raises(ScenarioError, match="JAXSYNC_KERNEL='fast'"):
        run_batch(pk, 1.0, 0.01, points=11)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        monkeypatch.setenv("JAXSYNC_KERNEL", "jax")
        run_batch(pk, 1.0, 0.01, points=11)     # off: no build attempted, no warning


@pytest.mark.slow
def test_gain_is_an_input_not_a_rebuild(case2):
    """The tuner changes only K: a second K reuses the same compiled kernel (one target),
    and its trajectories are those of the JAX step with that K."""
    s, d = case2
    m = assemble(d, s.network.agents, s.network.edges, s.network.delays)
    pk = pack([m], 0.01)
    t1 = kernel.build(pk.params)
    pk2 = pk.with_gain(0.7 * np.asarray(pk.params.K))
    assert kernel.build(pk2.params) == t1
    a = run_batch(pk2, 3.0, 0.01, points=31, kernel_mode="jax")
    b = run_batch(pk2, 3.0, 0.01, points=31, kernel_mode="c")
    c = run_batch(pk, 3.0, 0.01, points=31, kernel_mode="c")
    scale = np.nanmax(np.abs(a.y))
    assert np.nanmax(np.abs(a.y - b.y)) <= 1e-12 * scale
    assert np.nanmax(np.abs(c.y - b.y)) > 1e-3 * scale      # K did change the run


# holds the lock files of the libraries argv[2:] for a second, then puts argv[1]'s copies
# of them there: a process that is building them
_HOLD = """
import shutil, sys, time
from pathlib import Path
from jaxsync.cache import exclusive
src, dst = Path(sys.argv[1]), [Path(p) for p in sys.argv[2:]]
with exclusive(*dst):
    print("locked", flush=True)
    time.sleep(1.0)
    for p in dst:
        shutil.copy(src / p.name, p.with_suffix(".part"))
        p.with_suffix(".part").rename(p)
"""


def test_a_kernel_being_built_by_another_process_is_waited_for(case2, monkeypatch, tmp_path):
    """Where another process holds the locks of the libraries a build needs (it is
    building them), the build waits for it and loads its libraries: nothing compiled
    twice, the same kernel."""
    s, d = case2
    params = pack([assemble(d, s.network.agents, s.network.edges, s.network.delays)],
                  0.01).params
    t = kernel.build(params)                         # in the session's cache
    built = kernel._cache_dir()
    names = [f"rk4_{t.model}.so", f"rk4_binding_{t.name.split('_')[2]}.so"]
    assert all((built / n).exists() for n in names)
    monkeypatch.setenv("JAXSYNC_CACHE", str(tmp_path))          # an empty cache
    dst = [tmp_path / "kernels" / n for n in names]
    holder = subprocess.Popen([sys.executable, "-c", _HOLD, str(built), *map(str, dst)],
                              stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        compiled = []
        monkeypatch.setattr(kbuild, "_compile", lambda jobs, cxx: compiled.append(jobs))
        monkeypatch.setattr(kbuild, "_REGISTERED", {})      # this process has not built it
        monkeypatch.setattr(kbuild, "_FAILED", {})
        t0 = time.perf_counter()
        again = kernel.build(params)
        waited = time.perf_counter() - t0
    finally:
        holder.wait(timeout=60)
    assert holder.returncode == 0
    assert compiled == [] and again == t
    assert waited > 0.5            # it did wait for the holder's second
    assert all(p.exists() for p in dst)


def test_a_build_goes_on_unlocked_where_the_file_system_has_no_flock(monkeypatch, tmp_path):
    """On a file system without locks (flock fails, as on some network file systems) the
    block runs without the lock instead of failing, so the kernel still builds."""
    import errno

    from jaxsync import cache

    def no_locks(fh, op):
        raise OSError(errno.ENOLCK, "No locks available")

    monkeypatch.setattr(cache.fcntl, "flock", no_locks)
    ran = []
    with cache.exclusive(tmp_path / "k" / "a.so", tmp_path / "k" / "b.so"):
        ran.append(True)
    assert ran == [True]


def _threads_equal_jax_step(pk, T, threads):
    """Run pk unsharded over [0, T] (an output every 10 steps) with the JAX step and with
    the kernel on `threads` threads; assert the kernel's outputs equal the JAX step's to
    1e-12 of their scale and its sync errors to 1e-10; return both results."""
    points = int(round(T / 0.1)) + 1
    a = run_batch(pk, T, 0.01, points=points, kernel_mode="jax", shard=False)
    b = run_batch(pk, T, 0.01, points=points, kernel_mode="c", shard=False,
                  kernel_threads=threads)
    scale = np.nanmax(np.abs(a.y))
    assert scale > 0.1
    assert np.nanmax(np.abs(a.y - b.y)) <= 1e-12 * scale
    np.testing.assert_allclose(b.sync_error, a.sync_error, rtol=1e-10, atol=1e-14)
    return a, b


@pytest.mark.parametrize("sizes,threads,plan", [([400], 3, (3, 3)), ([300, 260], 4, (4, 2)),
                                                ([7, 23, 40], 2, (2, 1))])
@pytest.mark.slow
def test_kernel_threads_equal_jax_step(case2, sizes, threads, plan, monkeypatch):
    """The kernel's threads: one sample's agents split in 3 (each type's agents unevenly,
    one barrier per stage; 3 threads on this 2-core machine also tests a descheduled
    thread at a barrier), two teams of two threads, one thread per sample: the JAX step's
    trajectories to 1e-12 of their scale (MIN_AGENTS lowered: the default splits a
    sample's agents only from N = 8,192 on 2 threads)."""
    monkeypatch.setattr(policy, "MIN_AGENTS", 128)
    s, d = case2
    pk = pack(_random_models(s, d, sizes, seed=7), 0.01, tau_max=0.6)
    assert kernel.plan(len(sizes), pk.layout.n_agents, threads) == plan
    a, b = _threads_equal_jax_step(pk, 3.0, threads)
    np.testing.assert_array_equal(b.t_sync, a.t_sync)


@pytest.mark.parametrize("threads", [1, 2])
@pytest.mark.slow
def test_kernel_blocks_equal_jax_step(case2, threads, monkeypatch):
    """Each stage runs in blocks of kernel.BLK = 128 agents of one type and thread: a
    network of 1,500 agents (300, 600, 600 per type: full blocks and a partial one) on one
    thread, and split over 2 (150, 300, 300 per type and thread): the JAX step's
    trajectories to 1e-12 of their scale."""
    monkeypatch.setattr(policy, "MIN_AGENTS", 128)
    s, d = case2
    pk = pack(_random_models(s, d, [1500], seed=8), 0.01, tau_max=0.6)
    per_thread = np.array(pk.layout.type_slots) // threads
    assert np.all(per_thread > kernel.BLK) and np.all(per_thread % kernel.BLK > 0)
    assert kernel.plan(1, pk.layout.n_agents, threads) == (threads, threads)
    _threads_equal_jax_step(pk, 2.0, threads)


def test_kernel_threads_option_errors(case2, monkeypatch):
    """A bad thread count is refused in one line, from the argument or the environment."""
    s, d = case2
    pk = pack([assemble(d, s.network.agents, s.network.edges, s.network.delays)], 0.01)
    with pytest.raises(ValueError, match="kernel_threads=0"):
        run_batch(pk, 0.1, 0.01, points=2, kernel_mode="c", kernel_threads=0)
    monkeypatch.setenv("JAXSYNC_THREADS", "many")
    with pytest.raises(ScenarioError, match="JAXSYNC_THREADS='many'"):
        run_batch(pk, 0.1, 0.01, points=2, kernel_mode="c")
    monkeypatch.setenv("JAXSYNC_THREADS", "3")
    assert kernel.threads(1) == 3


@pytest.mark.slow
def test_padded_slots_hold_nothing_of_the_previous_sample(case2):
    """The samples of a call share the kernel's scratch. Sample A (types a, b, b, b) whose
    state overflows to Inf, then sample B (b, b, b: its slot 0 padded, the padded edges of
    weight 0 running from slot 0 to its real last agent): B's run is the JAX step's and
    its run alone, and only A diverges."""
    import dataclasses
    s, d = case2
    t0, t1 = sorted(set(s.network.agents))[:2]
    eA = np.array([[0, 1, 1.0], [1, 2, 1.0], [2, 3, 1.0], [3, 0, 1.0], [1, 0, 1.0],
                   [2, 1, 1.0], [3, 2, 1.0]])
    eB = np.array([[0, 1, 1.0], [1, 2, 1.0]])
    mA = assemble(d, [t0, t1, t1, t1], eA, np.full(4, 0.5), seed=0)
    mA = dataclasses.replace(mA, x0=tuple(1e308 * np.asarray(x) for x in mA.x0))
    mB = assemble(d, [t1, t1, t1], eB, np.zeros(3), seed=1)
    pk = pack([mA, mB], 0.01, tau_max=0.6)
    assert pk.layout.type_slots[0] == 1 and pk.batch.valid[1].tolist() == [0, 1, 1, 1]
    with np.errstate(all="ignore"):
        a = run_batch(pk, 1.0, 0.01, points=2, kernel_mode="jax", shard=False)
        b = run_batch(pk, 1.0, 0.01, points=2, kernel_mode="c", shard=False,
                      kernel_threads=1)
    alone = run_batch(pack([mB], 0.01, tau_max=0.6), 1.0, 0.01, points=2, kernel_mode="c",
                      shard=False)
    assert a.diverged.tolist() == [True, False] and b.diverged.tolist() == [True, False]
    np.testing.assert_allclose(b.sync_error[1], a.sync_error[1], rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(b.sync_error[1], alone.sync_error[0], rtol=1e-10, atol=1e-14)


@pytest.mark.slow
def test_kernel_divergence_equals_jax_step(case2, monkeypatch):
    """An uncertified design (rho = 1, eps = 3: delay margin 0.397) with delays up to 0.5
    diverges; the kernel does the per-output divergence test, freeze and sync error
    itself. Against the JAX step's path: the same diverged flags, the same output at which
    the diverged sample is frozen (NaN sync error and y from there), t_sync, and the
    trajectories to rounding, also with short chunks (a sample that enters a kernel call
    already diverged) and without recorded y."""
    import dataclasses
    s, d = case2
    s_bad = dataclasses.replace(s, design=dataclasses.replace(s.design, rho=1.0, eps=3.0))
    with pytest.warns(UserWarning, match="(?i)not certified"):
        d_bad = design(s_bad)
    ms = [assemble(d_bad, s.network.agents, s.network.edges, s.network.delays, seed=0),
          assemble(d_bad, s.network.agents, s.network.edges, np.full(5, 0.1), seed=0)]
    pk = pack(ms, 0.01)
    a = run_batch(pk, 100.0, 0.01, points=101, kernel_mode="jax")
    assert a.diverged.tolist() == [True, False]
    k_bad = int(np.argmax(np.isnan(a.sync_error[0])))
    assert 0 < k_bad < 100                       # it diverges inside the run
    scale = np.max(np.abs(a.y[1]))
    for chunk in (200, 7):
        b = run_batch(pk, 100.0, 0.01, points=101, kernel_mode="c", chunk_outputs=chunk)
        assert b.diverged.tolist() == [True, False]
        np.testing.assert_array_equal(np.isnan(b.sync_error), np.isnan(a.sync_error))
        np.testing.assert_array_equal(b.t_sync, a.t_sync)
        assert np.all(np.isnan(b.y[0, k_bad:])) and b.t_diverged[0] == a.t_diverged[0]
        assert np.max(np.abs(b.y[1] - a.y[1])) <= 1e-12 * scale
        # before its freeze the diverging sample tracks the JAX step to rounding, relative
        # to its size at each output (it grows by 1e8)
        ya, yb = a.y[0, :k_bad], b.y[0, :k_bad]
        size = np.max(np.abs(ya), axis=(1, 2))
        assert np.all(np.max(np.abs(ya - yb), axis=(1, 2)) <= 1e-9 * size)
    # two teams of two threads that split each sample's 5 agents: thread 0's freeze reaches
    # the other thread of its team
    monkeypatch.setattr(policy, "MIN_AGENTS", 2)
    assert kernel.plan(2, 5, 4) == (4, 2)
    t = run_batch(pk, 100.0, 0.01, points=101, kernel_mode="c", kernel_threads=4, shard=False)
    np.testing.assert_array_equal(np.isnan(t.sync_error), np.isnan(a.sync_error))
    np.testing.assert_array_equal(t.t_sync, a.t_sync)
    assert np.all(np.isnan(t.y[0, k_bad:]))
    assert np.max(np.abs(t.y[1] - a.y[1])) <= 1e-12 * scale
    c = run_batch(pk, 100.0, 0.01, points=101, kernel_mode="c", record_y=False)
    assert c.y is None
    np.testing.assert_allclose(c.sync_error, b.sync_error, rtol=1e-12, atol=0)
    np.testing.assert_array_equal(c.t_sync, a.t_sync)


def test_backend_is_reported(case2, caplog, monkeypatch):
    """The paper's Case 2 in continuous time runs on the kernel (backend "kernel", where
    g++ is here: test_kernel_builds_here); discrete time, and the kernel turned off, run
    the JAX step, with the reason in the result and in a debug log line. The kernel's
    chunk program is compiled with programs.KERNEL_OPTIONS, the JAX step's with none."""
    from jaxsync.sim import programs
    s, d = case2
    pk = pack([assemble(d, s.network.agents, s.network.edges, s.network.delays)], 0.01)
    chunk_options = []
    compiled = programs.compiled

    def spy(fn, args, static, options=None):
        if fn.__name__ == "_run_chunk":
            chunk_options.append(options)
        return compiled(fn, args, static, options)

    monkeypatch.setattr(programs, "compiled", spy)
    with caplog.at_level(logging.DEBUG, logger="jaxsync.sim.batch"):
        r = run_batch(pk, 1.0, 0.01, points=11, kernel_mode="auto")
    assert r.backend == "kernel" and "continuous time" in r.backend_reason
    assert "compiled kernel" in caplog.text
    r = run_batch(pk, 1.0, 0.01, points=11, kernel_mode="jax")
    assert r.backend == "jax" and "'jax'" in r.backend_reason
    assert chunk_options == [programs.KERNEL_OPTIONS, None]
    sd = discrete_scenario()
    dd = shared_design(sd)
    m = assemble(dd, sd.network.agents, sd.network.edges, sd.network.delays)
    caplog.clear()
    with caplog.at_level(logging.DEBUG, logger="jaxsync.sim.batch"):
        r = run_batch(pack([m], 1.0), 20.0, points=11, kernel_mode="auto")
    assert r.backend == "jax" and "discrete time" in r.backend_reason
    assert "JAX step (discrete time" in caplog.text


def test_kernel_supports():
    """supports: forward continuous-time runs on CPU; not differentiated runs, discrete
    time, other platforms or the kernel turned off, each with its reason."""
    s = paper(2)
    pk = pack([assemble(shared_design(s), s.network.agents, s.network.edges,
                        s.network.delays)], 0.01)
    ok = kernel.Request(time="continuous", platform="cpu", mode="auto")
    assert kernel.supports(pk.layout, pk.params, ok)[0]
    for req, why in ((ok._replace(forward=False), "derivative"),
                     (ok._replace(time="discrete"), "discrete time"),
                     (ok._replace(platform="gpu"), "CPU devices only"),
                     (ok._replace(mode="jax"), "off")):
        sup, reason = kernel.supports(pk.layout, pk.params, req)
        assert not sup and why in reason


def test_generated_source_is_short_lines_and_keyed():
    """The kernel's sources (templates and the generated includes of Case 2) have lines of
    at most 100 characters; the FFI handler lists every argument of kernel.FFI_ARGS in
    order; the model's cache key changes with any of its files; another closed loop with
    as many agent types has its own model library and shares the binding's."""
    s = paper(2)
    params = pack([assemble(shared_design(s), s.network.agents, s.network.edges,
                            s.network.delays)], 0.01).params
    src = kernel.sources(params)
    for lib in src:
        for name, text in lib.files:
            assert max(len(ln) for ln in text.splitlines()) <= 100, name
    ffi_h = src.binding.text("jaxsync_ffi.h")
    nt = len(params.Ak)
    names = [f"{a.name}{k}" if a.per_type else a.name for a in kernel.FFI_ARGS
             if a.role in ("in", "inout") for k in (range(nt) if a.per_type else [0])]
    pos = [ffi_h.index(f" {nm},   //") for nm in names]
    assert pos == sorted(pos)
    assert 'Attr<std::string_view>("model")' in ffi_h
    key = kernel._key(src.model, "g++")
    for k, (name, text) in enumerate(src.model.files):
        files = list(src.model.files)
        files[k] = (name, text + "\n")
        assert kernel._key(kernel.Sources(tuple(files)), "g++") != key, name
    other = params._replace(Ak=(1.5 * np.asarray(params.Ak[0]),) + tuple(params.Ak[1:]))
    src2 = kernel.sources(other)
    assert kernel._key(src2.model, "g++") != key
    assert src2.binding == src.binding
    # one precision per build: float64's handler only, float32 a build of its own
    assert "Regular64" in ffi_h and "Regular32" not in ffi_h
    src32 = kernel.sources(params, "float32")
    ffi32 = src32.binding.text("jaxsync_ffi.h")
    assert "Regular32" in ffi32 and "Regular64" not in ffi32
    assert kernel._key(src32.model, "g++") != key
    assert kernel._key(src32.binding, "g++") != kernel._key(src.binding, "g++")


def test_unregistered_model_is_refused(case2, monkeypatch):
    """The binding runs only the models registered in this process: a call naming another
    model fails with that reason (not a crash, not a wrong model's steps)."""
    s, d = case2
    pk = pack([assemble(d, s.network.agents, s.network.edges, s.network.delays)], 0.01)
    t = kernel.build(pk.params)
    fake = t._replace(model="0" * 16)
    monkeypatch.setattr(kernel, "build", lambda params, dtype="float64": fake)
    with pytest.raises(Exception, match="model 0000000000000000 is not registered"):
        run_batch(pk, 1.0, 0.01, points=11, kernel_mode="c")


def test_batch_outputs_equal_recorded_ones(case2):
    """The padded batch of test_kernel_equals_jax_step (N = 7, 23, 40), T = 6, with each
    backend: its sync errors and final outputs equal those recorded from commit 883e479
    (before the state was named and the kernel's C++ became a template; tests/data) to
    1e-12 of their scale."""
    import json
    from pathlib import Path
    rec = json.loads((Path(__file__).parent / "data" / "kernel_case2_batch.json").read_text())
    s, d = case2
    pk = pack(_random_models(s, d, [7, 23, 40]), 0.01, tau_max=0.6)
    for mode, name in (("c", "kernel"), ("jax", "jax")):
        r = run_batch(pk, 6.0, 0.01, points=61, kernel_mode=mode)
        assert r.backend == name
        e, y = np.array(rec[name]["sync_error"]), np.array(rec[name]["y_final"])
        assert np.max(np.abs(r.sync_error - e)) <= 1e-12 * np.max(e)
        y_now = np.nan_to_num(r.y[:, -1, :, 0], nan=0.0)
        assert np.max(np.abs(y_now - y)) <= 1e-12 * np.max(np.abs(y))
