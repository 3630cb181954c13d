"""Where jaxsync keeps what it can reuse between processes, and how a file gets there.

One folder, ``$JAXSYNC_CACHE`` (default ``~/.cache/jaxsync``), with one subfolder per kind:

* ``kernels/``  the compiled CPU kernels (:mod:`jaxsync.sim.kernel`), by a hash of their
  source;
* ``design/``   scenario designs (design/cache.py), by a hash of the design's inputs, the
  jaxsync version and the design code;
* ``xla/``      JAX's persistent compilation cache of the simulation programs
  (:func:`enable_compilation_cache`);
* ``programs/`` the same programs serialized under a key of what they are made from, so
  that a warm run neither traces nor lowers them (sim/programs.py; on with the
  compilation cache).

Deleting the folder (or any subfolder) is always safe: everything in it is rebuilt on
demand (``programs/`` fills again only for programs that ``xla/`` does not hold:
sim/programs.py). Files are written whole or not at all (:func:`write_atomic`), so processes
that fill the same cache at once never leave a partial file, and a file that takes long to
make (a kernel's build) is made by one of them while the others wait (:func:`exclusive`).
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import sys
import tempfile
from pathlib import Path

KINDS = ("kernels", "design", "xla", "programs")


def root() -> Path:
    """The cache folder: ``$JAXSYNC_CACHE``, else ``~/.cache/jaxsync``."""
    d = os.environ.get("JAXSYNC_CACHE", "").strip()
    return Path(d).expanduser() if d else Path.home() / ".cache" / "jaxsync"


def folder(kind: str) -> Path:
    """The subfolder of one kind of cached file (not created here)."""
    if kind not in KINDS:
        raise ValueError(f"cache kind {kind!r}: use one of {', '.join(KINDS)}")
    return root() / kind


def write_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same folder and
    ``os.replace``: a reader sees the old file or the new one, never a part of either."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".part")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


@contextlib.contextmanager
def exclusive(*paths: Path):
    """Hold an exclusive ``flock`` on a lock file beside each of ``paths`` (``.NAME.lock``,
    taken in sorted order, so that two processes asking for overlapping sets cannot
    deadlock): the processes that would make the same file at once take turns, and the
    later ones find it made. Where a lock cannot be had (a file system without ``flock``,
    as some network file systems are; a folder that cannot be written) the block runs
    without it: the files are still written atomically, only perhaps made twice."""
    with contextlib.ExitStack() as stack:
        for path in sorted(set(paths)):
            try:
                path.parent.mkdir(parents=True, exist_ok=True)
                fh = stack.enter_context(open(path.with_name(f".{path.name}.lock"), "a"))
                fcntl.flock(fh, fcntl.LOCK_EX)     # released when the file is closed
            except OSError:
                break
        yield


#: JAX options asked for before JAX was imported (enable_compilation_cache), set in its
#: config by apply_jax_options once it is
_PENDING: dict = {}


def enable_compilation_cache() -> Path | None:
    """Turn on JAX's persistent compilation cache in ``folder('xla')`` for this process
    (every compiled program is stored, however small or quick to compile, so a second
    process skips XLA's compilation of the simulation's scan programs), and jaxsync's own
    cache of those programs (sim/programs.py, which is on where JAX's cache is this one).
    Returns the folder, or None when it cannot be created (then nothing is cached).

    Where JAX is not imported yet, this does not import it: the options wait in this
    module until the simulator imports JAX (:func:`apply_jax_options`), so a command that
    turns the cache on and then refuses its input (a network too large for memory, found
    after the design) never imports JAX. Nothing goes into the environment: the processes
    this one starts do not inherit the setting."""
    d = folder("xla")
    try:
        d.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    _PENDING.update({"jax_compilation_cache_dir": str(d),
                     "jax_persistent_cache_min_compile_time_secs": 0.0,
                     "jax_persistent_cache_min_entry_size_bytes": 0})
    if "jax" in sys.modules:
        apply_jax_options()
    return d


def apply_jax_options() -> None:
    """Set in JAX's config the options :func:`enable_compilation_cache` was asked for
    before JAX was imported. The modules that import JAX for jaxsync's computations call
    it right after their import (sim/batch.py, sim/riccati.py), and the Dask runner before
    it reads them, so they are in place before anything is compiled."""
    if _PENDING:
        import jax
        for name, value in _PENDING.items():
            jax.config.update(name, value)
        _PENDING.clear()
