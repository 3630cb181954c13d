"""Gradient-based tuning of the protocol parameters (rho, eps) inside the certified region.

docs/math.md section 6: every (rho, eps) whose single-delay loop has an exact delay margin
above tau_bar synchronises every network, but how *fast* varies by a factor of three or
more across the certified region.  The tuner descends (log rho, log eps) with optax on a
Monte-Carlo loss simulated by the batched JAX simulator, every iterate projected into the
certified set:

* :mod:`.problem`: the frozen :class:`TuningProblem` (scenario, design, training and
  validation samples, :class:`TuneOptions`) and :func:`build_problem`;
* :mod:`.loss`: the loss, its forward-mode gradient, and :func:`evaluate` (an
  :class:`Evaluation` of one (rho, eps) on the validation samples);
* :mod:`.tangent`: the tangent network (the primal and both tangents as one closed loop),
  whose one forward run by the compiled kernel gives the loss and its gradient;
* :mod:`.project`: :func:`project_certified`, the projection as an optax transformation;
* :mod:`.run`: :func:`tune` (a list of :class:`TuneStep`), :func:`grid_search` and
  :func:`run_tuning` (``jaxsync tune``).

The modules load on first use of a name (this face imports nothing heavy).
"""

from __future__ import annotations

import importlib

_WHERE = {
    "TuneOptions": "problem", "TuningProblem": "problem", "build_problem": "problem",
    "Batch": "problem", "LossFunctions": "problem",
    "Evaluation": "loss", "evaluate": "loss", "loss_from_errors": "loss",
    "loss_functions": "loss", "train_loss": "loss", "value_and_grad": "loss",
    "gradient_backend": "loss", "start_kernel_build": "loss",
    "TangentBatch": "tangent", "tangent_models": "tangent",
    "tangent_value_and_grad": "tangent",
    "ProjectState": "project", "project_certified": "project",
    "Grid": "run", "TuneStep": "run", "boundary": "run", "default_grid": "run",
    "grid_search": "run", "json_safe": "run", "optimizer": "run", "run_tuning": "run",
    "tune": "run",
}

__all__ = sorted(_WHERE)


def __getattr__(name: str):
    mod = _WHERE.get(name)
    if mod is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{mod}", __name__), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_WHERE))
