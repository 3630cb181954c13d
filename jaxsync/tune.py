"""Gradient-based tuning of the protocol parameters (rho, eps) inside the certified region.

MATH.md section 6: every (rho, eps) whose single-delay loop has an exact delay margin
above tau_bar synchronises every network, but how *fast* varies by a factor of three or
more across the certified region.  This module tunes (log rho, log eps) by gradient
descent (optax, Adam by default) on a Monte-Carlo loss simulated by the batched JAX
simulator (``jaxsync.sim.batch.advance``), and keeps every iterate certified:

    theta_{k+1} = Proj( theta_k + optax_update(grad L_train(theta_k)) ),

where Proj clips (rho, eps) to a box and then, for the new rho, lowers eps to the largest
certified value at or below it (exact margin, bisection in log eps; see :func:`eps_max`).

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

Gradients are forward mode: ``jax.jvp`` over the two directions (log rho, log eps),
vmapped so the primal runs once.  Reverse mode through thousands of RK4 steps stores
the scan's residuals (state, ring buffer, stages) for every step; with two parameters
forward mode costs a small constant times the primal and no trajectory memory.  Measured
on the paper problem (bench/tune_paper.py, studies/tune/gradient_cost.json; 2-core CPU,
18 samples x 44 agent slots x 2000 RK4 steps): primal 0.77 s, forward 2.7 s, reverse
2.2 s, but reverse needs 296 MiB of temporaries (linear in samples, agents and steps)
against 4 MiB for forward mode, whose memory does not grow with the horizon; so forward
mode, a little slower here, is the one that scales (a study-sized batch in reverse
mode would need tens of GiB).
The derivative of K(rho, eps) comes from :mod:`jaxsync.sim.riccati` (implicit
differentiation of the Riccati equation).

Certification (MATH.md section 6) is exact and lives with the design
(:mod:`jaxsync.design.certified_set`): every iterate is certified, its margin reported.
"""

from __future__ import annotations

import functools
import math
import sys
import time as _time
from dataclasses import asdict, dataclass, field

import numpy as np

from .design.blas import one_blas_thread, single_blas_thread
from .design.certificate import certify, omega_max
from .design.certified_set import certified, eps_max, gain, margin, paper_rule, project
from .design.protocol import design_protocol
from .design.scenario_design import Design, design as design_scenario
from .errors import DesignError, ScenarioError
from .models import Scenario, check_scenario, check_simulable, check_study
from .io.outfiles import check_out_dir
from .io.results import write_tuning
from .study.sampling import draw_network, keys_from, round_up, sample_seed

__all__ = ["TuneOptions", "TuningProblem", "build_problem", "loss_from_errors", "optimizer",
           "run_tuning", "tune"]


@dataclass(frozen=True)
class TuneOptions:
    """Settings of :func:`run_tuning` (defaults sized for ``paper_tune.toml``)."""

    steps: int = 20                       # optimiser steps
    learning_rate: float = 0.1            # in log units (Adam moves ~lr per step)
    # an optax.GradientTransformation, or the name of an optax optimiser taking a
    # learning rate (the study file's and the command line's form)
    optimizer: object = "adam"
    start: str | tuple = "auto"           # "auto", "paper_rule" or (rho, eps)
    n_train: int | None = None            # per (family, N, scale); default study.samples
    n_val: int | None = None              # validation samples, default study.samples
    T_loss: float | None = None           # training horizon; default study.T / 2 (on the grid)
    floor: float = 1e-6                   # loss floor on e/e0
    floor_width: float = 1.0              # softness of the floor (natural-log units)
    rho_box: tuple = (1e-2, 1e2)           # the tuner's box (the search's is wider)
    eps_box: tuple = (1e-8, 1e2)
    grid_rho: tuple | None = None         # default: see default_grid
    grid_eps: tuple | None = None
    paper_factor: float = 1.05            # rho = factor / (2 cos(tau_bar omega_max))
    eps_rtol: float = 1e-6                # bisection resolution of eps_max
    plots: bool = True


# --------------------------------------------------------------------------- batches

@dataclass(eq=False)
class Batch:
    """A packed batch with its prepared device arrays and output grid."""

    keys: list
    packed: object               # sim.network.Packed
    params: object               # sim.network.Params (device arrays)
    b: object                    # sim.network.BatchArrays (device arrays)
    carry: object                # sim.batch.Carry
    S: int

    @property
    def layout(self):
        return self.packed.layout


