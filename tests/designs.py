"""One design per design problem and test process, for the tests that only need a design
to simulate with (not those about the design itself).

A scenario's design depends only on what ``jaxsync.design.cache.design_key`` hashes (time,
tau_bar, target, agent types, [design] overrides, the design code; test_design_cache.py
checks it), so scenarios with the same key share one design here, as they would share one
file of the design cache. The paper's Case 2 design, for one, is needed by test_sim,
test_kernel, test_variation_sim and the sharded-run subprocesses: about 3 s each time.
Warnings of the design are raised again on every call, as on a design cache hit.
"""

import pickle
import warnings

from jaxsync.design.cache import design_key
from jaxsync.design.scenario_design import design

_DESIGNS: dict = {}


def shared_design(scenario):
    """``design(scenario)``, computed once per design key in this process."""
    key = design_key(scenario)
    if key not in _DESIGNS:
        with warnings.catch_warnings(record=True) as rec:
            warnings.simplefilter("always")
            d = design(scenario)
        _DESIGNS[key] = (d, [(w.category, str(w.message)) for w in rec])
    d, caught = _DESIGNS[key]
    for category, message in caught:
        warnings.warn(message, category, stacklevel=2)
    return d


def shared_design_file(scenario, folder):
    """:func:`shared_design` pickled into ``folder`` (for a test's subprocess); the path."""
    path = folder / f"design_{design_key(scenario)}.pkl"
    path.write_bytes(pickle.dumps(shared_design(scenario), protocol=pickle.HIGHEST_PROTOCOL))
    return path
