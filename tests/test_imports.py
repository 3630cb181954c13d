"""The direction of imports between jaxsync's layers, read from the source (every import
statement, function-local ones included):

* ``jaxsync.design`` imports nothing of ``jaxsync.sim`` (the design is NumPy/SciPy only);
* ``jaxsync.sim`` imports no plotting (neither ``jaxsync.io.plots`` nor matplotlib);
* ``jaxsync.io.plots`` imports neither ``jaxsync.study`` nor ``jaxsync.tune`` (figures take
  arrays and tables);
* ``jaxsync.io`` as a whole (result files, exports, figures) imports nothing of
  ``jaxsync.study`` or ``jaxsync.tune``: the layers above write through it, and reading a
  study's files needs neither (the tables of ``results.sqlite`` live in ``jaxsync.io.schema``);
* no cycles among the modules (the package's ``__init__``, a facade of lazy re-exports,
  is not a node).

The checker runs on the package and, to show it can fail, on a copy of it with one import
reversed.
"""

from __future__ import annotations

import ast
import shutil
from pathlib import Path

import jaxsync

PKG = Path(jaxsync.__file__).parent


def _module_name(root: Path, path: Path) -> str:
    rel = path.relative_to(root.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def import_graph(root: Path) -> dict[str, set[str]]:
    """{module: the modules it imports} for every .py file below the package ``root``;
    imports of other packages appear under their top-level name (e.g. 'matplotlib')."""
    graph: dict[str, set[str]] = {}
    for path in sorted(root.rglob("*.py")):
        name = _module_name(root, path)
        is_pkg = path.name == "__init__.py"
        here = name.split(".") if is_pkg else name.split(".")[:-1]
        deps: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                deps.update(a.name for a in node.names)
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = here[:len(here) - node.level + 1]
                    mod = ".".join(base + ([node.module] if node.module else []))
                else:
                    mod = node.module
                deps.add(mod)
                # "from . import study" names a module
                deps.update(f"{mod}.{a.name}" for a in node.names)
        top = root.name
        # a package's face naming its own modules ("from . import runner") is no self-loop
        graph[name] = {d if d.split(".")[0] == top else d.split(".")[0] for d in deps} - {name}
    modules = set(graph)
    # keep only the names that are modules (drop "from .x import function" artefacts)
    return {m: {d for d in deps if d in modules or d.split(".")[0] != root.name}
            for m, deps in graph.items()}


def _within(mod: str, pkg: str) -> bool:
    return mod == pkg or mod.startswith(pkg + ".")


def violations(graph: dict[str, set[str]], top: str = "jaxsync") -> list[str]:
    """The broken rules of the module docstring, one line each."""
    bad = []
    for m, deps in sorted(graph.items()):
        for d in sorted(deps):
            if _within(m, f"{top}.design") and _within(d, f"{top}.sim"):
                bad.append(f"{m} imports {d}: design must not import sim")
            plotting = _within(d, f"{top}.io.plots") or d == "matplotlib"
            if _within(m, f"{top}.sim") and plotting:
                bad.append(f"{m} imports {d}: sim must not import plotting")
            above = any(_within(d, f"{top}.{p}") for p in ("study", "tune"))
            if m == f"{top}.io.plots" and above:
                bad.append(f"{m} imports {d}: plots must not import study or tune")
            if _within(m, f"{top}.io") and above:
                bad.append(f"{m} imports {d}: io must not import study or tune")
    nodes = {m: {d for d in deps if d in graph and d != top} for m, deps in graph.items()
             if m != top}
    state: dict[str, int] = {}

    def visit(m: str, path: list[str]) -> None:
        state[m] = 1
        for d in sorted(nodes[m]):
            if state.get(d) == 1:
                bad.append("cycle: " + " -> ".join(path[path.index(d):] + [m, d])
                           if d in path else f"cycle: {m} -> {d}")
            elif d not in state:
                visit(d, path + [m])
        state[m] = 2

    for m in sorted(nodes):
        if m not in state:
            visit(m, [])
    return bad


def test_the_package_keeps_the_import_direction():
    assert violations(import_graph(PKG)) == []


def _modules_below(root: Path, pkg: str) -> list[Path]:
    """The .py files of ``jaxsync/<pkg>`` other than package faces, whatever its layout
    (a module split into a package keeps this test's choices valid)."""
    return [p for p in sorted((root / pkg).rglob("*.py")) if p.name != "__init__.py"]


def _import_line(root: Path, path: Path, target: str) -> str:
    """A relative import of ``jaxsync.<target>`` written in ``path`` below ``root``."""
    dots = "." * len(path.relative_to(root).parts)
    mod, name = target.rsplit(".", 1) if "." in target else ("", target)
    return f"from {dots}{mod} import {name}  # noqa: F401"


def test_the_checker_sees_the_graph():
    g = import_graph(PKG)
    assert "jaxsync.sim.batch" in g["jaxsync.study.batches"]
    assert "jaxsync.io.schema" in g["jaxsync.study.store"]
    assert any(_within(d, "jaxsync.design.certificate") for d in g["jaxsync.design.protocol"])
    assert any("numpy" in g[m] for m in g if _within(m, "jaxsync.design.certificate"))


def _one_module(root: Path, name: str) -> Path:
    """``jaxsync/<name>.py``, or where ``name`` is a package, its first module."""
    single = root / f"{name}.py"
    return single if single.exists() else _modules_below(root, name)[0]


def test_a_reversed_import_fails(tmp_path):
    """A copy of the package with one import each way reversed: every rule reports."""
    root = tmp_path / "jaxsync"
    shutil.copytree(PKG, root, ignore=shutil.ignore_patterns("__pycache__", "*.so", "*.toml"))
    design = _modules_below(root, "design")[0]
    sim = _modules_below(root, "sim")[0]
    plots = root / "io" / "plots.py"
    export = root / "io" / "export.py"
    graphs = _one_module(root, "graphs")
    late = "def _late():\n    " + _import_line(root, design, "sim.batch")
    for path, line in [(design, late),
                       (sim, "import matplotlib  # noqa: F401"),
                       (plots, _import_line(root, plots, "tune")),
                       (export, _import_line(root, export, "study.store")),
                       (graphs, _import_line(root, graphs, "study.sampling"))]:
        with open(path, "a") as fh:
            fh.write("\n\n" + line + "\n")
    bad = violations(import_graph(root))
    assert any(f"{_module_name(root, design)} imports jaxsync.sim.batch" in b for b in bad)
    assert any(f"{_module_name(root, sim)} imports matplotlib" in b for b in bad)
    assert any("jaxsync.io.plots imports jaxsync.tune: plots" in b for b in bad)
    assert any("jaxsync.io.plots imports jaxsync.tune: io" in b for b in bad)
    assert any("jaxsync.io.export imports jaxsync.study.store: io" in b for b in bad)
    assert any(b.startswith("cycle:") and "jaxsync.graphs" in b
               and "jaxsync.study.sampling" in b for b in bad)