@dataclass(eq=False)
class TuningProblem:
    """Everything the optimiser needs (built once by :func:`build_problem`)."""

    scenario: Scenario
    design: Design
    A: np.ndarray
    B: np.ndarray
    time: str
    tau_bar: float | int
    options: TuneOptions
    train: Batch
    val: Batch
    T: float
    T_loss: float
    dt: float
    h: float
    points: int
    stride: int
    n_out: int                   # outputs of the training horizon
    _value_grad: object = None
    _value: object = None
    _loss: object = None
    _auto: object = None
    timing: dict = field(default_factory=dict)


def build_problem(scenario: Scenario, options: TuneOptions | None = None,
                  design: Design | None = None) -> TuningProblem:
    """Training and validation batches from the study sampler, and the jitted loss."""
    from .sim.batch import divisor_stride, prepare
    from .sim.network import assemble, pack

    opts = options or TuneOptions()
    st = check_study(scenario, "run_tuning")
    d = design or design_scenario(scenario)
    n_train = opts.n_train or st.samples
    n_val = opts.n_val or st.samples
    tk = keys_from(st, 0, n_train)
    vk = keys_from(st, n_train, n_val)     # the next indices: other sample seeds
    dt = 1.0 if scenario.discrete else float(st.dt)

    def models(keys):
        out = []
        for k in keys:
            net = draw_network(scenario, k, sample_seed(st, k))
            out.append(assemble(d, net.types, net.edges, net.delays, seed=net.x0_seed))
        return out

    mt, mv = models(tk), models(vk)
    allm = mt + mv
    # one layout for both batches: one compiled simulator
    slots = tuple(round_up(max(1, max(sum(1 for t in m.types if t == name) for m in allm)), 4)
                  for name in st.agent_types)
    E = round_up(max(len(m.edges) for m in allm), 64)
    tau_max = max(st.delay_scale) * scenario.tau_bar

    def batch(keys, ms):
        pk = pack(ms, dt, tau_max=tau_max, type_slots=slots, n_edges=E,
                  type_names=st.agent_types)
        params, b, carry = prepare(pk, tol=st.tol, dtype=st.dtype)
        return Batch(keys=keys, packed=pk, params=params, b=b, carry=carry, S=len(ms))

    T = float(st.T)
    h = dt
    n_steps = int(round(T / h))
    points = st.points or 201
    stride = divisor_stride(n_steps, points)
    if opts.T_loss is None:     # half the horizon, on the output grid
        n_loss = max(stride, (n_steps // 2) // stride * stride)
    else:
        n_loss = int(round(float(opts.T_loss) / h))
        if n_loss % stride or n_loss < stride or n_loss > n_steps:
            raise ScenarioError(f"T_loss = {opts.T_loss:g} must be a multiple of the output "
                                f"spacing {stride * h:g} of the study grid, at most T = {T:g}")
    T_loss = n_loss * h
    prob = TuningProblem(scenario=scenario, design=d, A=np.asarray(d.target.A, float),
                         B=np.asarray(d.target.B, float), time=scenario.time,
                         tau_bar=scenario.tau_bar, options=opts, train=batch(tk, mt),
                         val=batch(vk, mv), T=T, T_loss=T_loss, dt=dt, h=h, points=points,
                         stride=stride, n_out=n_loss // stride)
    _compile_loss(prob)
    return prob


# --------------------------------------------------------------------------- loss

def _phi_np(x, lf, w):
    return lf + w * np.logaddexp(0.0, (x - lf) / w)


def loss_from_errors(e, floor: float = 1e-6, width: float = 1.0) -> float:
    """NumPy value of the tuning loss from sync errors e (S, K + 1), column 0 = e(0)
    (e.g. ``run_batch(...).sync_error``): mean over samples and t_1..t_K of
    phi(log(e / e(0))), see the module docstring.  NaN (diverged) counts as log(1e8)."""
    from .sim.batch import GROWTH
    e = np.asarray(e, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        x = np.log(e[:, 1:] / e[:, :1])
    x = np.where(np.isfinite(x), x, math.log(GROWTH))
    return float(np.mean(_phi_np(x, math.log(floor), width)))


def _compile_loss(prob: TuningProblem) -> None:
    fns = _loss_functions(prob.A.tobytes(), prob.A.shape, prob.B.tobytes(), prob.B.shape,
                          prob.time, prob.train.layout, prob.stride, prob.n_out, prob.h,
                          float(prob.options.floor), float(prob.options.floor_width),
                          prob.train.S)
    prob._loss, prob._value, prob._value_grad = fns


@functools.lru_cache(maxsize=16)
def _loss_functions(A_bytes, A_shape, B_bytes, B_shape, time, layout, stride, n_out, h,
                    floor, width, S):
    """(loss, jit(loss), jit(forward-mode value and gradient)) for one problem shape;
    cached so that problems with the same target, layout and horizon share compilations."""
    import jax
    import jax.numpy as jnp

    from .sim.batch import GROWTH, advance
    from .sim.riccati import gain_K

    A = np.frombuffer(A_bytes, float).reshape(A_shape)
    B = np.frombuffer(B_bytes, float).reshape(B_shape)
    lf, w = math.log(floor), float(width)

    def loss(theta, params, b, carry):
        """Training loss (module docstring) at theta = (log rho, log eps)."""
        K = gain_K(A, B, jnp.exp(theta[0]), jnp.exp(theta[1]), time)
        params = params._replace(K=K.astype(params.K.dtype))
        e = advance(layout, stride, n_out, h, params, b, carry).out.e
        e0 = carry.e0
        x = jnp.log(e[:S] / e0[:S, None])
        x = jnp.where(jnp.isfinite(x), x, math.log(GROWTH))
        return jnp.mean(lf + w * jnp.logaddexp(0.0, (x - lf) / w))

    def value_grad(theta, params, b, carry):
        # forward mode: two tangents (log rho, log eps); under vmap the primal runs once
        f = lambda th: loss(th, params, b, carry)  # noqa: E731
        basis = jnp.eye(2, dtype=theta.dtype)
        vals, tans = jax.vmap(lambda v: jax.jvp(f, (theta,), (v,)))(basis)
        return vals[0], tans

    return loss, jax.jit(loss), jax.jit(value_grad)


def value_and_grad(prob: TuningProblem, theta):
    """(training loss, d loss / d (log rho, log eps)) at theta, forward mode."""
    import jax.numpy as jnp
    v, g = prob._value_grad(jnp.asarray(theta, jnp.float64), prob.train.params, prob.train.b,
                            prob.train.carry)
    return float(v), np.asarray(g, float)


def train_loss(prob: TuningProblem, theta) -> float:
    import jax.numpy as jnp
    return float(prob._value(jnp.asarray(theta, jnp.float64), prob.train.params,
                             prob.train.b, prob.train.carry))


# --------------------------------------------------------------------------- optimiser

def _project(prob: TuningProblem, theta, prev):
    o = prob.options
    return project(prob.A, prob.B, prob.time, prob.tau_bar, theta, prev, o.rho_box, o.eps_box,
                   o.eps_rtol)


def _paper_rule(prob: TuningProblem):
    o = prob.options
    return paper_rule(prob.A, prob.B, prob.time, prob.tau_bar, o.paper_factor, o.eps_box,
                      o.eps_rtol)


def _start(prob: TuningProblem):
    s = prob.options.start
    if s == "auto":
        return prob_auto(prob)
    if s == "paper_rule":
        return _paper_rule(prob)
    rho, eps = s
    return float(rho), float(eps)


@single_blas_thread
def prob_auto(prob: TuningProblem):
    """(rho, eps) of the automatic design (design_protocol with rho = eps = None)."""
    if getattr(prob, "_auto", None) is None:
        t = prob.design.target
        F = prob.scenario.design.F
        pd = design_protocol(t.A, t.B, t.C, prob.time, prob.tau_bar, rho=None, eps=None, F=F)
        prob._auto = pd
    return float(prob._auto.rho), float(prob._auto.eps)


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


def tune(prob: TuningProblem, progress: bool = False) -> list[dict]:
    """The optax loop over theta = (log rho, log eps); every iterate projected into the
    certified set (:func:`project`).  Returns the history: per iterate k = 0..steps the
    iterate (rho, eps), its training loss and gradient, its exact margin, and whether it
    was projected.  The iterate after the last update is evaluated too (no update)."""
    import optax

    opts = prob.options
    rho0, eps0 = _start(prob)
    theta = np.array([math.log(rho0), math.log(eps0)])
    theta, projected = _project(prob, theta, theta)
    if not certified(prob.A, prob.B, *np.exp(theta), prob.time, prob.tau_bar):
        raise DesignError(f"tuning: no certified eps for the start rho = {rho0:.4g} in the "
                          f"eps box {opts.eps_box}; start elsewhere")
    opt = optimizer(opts)
    state = opt.init(theta)
    hist = []
    t0 = _time.perf_counter()
    for k in range(opts.steps + 1):
        v, g = value_and_grad(prob, theta)
        rho, eps = math.exp(theta[0]), math.exp(theta[1])
        m = margin(prob.A, prob.B, rho, eps, prob.time,
                   tau_limit=None if prob.time == "continuous" else 2 * int(prob.tau_bar) + 10)
        hist.append({"step": k, "rho": rho, "eps": eps, "loss": v, "grad": g.tolist(),
                     "delay_margin": m if math.isfinite(m) else None,
                     "certified": certified(prob.A, prob.B, rho, eps, prob.time, prob.tau_bar),
                     "projected": bool(projected)})
        if progress:
            print(f"\rtune: step {k}/{opts.steps}, loss {v:.5g}, rho {rho:.4g}, eps {eps:.4g}, "
                  f"{_time.perf_counter() - t0:.0f} s   ", end="", file=sys.stderr, flush=True)
        if k == opts.steps:
            break
        if not np.all(np.isfinite(g)):
            raise DesignError(f"tuning: non-finite gradient at rho = {rho:.4g}, eps = {eps:.4g}")
        updates, state = opt.update(g, state, theta)
        new = np.asarray(optax.apply_updates(theta, updates), float)
        theta, projected = _project(prob, new, theta)
    if progress:
        print(file=sys.stderr)
    prob.timing["tune_s"] = _time.perf_counter() - t0
    return hist


# --------------------------------------------------------------------------- evaluation

def evaluate(prob: TuningProblem, rho: float, eps: float, batch: Batch | None = None,
             full: bool = True, T: float | None = None) -> dict:
    """Validation metrics of (rho, eps): t_sync from ``run_batch`` on the validation
    samples (median with never-synchronised samples counted as +inf; null if infinite),
    the loss on the same trajectories, and (``full``) the exact certificate.  ``batch``
    and ``T`` default to the validation batch and the study horizon."""
    from .sim.batch import run_batch

    bt = batch or prob.val
    st = prob.scenario.study
    K = gain(prob.A, prob.B, rho, eps, prob.time)
    r = run_batch(bt.packed.with_gain(K), prob.T if T is None else float(T), prob.dt,
                  tol=st.tol,
                  points=prob.points, record_y=False, dtype=st.dtype, progress=False)
    ts = np.where(np.isfinite(r.t_sync), r.t_sync, np.inf)
    med = float(np.median(ts))
    out = {"rho": float(rho), "eps": float(eps),
           "t_sync_median": med if math.isfinite(med) else None,
           "loss": loss_from_errors(r.sync_error, prob.options.floor, prob.options.floor_width),
           "converged_fraction": float(np.mean(np.isfinite(ts))),
           "t_sync": [float(v) if math.isfinite(v) else None for v in ts]}
    if full:
        with one_blas_thread():
            c = certify(prob.A, prob.B @ K, prob.tau_bar, prob.time)
        mg = c.delay_margin
        out.update({"delay_margin": (mg if isinstance(mg, int) else float(mg))
                    if math.isfinite(mg) else None,
                    "delay_margin_infinite": not math.isfinite(mg),
                    "decay_rate": float(c.decay_rate), "certified": bool(c.certified)})
    out["_e"] = r.sync_error
    out["_t"] = r.t
    return out


def _ts_key(ev):
    m = ev["t_sync_median"]
    return (math.inf if m is None else m, ev["loss"])


def default_grid(prob: TuningProblem):
    """The coarse comparison grid: the options' grid_rho / grid_eps, else 7 log-spaced rho
    from min(rho_auto, rho_paper) / 1.25 to 15 max(rho_auto, rho_paper) (within the box)
    and 9 log-spaced eps over four decades ending 1.5 times above the largest eps_max on
    that rho grid (so the top rows show the certified boundary)."""
    opts = prob.options
    if opts.grid_rho is not None:
        R = [float(v) for v in opts.grid_rho]
    else:
        ra = prob_auto(prob)[0]
        rp = _paper_rule(prob)[0]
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
    return R, E


def grid_search(prob: TuningProblem, progress: bool = False) -> dict:
    """Validation t_sync median over the (rho, log eps) grid of the options, certified
    points only (the others are not simulated: null)."""
    R, E = default_grid(prob)
    tsm = [[None] * len(E) for _ in R]
    loss = [[None] * len(E) for _ in R]
    cert = [[False] * len(E) for _ in R]
    best = None
    n = 0
    for i, rho in enumerate(R):
        for j, eps in enumerate(E):
            if not certified(prob.A, prob.B, rho, eps, prob.time, prob.tau_bar):
                continue
            ev = evaluate(prob, rho, eps, full=False)
            n += 1
            cert[i][j] = True
            tsm[i][j], loss[i][j] = ev["t_sync_median"], ev["loss"]
            if best is None or _ts_key(ev) < _ts_key(best):
                best = ev
            if progress:
                print(f"\rtune: grid {i * len(E) + j + 1}/{len(R) * len(E)} "
                      f"({n} certified simulated)   ", end="", file=sys.stderr, flush=True)
    if progress:
        print(file=sys.stderr)
    if best is None:
        raise DesignError("no point of the tuning grid is certified; widen grid_rho/grid_eps")
    return {"rho": R, "eps": E, "t_sync_median": tsm, "loss": loss, "certified": cert,
            "best": (best["rho"], best["eps"])}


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


# --------------------------------------------------------------------------- entry point

def _public(ev):
    return {k: v for k, v in ev.items() if not k.startswith("_")}


def run_tuning(scenario: Scenario, out, progress: bool = True,
               options: TuneOptions | None = None) -> dict:
    """``jaxsync tune FILE --out DIR``: tune (rho, eps) on the study's training samples,
    compare on validation samples, write ``DIR/tuning.json`` and plots; return the dict.

    tuning.json (ARCHITECTURE.md section 2): ``initial`` (automatic design), ``final``
    (tuned: the iterate with the lowest training loss), ``paper_rule`` (rho =
    1.05 / (2 cos(tau_bar omega_max)), largest certified eps), ``grid_best`` (the best
    certified point of the coarse (rho, log eps) grid by validation t_sync median), each
    with ``rho``, ``eps``, ``t_sync_median``, ``loss``, ``delay_margin``, ``certified`` (and
    ``decay_rate``, ``converged_fraction``, per-sample ``t_sync``), all on the same
    validation samples; ``history`` (per iterate: rho, eps, loss, grad, delay_margin,
    certified, projected); ``grid``; ``settings``; ``timing``.
    """
    t_start = _time.perf_counter()
    check_scenario(scenario, "run_tuning")
    check_simulable(scenario, "run_tuning")
    out = check_out_dir(out, files=("tuning.json",))
    opts = options or TuneOptions()
    prob = build_problem(scenario, opts)
    t_build = _time.perf_counter() - t_start
    hist = tune(prob, progress=progress)
    best_k = min(range(len(hist)), key=lambda k: hist[k]["loss"])
    rho_a, eps_a = prob_auto(prob)
    rho_p, eps_p = _paper_rule(prob)
    t0 = _time.perf_counter()
    grid = grid_search(prob, progress=progress)
    t_grid = _time.perf_counter() - t0
    evs = {"initial": evaluate(prob, rho_a, eps_a),
           "final": evaluate(prob, hist[best_k]["rho"], hist[best_k]["eps"]),
           "paper_rule": evaluate(prob, rho_p, eps_p),
           "grid_best": evaluate(prob, *grid["best"])}
    evs["final"]["step"] = best_k
    result = {k: _public(v) for k, v in evs.items()}
    result.update({
        "history": hist,
        "grid": {k: v for k, v in grid.items() if k != "best"},
        "time": scenario.time, "tau_bar": scenario.tau_bar,
        "omega_max": float(omega_max(prob.A, prob.time)),
        "validation": {"samples": prob.val.S,
                       "sample_indices": [n_train_of(prob), n_train_of(prob) + n_val_of(prob)]},
        "training": {"samples": prob.train.S, "T_loss": prob.T_loss},
        "settings": _settings(opts, scenario),
        "timing": {"build_s": t_build, "tune_s": prob.timing.get("tune_s"),
                   "grid_s": t_grid, "total_s": _time.perf_counter() - t_start},
    })
    result = _clean(result)
    if opts.plots:
        write_tuning(out, result, evs, boundary(prob))
    else:
        write_tuning(out, result)
    return result


def n_train_of(prob: TuningProblem) -> int:
    return prob.options.n_train or prob.scenario.study.samples


def n_val_of(prob: TuningProblem) -> int:
    return prob.options.n_val or prob.scenario.study.samples


def _settings(opts: TuneOptions, scenario: Scenario) -> dict:
    d = asdict(opts)
    if not isinstance(opts.optimizer, str):
        d["optimizer"] = repr(opts.optimizer)
    d["start"] = d["start"] if isinstance(d["start"], str) else list(d["start"])
    d["study"] = {"families": list(scenario.study.families), "sizes": list(scenario.study.sizes),
                  "samples": scenario.study.samples,
                  "delay_scale": list(scenario.study.delay_scale), "seed": scenario.study.seed,
                  "T": scenario.study.T, "dt": scenario.study.dt, "tol": scenario.study.tol}
    return d


def _clean(x):
    """JSON-safe: tuples to lists, NumPy scalars to Python, non-finite floats to None."""
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, (np.bool_, bool)):
        return bool(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        x = float(x)
        return x if math.isfinite(x) else None
    return x
