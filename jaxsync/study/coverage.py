"""How far a set of study folders has got: which shards of which split they hold, which
shards and samples of the study none of them holds, and whether they are one split at
all. ``jaxsync merge`` refuses a set that is not one split of one study or that misses a
sample (``--partial`` merges the latter anyway); ``jaxsync status`` prints the same
account.

Each store records its study's fingerprint and parsed file, and the shards run into it
(:data:`~jaxsync.study.store.META_SHARDS`: pairs (i, n), null for the whole study). The
study's keys are :func:`jaxsync.study.keyspace.key_space`'s positions 0..total-1; shard
(i, n) is the positions i, i + n, ... (round robin), so a shard is missing when no folder
records it and none holds any of its positions. A store of an older jaxsync records no
shards: its keys alone count.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import NamedTuple

from ..errors import JaxsyncError
from ..io.schema import META_VERSION
from ..models import Scenario, scenario_from_dict
from .keyspace import KeySpace, key_space
from .store import done_keys, open_read_only, store_shards

__all__ = ["Coverage", "Folder", "assess", "describe_gaps", "read_folder", "shard_label",
           "status_lines"]

#: the most shards or samples a one-line message names before "and K more"
_NAMED = 4


class Folder(NamedTuple):
    """One study folder's store: its meta and the positions (in the study's key order) of
    the samples it holds."""

    path: Path
    fingerprint: str
    version: str
    scenario: str               # the parsed study file as JSON (meta 'scenario')
    shards: tuple | None        # the shards run into it ((i, n), None: whole); None: unknown
    keys: frozenset             # the stored samples' coordinates (store.key_tuple)

    def label(self) -> str:
        """'shard 1/3', 'shards 0/4, 2/4', 'the whole study' or 'shards not recorded'."""
        if self.shards is None:
            return "shards not recorded (an older store)"
        if None in self.shards:
            return "the whole study"
        names = ", ".join(shard_label(s) for s in self.shards)
        return f"shard{'s' if len(self.shards) > 1 else ''} {names}"


def shard_label(shard) -> str:
    """'i/n', or 'all' for the whole study (None)."""
    return "all" if shard is None else f"{shard[0]}/{shard[1]}"


def read_folder(path: str | Path) -> Folder:
    """The store of the study folder ``path`` (checked: store.open_read_only), refused in
    one line when it is not a study folder or lacks what a merge needs."""
    path = Path(path)
    db = path / "results.sqlite"
    if not path.is_dir() or not db.is_file():
        raise JaxsyncError(f"{path} is not a study folder (no results.sqlite in it); give the "
                           f"--out folders of 'jaxsync study'")
    con = open_read_only(db)
    try:
        meta = dict(con.execute("SELECT key, value FROM meta").fetchall())
        for key in ("scenario", META_VERSION):
            if key not in meta:
                raise JaxsyncError(f"{db} lacks the study's {key} (written by an older "
                                   f"jaxsync?); rerun that study or shard with this version")
        return Folder(path, meta["fingerprint"], meta[META_VERSION], meta["scenario"],
                      store_shards(con), frozenset(done_keys(con)))
    finally:
        con.close()


def _study(folder: Folder) -> Scenario:
    """The study file a folder's store records, parsed."""
    return scenario_from_dict(json.loads(folder.scenario), source=f"{folder.path}'s study")


class Share(NamedTuple):
    """A folder's part of the study: the positions of its recorded shards (None when not
    recorded) and of the samples it holds."""

    folder: Folder
    expected: int | None        # samples of its recorded shards
    held: frozenset             # positions of the samples it holds


