"""Studies on a ``dask.distributed`` cluster: ``jaxsync study FILE --out DIR --dask ADDRESS``.

This process (the client) computes the design once and plans the batches as the
in-process study does: per size N the padded layout of the whole group of samples
(:func:`jaxsync.study.batches.group_layout`, from the agent types and edge counts of every
sample, drawn here) and one sample count per batch (:func:`jaxsync.study.batches.batch_plan`,
cut further so that every worker gets some batches). A task is one batch of sample keys;
the worker draws the networks of its keys (each a pure function of its key), simulates the
batch (:func:`jaxsync.study.batches.simulate_chunk`) and returns the rows; the client stores
every finished task in one transaction (:func:`jaxsync.study.store.store_chunk`). It is the
only writer of ``results.sqlite``, so resuming works as without Dask.

The scenario and design travel inside every task, pickled once here (a few kB); a worker
unpickles them once (kept by their hash), and no task depends on data held by a worker
that may be lost. A worker that dies during a task: the scheduler gives the task to
another worker (``distributed.scheduler.allowed-failures``, 3 deaths of one task by
default, then KilledWorker, reported in one line); only the result that reaches the
client is stored, and a duplicate row could not be stored (the primary key).

ADDRESS is a scheduler (``tcp://host:8786``, started with ``dask scheduler``, with workers
from ``dask worker`` or dask-jobqueue) or ``local:K``, a ``LocalCluster`` of K worker
processes (one thread each) that lives as long as the study. ``distributed`` is the
optional extra ``jaxsync[dask]``.
"""

from __future__ import annotations

import contextlib
import hashlib
import itertools
import math
import os
import pickle
import re
import uuid

from ..errors import JaxsyncError, MissingDependencyError
from ..progress import Progress

__all__ = ["CONNECT_TIMEOUT", "check_address", "connect", "local_cluster", "run_groups"]

#: seconds to wait for a scheduler at a tcp:// (or other) address before giving up
CONNECT_TIMEOUT = 5.0

#: task retries after an exception inside the task (a worker's death is handled by the
#: scheduler's own rescheduling, not counted here)
RETRIES = 1

_INSTALL = "pip install 'jaxsync[dask]'"


def require_distributed():
    """The ``distributed`` module, or a one-line error saying how to install it."""
    try:
        import distributed
    except ImportError:
        raise MissingDependencyError(f"--dask needs the optional package distributed, "
                                     f"which is not installed; install it with "
                                     f"{_INSTALL}") from None
    return distributed


def check_address(address: str) -> str | int:
    """``'local:K'`` -> K (>= 1); a scheduler address (``scheme://host:port`` or
    ``host:port``) -> itself; else a one-line error. Checks that distributed imports."""
    require_distributed()
    text = str(address).strip()
    if text.startswith("local:"):
        k = text[len("local:"):]
        if not k.isdigit() or int(k) < 1:
            raise JaxsyncError(f"--dask {address}: local:K needs a whole number K >= 1 of "
                               f"worker processes, e.g. --dask local:4")
        _check_local_memory(int(k))
        return int(k)
    if not re.fullmatch(r"([a-z][a-z0-9+.-]*://)?[^\s/:]+(:\d+)?", text) or ":" not in text:
        raise JaxsyncError(f"--dask {address!r} is not a scheduler address; give "
                           f"tcp://HOST:PORT (a running dask scheduler) or local:K (K "
                           f"worker processes on this machine)")
    from distributed.comm.registry import backends
    scheme = text.partition("://")[0] if "://" in text else None
    if scheme is not None and scheme not in backends:
        # http:// is the dashboard's address, not the scheduler's
        raise JaxsyncError(f"--dask {address!r}: dask does not speak {scheme}://; give "
                           f"tcp://HOST:PORT (a running dask scheduler; schemes "
                           f"{', '.join(sorted(backends))}) or local:K (K worker processes "
                           f"on this machine)")
    return text


