"""The tuning loss, its forward-mode gradient through the batched simulator, and the
validation metrics of one (rho, eps).

Loss (``synchronisation speed``), per sample s with sync error e_s(t) (the contract's
max_{i,j} |y_i - y_j|) on the output grid t_k = k T / K, k = 1..K:

    L = mean_s (1/K) sum_k  phi( log(e_s(t_k) / e_s(0)) ),
    phi(x) = f + w log(1 + exp((x - f) / w))        (a smooth max(x, f); f = log floor)

i.e. the time average of the log of the normalised sync error, floored smoothly at
``floor`` (default 1e-6, three decades below the t_sync tolerance 1e-3) with width w = 1.
Why this loss:

* log(e/e0) is linear in time for an exponentially decaying error, so every part of the
  horizon contributes about equally: the loss stays informative over the whole horizon,
  unlike the (time-weighted) integral of the *squared* normalised error, which is
  dominated by the first transients (e^2 has fallen by 1e-6 once e has reached t_sync's
  level).  Measured on a 10 x 10 (rho, eps) grid of the paper's problem (24 samples,
  T = 80, certified points only), the Spearman rank correlation with the t_sync median
  is 0.83 for the time-weighted squared error (its minimiser does not synchronise
  within T), 0.992 for the plain log average and 0.996 with the floor 1e-6; on a finer
  7 x 7 grid around the optimum 0.973 and 0.982 (0.954 with the default T_loss = T/2,
  which still has the same minimiser).
* with decay e/e0 ~ exp(-a t) the floored loss is |log f| (t_f / (2 T) - 1) with t_f the
  time to reach the floor: an affine, smooth proxy of a *reaching time*, the quantity
  t_sync measures, while the plain log average keeps rewarding the asymptotic rate long
  after the tolerance is reached.  The floor sits well below tol so the gradient still
  sees the approach to tol.
* a diverged sample (which cannot happen inside the certified region) counts as
  log(GROWTH) at every later time, with zero gradient.

The training loss runs the batched JAX simulator (``jaxsync.sim.batch.advance``) with the
gain K(rho, eps) of :mod:`jaxsync.sim.riccati` (implicit differentiation of the Riccati
equation).  Gradients are forward mode: ``jax.jvp`` over the two directions (log rho,
log eps), vmapped so the primal runs once.  Reverse mode through thousands of RK4 steps
stores the scan's residuals (state, ring buffer, stages) for every step, so its memory
grows linearly with samples, agents and steps; with two parameters forward mode costs a
small constant times the primal and needs no trajectory memory, so it is the one that
scales to study-sized batches.  bench/tune_paper.py measures both
(studies/tune/gradient_cost.json).

That ``jax.jvp`` is the reference.  Where the compiled kernel runs the training batch's
*tangent network* (the primal and both tangents as one closed loop, :mod:`.tangent`), the
value and gradient come from one forward run of it instead, at the kernel's speed
(:func:`value_and_grad`, :func:`gradient_backend`); tests/test_tune_kernel.py checks the
two agree to 1e-9.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import numpy as np

from ..design.blas import one_blas_thread
from ..design.certificate import certify
from ..design.certified_set import gain
from .problem import Batch, LossFunctions, TuningProblem
from .tangent import errors_loss, kernel_ready, tangent_value_and_grad

__all__ = ["Evaluation", "evaluate", "gradient_backend", "loss_from_errors",
           "loss_functions", "start_kernel_build", "train_loss", "value_and_grad"]


def _phi_np(x, lf, w):
    return lf + w * np.logaddexp(0.0, (x - lf) / w)


def loss_from_errors(e, floor: float = 1e-6, width: float = 1.0) -> float:
    """NumPy value of the tuning loss from sync errors e (S, K + 1), column 0 = e(0)
    (e.g. ``run_batch(...).sync_error``): mean over samples and t_1..t_K of
    phi(log(e / e(0))), see the module docstring.  NaN (diverged) counts as log(1e8)."""
    from ..sim.batch import GROWTH
    e = np.asarray(e, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        x = np.log(e[:, 1:] / e[:, :1])
    x = np.where(np.isfinite(x), x, math.log(GROWTH))
    return float(np.mean(_phi_np(x, math.log(floor), width)))


def loss_functions(prob: TuningProblem) -> LossFunctions:
    """The problem's loss functions (built on first use, then kept in its cache)."""
    c = prob._cache
    if c.functions is None:
        c.functions = _loss_functions(
            prob.A.tobytes(), prob.A.shape, prob.B.tobytes(), prob.B.shape, prob.time,
            prob.train.layout, prob.stride, prob.n_out, prob.h, float(prob.options.floor),
            float(prob.options.floor_width), prob.train.S)
    return c.functions


