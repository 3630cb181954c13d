"""The tuner's loop, the comparison grid and ``jaxsync tune``'s entry point.

:func:`tune` runs ``optax.chain(opt, project_certified(...))`` over theta = (log rho,
log eps) on the training loss (:mod:`jaxsync.tune.loss`), every iterate certified
(:mod:`jaxsync.tune.project`); :func:`grid_search` simulates the certified points of a
coarse (rho, log eps) grid on the validation samples; :func:`run_tuning` compares the
tuned point with the automatic design, the paper's rule and the grid's best and writes
tuning.json (docs/formats.md) and the figures.
"""

from __future__ import annotations

import math
import time as _time
from dataclasses import asdict
from typing import NamedTuple

import numpy as np

from ..design.certificate import omega_max
from ..design.certified_set import eps_max, project
from ..errors import DesignError, ScenarioError
from ..io.outfiles import check_out_dir
from ..io.results import write_tuning
from ..models import Scenario, check_scenario, check_simulable
from ..progress import Progress, as_progress
from .loss import Evaluation, evaluate, gradient_backend, start_kernel_build, value_and_grad
from .problem import TuneOptions, TuningProblem, build_problem
from .project import project_certified

__all__ = ["Grid", "TuneStep", "boundary", "default_grid", "grid_search", "json_safe",
           "optimizer", "run_tuning", "tune"]


class TuneStep(NamedTuple):
    """One iterate of :func:`tune`: (rho, eps), its training loss and gradient in (log rho,
    log eps), its exact delay margin (None if infinite), whether it is certified, and
    whether the projection moved it."""

    step: int
    rho: float
    eps: float
    loss: float
    grad: tuple
    delay_margin: float | int | None
    certified: bool
    projected: bool

    def to_json(self) -> dict:
        """tuning.json's history entry (docs/formats.md)."""
        d = self._asdict()
        d["grad"] = list(self.grad)
        return d


class Grid(NamedTuple):
    """The comparison grid (:func:`grid_search`): validation t_sync median and loss per
    (rho, eps) (None where not certified, hence not simulated), the certified mask, and
    the best point (rho, eps)."""

    rho: list
    eps: list
    t_sync_median: list
    loss: list
    certified: list
    best: tuple

    def to_json(self) -> dict:
        """tuning.json's ``grid`` (without the best point, which ``grid_best`` reports)."""
        d = self._asdict()
        del d["best"]
        return d


def optimizer(opts: TuneOptions):
    """The optax transformation of the options: ``opts.optimizer`` itself when it is an
    ``optax.GradientTransformation``, else ``optax.<name>(opts.learning_rate)``."""
    import optax

    o = opts.optimizer
    if isinstance(o, optax.GradientTransformation):
        return o
    f = getattr(optax, o, None) if isinstance(o, str) else None
    if f is None or not callable(f):
        raise ScenarioError(f"optimizer {o!r} is neither an optax.GradientTransformation nor "
                            f"the name of an optax optimiser (e.g. 'adam', 'sgd')")
    return f(opts.learning_rate)


def _start(prob: TuningProblem):
    s = prob.options.start
    if s == "auto":
        return prob.auto()
    if s == "paper_rule":
        return prob.paper_rule()
    rho, eps = s
    return float(rho), float(eps)


