"""The design cache (jaxsync/design/cache.py): a hit is the design computed afresh, any
changed input misses, concurrent writers leave a valid file, a corrupt file is rebuilt
with a warning. Every test uses its own cache folder (JAXSYNC_CACHE)."""

import os
import pickle
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from jaxsync.design import cache as dc
from jaxsync.models import scenario_from_dict

# The paper's target and two of its agents, with rho and eps given (the automatic search
# is not what is tested here, and a given (rho, eps) designs in a fraction of a second).
SCEN = {
    "time": "continuous", "tau_bar": 0.6,
    "target": {"A": [[0, 1, 0], [0, 0, 1], [0, -1, 0]], "B": [[0], [0], [1]],
               "C": [[1, 0, 0]]},
    "design": {"rho": 2.0, "eps": 0.05, "F": [[30], [30], [10]]},
    "agents": {"a1": {"A": [[0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1], [0, 0, 0, 0]],
                      "B": [[0, 1], [0, 0], [1, 0], [0, 1]], "C": [[1, 0, 0, 0]]},
               "a2": {"A": [[0, 1, 0], [0, 0, 1], [0, 0, 0]], "B": [[0], [0], [1]],
                      "C": [[1, 0, 0]]}},
    "network": {"agents": ["a1", "a2"], "edges": [[0, 1, 1.0]], "delays": [0.1, 0.2]},
    "simulation": {"T": 1.0},
}


def scenario(**changes):
    data = {k: (dict(v) if isinstance(v, dict) else v) for k, v in SCEN.items()}
    data.update(changes)
    return scenario_from_dict(data, source="<test>")


@pytest.fixture
def cache_dir(tmp_path, monkeypatch):
    monkeypatch.setenv("JAXSYNC_CACHE", str(tmp_path))
    return tmp_path / "design"


@pytest.fixture
def count(monkeypatch):
    """Counts the designs actually computed (the real design runs)."""
    calls = []
    real = dc.design

    def counting(s, **kw):
        calls.append(s)
        return real(s, **kw)

    monkeypatch.setattr(dc, "design", counting)
    return calls


def _same(a, b):
    pa, pb = a.protocol, b.protocol
    assert (pa.rho, pa.eps, pa.delay_margin, pa.decay_rate, pa.certified) == \
        (pb.rho, pb.eps, pb.delay_margin, pb.decay_rate, pb.certified)
    np.testing.assert_array_equal(pa.K, pb.K)
    for name in a.agents:
        np.testing.assert_array_equal(a.agents[name].A, b.agents[name].A)


def test_hit_is_the_fresh_design_and_skips_it(cache_dir, count):
    s = scenario()
    first = dc.cached_design(s)
    assert len(count) == 1 and len(list(cache_dir.glob("*.pkl"))) == 1
    again = dc.cached_design(s)
    assert len(count) == 1                       # read, not designed
    _same(again, first)
    fresh = dc.cached_design(s, use_cache=False)   # designed again, the cache not read
    assert len(count) == 2
    _same(again, fresh)
    # another network or simulation does not change the design's inputs
    s2 = scenario(network={"agents": ["a2", "a1", "a2"], "edges": [[0, 1, 1.0], [1, 2, 1.0]],
                           "delays": [0.3, 0.2, 0.0]}, simulation={"T": 5.0})
    dc.cached_design(s2)
    assert len(count) == 2


def test_any_changed_input_misses(cache_dir, count, monkeypatch):
    base = scenario()
    dc.cached_design(base)
    tgt = {k: [list(r) for r in v] for k, v in SCEN["target"].items()}
    tgt["A"][2][1] = -1.0 + 1e-12                # one matrix entry, by one rounding step
    ag = {k: dict(v) for k, v in SCEN["agents"].items()}
    ag["a2"] = dict(ag["a2"], A=[[0, 1, 0], [0, 0, 1], [0, 0, -1e-9]])
    changed = [scenario(target=tgt), scenario(agents=ag), scenario(tau_bar=0.6000001),
               scenario(design=dict(SCEN["design"], eps=0.0500001)),
               scenario(agents={"b": SCEN["agents"]["a1"], "a2": SCEN["agents"]["a2"]},
                        network=dict(SCEN["network"], agents=["b", "a2"]))]   # renamed type
    keys = {dc.design_key(base)} | {dc.design_key(s) for s in changed}
    assert len(keys) == 1 + len(changed)
    for s in changed:
        dc.cached_design(s)
    assert len(count) == 1 + len(changed)
    # the version and the design code are part of the key
    assert dc.design_key(base, version="0.0.0-other") != dc.design_key(base)
    monkeypatch.setattr("jaxsync.version.__version__", "0.0.0-other")
    dc.cached_design(base)
    assert len(count) == 2 + len(changed)
    monkeypatch.undo()
    monkeypatch.setattr(dc, "code_hash", lambda: "another design code")
    k_other = dc.design_key(base)
    monkeypatch.undo()
    assert k_other != dc.design_key(base)