@functools.lru_cache(maxsize=16)
def _loss_functions(A_bytes, A_shape, B_bytes, B_shape, time, layout, stride, n_out, h,
                    floor, width, S) -> LossFunctions:
    """(loss, jit(loss), jit(forward-mode value and gradient)) for one problem shape;
    cached so that problems with the same target, layout and horizon share compilations."""
    import jax
    import jax.numpy as jnp

    from ..sim.batch import advance
    from ..sim.riccati import gain_K

    A = np.frombuffer(A_bytes, float).reshape(A_shape)
    B = np.frombuffer(B_bytes, float).reshape(B_shape)

    def loss(theta, params, b, carry):
        """Training loss (module docstring) at theta = (log rho, log eps)."""
        K = gain_K(A, B, jnp.exp(theta[0]), jnp.exp(theta[1]), time)
        params = params._replace(K=K.astype(params.K.dtype))
        e = advance(layout, stride, n_out, h, params, b, carry).out.e
        return errors_loss(e[:S], carry.e0[:S], floor, width)

    def value_grad(theta, params, b, carry):
        # forward mode: two tangents (log rho, log eps); under vmap the primal runs once
        f = lambda th: loss(th, params, b, carry)  # noqa: E731
        basis = jnp.eye(2, dtype=theta.dtype)
        vals, tans = jax.vmap(lambda v: jax.jvp(f, (theta,), (v,)))(basis)
        return vals[0], tans

    return LossFunctions(loss, jax.jit(loss), jax.jit(value_grad))


def value_and_grad(prob: TuningProblem, theta, backend: str | None = None):
    """(training loss, d loss / d (log rho, log eps)) at theta, forward mode: one run of
    the training batch's tangent network (:mod:`jaxsync.tune.tangent`) where the compiled
    kernel runs it, else ``jax.jvp`` through the JAX step (:func:`loss_functions`).
    ``backend``: ``"kernel"`` or ``"jax"`` to choose (default :func:`gradient_backend`)."""
    import jax.numpy as jnp
    if (backend or gradient_backend(prob)) == "kernel":
        o = prob.options
        v, g, _ = tangent_value_and_grad(prob.tangent, prob.A, prob.B, prob.time, theta,
                                         prob.T_loss, prob.dt, prob.n_out, o.floor,
                                         o.floor_width, prob.scenario.study.dtype)
        return v, g
    tr = prob.train
    v, g = loss_functions(prob).value_grad(jnp.asarray(theta, jnp.float64), tr.params, tr.b,
                                           tr.carry)
    return float(v), np.asarray(g, float)


def gradient_backend(prob: TuningProblem) -> str:
    """What computes the gradients of this problem: ``"kernel"`` (the tangent network by
    the compiled kernel: kernel.supports says yes for it and it builds) or ``"jax"``
    (``jax.jvp`` through the JAX step); decided once per problem, the kernel built then
    (the problem's background build, :func:`start_kernel_build`, when one was started)."""
    c = prob._cache
    if c.backend is None:
        if prob.tangent is None:
            ok, why = False, "no tangent network"
        else:
            ok, why = c.build.result() if c.build is not None else \
                kernel_ready(prob.tangent, prob.scenario.study.dtype)
        c.backend = ("kernel" if ok else "jax", why)
    return c.backend[0]


def start_kernel_build(prob: TuningProblem) -> None:
    """Decide :func:`gradient_backend` (building the tangent network's kernel: the C++
    compiler runs in its own process) in a background thread, so that the work before the
    first gradient (the automatic design, the start's certification) overlaps it."""
    from concurrent.futures import ThreadPoolExecutor
    c = prob._cache
    if c.backend is not None or c.build is not None or prob.tangent is None:
        return
    pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="jaxsync-kernel")
    c.build = pool.submit(kernel_ready, prob.tangent, prob.scenario.study.dtype)
    pool.shutdown(wait=False)


