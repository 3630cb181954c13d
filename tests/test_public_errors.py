"""Every public entry point refuses bad input with a JaxsyncError subclass (one line),
never a bare TypeError, KeyError, ValueError or AttributeError from inside."""

import inspect
import warnings

import pytest

import jaxsync
from jaxsync import graphs
from jaxsync.errors import JaxsyncError

#: the public faces' functions (their data types are constructed, not called with input)
FACES = {
    "jaxsync": (jaxsync, jaxsync.__all__),
    "jaxsync.graphs": (graphs, graphs.__all__),
    "jaxsync.io": (None, ("export_csv", "export_parquet", "save_simulation")),
    "jaxsync.sim.batch": (None, ("run_batch",)),
    "jaxsync.models": (None, ("load_scenario", "scenario_from_dict", "as_system",
                              "as_target", "make_system", "make_target", "check_time",
                              "check_scenario")),
}
#: registration hooks for extensions, which refuse with the ValueError / TypeError of a
#: programming mistake (tests/test_extensions.py)
EXTENSION_HOOKS = {"register_family", "unregister_family"}


def _entry_points():
    import importlib
    out = []
    for face, (mod, names) in FACES.items():
        mod = mod or importlib.import_module(face)
        for name in names:
            obj = getattr(mod, name)
            if inspect.isclass(obj) or not callable(obj) or name in EXTENSION_HOOKS:
                continue
            out.append(pytest.param(obj, id=f"{face}.{name}"))
    return out


class Bad:
    """An argument no entry point takes (not a scenario, a path, a matrix, a number)."""

    def __repr__(self):
        return "Bad()"


@pytest.mark.parametrize("fn", _entry_points())
def test_bad_input_is_a_jaxsync_error(fn, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)          # nothing written outside the test's folder
    params = [p for p in inspect.signature(fn).parameters.values()
              if p.default is p.empty and p.kind in (p.POSITIONAL_ONLY,
                                                     p.POSITIONAL_OR_KEYWORD)]
    args = [Bad()] * max(1, len(params))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            fn(*args)
        except JaxsyncError as exc:
            assert "\n" not in str(exc) and str(exc), repr(exc)
            return
    # a question, not a request: whether junk has a spanning tree (no), a hint for a name
    assert fn.__name__ in {"has_spanning_tree", "family_hint"}, f"{fn.__name__} accepted"


def test_the_walk_covers_the_main_commands():
    names = {p.values[0].__name__ for p in _entry_points()}
    assert {"design", "simulate", "run_study", "run_tuning", "analyse", "load_scenario",
            "scenario_from_dict", "run_batch", "export_csv", "save_simulation",
            "generate", "as_edges"} <= names
