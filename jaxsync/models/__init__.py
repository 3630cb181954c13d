"""Agent and target models, delay laws, scenario and study files: what a scenario is.

* :mod:`.time`: the time domain :class:`Time`.
* :mod:`.systems`: agent and target models (:class:`LinearSystem`, :class:`Target`) and
  their normalisation from arrays, dicts or python-control objects.
* :mod:`.delays`: the delay laws (:class:`Constant`, :class:`Sinusoid`,
  :class:`Piecewise`, the base :class:`DelayLaw` and :func:`register_law`).
* :mod:`.network`: the scenario's parts (:class:`Network`, :class:`GraphSchedule`,
  :class:`Simulation`, :class:`StudySpec`, :class:`Scenario`).
* :mod:`.files`: scenario files (:func:`load_scenario`, :func:`scenario_from_dict`).
* :mod:`.checks`: what each command needs of a scenario (:func:`check_network`, ...).
* :mod:`.values`: the value checks every refusal goes through (:func:`whole_steps`).

Nothing here imports JAX or SciPy: the command line refuses bad input before either loads.
"""

from __future__ import annotations

from .checks import check_network, check_scenario, check_simulable, check_study
from .delays import (CONSTANT, Constant, DelayLaw, DelayVariation, LawError, Piecewise,
                     Sinusoid, delay_range, law_class, law_kinds, max_delay, register_law,
                     tau_at, unregister_law)
from .files import load_scenario, scenario_from_dict
from .network import DesignOverrides, GraphSchedule, Network, Scenario, Simulation, StudySpec
from .systems import MAX_ENTRY, LinearSystem, Target, as_system, as_target, make_system, \
    make_target
from .time import Time, check_time
from .values import whole_steps

__all__ = [
    "CONSTANT", "MAX_ENTRY", "Constant", "DelayLaw", "DelayVariation", "DesignOverrides",
    "GraphSchedule", "LawError", "LinearSystem", "Network", "Piecewise", "Scenario",
    "Simulation", "Sinusoid", "StudySpec", "Target", "Time", "as_system", "as_target",
    "check_network", "check_scenario", "check_simulable", "check_study", "check_time",
    "delay_range", "law_class", "law_kinds", "load_scenario", "make_system", "make_target",
    "max_delay", "register_law", "scenario_from_dict", "tau_at", "unregister_law",
    "whole_steps",
]
