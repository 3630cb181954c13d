"""jaxsync: scale-free output synchronization of heterogeneous linear agents with unknown,
non-uniform input delays (Nojavanzadeh, Liu, Saberi, Stoorvogel).

The public API, re-exported once here:

* models:  :func:`load_scenario`, :func:`scenario_from_dict`, :func:`as_system`,
  :class:`LinearSystem`, :class:`Target`, :class:`Scenario`
* design:  :func:`analyse` (structure of one agent), :func:`design_precompensator`,
  :func:`design` (a whole scenario: precompensators, protocol, certificate)
* simulate: :func:`simulate` (one scenario, JAX; imported on first use),
  :func:`save_simulation` (its files)
* graphs:  :func:`generate` (families in :data:`FAMILIES`), :func:`as_edges`,
  :func:`has_spanning_tree`, :func:`check_spanning_tree`
* study:   :func:`run_study`, :func:`export_csv`
* tune:    :func:`run_tuning` (optax over log eps, log rho, inside the certified set)
"""

from .errors import DesignError, JaxsyncError, NumericalWarning, ScenarioError, StructureError
from .models import (LinearSystem, Scenario, Target, as_system, load_scenario, make_system,
                     make_target, scenario_from_dict)
# the design modules import scipy.linalg and slycot only where they compute; bound here
# eagerly so that ``jaxsync.design`` stays the function, never the subpackage
from .design.structure import Structure, analyse, check_target
from .design.precompensator import CompensatedAgent, Precompensator, design_precompensator
from .design.scenario_design import Design, design

__all__ = [
    "JaxsyncError", "ScenarioError", "StructureError", "DesignError", "NumericalWarning",
    "LinearSystem", "Target", "Scenario", "as_system", "make_system", "make_target",
    "load_scenario", "scenario_from_dict",
    "Structure", "analyse", "check_target",
    "CompensatedAgent", "Precompensator", "design_precompensator",
    "Design", "design", "simulate", "save_simulation",
    "FAMILIES", "generate", "as_edges", "has_spanning_tree", "check_spanning_tree",
    "run_study", "export_csv", "run_tuning",
]

from .version import __version__ as __version__

_GRAPHS = ("FAMILIES", "generate", "as_edges", "has_spanning_tree", "check_spanning_tree")


def __getattr__(name):
    # the JAX side and the graphs (scipy.sparse) are imported on first use, so the design
    # commands start fast
    if name in _GRAPHS:
        from . import graphs
        return getattr(graphs, name)
    if name in ("simulate", "SimulationResult"):
        from .sim import api
        return getattr(api, name)
    if name == "run_study":
        from .study.runner import run_study
        return run_study
    if name == "export_csv":
        from .io.export import export_csv
        return export_csv
    if name == "save_simulation":
        from .io.results import save_simulation
        return save_simulation
    if name == "run_tuning":
        from . import tune
        return tune.run_tuning
    raise AttributeError(f"module 'jaxsync' has no attribute {name!r}")
