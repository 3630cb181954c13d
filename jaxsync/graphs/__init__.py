"""Communication graphs: the graph families, user graphs as edge arrays, and the one
structural check the theory needs (docs/math.md section 1).

A graph on agents ``0..N-1`` is an edge array of shape ``(E, 3)``, float, with rows
``[j, i, a_ij]``: agent ``i`` receives from agent ``j`` (information flows ``j -> i``),
``a_ij > 0``, no self loops, no repeated ``(j, i)`` pair. The design is scale-free: the
only promise about the graph is that it contains a *directed spanning tree* (some root
reaches every agent along edges ``j -> i``).

* :mod:`.families`: :func:`generate` builds a graph of one of :data:`FAMILIES`, always
  with a directed spanning tree; :func:`register_family` adds a family (one generator
  ``(N, rng, **params) -> (senders, receivers)`` and its registration), which the study's
  validation, its sampler and the command line then find by name.
* :mod:`.edges`: :func:`as_edges` normalises a user graph (an edge list or array, or a
  networkx-like digraph).
* :mod:`.reach`: :func:`has_spanning_tree`, :func:`unreached`, :func:`check_spanning_tree`
  test the spanning-tree condition in O(N + E).
"""

from __future__ import annotations

from .edges import as_edges
from .families import (FAMILIES, Family, family_hint, generate, register_family,
                       unregister_family)
from .reach import check_spanning_tree, has_spanning_tree, unreached

__all__ = ["FAMILIES", "Family", "generate", "register_family", "unregister_family",
           "family_hint", "has_spanning_tree", "unreached", "check_spanning_tree", "as_edges"]
