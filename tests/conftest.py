"""Test set-up: the test helpers (factories, paper, reference) import as plain modules,
and BLAS runs single-threaded (tiny matrices; threads only contend on 2 cores)."""

import os
import sys
from pathlib import Path
from typing import NamedTuple

import pytest

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
# the tests' runs are short: XLA's optimisation passes cost more compile time than they
# save in stepping (results agree to rounding; the benchmarks run with them)
os.environ.setdefault("JAX_DISABLE_MOST_OPTIMIZATIONS", "1")
# and XLA's classic CPU fusion emitters, which compile a step's program in about 0.6x the
# time of the MLIR ones (bench/compile_options.py; jaxsync compiles the kernel's programs
# with them, sim/programs.KERNEL_OPTIONS, and the JAX step's with the MLIR ones)
if "xla_cpu_use_fusion_emitters" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "")
                               + " --xla_cpu_use_fusion_emitters=false").strip()
os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, os.path.dirname(__file__))

# jaxsync's cache folder (kernels, designs, XLA programs) is one of this test session's,
# never the user's: made when the controlling process loads this file, inherited by the
# xdist workers (which see JAXSYNC_TEST_CACHE already set), removed at the session's end.
# Tests of the caches themselves set folders of their own.
if "JAXSYNC_TEST_CACHE" not in os.environ:
    import tempfile
    os.environ["JAXSYNC_TEST_CACHE"] = tempfile.mkdtemp(prefix="jaxsync-tests-")
    _OWN_CACHE = True
else:
    _OWN_CACHE = False
os.environ["JAXSYNC_CACHE"] = os.environ["JAXSYNC_TEST_CACHE"]


def pytest_unconfigure(config):
    if _OWN_CACHE:
        import shutil
        shutil.rmtree(os.environ["JAXSYNC_TEST_CACHE"], ignore_errors=True)


def pytest_configure(config):
    """``-n`` without ``--dist``: work stealing rather than xdist's default ``load``. Each
    worker starts with a contiguous half of the tests (a module's tests stay together, so
    its module fixtures, designs and compiled programs are made once, not on both workers)
    and an idle worker takes tests from the end of the other's queue."""
    args = list(config.invocation_params.args) + config.getini("addopts")
    if (getattr(config.option, "dist", "no") == "load"
            and getattr(config.option, "numprocesses", None)
            and not any(a == "-d" or a.startswith("--dist") for a in args)):
        config.option.dist = "worksteal"


def _group(item) -> tuple:
    """A module's place in the run: modules marked ``shares(resource)`` (a costly design and
    its compiled programs, made once per process) by resource, so that each sits on one
    worker with the others sharing it; then the rest, in collection order."""
    mark = item.get_closest_marker("shares")
    return (0, mark.args[0]) if mark is not None else (1, "")


def pytest_collection_modifyitems(session, config, items):
    # a stable sort: the tests of a module keep their order. With -n 2 work stealing
    # starts each worker on one half of the list and an idle worker takes tests from the
    # end of the other's queue, the many short unmarked ones
    items.sort(key=_group)


class TinyStudy(NamedTuple):
    """test_shards' tiny study (12 samples, N = 4 and 6) run whole in this process: its
    file, scenario and folder."""

    file: Path
    scenario: object
    out: Path


@pytest.fixture(scope="session")
def tiny_whole(tmp_path_factory) -> TinyStudy:
    """The tiny study run whole once per test process: test_shards merges its shards
    against it, test_dask runs it on a cluster against it."""
    import jaxsync
    from jaxsync.study.runner import run_study

    from designs import shared_design
    from test_shards import tiny_study
    tmp = tmp_path_factory.mktemp("tiny")
    f = tiny_study(tmp)
    sc = jaxsync.load_scenario(f)
    run_study(sc, tmp / "whole", progress=False, design=shared_design(sc))
    return TinyStudy(f, sc, tmp / "whole")