class Coverage(NamedTuple):
    """How far the folders of one study (one fingerprint) have got together."""

    scenario: Scenario
    total: int                  # the study's samples
    shares: tuple               # one Share per folder, in the order given
    split: int | None           # n, when every recorded shard is one of n
    missing_shards: tuple       # i of the shards i/split no folder has
    missing: int                # samples of the study no folder holds
    first_missing: tuple        # the coordinates of the first few of them
    problem: str | None         # why the folders are not one split of the study

    @property
    def held(self) -> int:
        return self.total - self.missing

    @property
    def complete(self) -> bool:
        """One split (or the whole study) holding every sample."""
        return self.problem is None and not self.missing and not self.missing_shards

    def unfinished(self) -> list:
        """The shares that hold fewer samples than their recorded shards have."""
        return [s for s in self.shares if s.expected is not None
                and len(s.held) < s.expected]

    def present(self) -> list[str]:
        """The labels of the shards given ('i/n', 'all', 'unrecorded' for a store of an
        older jaxsync), each once, in the order given."""
        out = []
        for s in self.shares:
            shards = s.folder.shards
            out += ["unrecorded"] if shards is None else [shard_label(x) for x in shards]
        return list(dict.fromkeys(out))


def _positions(space: KeySpace, shards: tuple) -> range | set:
    if None in shards:
        return range(space.total)
    if len(shards) == 1:
        i, n = shards[0]
        return range(i, space.total, n)
    return set().union(*(range(i, space.total, n) for i, n in shards))


def _problem(shares: list[Share]) -> str | None:
    """Why the folders are not one split of the study, else None: a folder given twice, a
    whole study beside other folders, shards of two splits, one shard in two folders,
    a sample in two folders, a sample the study does not have."""
    seen: dict = {}
    for s in shares:
        p = s.folder.path.resolve()
        if p in seen:
            return f"{s.folder.path} is given twice; give each folder once"
        seen[p] = s.folder.path
    whole = [s.folder.path for s in shares if s.folder.shards and None in s.folder.shards]
    if whole and len(shares) > 1:
        other = next(s.folder.path for s in shares if s.folder.path != whole[0])
        return (f"{whole[0]} holds the whole study, so {other} beside it gives its samples "
                f"twice; give the shards of one split, or {whole[0]} alone")
    owner: dict = {}
    splits: dict = {}
    for s in shares:
        for sh in (x for x in s.folder.shards or () if x is not None):
            splits.setdefault(sh[1], (s.folder.path, sh))
            if sh in owner:
                return (f"shard {shard_label(sh)} is in both {owner[sh]} and {s.folder.path}; "
                        f"give each shard once")
            owner[sh] = s.folder.path
    if len(splits) > 1:
        (pa, a), (pb, b) = list(splits.values())[:2]
        return (f"{pa} is shard {shard_label(a)} and {pb} shard {shard_label(b)}: shards of "
                f"two different splits; give the shards of one split (all i/{a[1]}, or all "
                f"i/{b[1]})")
    held: dict = {}
    for s in shares:
        for q in s.held:
            if q in held:
                return (f"{held[q]} and {s.folder.path} hold the same samples (the same "
                        f"shard, or overlapping ones); give each shard once")
            held[q] = s.folder.path
    return None


def assess(folders: list[Folder]) -> Coverage:
    """The coverage of the study by ``folders`` (all of one fingerprint)."""
    scenario = _study(folders[0])
    space = key_space(scenario.study)
    total = space.total
    shares = []
    stray = None
    for f in folders:
        held = {space.position(k) for k in f.keys}
        if None in held:
            stray = stray or (f"{f.path} holds samples the study does not have (edited "
                              f"outside jaxsync?); rerun that shard into a new folder")
            held.discard(None)
        exp = None if f.shards is None else len(_positions(space, f.shards))
        shares.append(Share(f, exp, frozenset(held)))
    problem = stray or _problem(shares)
    union = frozenset().union(*(s.held for s in shares))
    first = []
    for q in range(total):
        if len(first) >= _NAMED:
            break
        if q not in union:
            first.append(space.key_at(q))
    recorded = {sh for s in shares for sh in (s.folder.shards or ()) if sh is not None}
    splits = {sh[1] for sh in recorded}
    split = splits.pop() if len(splits) == 1 else None
    missing_shards = ()
    if split is not None and not any(s.folder.shards and None in s.folder.shards
                                     for s in shares):
        residues = {q % split for q in union}
        missing_shards = tuple(i for i in range(split) if (i, split) not in recorded
                               and i not in residues and i < total)
    return Coverage(scenario, total, tuple(shares), split, missing_shards,
                    total - len(union), tuple(first), problem)