def _check_local_memory(n_workers: int) -> None:
    """Refuse at once ``local:K`` whose K worker processes (each an interpreter with JAX,
    memory.BASE_BYTES) do not fit in the available memory."""
    from ..cpus import cores
    from ..sim.memory import BASE_BYTES, available
    need, have = n_workers * BASE_BYTES, available()
    if need > have:
        fit = max(1, int(have // BASE_BYTES))
        raise JaxsyncError(f"--dask local:{n_workers}: {n_workers} worker processes need "
                           f"about {need / 1e9:.3g} GB (an interpreter with JAX each) but "
                           f"{have / 1e9:.3g} GB is available; give local:K with K <= "
                           f"{fit} (this machine has {cores()} cores: local:"
                           f"{min(fit, cores())} uses them all)")


def _starting(n_workers: int) -> str:
    """The line said before ``local:K``'s workers start (which takes a while: each loads
    JAX), with a word where K exceeds the cores."""
    from ..cpus import cores
    c = cores()
    line = f"dask: starting {n_workers} local worker processes on {c} cores"
    if n_workers > c:
        line += (f"; more workers than cores share them and start slowly (each loads JAX), "
                 f"local:{c} uses every core")
    return line


def _worker_env(n_workers: int) -> dict:
    """The environment of local worker processes: one XLA CPU device each (the ``jaxsync``
    command makes one per core in this process, cli.cpu_devices) and the compiled kernel's
    threads (``JAXSYNC_THREADS``) shared out, so K workers do not each use every core."""
    from ..cpus import cores
    flags = re.sub(r"--xla_force_host_platform_device_count=\S*", "",
                   os.environ.get("XLA_FLAGS", "")).strip()
    env = {"XLA_FLAGS": flags, "JAXSYNC_CPU_DEVICES": "1"}
    if not os.environ.get("JAXSYNC_THREADS", "").strip():
        env["JAXSYNC_THREADS"] = str(max(1, cores() // n_workers))
    return env


def local_cluster(n_workers: int):
    """A ``LocalCluster`` of ``n_workers`` processes of one thread each on this machine's
    loopback, no dashboard (the scheduler's health server on a free port, not 8787, which
    another cluster may hold). The processes are started by multiprocessing's spawn and
    so see this process's sys.path and environment (jaxsync imports there as here)."""
    import logging

    from distributed import LocalCluster
    return LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True,
                        host="127.0.0.1", dashboard_address=None,
                        scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},
                        silence_logs=logging.ERROR, env=_worker_env(n_workers),
                        preload=[__name__])


def dask_setup(worker) -> None:
    """Preloaded into local workers (:func:`local_cluster`): a Ctrl-C on the terminal
    reaches the whole process group, and the client alone stops the study (it cancels the
    tasks and closes the cluster), so the workers ignore it instead of dying with a
    traceback each."""
    import signal
    try:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    except ValueError:      # not the worker process's main thread: leave it
        pass


@contextlib.contextmanager
def connect(address: str):
    """A ``distributed.Client`` of ``address`` (see :func:`check_address`), closed (with its
    LocalCluster, for ``local:K``) on leaving. An address where no scheduler answers within
    CONNECT_TIMEOUT seconds is a one-line error."""
    spec = check_address(address)
    from distributed import Client
    with contextlib.ExitStack() as stack:
        if isinstance(spec, int):
            Progress()(_starting(spec))         # at once: the start takes a while
            cluster = stack.enter_context(local_cluster(spec))
            client = stack.enter_context(Client(cluster))
            client.wait_for_workers(spec)
        else:
            try:
                client = Client(spec, timeout=CONNECT_TIMEOUT)
            except (OSError, TimeoutError) as exc:
                raise JaxsyncError(
                    f"--dask {address}: no dask scheduler answered within "
                    f"{CONNECT_TIMEOUT:g} s ({_one_line(exc)}); start one with 'dask "
                    f"scheduler' (and workers with 'dask worker {spec}'), or use --dask "
                    f"local:K") from None
            stack.enter_context(client)
        yield client


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


def run_groups(dask, scenario, design, con, groups: list, bar, *, dt: float, points: int,
               tau_max: float, batch_size: int | None) -> None:
    """Simulate the keys of ``groups`` (an iterable of one list of
    :class:`~jaxsync.study.sampling.SampleKey` per size) on the cluster ``dask`` (a Client,
    or an address for :func:`connect`) and store each finished batch in ``con``, updating
    ``bar``."""
    groups = iter(groups)
    first = next(groups, None)
    if first is None:
        return
    groups = itertools.chain([first], groups)
    if isinstance(dask, str):
        with connect(dask) as client:
            return run_groups(client, scenario, design, con, groups, bar, dt=dt,
                              points=points, tau_max=tau_max, batch_size=batch_size)
    from distributed import as_completed

    from ..version import __version__
    from .sampling import draw_network, sample_seed
    from .batches import batch_plan, edge_count, group_layout
    client = dask
    st = scenario.study
    blob = pickle.dumps((scenario, design), protocol=pickle.HIGHEST_PROTOCOL)
    digest = hashlib.sha256(blob).hexdigest()
    cache = _compilation_cache_on()
    workers = max(1, len(client.nthreads()))
    run = uuid.uuid4().hex[:8]
    pending = as_completed()
    futures = []
    try:
        for group in groups:
            N = group[0].N
            drawn = [draw_network(scenario, k, sample_seed(st, k)) for k in group]
            slots, n_edges = group_layout(st, [net.types for net in drawn],
                                          [edge_count(net.edges, net.schedule)
                                           for net in drawn])
            _, size = batch_plan(len(group), N, batch_size)
            # at least two batches per worker where the group allows it
            _, size = batch_plan(len(group), N, min(size, math.ceil(len(group) /
                                                                    (2 * workers))))
            plan = dict(size=size, slots=slots, n_edges=n_edges, dt=dt, points=points,
                        tau_max=tau_max)
            for b0 in range(0, len(group), size):
                f = client.submit(run_task, digest, blob, group[b0:b0 + size], plan, cache,
                                  __version__, key=f"jaxsync-study-{run}-N{N}-{b0}",
                                  retries=RETRIES)
                futures.append(f)
                pending.add(f)
            # store what has finished while the next size is drawn
            for f in pending.next_batch(block=False):
                _store(con, f, bar)
        for f in pending:
            _store(con, f, bar)
    finally:
        client.cancel([f for f in futures if not f.done()])


def _store(con, future, bar) -> None:
    from distributed import KilledWorker

    from .store import store_chunk
    try:
        rows, traces, t_grid = future.result()
    except KilledWorker as exc:
        raise JaxsyncError(f"dask: the workers running a batch died again and again "
                           f"({_one_line(exc)}); out of memory? give a smaller "
                           f"--batch-size or workers with more memory; finished batches "
                           f"are saved: rerun to resume") from None
    except ImportError as exc:
        raise JaxsyncError(f"dask: a worker cannot import what jaxsync needs "
                           f"({_one_line(exc)}); install this jaxsync where the workers run"
                           ) from None
    store_chunk(con, rows, traces, t_grid)
    future.release()
    bar.update(len(rows))


def _compilation_cache_on() -> bool:
    """Whether this process uses JAX's persistent compilation cache (then the workers use
    theirs: their own ``$JAXSYNC_CACHE``, shared safely by concurrent processes)."""
    import jax

    from ..cache import apply_jax_options
    apply_jax_options()          # an enable_compilation_cache of before JAX's import
    return bool(jax.config.jax_compilation_cache_dir)


_PAYLOADS: dict[str, tuple] = {}      # hash -> (scenario, design), per worker process


def run_task(digest: str, blob: bytes, keys: list, plan: dict, cache: bool, version: str):
    """On a worker: draw, assemble and simulate one batch of sample keys; return
    :func:`jaxsync.study.batches.simulate_chunk`'s ``(rows, traces, t grid)``."""
    from ..version import __version__
    if version != __version__:
        raise JaxsyncError(f"dask: a worker runs jaxsync {__version__}, this process "
                           f"{version}; install one version on both")
    if digest not in _PAYLOADS:
        if cache:
            from ..cache import enable_compilation_cache
            enable_compilation_cache()
        _PAYLOADS.clear()
        _PAYLOADS[digest] = pickle.loads(blob)
    scenario, design = _PAYLOADS[digest]
    from .batches import draw_group, simulate_chunk
    return simulate_chunk(scenario.study, draw_group(scenario, design, keys), **plan)
