"""The shape of the repository, measured from its source: what a newcomer relies on when
adding something.

* the time domain is a type: at most a handful of comparisons against the strings
  "discrete" / "continuous" (the file parser's) in the package;
* no module over 700 lines, at most 12 modules at the package's top level;
* no C++ control flow in Python strings (it lives in ``jaxsync/sim/csrc/``);
* every file path a document or docstring names exists in the repository, and nothing
  cites a document the repository does not contain;
* no line longer than the line length set in ``pyproject.toml``.

Each checker also runs on a small counter-example, to show it can fail.
"""

from __future__ import annotations

import ast
import io
import os
import re
import tokenize
import tomllib
from pathlib import Path

import jaxsync

PKG = Path(jaxsync.__file__).parent
REPO = PKG.parent
TIME_STRINGS = ("discrete", "continuous")
MAX_TIME_COMPARES = 6
MAX_LINES = 700
MAX_TOP_LEVEL = 12


def _py_files(root: Path) -> list[Path]:
    return sorted(p for p in root.rglob("*.py") if "__pycache__" not in p.parts)


def time_string_compares(source: str) -> int:
    """Comparisons (==, !=, in, ...) with a literal "discrete" or "continuous" operand,
    also inside a literal tuple, list or set operand."""
    n = 0
    for node in ast.walk(ast.parse(source)):
        if not isinstance(node, ast.Compare):
            continue
        for op in [node.left, *node.comparators]:
            elts = op.elts if isinstance(op, (ast.Tuple, ast.List, ast.Set)) else [op]
            n += sum(isinstance(e, ast.Constant) and e.value in TIME_STRINGS for e in elts)
    return n


def cpp_in_strings(source: str) -> list[str]:
    """The Python string literals (docstrings and the literal parts of f-strings, which
    the parser gives as constants too) holding C++ control flow: a ``for (`` loop head or
    a ``#pragma``."""
    return [node.value[:60] for node in ast.walk(ast.parse(source))
            if isinstance(node, ast.Constant) and isinstance(node.value, str)
            and ("for (" in node.value or "#pragma" in node.value)]


def test_the_time_domain_is_a_type_not_a_string():
    counts = {str(p.relative_to(REPO)): time_string_compares(p.read_text())
              for p in _py_files(PKG)}
    counts = {k: v for k, v in counts.items() if v}
    assert sum(counts.values()) <= MAX_TIME_COMPARES, counts


def test_the_compare_counter_sees_string_tests():
    src = ('if time == "discrete":\n    pass\nx = t in ("continuous", "discrete")\n'
           'y = "continuous" != mode\n')
    assert time_string_compares(src) == 4


def test_modules_are_small_and_the_top_level_is_lean():
    big = {str(p.relative_to(REPO)): n for p in _py_files(PKG)
           if (n := len(p.read_text().splitlines())) > MAX_LINES}
    assert big == {}
    top = sorted(p.name for p in PKG.glob("*.py"))
    assert len(top) <= MAX_TOP_LEVEL, top


def test_no_cpp_control_flow_in_python_strings():
    found = {str(p.relative_to(REPO)): s for p in _py_files(PKG)
             if (s := cpp_in_strings(p.read_text()))}
    assert found == {}


def test_the_cpp_checker_sees_generated_loops():
    src = 'def f(n):\n    return f"for (int i = 0; i < {n}; ++i)" + "#pragma GCC ivdep"\n'
    assert len(cpp_in_strings(src)) == 2


# --------------------------------------------------------------------------- references

#: file names a text may cite, relative to the repository (or to the text's folder)
_PATH = re.compile(r"(?<![\w./-])((?:[\w.-]+/)*[\w-]+\.(?:py|md|toml|cc|h|sh|json|cff))\b")
#: a path that climbs out of the citing file's folder (``../other/notes.md``)
_CLIMB = re.compile(r"(?<![\w.])((?:\.\./)+[\w.-]+(?:/[\w.-]+)*)")
_GENERATED = ("bench/results/", "studies/")


def _texts() -> list[Path]:
    out = _py_files(PKG) + _py_files(REPO / "tests") + _py_files(REPO / "bench")
    out += _py_files(REPO / "scripts")
    out += sorted(REPO.glob("*.md")) + sorted((REPO / "docs").rglob("*.md"))
    out += sorted((REPO / "bench").glob("*.md")) + sorted((REPO / "studies").rglob("*.md"))
    out += sorted((PKG / "sim" / "csrc").glob("*"))
    # this file's own counter-examples name files that do not exist on purpose
    return [p for p in out if p.is_file() and p.name != "test_house.py"]


#: the folders a cited path may start with (the repository's and the package's own)
_FOLDERS = {"jaxsync", "tests", "bench", "docs", "scripts", "studies", "design", "sim",
            "study", "io", "models", "tune", "kernel", "certificate", "csrc"}


def _cited(name: str) -> bool:
    """Whether ``name`` reads as a citation of a repository file: a path below one of
    :data:`_FOLDERS`, a bare module name (``batch.py``) or a capitalised document
    (``BENCHMARKS.md``); bare data names (``result.json``, ``out.toml``) name files a
    command writes or a user gives, not the repository's."""
    if "/" in name:
        return name.split("/")[0] in _FOLDERS
    return name.endswith(".py") or (name.endswith(".md") and name[0].isupper())