def test_code_hash_covers_the_design_sources(tmp_path, monkeypatch):
    """code_hash reads every module below jaxsync/design/ and jaxsync/models/: a copy of the
    package with one changed comment in protocol.py, then in the models' time.py, hashes
    differently."""
    import shutil
    import jaxsync
    src = Path(jaxsync.__file__).parent
    dst = tmp_path / "pkg" / "jaxsync"
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns("__pycache__"))
    code = ("import sys; sys.path.insert(0, sys.argv[1]); "
            "from jaxsync.design.cache import code_hash; print(code_hash())")
    run = lambda: subprocess.run([sys.executable, "-c", code, str(dst.parent)],  # noqa: E731
                                 capture_output=True, text=True, check=True).stdout.strip()
    h0 = run()
    for f in ("design/protocol.py", "models/time.py"):
        p = dst / f
        p.write_text(p.read_text() + "\n# changed\n")
        h1 = run()
        assert h1 != h0
        h0 = h1


def test_corrupt_file_is_ignored_with_a_warning_and_rebuilt(cache_dir, count):
    s = scenario()
    good = dc.cached_design(s)
    path = dc.path_of(dc.design_key(s))
    for junk in (b"not a pickle", path.read_bytes()[:50],
                 pickle.dumps({"key": "another", "design": good, "warnings": []})):
        path.write_bytes(junk)
        with pytest.warns(RuntimeWarning, match="unreadable design cache file"):
            d = dc.cached_design(s)
        _same(d, good)
        with warnings.catch_warnings():
            warnings.simplefilter("error")       # rebuilt: read back without a warning
            _same(dc.cached_design(s), good)
    assert len(count) == 4


def test_warnings_of_the_design_are_raised_again_on_a_hit(cache_dir, count):
    # rho, eps far outside the certified set: design_protocol warns NOT certified
    s = scenario(design=dict(SCEN["design"], rho=50.0, eps=10.0))
    with pytest.warns(UserWarning) as fresh:
        dc.cached_design(s)
    with pytest.warns(UserWarning) as hit:
        dc.cached_design(s)
    assert len(count) == 1
    assert [str(w.message) for w in fresh] == [str(w.message) for w in hit] != []


WRITER = """
import sys
from jaxsync.design.cache import cached_design, design_key, path_of
from jaxsync.models import load_scenario
d = cached_design(load_scenario(sys.argv[1]))
print(d.protocol.rho, d.protocol.eps)
"""


def test_two_processes_filling_the_cache_at_once_leave_a_valid_file(cache_dir, tmp_path):
    from importlib import resources
    env = dict(os.environ, JAXSYNC_CACHE=str(cache_dir.parent))
    with resources.as_file(resources.files("jaxsync") / "scenarios" / "paper_case1.toml") as f:
        procs = [subprocess.Popen([sys.executable, "-c", WRITER, str(f)], env=env,
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
                 for _ in range(2)]
        outs = [p.communicate(timeout=300) for p in procs]
        from jaxsync.models import load_scenario
        sc = load_scenario(f)
    assert all(p.returncode == 0 for p in procs), [o[1] for o in outs]
    assert outs[0][0] == outs[1][0]
    files = list(cache_dir.iterdir())
    assert [p.name for p in files] == [f"{dc.design_key(sc)}.pkl"]   # no partial files
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        d = dc.cached_design(sc)
    assert f"{d.protocol.rho} {d.protocol.eps}" == outs[0][0].strip()


def test_write_atomic_never_shows_a_partial_file(tmp_path):
    from jaxsync.cache import write_atomic
    p = tmp_path / "f.bin"
    write_atomic(p, b"a" * 10)
    write_atomic(p, b"b" * 20)
    assert p.read_bytes() == b"b" * 20 and [q.name for q in tmp_path.iterdir()] == ["f.bin"]
