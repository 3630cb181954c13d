"""The design runs on one BLAS thread, and only the design: the limit is scoped to it."""

import json
import os
import subprocess
import sys
from importlib import resources

import threadpoolctl

from jaxsync.design import protocol
from jaxsync.design import scenario_design as sd

CASE1 = resources.files("jaxsync") / "scenarios" / "paper_case1.toml"


def _blas_threads():
    return {i["filepath"]: i["num_threads"] for i in threadpoolctl.threadpool_info()
            if i["user_api"] == "blas"}


def test_design_runs_on_one_blas_thread_and_restores_the_count(monkeypatch):
    import scipy.linalg  # noqa: F401   (every library the design uses is loaded before
    import slycot  # noqa: F401         # the counts are set and taken)
    seen = []
    real = protocol.solve_care

    def spy(*a, **k):
        seen.append(_blas_threads())
        return real(*a, **k)

    monkeypatch.setattr(protocol, "solve_care", spy)
    from jaxsync.models import load_scenario
    with resources.as_file(CASE1) as f:
        sc = load_scenario(f)
    with threadpoolctl.threadpool_limits(limits=2, user_api="blas"):
        before = _blas_threads()
        assert len(before) >= 2 and all(n == 2 for n in before.values())
        sd.design(sc)
        after = _blas_threads()
    assert seen and all(set(s) == set(before) and all(n == 1 for n in s.values())
                        for s in seen), seen[:1]
    assert after == before


FRESH = """
import json, sys, threadpoolctl
from jaxsync.design import protocol
from jaxsync.design.cache import cached_design
from jaxsync.models import load_scenario
def threads():
    return {i["filepath"]: i["num_threads"] for i in threadpoolctl.threadpool_info()
            if i["user_api"] == "blas"}
seen, real = [], protocol.solve_care
def spy(*a, **k):
    seen.append(threads())
    return real(*a, **k)
protocol.solve_care = spy
loaded = sorted(m for m in ("scipy.linalg", "slycot") if m in sys.modules)
cached_design(load_scenario(sys.argv[1]), use_cache=False)
print(json.dumps({"loaded_before": loaded, "inside": seen[0], "after": threads()}))
"""


def test_a_fresh_process_designs_on_one_thread_of_every_blas():
    """As ``jaxsync design`` runs it: SciPy and slycot (each with its own OpenBLAS) are not
    loaded before the design starts, and their libraries are limited too (each OpenBLAS
    starts with 2 threads here: OPENBLAS_NUM_THREADS, which the suite sets to 1, is 2 in
    this process)."""
    env = dict(os.environ, OPENBLAS_NUM_THREADS="2")
    with resources.as_file(CASE1) as f:
        out = subprocess.run([sys.executable, "-c", FRESH, str(f)], capture_output=True,
                             text=True, check=True, env=env).stdout
    r = json.loads(out.splitlines()[-1])
    assert r["loaded_before"] == []              # the case this test is about
    assert len(r["inside"]) >= 3, r             # NumPy's, SciPy's and slycot's OpenBLAS
    assert all(n == 1 for n in r["inside"].values()), r
    assert set(r["after"]) == set(r["inside"]) and all(n == 2 for n in r["after"].values()), r
