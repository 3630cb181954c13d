"""The sample keys of a study (or of one shard of it) as arithmetic, not as a list.

A study's keys are the product of its axes, family x N x delay scale x delay variation x
switch period x sample index, in that order with the index last (the order of
:func:`jaxsync.study.sampling.all_keys`); the key at position ``q`` is ``q`` written in
that mixed radix. Shard ``(i, n)`` is positions ``i, i + n, ...`` (a ``range``), so a
study of a trillion samples, or one of its shards, is a few integers: its length, its
keys, the groups the runner simulates and the check whether a stored row belongs to it
cost nothing of the size of ``samples``.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence

from ..models import StudySpec
from .sampling import SampleKey, variation_label
from .store import key_tuple

__all__ = ["KeySpace", "key_space"]


class KeySpace(Sequence):
    """The keys of ``st`` at ``positions`` (a ``range`` of positions in the study's key
    order); a read-only sequence of :class:`~jaxsync.study.sampling.SampleKey`."""

    def __init__(self, st: StudySpec, positions: range | None = None):
        self.axes = (tuple(st.families), tuple(int(N) for N in st.sizes),
                     tuple(float(s) for s in st.delay_scale),
                     tuple(variation_label(v) for v in st.delay_variation),
                     tuple(float(p) for p in st.switch_period), int(st.samples))
        self.st = st
        total = 1
        for a in self.axes[:-1]:
            total *= len(a)
        self.total = total * self.axes[-1]
        self.positions = range(self.total) if positions is None else positions

    def __len__(self) -> int:
        return len(self.positions)

    def __getitem__(self, i):
        if isinstance(i, slice):
            return KeySpace(self.st, self.positions[i])
        return self.key_at(self.positions[i])

    def key_at(self, q: int) -> SampleKey:
        """The key at position ``q`` of the whole study."""
        fams, sizes, scales, vs, sws, n = self.axes
        q, k = divmod(q, n)
        q, w = divmod(q, len(sws))
        q, v = divmod(q, len(vs))
        q, s = divmod(q, len(scales))
        f, N = divmod(q, len(sizes))
        return SampleKey(fams[f], sizes[N], scales[s], k, vs[v], sws[w])

    def position(self, coords: tuple) -> int | None:
        """The position of a key given as the store's coordinates ``(family, N, scale,
        variation, switch period, index)`` in the whole study, or None if it has none."""
        fams, sizes, scales, vs, sws, n = self.axes
        f, N, s, v, sw, k = coords
        try:
            idx = (fams.index(f), sizes.index(int(N)), scales.index(float(s)), vs.index(v),
                   sws.index(float(sw)))
        except ValueError:
            return None
        if not 0 <= int(k) < n:
            return None
        q = 0
        for i, a in zip(idx, self.axes[:-1]):
            q = q * len(a) + i
        return q * n + int(k)

    def __contains__(self, key) -> bool:
        coords = key if isinstance(key, tuple) else (
            key.family, key.N, key.delay_scale, key.variation, key.switch_period, key.sample)
        q = self.position(coords)
        return q is not None and q in self.positions

    def __iter__(self) -> Iterator[SampleKey]:
        return (self.key_at(q) for q in self.positions)

    def _block(self, f: int, N: int, s: int, v: int, w: int) -> range:
        """The positions of this space in the block of one (family, N, scale, variation,
        switch period): indices 0..samples-1 of the study, those of ``positions``."""
        fams, sizes, scales, vs, sws, n = self.axes
        start = ((((f * len(sizes) + N) * len(scales) + s) * len(vs) + v) * len(sws) + w) * n
        p = self.positions
        if not len(p):
            return range(0)
        step = p.step
        lo = max(0, -(-(start - p.start) // step))
        hi = max(lo, min(len(p), -(-(start + n - p.start) // step)))
        return p[lo:hi]

    def groups(self, done: set = frozenset()) -> Iterator[list[SampleKey]]:
        """The keys of each (N, variation, switch period), those whose coordinates are not
        in ``done``, one list per group in the order of the group's first key; groups with
        nothing to do are left out. One group's list is made at a time."""
        fams, sizes, scales, vs, sws, n = self.axes
        combos = []
        for N in range(len(sizes)):
            for v in range(len(vs)):
                for w in range(len(sws)):
                    blocks = [self._block(f, N, s, v, w) for f in range(len(fams))
                              for s in range(len(scales))]
                    firsts = [b[0] for b in blocks if len(b)]
                    if firsts:
                        combos.append((min(firsts), blocks))
        for _, blocks in sorted(combos, key=lambda c: c[0]):
            keys = [key for b in blocks for key in map(self.key_at, b)
                    if not done or key_tuple(key) not in done]
            if keys:
                yield keys


def key_space(st: StudySpec, shard: tuple[int, int] | None = None) -> KeySpace:
    """The keys of the study ``st``, or of its shard ``(i, n)`` (positions i, i + n, ...,
    the partition of :func:`jaxsync.study.sampling.shard_keys`)."""
    space = KeySpace(st)
    if shard is None:
        return space
    i, n = shard
    return KeySpace(st, range(i, space.total, n))