def tune(prob: TuningProblem, progress=False) -> list[TuneStep]:
    """The optax loop over theta = (log rho, log eps), the optimiser chained with the
    projection into the certified set (:func:`~jaxsync.tune.project.project_certified`).
    Returns the history: per iterate k = 0..steps a :class:`TuneStep`.  The iterate after
    the last update is evaluated too (no update).  ``progress``: see
    :func:`jaxsync.progress.as_progress`."""
    import optax

    bar = as_progress(progress)
    opts = prob.options
    start_kernel_build(prob)        # the gradients' kernel builds while the start is found
    rho0, eps0 = _start(prob)
    theta = np.array([math.log(rho0), math.log(eps0)])
    theta, projected = project(prob.A, prob.B, prob.time, prob.tau_bar, theta, theta,
                               opts.rho_box, opts.eps_box, opts.eps_rtol)
    if not prob.certified(*np.exp(theta)):
        raise DesignError(f"tuning: no certified eps for the start rho = {rho0:.4g} in the "
                          f"eps box {opts.eps_box}; start elsewhere")
    tx = optax.chain(optimizer(opts),
                     project_certified(prob.A, prob.B, prob.time, prob.tau_bar, opts.rho_box,
                                       opts.eps_box, opts.eps_rtol))
    state = tx.init(theta)
    hist = []
    t0 = t_last = _time.perf_counter()
    backend = gradient_backend(prob)
    step_s = prob._cache.step_s = []
    for k in range(opts.steps + 1):
        v, g = value_and_grad(prob, theta, backend)
        rho, eps = math.exp(theta[0]), math.exp(theta[1])
        m = prob.margin(rho, eps)
        ok = prob.certified(rho, eps)
        hist.append(TuneStep(step=k, rho=rho, eps=eps, loss=v, grad=tuple(g.tolist()),
                             delay_margin=m if math.isfinite(m) else None,
                             certified=ok, projected=bool(projected)))
        now = _time.perf_counter()
        bar(f"tune: step {k}/{opts.steps}: loss {v:.6g}, |grad| {float(np.hypot(*g)):.3g}, "
            f"rho {rho:.4g}, eps {eps:.4g}, margin {m:.4g} "
            f"({'certified' if ok else 'NOT certified'} > {prob.tau_bar:g}), "
            f"{now - t_last:.2f} s/step ({backend} gradient), {now - t0:.0f} s",
            force=True)
        step_s.append(now - t_last)
        t_last = now
        if k == opts.steps:
            break
        if not np.all(np.isfinite(g)):
            raise DesignError(f"tuning: non-finite gradient at rho = {rho:.4g}, "
                              f"eps = {eps:.4g}")
        _, state = tx.update(g, state, theta)
        theta, projected = state[-1]       # the projection's own point (project.py)
    bar.close()
    prob._cache.tune_s = _time.perf_counter() - t0
    return hist


def _ts_key(ev: Evaluation):
    m = ev.t_sync_median
    return (math.inf if m is None else m, ev.loss)


def default_grid(prob: TuningProblem):
    """The coarse comparison grid: the options' grid_rho / grid_eps, else 7 log-spaced rho
    from min(rho_auto, rho_paper) / 1.25 to 15 max(rho_auto, rho_paper) (within the box)
    and 9 log-spaced eps over four decades ending 1.5 times above the largest eps_max on
    that rho grid (so the top rows show the certified boundary)."""
    if prob._cache.grid is not None:
        return prob._cache.grid
    opts = prob.options
    if opts.grid_rho is not None:
        R = [float(v) for v in opts.grid_rho]
    else:
        ra = prob.auto()[0]
        rp = prob.paper_rule()[0]
        lo = max(min(ra, rp) / 1.25, opts.rho_box[0])
        hi = min(max(ra, rp) * 15.0, opts.rho_box[1])
        R = [float(v) for v in np.geomspace(lo, hi, 7)]
    if opts.grid_eps is not None:
        E = [float(v) for v in opts.grid_eps]
    else:
        em = [eps_max(prob.A, prob.B, r, prob.time, prob.tau_bar, upper=opts.eps_box[1],
                      lower=opts.eps_box[0], rtol=1e-3) for r in R]
        em = [v for v in em if v is not None]
        top = min(1.5 * max(em), opts.eps_box[1]) if em else opts.eps_box[1]
        E = [float(v) for v in np.geomspace(max(top * 1e-4, opts.eps_box[0]), top, 9)]
    prob._cache.grid = (R, E)
    return R, E


def grid_search(prob: TuningProblem, progress=False) -> Grid:
    """Validation t_sync median over the (rho, log eps) grid of the options, certified
    points only (the others are not simulated: None)."""
    bar = as_progress(progress)
    R, E = default_grid(prob)
    tsm = [[None] * len(E) for _ in R]
    loss = [[None] * len(E) for _ in R]
    cert = [[False] * len(E) for _ in R]
    best = None
    n = 0
    for i, rho in enumerate(R):
        for j, eps in enumerate(E):
            if not prob.certified(rho, eps):
                continue
            ev = evaluate(prob, rho, eps, full=False)
            n += 1
            cert[i][j] = True
            tsm[i][j], loss[i][j] = ev.t_sync_median, ev.loss
            if best is None or _ts_key(ev) < _ts_key(best):
                best = ev
            bar(f"tune: grid {i * len(E) + j + 1}/{len(R) * len(E)} "
                f"({n} certified simulated)")
    bar.close()
    if best is None:
        raise DesignError("no point of the tuning grid is certified; widen grid_rho/grid_eps")
    return Grid(rho=R, eps=E, t_sync_median=tsm, loss=loss, certified=cert,
                best=(best.rho, best.eps))


