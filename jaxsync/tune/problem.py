"""The tuning problem: the scenario, its design, the training and validation samples and
the options, built once by :func:`build_problem` and then read-only.

Training samples are the study's sample indices 0..n_train-1, validation samples the next
n_val indices of the same sampler (other sample seeds). Both batches share one packed
layout (the largest agent counts and edge count over both, rounded up), so one compiled
simulator serves both. The training horizon T_loss lies on the study's output grid.

What the problem computes on demand (the compiled loss functions, the automatic design,
the paper's rule, the comparison grid) is kept in its private :class:`_Cache`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, NamedTuple

import numpy as np

from ..design.blas import single_blas_thread
from ..design.certificate import margin_clears
from ..design.certified_set import certified as is_certified
from ..design.certified_set import margin as certified_margin
from ..design.certified_set import paper_rule as certified_paper_rule
from ..design.protocol import ProtocolDesign, design_protocol
from ..design.scenario_design import Design, design as design_scenario
from ..errors import ScenarioError
from ..models import Scenario, check_study
from ..models.time import Time, check_time
from ..study.sampling import draw_network, keys_from, round_up, sample_seed
from .tangent import tangent_batch

__all__ = ["Batch", "LossFunctions", "TuneOptions", "TuningProblem", "build_problem"]


@dataclass(frozen=True)
class TuneOptions:
    """Settings of :func:`~jaxsync.tune.run_tuning` (defaults sized for
    ``paper_tune.toml``)."""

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
    grid_rho: tuple | None = None         # default: see run.default_grid
    grid_eps: tuple | None = None
    paper_factor: float = 1.05            # rho = factor / (2 cos(tau_bar omega_max))
    eps_rtol: float = 1e-6                # bisection resolution of eps_max
    plots: bool = True


@dataclass(frozen=True, eq=False)
class Batch:
    """A packed batch with its prepared device arrays."""

    keys: list
    packed: Any                  # sim.pack.Packed
    params: Any                  # sim.pack.Params (device arrays)
    b: Any                       # sim.pack.BatchArrays (device arrays)
    carry: Any                   # sim.batch.Carry
    S: int

    @property
    def layout(self):
        return self.packed.layout


class LossFunctions(NamedTuple):
    """The training loss at theta = (log rho, log eps) of one problem shape, each a function
    of (theta, params, b, carry): plain, jitted, and jitted forward-mode value and gradient
    (:func:`jaxsync.tune.loss.loss_functions`)."""

    loss: Callable
    value: Callable
    value_grad: Callable


@dataclass
class _Cache:
    """What a :class:`TuningProblem` computes once, on first use."""

    functions: LossFunctions | None = None
    auto: ProtocolDesign | None = None
    paper_rule: tuple[float, float] | None = None
    grid: tuple[list[float], list[float]] | None = None
    tune_s: float | None = None          # wall time of the last tune (tuning.json's timing)
    step_s: list = field(default_factory=list)       # its seconds per step
    backend: tuple[str, str] | None = None   # the gradients' backend and why (loss.py)
    margins: dict = field(default_factory=dict)      # (rho, eps) -> exact delay margin
    certified: dict = field(default_factory=dict)    # (rho, eps) -> certified
    certificates: dict = field(default_factory=dict)  # (rho, eps) -> certify(...)
    evaluations: dict = field(default_factory=dict)  # (rho, eps, batch, T) -> Evaluation
    build: Any = None                    # its background decision (loss.start_kernel_build)


@dataclass(frozen=True, eq=False)
class TuningProblem:
    """Everything the optimiser needs (built once by :func:`build_problem`)."""

    scenario: Scenario
    design: Design
    A: np.ndarray
    B: np.ndarray
    time: Time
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
    #: the training batch's tangent network (tangent.TangentBatch): the gradient by one
    #: forward run of the compiled kernel where it runs
    tangent: Any = None
    _cache: _Cache = field(default_factory=_Cache, init=False, repr=False)

    @property
    def n_train(self) -> int:
        """Training samples per (family, N, scale) (the validation indices start here)."""
        return self.options.n_train or self.scenario.study.samples

    @property
    def n_val(self) -> int:
        return self.options.n_val or self.scenario.study.samples

    @single_blas_thread
    def auto(self) -> tuple[float, float]:
        """(rho, eps) of the automatic design (design_protocol with rho = eps = None)."""
        c = self._cache
        if c.auto is None:
            t = self.design.target
            F = self.scenario.design.F
            c.auto = design_protocol(t.A, t.B, t.C, self.time, self.tau_bar, rho=None,
                                     eps=None, F=F)
        return float(c.auto.rho), float(c.auto.eps)

    def margin(self, rho: float, eps: float) -> float | int:
        """The exact delay margin of (rho, eps)
        (:func:`~jaxsync.design.certified_set.margin`; discrete time: up to 2 tau_bar + 10
        steps), computed once per (rho, eps)."""
        key = (float(rho), float(eps))
        m = self._cache.margins
        if key not in m:
            lim = None if self.time.continuous else 2 * int(self.tau_bar) + 10
            m[key] = certified_margin(self.A, self.B, *key, self.time, tau_limit=lim)
        return m[key]

    def certified(self, rho: float, eps: float) -> bool:
        """Whether (rho, eps) is certified (:func:`~jaxsync.design.certified_set.
        certified`, exact), computed once per (rho, eps): in continuous time from the
        cached margin (:meth:`margin`), as ``certified`` computes it."""
        key = (float(rho), float(eps))
        c = self._cache.certified
        if key not in c:
            if self.time.continuous:
                c[key] = margin_clears(self.margin(*key), self.tau_bar)
            else:
                c[key] = is_certified(self.A, self.B, *key, self.time, self.tau_bar)
        return c[key]

    def paper_rule(self) -> tuple[float, float]:
        """(rho, eps) of the paper's rule
        (:func:`~jaxsync.design.certified_set.paper_rule`)."""
        c = self._cache
        if c.paper_rule is None:
            o = self.options
            c.paper_rule = certified_paper_rule(self.A, self.B, self.time, self.tau_bar,
                                                o.paper_factor, o.eps_box, o.eps_rtol)
        return c.paper_rule


def build_problem(scenario: Scenario, options: TuneOptions | None = None,
                  design: Design | None = None) -> TuningProblem:
    """Training and validation batches from the study sampler (module docstring)."""
    from ..sim.batch import divisor_stride, prepare
    from ..sim.network import assemble, pack

    opts = options or TuneOptions()
    st = check_study(scenario, "run_tuning")
    from ..sim.memory import check_tune_work    # a tune beyond reason, before the design
    check_tune_work(scenario.source, len(st.families) * len(st.delay_scale) * float(
        (opts.n_train or st.samples) + (opts.n_val or st.samples)), st.sizes, st.T,
        1.0 if scenario.discrete else st.dt, opts.steps, scenario.discrete)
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
            # generate() returned the graph with a spanning tree: not checked again
            out.append(assemble(d, net.types, net.edges, net.delays, seed=net.x0_seed,
                                variation=net.variation, schedule=net.schedule,
                                graph_checked=True))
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
    tangent = tangent_batch(mt, dt, tau_max=tau_max, type_slots=slots, n_edges=E,
                            type_names=st.agent_types)
    return TuningProblem(scenario=scenario, design=d, A=np.asarray(d.target.A, float),
                         B=np.asarray(d.target.B, float), time=check_time(scenario.time),
                         tau_bar=scenario.tau_bar, options=opts, train=batch(tk, mt),
                         val=batch(vk, mv), T=T, T_loss=T_loss, dt=dt, h=h, points=points,
                         stride=stride, n_out=n_loss // stride, tangent=tangent)
