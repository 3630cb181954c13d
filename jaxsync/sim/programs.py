"""The simulation's compiled programs, kept between processes.

JAX's persistent compilation cache is keyed by the lowered program, so a warm run traces
and lowers each program before it can find it. This module keys a program by what it is
made from instead, so a hit skips tracing, lowering and JAX's cache look-up and loads the
serialized executable (``jax.experimental.serialize_executable``):

* the jitted function (module and name) and its static arguments (their ``repr``: the
  layout, stride, outputs per chunk, time step and the step of steps.py with its kernel
  call, all NamedTuples or frozen dataclasses of plain values), and the XLA options it is
  compiled with;
* every dynamic argument's tree structure, shape, dtype, weak type and sharding;
* the source of the jaxsync package (every ``.py`` file: a changed line is a new key),
  the JAX and jaxlib versions, every JAX configuration value, ``XLA_FLAGS``, the devices
  (platform, kind, ids), the platform version and the CPU's feature flags.

Files are ``programs/<key>.bin`` in jaxsync's cache (cache.py), written whole or not at
all; a file that cannot be read is reported with a warning and compiled again. Only a
program XLA has just compiled is stored: one that JAX loaded from its own persistent
cache does not serialize whole on CPU (running it after loading failed: "Function
bitcast_bitcast_fusion.2 not found"; compiling the same program again in that process,
with JAX's cache off, gave one that failed in the same way), so it is used and not
stored. Where JAX's cache holds a program that this cache does not (after an upgrade that
left the program unchanged, or with ``programs/`` deleted alone), runs trace and load it
as before; deleting ``xla/`` too lets this cache fill again. The files are used only
where JAX's persistent compilation cache is jaxsync's
(cache.enable_compilation_cache: the CLI's default, off with ``--no-cache``;
:func:`stored`); always, a program compiled once in a process is not compiled again for
the same key.
"""

from __future__ import annotations

import functools
import hashlib
import os
import pickle
import warnings
from pathlib import Path
from typing import Any, Callable

#: the layout of the stored files; a change of it is a new key
FORMAT = 2


_MEMO: dict[str, Callable] = {}      # key -> the compiled program (this process)
_jax_hits = 0                        # hits of JAX's persistent cache in this process
_listening = False


def _count_hit(name: str, **kwargs) -> None:
    global _jax_hits
    if name == "/jax/compilation_cache/cache_hits":
        _jax_hits += 1


def _listen() -> None:
    """Count JAX's persistent-cache hits (jax.monitoring events), once per process."""
    global _listening
    if not _listening:
        from jax import monitoring
        monitoring.register_event_listener(_count_hit)
        _listening = True


def stored() -> bool:
    """Whether compiled programs are stored in (and read from) jaxsync's cache folder
    (``programs/``): where JAX's persistent compilation cache is jaxsync's ``xla/``."""
    import jax

    from ..cache import folder
    return jax.config.jax_compilation_cache_dir == str(folder("xla"))