def boundary(prob: TuningProblem, n: int = 40):
    """(rho, eps_max(rho)) on a log rho grid spanning the tuning grid (for the plot)."""
    opts = prob.options
    R, E = default_grid(prob)
    rhos = np.geomspace(min(R) / 1.5, max(R) * 1.5, n)
    em = [eps_max(prob.A, prob.B, float(r), prob.time, prob.tau_bar,
                  upper=max(opts.eps_box[1], max(E) * 3),
                  lower=min(opts.eps_box[0], min(E) / 3), rtol=1e-4)
          for r in rhos]
    return rhos, np.array([np.nan if v is None else v for v in em])


def run_tuning(scenario: Scenario, out, progress=True,
               options: TuneOptions | None = None) -> dict:
    """``jaxsync tune FILE --out DIR``: tune (rho, eps) on the study's training samples,
    compare on validation samples, write ``DIR/tuning.json`` and plots; return the dict.

    tuning.json (docs/formats.md): ``initial`` (automatic design), ``final`` (tuned: the
    iterate with the lowest training loss), ``paper_rule`` (rho = 1.05 / (2 cos(tau_bar
    omega_max)), largest certified eps), ``grid_best`` (the best certified point of the
    coarse (rho, log eps) grid by validation t_sync median), each with ``rho``, ``eps``,
    ``t_sync_median``, ``loss``, ``delay_margin``, ``certified`` (and ``decay_rate``,
    ``converged_fraction``, per-sample ``t_sync``), all on the same validation samples;
    ``history`` (per iterate: rho, eps, loss, grad, delay_margin, certified, projected);
    ``grid``; ``settings``; ``timing``.
    """
    t_start = _time.perf_counter()
    check_scenario(scenario, "run_tuning")
    check_simulable(scenario, "run_tuning")
    out = check_out_dir(out, files=("tuning.json",))
    opts = options or TuneOptions()
    bar: Progress = as_progress(progress)
    prob = build_problem(scenario, opts)
    start_kernel_build(prob)
    t_build = _time.perf_counter() - t_start
    hist = tune(prob, progress=bar)
    best_k = min(range(len(hist)), key=lambda k: hist[k].loss)
    rho_a, eps_a = prob.auto()
    rho_p, eps_p = prob.paper_rule()
    t0 = _time.perf_counter()
    grid = grid_search(prob, progress=bar)
    t_grid = _time.perf_counter() - t0
    evs = {"initial": evaluate(prob, rho_a, eps_a),
           "final": evaluate(prob, hist[best_k].rho, hist[best_k].eps)._replace(step=best_k),
           "paper_rule": evaluate(prob, rho_p, eps_p),
           "grid_best": evaluate(prob, *grid.best)}
    result = {k: v.to_json() for k, v in evs.items()}
    result.update({
        "history": [h.to_json() for h in hist],
        "grid": grid.to_json(),
        "time": scenario.time, "tau_bar": scenario.tau_bar,
        "omega_max": float(omega_max(prob.A, prob.time)),
        "validation": {"samples": prob.val.S,
                       "sample_indices": [prob.n_train, prob.n_train + prob.n_val]},
        "training": {"samples": prob.train.S, "T_loss": prob.T_loss},
        "settings": _settings(opts, scenario),
        "timing": {"build_s": t_build, "tune_s": prob._cache.tune_s,
                   "grid_s": t_grid, "total_s": _time.perf_counter() - t_start,
                   "step_s": prob._cache.step_s, "gradient": prob._cache.backend[0],
                   "gradient_reason": prob._cache.backend[1]},
    })
    result = json_safe(result)
    if opts.plots:
        write_tuning(out, result, evs, boundary(prob))
    else:
        write_tuning(out, result)
    return result


def _settings(opts: TuneOptions, scenario: Scenario) -> dict:
    d = asdict(opts)
    if not isinstance(opts.optimizer, str):
        d["optimizer"] = repr(opts.optimizer)
    d["start"] = d["start"] if isinstance(d["start"], str) else list(d["start"])
    st = scenario.study
    d["study"] = {"families": list(st.families), "sizes": list(st.sizes),
                  "samples": st.samples, "delay_scale": list(st.delay_scale), "seed": st.seed,
                  "T": st.T, "dt": st.dt, "tol": st.tol}
    return d


def json_safe(x):
    """JSON-safe: tuples to lists, NumPy scalars to Python, non-finite floats to None."""
    if isinstance(x, dict):
        return {k: json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_safe(v) for v in x]
    if isinstance(x, (np.bool_, bool)):
        return bool(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        x = float(x)
        return x if math.isfinite(x) else None
    return x