def train_loss(prob: TuningProblem, theta) -> float:
    """The training loss at theta = (log rho, log eps)."""
    import jax.numpy as jnp
    tr = prob.train
    return float(loss_functions(prob).value(jnp.asarray(theta, jnp.float64), tr.params,
                                            tr.b, tr.carry))


class Evaluation(NamedTuple):
    """Validation metrics of one (rho, eps) (:func:`evaluate`).

    ``t_sync`` per sample (None: never synchronised), ``t_sync_median`` with the
    never-synchronised samples counted as +inf (None if infinite), ``loss`` on the same
    trajectories, whose sync errors ``sync_error`` (S, K + 1) on the times ``t`` are kept
    for the figures.  The certificate's fields are None unless it was evaluated
    (``full``); ``delay_margin`` is None when infinite.  ``step``: the tuning step this
    point came from (the tuned result only)."""

    rho: float
    eps: float
    t_sync_median: float | None
    loss: float
    converged_fraction: float
    t_sync: list
    sync_error: np.ndarray
    t: np.ndarray
    delay_margin: float | int | None = None
    delay_margin_infinite: bool | None = None
    decay_rate: float | None = None
    certified: bool | None = None
    step: int | None = None

    def to_json(self) -> dict:
        """tuning.json's record (docs/formats.md): the metrics without the trajectories;
        the certificate's keys when it was evaluated, ``step`` when set."""
        d = {"rho": self.rho, "eps": self.eps, "t_sync_median": self.t_sync_median,
             "loss": self.loss, "converged_fraction": self.converged_fraction,
             "t_sync": self.t_sync}
        if self.certified is not None:
            d.update({"delay_margin": self.delay_margin,
                      "delay_margin_infinite": self.delay_margin_infinite,
                      "decay_rate": self.decay_rate, "certified": self.certified})
        if self.step is not None:
            d["step"] = self.step
        return d


def evaluate(prob: TuningProblem, rho: float, eps: float, batch: Batch | None = None,
             full: bool = True, T: float | None = None) -> Evaluation:
    """Validation metrics of (rho, eps): t_sync from ``run_batch`` on the validation
    samples, the loss on the same trajectories, and (``full``) the exact certificate.
    ``batch`` and ``T`` default to the validation batch and the study horizon; each
    (rho, eps) is simulated and certified once per batch and horizon."""
    bt = batch or prob.val
    K = gain(prob.A, prob.B, rho, eps, prob.time)
    # a point simulated before on the same batch and horizon (a grid point that is then
    # the grid's best) is not simulated again
    key = (float(rho), float(eps), id(bt), None if T is None else float(T))
    ev = prob._cache.evaluations.get(key)
    if ev is None:
        ev = _simulate(prob, bt, K, rho, eps, T)
        prob._cache.evaluations[key] = ev
    if full:
        ck = (float(rho), float(eps))
        c = prob._cache.certificates.get(ck)
        if c is None:
            with one_blas_thread():
                c = prob._cache.certificates[ck] = certify(prob.A, prob.B @ K, prob.tau_bar,
                                                          prob.time)
        mg = c.delay_margin
        ev = ev._replace(delay_margin=(mg if isinstance(mg, int) else float(mg))
                         if math.isfinite(mg) else None,
                         delay_margin_infinite=not math.isfinite(mg),
                         decay_rate=float(c.decay_rate), certified=bool(c.certified))
    return ev


def _simulate(prob: TuningProblem, bt: Batch, K, rho, eps, T) -> Evaluation:
    """The validation metrics of gain K on batch ``bt`` (:func:`evaluate`, no
    certificate)."""
    from ..sim.batch import run_batch
    st = prob.scenario.study
    r = run_batch(bt.packed.with_gain(K), prob.T if T is None else float(T), prob.dt,
                  tol=st.tol,
                  points=prob.points, record_y=False, dtype=st.dtype, progress=False)
    ts = np.where(np.isfinite(r.t_sync), r.t_sync, np.inf)
    med = float(np.median(ts))
    ev = Evaluation(
        rho=float(rho), eps=float(eps), t_sync_median=med if math.isfinite(med) else None,
        loss=loss_from_errors(r.sync_error, prob.options.floor, prob.options.floor_width),
        converged_fraction=float(np.mean(np.isfinite(ts))),
        t_sync=[float(v) if math.isfinite(v) else None for v in ts],
        sync_error=r.sync_error, t=r.t)
    return ev
