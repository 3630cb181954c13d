"""Result files: the output folder is checked before any work, and every file is written
under a temporary name in its folder and renamed into place (``os.replace``, atomic on
one file system), so a failure leaves the previous state and no half-written file.
"""

from __future__ import annotations

import os
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Callable, Iterable, Iterator

from ..errors import JaxsyncError

#: the files a study writes into its folder besides the plots
STUDY_FILES = ("results.sqlite", "summary.json")


def result_files(plot: bool = True) -> tuple[str, ...]:
    """The files ``jaxsync simulate`` (results.save_simulation) writes (docs/formats.md)."""
    return ("result.json", "trajectories.npz", "model.json", "model.npz") + (
        ("outputs.png",) if plot else ())


def _existing_ancestor(p: Path) -> Path:
    a = p.absolute()
    while not a.exists() and a != a.parent:
        a = a.parent
    return a


def _probe(folder: Path, option: str, shown: Path) -> None:
    """Create and delete a temporary file in ``folder``: the only sure test of writing
    (permissions, read-only or virtual file systems such as /proc)."""
    try:
        fd, name = tempfile.mkstemp(prefix=".jaxsync-probe-", dir=folder)
        os.close(fd)
        os.unlink(name)
    except OSError as exc:
        raise JaxsyncError(f"{option} {shown}: cannot write in {folder} "
                           f"({exc.strerror or exc}); choose a folder you can write "
                           f"to") from None


def check_out_dir(path: str | os.PathLike, option: str = "--out",
                  files: Iterable[str] = ()) -> Path:
    """Refuse an output folder that cannot hold the results, creating nothing: not an
    empty name, not an existing file, a nearest existing ancestor that is a folder one can
    write in, and none of ``files`` (names inside it) an existing folder."""
    if str(path).strip() == "":
        raise JaxsyncError(f"{option} is empty; give the folder for the results")
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise JaxsyncError(f"{option} {p}: is an existing file, not a folder; give a folder "
                           f"(new or existing)")
    anc = _existing_ancestor(p)
    if not anc.is_dir():
        raise JaxsyncError(f"{option} {p}: {anc} is a file, not a folder, so {p} cannot be "
                           f"created; give a path inside a folder")
    _probe(anc, option, p)
    for name in files:
        f = p / name
        if f.is_dir():
            raise JaxsyncError(f"{option} {p}: {f} is a folder where the result file goes; "
                               f"remove or rename it")
    return p


def check_out_file(path: str | os.PathLike, option: str = "--json") -> Path:
    """Refuse an output file path before any work: not empty, not a folder, its folder
    existing and writable (nothing is created)."""
    if str(path).strip() == "":
        raise JaxsyncError(f"{option} is empty; give the file to write")
    p = Path(path)
    if p.is_dir():
        raise JaxsyncError(f"{option} {p}: is a folder; give a file name, e.g. "
                           f"{p / 'out.json'}")
    parent = p.absolute().parent
    if not parent.exists():
        raise JaxsyncError(f"{option} {p}: folder {p.parent} does not exist; create it first")
    if not parent.is_dir():
        raise JaxsyncError(f"{option} {p}: {p.parent} is not a folder; give a path inside a "
                           f"folder")
    _probe(parent, option, p)
    return p


def _temp_name(path: Path) -> Path:
    # same folder (so the rename stays on one file system), same suffix (matplotlib and
    # NumPy pick the format from it), a dot in front (hidden while it is being written)
    return path.with_name(f".{path.stem}.tmp{os.getpid()}{path.suffix}")


@contextmanager
def staged(paths: Iterable[Path]) -> Iterator[list[Path]]:
    """Temporary names for ``paths``; on a clean exit all are renamed into place, on an
    error all are removed (the files at ``paths`` stay as they were)."""
    paths = [Path(p) for p in paths]
    temps = [_temp_name(p) for p in paths]
    try:
        yield temps
    except BaseException:
        for t in temps:
            t.unlink(missing_ok=True)
        raise
    for t, p in zip(temps, paths):
        os.replace(t, p)


def write_atomic(path: str | os.PathLike, write: Callable[[Path], object]) -> Path:
    """``write(temp)`` then rename the temporary file to ``path``."""
    path = Path(path)
    with staged([path]) as (tmp,):
        write(tmp)
    return path


def write_text(path: str | os.PathLike, text: str) -> Path:
    """``path.write_text(text)`` through a temporary file."""
    return write_atomic(path, lambda t: t.write_text(text))


def save_figure(fig, path: str | os.PathLike, dpi: int) -> Path:
    """``fig.savefig`` through a temporary file (the format from the suffix)."""
    path = Path(path)
    fmt = path.suffix.lstrip(".") or "png"
    return write_atomic(path, lambda t: fig.savefig(t, dpi=dpi, format=fmt))


@contextmanager
def new_folder(path: str | os.PathLike) -> Iterator[Path]:
    """``path`` created (with parents) for the body; the folders this created are removed
    again if the body fails before writing anything into them."""
    p = Path(path)
    created = []
    a = p.absolute()
    while not a.exists():
        created.append(a)
        a = a.parent
    p.mkdir(parents=True, exist_ok=True)
    try:
        yield p
    except BaseException:
        for c in created:           # innermost first; only empty ones go
            try:
                c.rmdir()
            except OSError:
                break
        raise
