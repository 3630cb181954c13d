"""Building the kernel: its C++ sources (:func:`sources`: the templates of this package
and the generated includes), their compilation into two shared libraries, the cache, and
the registration of the libraries with XLA (:func:`build`).

The model's library runs the steps: the model-independent part is the source file
``csrc/rk4_kernel.cc`` of this package, the closed loop's part the generated includes
(codegen.py). The binding's library (``csrc/rk4_binding.cc`` and the generated handler
``jaxsync_ffi.h``) is XLA's FFI handler: it fills the struct of the call's arguments
(``jaxsync_args.h``, shared by both) and calls the model its attribute ``model`` names,
registered by :func:`build`. It depends only on the number of agent types and the
precision, so it is built once for all closed loops of that kind: XLA's FFI templates are
more than half of what one library would take to compile.

Each library is compiled with the system's C++ compiler (``$CXX``, default ``g++``;
cached in the ``kernels`` folder of jaxsync's cache (cache.py: ``$JAXSYNC_CACHE/kernels``,
default ``~/.cache/jaxsync/kernels``) by a hash of its whole source (template and
includes), the flags, the CPU's feature flags and the JAX version); a failed build is a
:class:`~jaxsync.errors.KernelBuildError`.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import os
import platform
import shutil
import subprocess
import tempfile
import threading
import warnings
from importlib import resources
from pathlib import Path
from typing import NamedTuple

from ...errors import KernelBuildError
from .codegen import model_h
from .ffi import PRECISION, Target, args_h, ffi_h

_REGISTERED: dict[str, Target] = {}   # model key -> its built kernel
_BINDINGS: dict[str, ctypes.CDLL] = {}    # binding key -> the loaded binding
_MODELS: dict[str, ctypes.CDLL] = {}      # model key -> the loaded model library
_BUILD_LOCK = threading.Lock()
_FAILED: dict[str, str] = {}         # model key -> why the build failed
_WARNED = {"done": False}

#: the package whose folder csrc/ holds the C++ templates (package data)
_CSRC_PACKAGE = __package__.rpartition(".")[0]

#: the model-independent C++ files (package data: csrc/ of jaxsync.sim): the model's
#: library's source, its RK4 stages and its breakpoint crossings, the header both
#: libraries share and the binding's source
TEMPLATE = "csrc/rk4_kernel.cc"
STAGES_H = "csrc/rk4_stages.h"
CROSSING_H = "csrc/rk4_crossing.h"
SHARED_H = "csrc/rk4_shared.h"
BINDING = "csrc/rk4_binding.cc"


class Sources(NamedTuple):
    """The C++ sources of one shared library: ``(file name, text)`` pairs, the first the
    file compiled, the others what it includes."""

    files: tuple[tuple[str, str], ...]

    def text(self, name: str) -> str:
        """The text of file ``name``."""
        return dict(self.files)[name]


class KernelSources(NamedTuple):
    """The two libraries of one closed loop's kernel in one precision: the model's
    (``rk4_kernel.cc`` with the templates ``rk4_stages.h`` and ``rk4_crossing.h`` and the
    generated ``jaxsync_args.h`` and ``jaxsync_model.h``) and the FFI binding's
    (``rk4_binding.cc`` with ``jaxsync_args.h`` and ``jaxsync_ffi.h``), which depends on
    the number of agent types and the precision only."""

    model: Sources
    binding: Sources


def _package_file(path: str) -> str:
    return resources.files(_CSRC_PACKAGE).joinpath(path).read_text()


def template() -> str:
    """The model-independent C++ source of the model's library (package data)."""
    return _package_file(TEMPLATE)


def sources(params, dtype: str = "float64") -> KernelSources:
    """The kernel's C++ sources for one closed loop (NumPy pack.Params) in one
    precision (``float64`` or ``float32``)."""
    if dtype not in PRECISION:
        raise ValueError(f"dtype {dtype!r}: the kernel is built for float64 or float32")
    nt = len(params.Ak)
    shared = ("rk4_shared.h", _package_file(SHARED_H))
    args = ("jaxsync_args.h", args_h(nt))
    model = Sources((("rk4_kernel.cc", template()), shared,
                     ("rk4_stages.h", _package_file(STAGES_H)),
                     ("rk4_crossing.h", _package_file(CROSSING_H)), args,
                     ("jaxsync_model.h", model_h(params, dtype))))
    binding = Sources((("rk4_binding.cc", _package_file(BINDING)), shared, args,
                       ("jaxsync_ffi.h", ffi_h(nt, dtype))))
    return KernelSources(model=model, binding=binding)


def _cache_dir() -> Path:
    from ...cache import folder
    return folder("kernels")


