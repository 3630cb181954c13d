"""A network's per-agent lists given as files beside the scenario or as arrays: the readers
and their vectorised checks (docs/formats.md, "Large networks").

``[network] agents``, ``edges`` and ``delays`` may each name a file (relative to the
scenario's folder) instead of an inline list:

* agents: ``.csv`` / ``.txt``, one type name per line, no header; or ``.npy`` of strings;
* edges: ``.npz`` with integer arrays ``j``, ``i`` and (optional, default 1.0) float
  ``a``; ``.npy`` of shape (E, 2) or (E, 3); ``.csv`` with the header ``j,i,a`` (or
  ``j,i``); ``.parquet`` with those columns (the ``formats`` extra: pyarrow);
* delays: ``.npy`` of shape (N,); ``.csv`` / ``.txt``, one value per line.

Every check runs on whole arrays (no loop over edges or agents in Python) and refuses
the first offender in one line naming the file, the row and the fix. In the Python API
the same keys take NumPy arrays (and a networkx graph for ``edges``), checked alike.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ..graphs.edges import edge_problem
from .values import _fail

AGENT_SUFFIXES = (".csv", ".txt", ".npy")
EDGE_SUFFIXES = (".npz", ".npy", ".csv", ".parquet")
DELAY_SUFFIXES = (".npy", ".csv", ".txt")
SUFFIXES = {"agents": AGENT_SUFFIXES, "edges": EDGE_SUFFIXES, "delays": DELAY_SUFFIXES}


class Rows:
    """How the rows of one source are named in messages: ``row k`` of an array, ``line L``
    of a text file (``first``: the line of row 0, 2 below a header)."""

    def __init__(self, label: str, first_line: int | None = None):
        self.label, self.first_line = label, first_line

    def name(self, k: int) -> str:
        if self.first_line is None:
            return f"row {k}"
        return f"line {k + self.first_line}"


def file_path(src: str, key: str, value: str, folder: Path | None) -> Path:
    """The file a ``[network]`` key names, beside the scenario (``folder``; None: the
    working directory), checked to exist and to have a suffix the key reads."""
    where = "[network]"
    path = Path(value)
    if not path.is_absolute() and folder is not None:
        path = folder / path
    if path.suffix.lower() not in SUFFIXES[key]:
        raise _fail(src, where, f"{key} = {value!r} is neither a list nor a file of a known "
                    f"kind", f"give an inline list or a file ending in "
                    f"{', '.join(SUFFIXES[key])}")
    if not path.is_file():
        raise _fail(src, where, f"{key} file {value} is not found (looked for {path})",
                    "put it beside the scenario (paths are relative to the scenario's "
                    "folder) or fix the name")
    return path


def _load_npy(src: str, key: str, path: Path) -> np.ndarray:
    try:
        return np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError) as exc:
        raise _fail(src, f"[network] {key} file {path.name}",
                    f"is not a readable NumPy file ({str(exc).splitlines()[0]})",
                    "write it with numpy.save (object arrays are not read)") from None


def _text_column(src: str, key: str, path: Path, dtype) -> np.ndarray:
    """One value per line of a text file, as an array (NumPy's C parser)."""
    where = f"[network] {key} file {path.name}"
    try:
        a = np.loadtxt(path, dtype=dtype, delimiter=",", comments=None, ndmin=1)
    except ValueError as exc:
        msg = str(exc).splitlines()[0]
        raise _fail(src, where, f"cannot be read as one value per line ({msg})",
                    "write one value per line, no header") from None
    if a.ndim != 1:
        raise _fail(src, where, f"has {a.shape[1]} columns",
                    "write one value per line (no commas, no header)")
    return a


def _column_file(src: str, key: str, value: Any, folder: Path | None,
                 kind: type) -> tuple[np.ndarray, Rows, str]:
    """A per-agent list named by a file: a ``.npy`` array, or a text file of one value per
    line (parsed as ``kind``; strings stripped of surrounding blanks). Returns the array,
    its row numbering for messages and the message's place."""
    path = file_path(src, key, str(value), folder)
    if path.suffix.lower() == ".npy":
        a, rows = _load_npy(src, key, path), Rows(path.name)
    else:
        a, rows = _text_column(src, key, path, kind), Rows(path.name, 1)
        if kind is str:
            a = np.char.strip(a)
    return a, rows, f"[network] {key} file {path.name}"


# --------------------------------------------------------------------------- agents

def agent_types(src: str, value: Any, names: Mapping[str, Any],
                folder: Path | None) -> np.ndarray:
    """``[network] agents`` given as a file or an array: the type names (N,) as a NumPy
    string array, each one a defined agent type."""
    if is_file_value(value):
        a, rows, where = _column_file(src, "agents", value, folder, str)
    else:
        a, rows, where = np.asarray(value), Rows("agents"), "[network] agents"
    if a.ndim != 1 or a.dtype.kind not in "US":
        raise _fail(src, where, f"holds a {a.dtype} array of shape {a.shape}",
                    "give one agent type name per agent (a 1-d array of strings)")
    a = a.astype(str)
    uniq, first = np.unique(a, return_index=True)
    unknown = [(int(k), str(u)) for u, k in zip(uniq.tolist(), first.tolist())
               if u not in names]
    if unknown:
        k, t = min(unknown)
        raise _fail(src, where, f"{rows.name(k)}: {t!r} is not a defined agent type",
                    f"define [agents.{t}] or use one of {', '.join(names)}")
    return a


# --------------------------------------------------------------------------- edges

def _edge_arrays(src: str, path: Path) -> tuple[Any, Any, Any, Rows]:
    """The columns j, i, a (a None: all 1.0) of an edge file, and how its rows are named."""
    where = f"[network] edges file {path.name}"
    suffix = path.suffix.lower()
    if suffix == ".npz":
        try:
            z = np.load(path, allow_pickle=False)
            cols = {k: z[k] for k in z.files}
        except (ValueError, OSError, EOFError) as exc:
            raise _fail(src, where, f"is not a readable .npz ({str(exc).splitlines()[0]})",
                        "write it with numpy.savez(path, j=..., i=..., a=...)") from None
        missing = [k for k in ("j", "i") if k not in cols]
        extra = sorted(set(cols) - {"j", "i", "a"})
        if missing or extra:
            have = ", ".join(sorted(cols)) or "no arrays"
            raise _fail(src, where, f"holds {have}",
                        "give arrays j and i (integers) and optionally a (weights), e.g. "
                        "numpy.savez(path, j=j, i=i, a=a)")
        return cols["j"], cols["i"], cols.get("a"), Rows(path.name)
    if suffix == ".npy":
        a = _load_npy(src, "edges", path)
        if a.ndim != 2 or a.shape[1] not in (2, 3):
            raise _fail(src, where, f"has shape {a.shape}",
                        "give an (E, 2) or (E, 3) array of rows [j, i(, a_ij)]")
        return a[:, 0], a[:, 1], a[:, 2] if a.shape[1] == 3 else None, Rows(path.name)
    if suffix == ".parquet":
        try:
            import pyarrow.parquet as pq
        except ImportError:
            raise _fail(src, where, "needs pyarrow to be read",
                        "pip install 'jaxsync[formats]', or give the edges as .npz or "
                        ".csv") from None
        try:
            t = pq.read_table(path)
        except Exception as exc:     # pyarrow raises its own ArrowInvalid, OSError, ...
            raise _fail(src, where, f"is not a readable Parquet file "
                        f"({str(exc).splitlines()[0]})", "write it with pandas.to_parquet "
                        "or pyarrow.parquet.write_table") from None
        names = list(t.column_names)
        if names not in (["j", "i"], ["j", "i", "a"]):
            raise _fail(src, where, f"has columns {names}",
                        "give the columns j, i and optionally a, in that order")
        cols = [t.column(k).to_numpy() for k in names]
        return cols[0], cols[1], cols[2] if len(cols) == 3 else None, Rows(path.name)
    with open(path, encoding="utf-8-sig") as fh:
        header = fh.readline().strip().replace(" ", "")
    if header not in ("j,i,a", "j,i"):
        raise _fail(src, where, f"line 1: header {header[:40]!r} is not j,i,a",
                    "start the file with the header line j,i,a (or j,i for weights 1)")
    try:
        a = np.loadtxt(path, dtype=float, delimiter=",", skiprows=1, ndmin=2,
                       encoding="utf-8-sig")
    except ValueError as exc:
        raise _fail(src, where, f"cannot be read ({str(exc).splitlines()[0]}; rows count "
                    f"from 1 after the header)", f"write {header.count(',') + 1} numbers "
                    f"per line after the header {header}") from None
    width = header.count(",") + 1
    if a.size and a.shape[1] != width:
        raise _fail(src, where, f"has {a.shape[1]} columns after the header {header}",
                    f"write {width} numbers per line")
    a = a.reshape(-1, width)
    return a[:, 0], a[:, 1], a[:, 2] if width == 3 else None, Rows(path.name, 2)


def edge_array(src: str, value: Any, N: int, folder: Path | None) -> np.ndarray:
    """``[network] edges`` given as a file or an array (E, 2) / (E, 3): the checked (E, 3)
    float edge array (integer indices in 0..N-1, no self loops, weights positive and
    finite, each (j, i) once)."""
    if is_file_value(value):
        path = file_path(src, "edges", str(value), folder)
        j, i, a, rows = _edge_arrays(src, path)
        where = f"[network] edges file {path.name}"
    else:
        try:
            arr = np.asarray(value)
        except ValueError:
            arr = np.asarray(value, dtype=object)
        where, rows = "[network] edges", Rows("edges")
        if arr.ndim != 2 or arr.shape[1] not in (2, 3) or arr.dtype.kind not in "iuf":
            raise _fail(src, where, f"is a {arr.dtype} array of shape {arr.shape}",
                        "give an (E, 2) or (E, 3) numeric array of rows [j, i(, a_ij)]")
        j, i, a = arr[:, 0], arr[:, 1], arr[:, 2] if arr.shape[1] == 3 else None
    return checked_edges(src, where, rows, j, i, a, N)


def checked_edges(src: str, where: str, rows: Rows, j: Any, i: Any, a: Any,
                  N: int) -> np.ndarray:
    """Columns j, i, a (a None: weights 1) as a checked (E, 3) float edge array."""
    j, i = np.asarray(j), np.asarray(i)
    a = np.ones(len(j)) if a is None else np.asarray(a)
    if not (j.ndim == i.ndim == a.ndim == 1 and len(j) == len(i) == len(a)):
        raise _fail(src, where, f"has columns of shapes {j.shape}, {i.shape}, {a.shape}",
                    "give j, i and a as 1-d arrays of one length (one entry per edge)")
    for lbl, col in (("j", j), ("i", i), ("a", a)):
        if col.dtype.kind not in "iuf":
            raise _fail(src, where, f"column {lbl} holds {col.dtype} values",
                        "give numbers (integer agent indices j, i; float weights a)")
    found = edge_problem(j, i, a, N, rows.name)
    if found is not None:
        k, problem, fix = found
        raise _fail(src, where, f"{rows.name(k)}: {problem}", fix)
    return np.column_stack([j.astype(np.float64), i.astype(np.float64),
                            a.astype(np.float64)])


# --------------------------------------------------------------------------- delays

def delay_array(src: str, value: Any, N: int, discrete: bool,
                folder: Path | None) -> np.ndarray:
    """``[network] delays`` given as a file or an array: (N,) float, finite and >= 0
    (whole steps in discrete time)."""
    if is_file_value(value):
        d, rows, where = _column_file(src, "delays", value, folder, float)
    else:
        d, rows, where = np.asarray(value), Rows("delays"), "[network] delays"
    if d.dtype.kind not in "iuf" or d.ndim != 1:
        raise _fail(src, where, f"is a {d.dtype} array of shape {d.shape}",
                    "give one number per agent (a 1-d array)")
    if len(d) != N:
        raise _fail(src, where, f"has {len(d)} entries for N = {N} agents",
                    "give one delay per agent")
    d = d.astype(np.float64)
    bad = np.flatnonzero(~np.isfinite(d) | (d < 0))
    if len(bad):
        k = int(bad[0])
        raise _fail(src, where, f"{rows.name(k)}: delay {d[k]:g} is not a finite number "
                    f">= 0", "give non-negative finite delays")
    if discrete:
        bad = np.flatnonzero(d != np.round(d))
        if len(bad):
            k = int(bad[0])
            raise _fail(src, where, f"{rows.name(k)}: delay {d[k]:g} is not a whole number "
                        f"of steps (discrete time)", "give integer delays")
    return d


def is_file_value(value: Any) -> bool:
    """A key's value names a file (a string), rather than an inline list or an array."""
    return isinstance(value, (str, Path))


__all__ = ["agent_types", "checked_edges", "delay_array", "edge_array", "file_path",
           "is_file_value"]
