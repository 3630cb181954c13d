"""The design of a scenario, cached on disk by a content hash of what it depends on.

A scenario's design (precompensators, protocol, certificate: scenario_design.design)
depends only on ``time``, ``tau_bar``, the target, the agent types (names, order and
matrices), the ``[design]`` overrides, and the code that computes it. :func:`design_key`
hashes exactly those: every matrix by its exact bytes, the jaxsync version, and the source
of ``jaxsync/design/`` and ``jaxsync/models/`` (so no code change, released or not,
can give a stale hit). Re-running a scenario with another network or a study with other
graphs then skips the design.

The files live in ``design/`` of jaxsync's cache (jaxsync/cache.py), one pickle per key
(the key is stored inside and checked on load), written whole through a temporary file
and ``os.replace``: processes that fill the cache at once leave one valid file. A file that
cannot be read back is ignored with a warning and rebuilt. Warnings raised while designing
are stored with the design and raised again on a hit, so a cached design says what a fresh
one says. Refusals (exceptions) are not cached.
"""

from __future__ import annotations

import functools
import hashlib
import json
import pickle
import warnings
from pathlib import Path

import numpy as np

from .. import cache
from ..models import Scenario
from .scenario_design import Design, design

#: the layout of the stored files; a change of it is a new key
FORMAT = 1


@functools.cache
def code_hash() -> str:
    """sha256 of the design code's source (every ``.py`` below ``jaxsync/design/`` and
    ``jaxsync/models/``)."""
    pkg = Path(__file__).resolve().parent.parent
    h = hashlib.sha256()
    for f in sorted([*pkg.glob("design/**/*.py"), *pkg.glob("models/**/*.py")]):
        h.update(f.relative_to(pkg).as_posix().encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()


def _array(a) -> list | None:
    if a is None:
        return None
    a = np.ascontiguousarray(a, dtype=float)
    return [list(a.shape), a.tobytes().hex()]


def design_key(scenario: Scenario, version: str | None = None) -> str:
    """The content hash of everything :func:`~jaxsync.design.scenario_design.design`
    depends on (``version``: the jaxsync version, default the installed one)."""
    if version is None:
        from ..version import __version__ as version
    t, o = scenario.target, scenario.design
    blob = {"format": FORMAT, "version": version, "code": code_hash(),
            "time": scenario.time, "tau_bar": float(scenario.tau_bar).hex(),
            "target": [_array(t.A), _array(t.B), _array(t.C)],
            "agents": [[name, _array(a.A), _array(a.B), _array(a.C), _array(a.Cm)]
                       for name, a in scenario.agents.items()],
            "design": [None if o.rho is None else float(o.rho).hex(),
                       None if o.eps is None else float(o.eps).hex(), _array(o.F)]}
    return hashlib.sha256(json.dumps(blob, sort_keys=True).encode()).hexdigest()[:32]


def path_of(key: str) -> Path:
    return cache.folder("design") / f"{key}.pkl"


def _load(path: Path, key: str):
    """The stored (design, warnings) of ``key``, or None when there is no file; raises on
    a file that is not one of ours for this key."""
    try:
        blob = path.read_bytes()
    except FileNotFoundError:
        return None
    entry = pickle.loads(blob)
    if not (isinstance(entry, dict) and entry.get("key") == key
            and isinstance(entry.get("design"), Design)):
        raise ValueError("not a design of this key")
    return entry["design"], entry["warnings"]


def cached_design(scenario: Scenario, *, use_cache: bool = True, progress=None) -> Design:
    """``design(scenario)``, read from the design cache where it is there (and written to
    it where not); ``use_cache=False``: designed afresh, the cache neither read nor
    written. ``progress`` is passed to a design that is computed."""
    if not use_cache:
        return design(scenario, progress=progress)
    key = design_key(scenario)
    path = path_of(key)
    try:
        hit = _load(path, key)
    except Exception as exc:   # noqa: BLE001 (any unreadable file is rebuilt)
        warnings.warn(f"jaxsync: ignoring the unreadable design cache file {path} "
                      f"({type(exc).__name__}: {' '.join(str(exc).split())[:200]}); "
                      f"designing afresh and rewriting it", RuntimeWarning, stacklevel=2)
        hit = None
    if hit is not None:
        d, caught = hit
        for category, message in caught:
            warnings.warn(message, category, stacklevel=2)
        return d
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        d = design(scenario, progress=progress)
    caught = [(w.category, str(w.message)) for w in rec]
    for category, message in caught:
        warnings.warn(message, category, stacklevel=2)
    try:
        cache.write_atomic(path, pickle.dumps({"key": key, "design": d, "warnings": caught},
                                              protocol=pickle.HIGHEST_PROTOCOL))
    except (OSError, pickle.PicklingError, TypeError, AttributeError) as exc:
        warnings.warn(f"jaxsync: the design cache file {path} could not be written "
                      f"({exc}); the design is not cached", RuntimeWarning, stacklevel=2)
    return d