@functools.cache
def cpu_tag() -> str:
    """A hash of the CPU's feature flags (what ``-march=native`` and XLA build for)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("flags"):
                return hashlib.sha256(line.encode()).hexdigest()[:8]
    except OSError:
        pass
    return platform.machine()


#: g++ flags of the model's library (the steps: optimised for this CPU)
FLAGS = ["-O3", "-march=native", "-std=c++17", "-shared", "-fPIC", "-pthread",
         "-fno-math-errno", "-w"]
#: g++ flags of the binding's library (it decodes the arguments once per call: not
#: worth optimising, so it builds quickly)
BINDING_FLAGS = ["-O0", "-std=c++17", "-shared", "-fPIC", "-w"]


def _key(src: Sources, cxx: str, flags: list[str] = FLAGS) -> str:
    """The cache key of a build: every source file, the compiler, its flags, the CPU's
    feature flags and the JAX version (whose FFI header the binding is built against)."""
    import jax
    text = "\0".join(f"{n}\0{t}" for n, t in src.files) + " ".join(flags) + cxx \
        + cpu_tag() + jax.__version__
    return hashlib.sha256(text.encode()).hexdigest()[:16]


class _Job(NamedTuple):
    """One library to compile: its sources, flags and cache file."""

    src: Sources
    flags: list[str]
    so: Path


def _compile(jobs: list[_Job], cxx: str) -> None:
    """Compile each job's sources into its shared library, the compilers running at once
    (atomically: a concurrent build never sees half of a library); RuntimeError with the
    compiler's errors if one fails."""
    import jax

    from ...cache import write_atomic
    if shutil.which(cxx) is None:
        raise RuntimeError(f"no C++ compiler '{cxx}' on PATH (set CXX)")
    with tempfile.TemporaryDirectory() as tmp:
        procs = []
        for k, job in enumerate(jobs):
            d = Path(tmp) / str(k)
            d.mkdir()
            for name, text in job.src.files:
                (d / name).write_text(text)
            cmd = [cxx, *job.flags, f"-I{d}", f"-I{jax.ffi.include_dir()}",
                   str(d / job.src.files[0][0]), "-o", str(d / "lib.so")]
            procs.append(subprocess.Popen(cmd, stdout=subprocess.DEVNULL,
                                          stderr=subprocess.PIPE, text=True))
        errs = [p.communicate()[1] for p in procs]
        failed = []
        for k, (job, proc, err) in enumerate(zip(jobs, procs, errs)):
            if proc.returncode == 0:        # kept even where the other one failed
                write_atomic(job.so, (Path(tmp) / str(k) / "lib.so").read_bytes())
            else:
                failed += [ln for ln in err.splitlines() if "error" in ln] or [err.strip()]
        if failed:
            raise RuntimeError(f"{cxx} failed: {' | '.join(failed)[:800]}")


def build(params, dtype: str = "float64") -> Target:
    """Compile (or find in the cache) and register the kernel of ``params`` (NumPy
    pack.Params) in precision ``dtype``: the model's library, and the binding's of its
    number of agent types and precision where this machine has not built it yet; the
    model registered with the binding, the binding's handler with XLA (once per process).
    :class:`~jaxsync.errors.KernelBuildError` where it cannot be built (again at once for a
    build that failed before in this process)."""
    with _BUILD_LOCK:              # one build at a time in a process (threads share it)
        return _build(params, dtype)


def _build(params, dtype: str) -> Target:
    import jax

    from ...cache import exclusive
    src = sources(params, dtype)
    cxx = os.environ.get("CXX", "g++")
    key, bkey = _key(src.model, cxx), _key(src.binding, cxx, BINDING_FLAGS)
    if key in _REGISTERED:
        return _REGISTERED[key]
    if key in _FAILED:
        raise KernelBuildError(f"the compiled CPU kernel did not build: {_FAILED[key]}")
    so, bso = _cache_dir() / f"rk4_{key}.so", _cache_dir() / f"rk4_binding_{bkey}.so"
    bits = PRECISION[dtype][0]
    name = f"jaxsync_rk4_{bkey}_{bits}"
    try:
        jobs = [j for j in (_Job(src.model, FLAGS, so), _Job(src.binding, BINDING_FLAGS, bso))
                if not j.so.exists()]
        if jobs:
            # another process building the same libraries (a study's shards starting
            # together) builds them once: this one waits, then finds them
            with exclusive(*(j.so for j in jobs)):
                jobs = [j for j in jobs if not j.so.exists()]
                if jobs:
                    _compile(jobs, cxx)
        if bkey not in _BINDINGS:
            blib = ctypes.CDLL(str(bso))
            blib.jaxsync_register.argtypes = [ctypes.c_char_p, ctypes.c_void_p]
            blib.jaxsync_register.restype = None
            handler = jax.ffi.pycapsule(getattr(blib, f"Regular{bits}"))
            jax.ffi.register_ffi_target(name, handler, platform="cpu")
            _BINDINGS[bkey] = blib
        lib = ctypes.CDLL(str(so))
        _BINDINGS[bkey].jaxsync_register(key.encode(),
                                         ctypes.cast(lib.jaxsync_entry, ctypes.c_void_p))
        _MODELS[key] = lib
    except Exception as e:   # noqa: BLE001 (any failure is the build's: reported as one)
        _FAILED[key] = str(e)
        raise KernelBuildError(f"the compiled CPU kernel did not build: {e}") from e
    _REGISTERED[key] = Target(name=name, model=key, dtype=dtype)
    return _REGISTERED[key]


def warn_unavailable(err: KernelBuildError) -> None:
    """The one-time warning that the JAX step runs instead of a kernel that did not
    build (kernel mode ``auto``)."""
    if not _WARNED["done"]:
        _WARNED["done"] = True
        why = str(err).removeprefix("the compiled CPU kernel did not build: ")
        warnings.warn(f"jaxsync: the compiled CPU kernel is not available ({why}); "
                      f"using the JAX step (slower)", RuntimeWarning, stacklevel=3)