def _resolves(name: str, where: Path, names: set[str], stems: set[str]) -> bool:
    """A cited path exists relative to the repository, to the citing file's folder, or
    below jaxsync/ (docstrings name modules as ``sim/batch.py``); a bare file name
    exists somewhere in the repository."""
    if (REPO / name).exists() or (where.parent / name).exists() or (PKG / name).exists():
        return True
    if "/" not in name:
        return name in stems
    return any(n.endswith("/" + name) for n in names)


def _rel(f: Path) -> str:
    return str(f.relative_to(REPO)) if f.is_relative_to(REPO) else f.name


def _prose(f: Path) -> list[tuple[int, str]]:
    """(line number, text) of what a reader reads as prose: a document's every line; a
    Python file's comments and docstrings (its other strings are data, e.g. the name of a
    file a test writes)."""
    text = f.read_text(errors="replace")
    if f.suffix != ".py":
        return list(enumerate(text.splitlines(), 1))
    tokens = tokenize.generate_tokens(io.StringIO(text).readline)
    out = [(tok.start[0], tok.string) for tok in tokens if tok.type == tokenize.COMMENT]
    for node in ast.walk(ast.parse(text)):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            body = node.body
            if (body and isinstance(body[0], ast.Expr)
                    and isinstance(body[0].value, ast.Constant)
                    and isinstance(body[0].value.value, str)):
                first = body[0].lineno
                out += [(first + k, line) for k, line in
                        enumerate(body[0].value.value.splitlines())]
    return sorted(out)


def climbs_out(name: str, where: Path) -> str | None:
    """Why a ``../`` path cited in ``where`` is no citation of the repository's own (None
    when it names an existing file or folder of the repository)."""
    target = (where.parent / name).resolve()
    if not target.is_relative_to(REPO):
        return "lies outside the repository"
    return None if target.exists() else "does not exist"


def broken_references(files: list[Path]) -> list[str]:
    names = set()
    for top, subdirs, here in os.walk(REPO):
        # the repository's own tree, not the virtual environment or git's store
        subdirs[:] = [d for d in subdirs if not d.startswith(".") and d != "__pycache__"]
        names.update(str((Path(top) / f).relative_to(REPO)) for f in here + subdirs)
    stems = {Path(n).name for n in names}
    bad = []
    for f in files:
        for k, line in _prose(f):
            for m in _CLIMB.finditer(line):
                if (why := climbs_out(m.group(1), f)) is not None:
                    bad.append(f"{_rel(f)}:{k}: {m.group(1)} {why}")
            for m in _PATH.finditer(line):
                name = m.group(1)
                if name.startswith(_GENERATED) or not _cited(name):
                    continue
                if not _resolves(name, f, names, stems):
                    bad.append(f"{_rel(f)}:{k}: {name} does not exist")
    return bad


def test_every_cited_file_exists_in_the_repository():
    assert broken_references(_texts()) == []


def test_the_reference_checker_sees_a_missing_file(tmp_path):
    f = tmp_path / "note.md"
    f.write_text("See NOTES.md section 5, ../elsewhere/plan.md and docs/nowhere.md; "
                 "jaxsync/models/time.py is real.\n")
    g = tmp_path / "mod.py"
    g.write_text('"""Steps as in sim/nowhere.py."""\n\nNAME = "written_by_a_test.py"  # cf. '
                 'bench/gone.py\n')
    bad = broken_references([f, g])
    assert any("mod.py:1: sim/nowhere.py does not exist" in b for b in bad)
    assert any("mod.py:3: bench/gone.py does not exist" in b for b in bad)
    assert not any("written_by_a_test.py" in b for b in bad)
    assert any("outside the repository" in b for b in bad)
    assert any("NOTES.md does not exist" in b for b in bad)
    # from a document in docs/, a briefing beside the checkout is outside the repository,
    # and the repository's own README is not
    assert climbs_out("../../briefing/design/notes.md", REPO / "docs" / "x.md") \
        == "lies outside the repository"
    assert climbs_out("../README.md", REPO / "docs" / "x.md") is None
    assert any("docs/nowhere.md does not exist" in b for b in bad)
    assert not any("time.py does not exist" in b for b in bad)


# --------------------------------------------------------------------------- line length

def line_length() -> int:
    cfg = tomllib.loads((REPO / "pyproject.toml").read_text())
    return cfg["tool"]["ruff"]["line-length"]


def long_lines(files: list[Path], limit: int) -> list[str]:
    return [f"{_rel(f)}:{k}: {len(line)} characters"
            for f in files for k, line in enumerate(f.read_text().splitlines(), 1)
            if len(line) > limit]


def test_no_line_over_the_configured_length():
    files = (_py_files(PKG) + _py_files(REPO / "tests") + _py_files(REPO / "bench")
             + _py_files(REPO / "scripts"))
    assert long_lines(files, line_length()) == []


def test_the_line_checker_sees_a_long_line(tmp_path):
    g = tmp_path / "long.py"
    g.write_text("x = 1\n" + "y = '" + "a" * line_length() + "'\n")
    assert long_lines([g], line_length()) == [f"long.py:2: {line_length() + 6} characters"]