@functools.cache
def _code_hash() -> str:
    """sha256 of the jaxsync package's Python source."""
    root = Path(__file__).resolve().parent.parent
    h = hashlib.sha256()
    for f in sorted(root.rglob("*.py")):
        h.update(str(f.relative_to(root)).encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()


def _leaf(x: Any) -> str:
    """What a compiled program assumes of one dynamic argument."""
    import jax
    import numpy as np
    if isinstance(x, jax.Array):
        return f"{x.shape}|{x.dtype}|{x.aval.weak_type}|{x.sharding!r}"
    a = np.asarray(x)
    return f"np|{a.shape}|{a.dtype}"


def key(fn: Any, args: tuple, static: tuple[int, ...],
        options: dict[str, Any] | None = None) -> str:
    """The cache key of ``fn`` compiled for ``args`` with XLA ``options`` (module doc)."""
    import jax
    import jaxlib

    from .kernel import cpu_tag
    dyn = tuple(a for k, a in enumerate(args) if k not in static)
    leaves, tree = jax.tree_util.tree_flatten(dyn)
    parts = [str(FORMAT), f"{fn.__module__}.{getattr(fn, '__qualname__', fn.__name__)}",
             repr(tuple(args[k] for k in static)), str(tree), *map(_leaf, leaves),
             _code_hash(), jax.__version__, jaxlib.__version__,
             repr(sorted(jax.config.values.items())), os.environ.get("XLA_FLAGS", ""),
             repr([(d.platform, d.device_kind, d.id) for d in jax.devices()]),
             jax.devices()[0].client.platform_version, cpu_tag(),
             repr(sorted((options or {}).items()))]
    return hashlib.sha256("\0".join(parts).encode()).hexdigest()[:32]


def _path(k: str) -> Path:
    from ..cache import folder
    return folder("programs") / f"{k}.bin"


def _load(path: Path) -> Callable | None:
    """The program stored at ``path``, or None (a warning) where it cannot be read."""
    import jax
    from jax.experimental import serialize_executable as se
    try:
        data, in_tree, out_tree, ids = pickle.loads(path.read_bytes())
        by_id = {d.id: d for d in jax.devices()}
        return se.deserialize_and_load(data, in_tree, out_tree,
                                       execution_devices=[by_id[i] for i in ids])
    except Exception as e:   # noqa: BLE001 (any unreadable file is compiled again)
        warnings.warn(f"jaxsync: the cached program {path.name} could not be read "
                      f"({type(e).__name__}: {e}); compiling it again", RuntimeWarning,
                      stacklevel=3)
        return None


def _store(path: Path, exe: Any) -> None:
    """Serialize ``exe`` to ``path`` (a warning where it cannot be: the run goes on)."""
    from jax.experimental import serialize_executable as se

    from ..cache import write_atomic
    try:
        data, in_tree, out_tree = se.serialize(exe)
        # the devices it runs on, in the order of its device assignment
        ids = [d.id for d in exe._executable._unloaded_executable.device_list]
        write_atomic(path, pickle.dumps((data, in_tree, out_tree, ids)))
    # any failure is only a missed cache entry: the program is compiled again next time
    except Exception as e:   # noqa: BLE001
        warnings.warn(f"jaxsync: the compiled program could not be stored in the cache "
                      f"({type(e).__name__}: {e})", RuntimeWarning, stacklevel=3)


#: XLA options of the programs that run the compiled kernel (CPU): XLA's classic fusion
#: emitters in place of its MLIR ones. The kernel's chunk program holds the JAX step for
#: steps 0 and 1 (many small fusions), which the classic emitters compile sooner, with the
#: same bits and the same steps; the JAX step's own programs keep the MLIR emitters, whose
#: code steps faster there (bench/compile_options.py measures both).
KERNEL_OPTIONS = {"xla_cpu_use_fusion_emitters": False}


def compiled(fn: Any, args: tuple, static: tuple[int, ...],
             options: dict[str, Any] | None = None) -> Callable:
    """``fn.lower(*args).compile(compiler_options=options)`` (``fn`` jitted with
    ``static_argnums=static``), or the same program from this process or the cache: call
    it with the dynamic arguments only, in their order."""
    k = key(fn, args, static, options)
    exe = _MEMO.get(k)
    if exe is not None:
        return exe
    disk = stored()
    if disk and _path(k).exists():
        loaded = _load(_path(k))
        if loaded is not None:
            exe = _Loaded(loaded, _path(k), lambda: _compile(fn, args, options, None))
    if exe is None:
        exe = _compile(fn, args, options, _path(k) if disk else None)
    _MEMO[k] = exe
    return exe


def _compile(fn: Any, args: tuple, options: dict[str, Any] | None,
             path: Path | None) -> Any:
    """``fn`` lowered and compiled; stored at ``path`` (None: not stored) when no program
    of this process came from JAX's persistent cache: after such a load, programs compiled
    in the same process were seen to serialize without functions they share with it
    ("Function bitcast_bitcast_fusion.2 not found" when another process ran them)."""
    if path is not None:
        _listen()
    exe = fn.lower(*args).compile(compiler_options=options)
    if path is not None and _jax_hits == 0:
        _store(path, exe)
    return exe


class _Loaded:
    """A program read from ``programs/``: called as the program; where its first call
    fails because the stored executable lacks a function (a damaged entry), the file is
    removed with a warning and the program compiled again, so a run never fails on the
    cache."""

    def __init__(self, exe: Any, path: Path, recompile: Callable[[], Any]):
        self._exe, self._path, self._recompile, self._checked = exe, path, recompile, False

    def __call__(self, *args):
        if self._checked:
            return self._exe(*args)
        import jax
        try:
            out = self._exe(*args)
        except jax.errors.JaxRuntimeError as e:
            if "not found" not in str(e).lower():
                raise
            warnings.warn(f"jaxsync: the cached program {self._path.name} could not run "
                          f"({e}); removed and compiled again", RuntimeWarning,
                          stacklevel=2)
            self._path.unlink(missing_ok=True)
            self._exe = self._recompile()
            out = self._exe(*args)
        self._checked = True
        return out
