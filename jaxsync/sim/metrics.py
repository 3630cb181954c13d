"""Metrics computed inside the scan (docs/math.md section 7; in the files: docs/formats.md).

* sync error ``e(t) = max_{i,j} |y_i - y_j|_inf`` over the sample's real (unpadded) agents;
* ``t_sync``: the first step time from which e stays below ``tol * e(0)``, e checked after
  every step (scan.tracked; NaN if never, 0 if e(0) = 0 or e(0) < tol e(0));
* ``diverged``: a non-finite value or a state beyond ``growth`` times its initial size.
"""

from __future__ import annotations

import jax.numpy as jnp
import jax


def sync_error(y, valid):
    """max over output components of (max_i y_i - min_i y_i) over valid agents."""
    big = jnp.asarray(jnp.inf, y.dtype)
    hi = jnp.max(jnp.where(valid[:, None], y, -big), axis=0)
    lo = jnp.min(jnp.where(valid[:, None], y, big), axis=0)
    return jnp.max(hi - lo)


def state_size(state):
    """Largest absolute entry of a state pytree."""
    return jnp.max(jnp.stack([jnp.max(jnp.abs(leaf)) if leaf.size
                              else jnp.zeros((), leaf.dtype)
                              for leaf in jax.tree_util.tree_leaves(state)]))
