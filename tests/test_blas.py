"""The design runs on one BLAS thread, and only the design: the limit is scoped to it."""

from importlib import resources

import threadpoolctl

from jaxsync.design import scenario_design as sd


def _blas_threads():
    return {i["filepath"]: i["num_threads"] for i in threadpoolctl.threadpool_info()
            if i["user_api"] == "blas"}


def test_design_runs_on_one_blas_thread_and_restores_the_count(monkeypatch):
    seen = []
    real = sd.check_target

    def spy(*a, **k):
        seen.append(_blas_threads())
        return real(*a, **k)

    monkeypatch.setattr(sd, "check_target", spy)
    from jaxsync.models import load_scenario
    with resources.as_file(resources.files("jaxsync") / "scenarios" / "paper_case1.toml") as f:
        sc = load_scenario(f)
    with threadpoolctl.threadpool_limits(limits=2, user_api="blas"):
        before = _blas_threads()
        assert before and all(n == 2 for n in before.values())
        sd.design(sc, protocol=False)
        after = _blas_threads()
    assert seen and all(n == 1 for n in seen[0].values()), seen
    assert after == before
