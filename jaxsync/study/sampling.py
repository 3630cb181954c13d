"""The study sampler: sample keys, their seeds, and the network each key draws.

A sample is a pure function of its key and the study seed; the draw itself (keys,
seeds, :class:`DrawnNetwork`) is :mod:`jaxsync.models.draw`, which a scenario's drawn
``[network]`` shares, so a scenario with ``family = ...`` gets exactly the network the
study with the same values draws for that key. This module adds the study's key lists
and its shards.
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import JaxsyncError
from ..models import Scenario, StudySpec
from ..models.draw import DrawnNetwork, SampleKey, draw_sample, sample_seed, variation_label

__all__ = ["DrawnNetwork", "SampleKey", "all_keys", "check_shard", "draw_network", "keys_from",
           "parse_shard", "round_up", "sample_seed", "shard_keys", "variation_label"]


def keys_from(st: StudySpec, start: int, count: int) -> list[SampleKey]:
    """Keys with sample indices start..start+count-1 for every (family, N, scale,
    variation, switch period), in that order, the index last."""
    return [SampleKey(f, N, float(s), k, variation_label(v), float(sw))
            for f in st.families for N in st.sizes for s in st.delay_scale
            for v in st.delay_variation for sw in st.switch_period
            for k in range(start, start + count)]


def all_keys(st: StudySpec) -> list[SampleKey]:
    """Every key of the study (indices 0..samples-1)."""
    return keys_from(st, 0, st.samples)


def draw_network(scenario: Scenario, key: SampleKey, seed: int) -> DrawnNetwork:
    """The network of one sample of ``scenario``'s study, from ``seed``
    (:func:`jaxsync.models.draw.draw_sample`)."""
    return draw_sample(scenario.study, scenario.tau_bar, scenario.discrete, key, seed)


def round_up(v: int, q: int) -> int:
    """The smallest multiple of q at or above v (padded batch dimensions)."""
    return int(math.ceil(v / q) * q)


def parse_shard(text: str) -> tuple[int, int]:
    """'i/n' -> (i, n) with 0 <= i < n, or a one-line error."""
    try:
        i_s, n_s = str(text).split("/")
        i, n = int(i_s), int(n_s)
    except ValueError:
        raise JaxsyncError(f"--shard {text!r} is not of the form i/n (two integers, e.g. 0/4 "
                           f"for the first of four shards)") from None
    if n < 1 or not 0 <= i < n:
        raise JaxsyncError(f"--shard {text}: need 0 <= i < n (shards are numbered 0 to "
                           f"n - 1), e.g. --shard 0/{max(n, 1)}")
    return i, n


def check_shard(shard) -> tuple[int, int] | None:
    """``run_study``'s ``shard``: None, or a pair (i, n) of whole numbers with 0 <= i < n
    (returned as a tuple of ints); else a one-line error."""
    if shard is None:
        return None
    try:
        i, n = shard
        ok = all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) for v in (i, n))
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise JaxsyncError(f"shard {shard!r} is not a pair (i, n) of whole numbers; give "
                           f"e.g. shard=(0, 4) for the first of four shards, or None")
    if n < 1 or not 0 <= i < n:
        raise JaxsyncError(f"shard {(int(i), int(n))}: need 0 <= i < n (shards are numbered "
                           f"0 to n - 1), e.g. shard=(0, {max(int(n), 1)})")
    return int(i), int(n)


def shard_keys(keys: list, shard: tuple[int, int] | None) -> list:
    """The keys of shard (i, n): positions i, i + n, ... of ``keys`` (all when None)."""
    if shard is None:
        return list(keys)
    i, n = shard
    return list(keys[i::n])