def _few(items: list[str]) -> str:
    named = ", ".join(items[:_NAMED])
    return named + (f" and {len(items) - _NAMED} more" if len(items) > _NAMED else "")


def _key_text(k) -> str:
    extra = (f", {k.variation}" if k.variation != "constant" else "") + (
        f", switch period {k.switch_period:g}" if k.switch_period else "")
    return f"{k.family} N = {k.N} delay scale {k.delay_scale:g}{extra} sample {k.sample}"


def describe_gaps(cov: Coverage) -> str:
    """What the folders lack, in one line: the missing shards, the unfinished folders, or
    (stores that record no shards) the first missing samples."""
    parts = []
    if cov.missing_shards:
        n = len(cov.missing_shards)
        parts.append(f"shard{'s' if n > 1 else ''} "
                     f"{_few([f'{i}/{cov.split}' for i in cov.missing_shards])} "
                     f"{'are' if n > 1 else 'is'} missing")
    parts += [f"{s.folder.path} ({s.folder.label()}) holds {len(s.held)} of its "
              f"{s.expected} samples" for s in cov.unfinished()]
    if not parts and cov.missing:
        more = cov.missing - len(cov.first_missing)
        parts.append("missing " + ", ".join(_key_text(k) for k in cov.first_missing)
                     + (f" and {more} more" if more else ""))
    return (f"the folders hold {cov.held} of the study's {cov.total} samples: "
            + "; ".join(parts))


def _groups(folders: list[Folder]) -> list[list[Folder]]:
    by: dict = {}
    for f in folders:
        by.setdefault(f.fingerprint, []).append(f)
    return list(by.values())


def status_lines(dirs: list[str | Path]) -> list[str]:
    """``jaxsync status``: for the folders of each study among ``dirs`` (grouped by
    fingerprint), one line per folder (its shards, samples held of those expected) and
    lines for the missing shards, what keeps them from being one split, and whether they
    are complete."""
    folders = [read_folder(d) for d in dirs]
    lines = []
    for group in _groups(folders):
        cov = assess(group)
        lines.append(f"study {cov.scenario.name} (fingerprint {group[0].fingerprint}, "
                     f"jaxsync {group[0].version}): {cov.total} samples")
        for s in cov.shares:
            of = "" if s.expected is None else f" of {s.expected}"
            state = ("" if s.expected is None else
                     ", finished" if len(s.held) >= s.expected else ", unfinished")
            lines.append(f"  {s.folder.path}: {s.folder.label()}, {len(s.held)}{of} "
                         f"samples{state}")
        if cov.missing_shards:
            lines.append("  missing shards: " + ", ".join(f"{i}/{cov.split}"
                                                          for i in cov.missing_shards))
        if cov.problem is not None:
            lines.append(f"  not one split: {cov.problem}")
        if cov.complete:
            join = ("" if len(group) == 1 else
                    "; 'jaxsync merge OUT " + " ".join(str(f.path) for f in group)
                    + "' joins them")
            lines.append(f"  complete: {cov.held} of {cov.total} samples{join}")
        elif cov.missing or cov.missing_shards:
            lines.append(f"  incomplete: {cov.held} of {cov.total} samples "
                         f"({cov.missing} missing)")
        else:
            lines.append(f"  every sample held ({cov.total}), but not as one split: merge "
                         f"refuses these folders together")
    return lines
