"""The kernel's FFI schema: the arguments of its XLA FFI call (:data:`FFI_ARGS`, one table
from which the C++ struct of the call's arguments ``jaxsync_args.h``, the binding's handler
``jaxsync_ffi.h``, their comments and the Python call are all made), what one call reads
and returns (:class:`KernelInputs`, :class:`KernelOut`), the kernel's own history tables
(:func:`tables`) and the call itself (:func:`kernel_outputs`, through
``jax.ffi.ffi_call``).

One call runs a whole chunk of outputs (many strides of steps n >= 2) and does
scan.scan_outputs' per-output work itself: the divergence test (``max |state| > GROWTH
max(size(0), 1)`` or not finite: the sample's state and history set to 0, and it is not
stepped again), y = C_k x and the sync error of metrics.py; and after every step
t_sync's running last violation (scan.tracked).
"""

from __future__ import annotations

from operator import attrgetter
from typing import Any, NamedTuple

import numpy as np

from .codegen import GENERATED, lines
from .policy import Plan

CALLS = {"traced": 0}                # kernel calls traced (tests check it is used)

#: the kernel's precisions: the handler's bits (its symbol RegularBITS) and FFI type
PRECISION = {"float64": ("64", "F64"), "float32": ("32", "F32")}

class KernelTable(NamedTuple):
    """The kernel's own history tables, from pack.delay_table (:func:`tables`)."""

    hw: Any            # (..., N, 3, 4) history weights of each stage query (tables)
    flag: Any          # (..., N) int32: bit 0 tau = 0 (exact), bit 1 stage 1 of 0 < tau <= h


def tables(tab) -> KernelTable:
    """The kernel's tables of a :class:`~jaxsync.sim.pack.DelayTable` (NumPy): per
    stage query the cubic Hermite weights of (v0, h v0', v1, h v1') at u,
    (2u^3 - 3u^2 + 1, u^3 - 2u^2 + u, -2u^3 + 3u^2, u^3 - u^2); at stage 1 of
    0 < tau <= h (``birk``) the weights of (v(t_{n-1}), h v'(t_{n-1}), v(t_n), v(t_{n-2}))
    of integrate.rk4_step's cubic, (1 - u^2, u - u^3, (u^2 + u^3) / 2, (u^2 - u^3) / 2);
    and the flags of tau = 0 and of that case."""
    u = np.asarray(tab.u)
    u2, u3 = u * u, u * u * u
    hw = np.stack([2 * u3 - 3 * u2 + 1, u3 - 2 * u2 + u, -2 * u3 + 3 * u2, u3 - u2], -1)
    ub = u[..., 0]
    hb = np.stack([1 - ub ** 2, ub - ub ** 3, 0.5 * (ub ** 2 + ub ** 3),
                   0.5 * (ub ** 2 - ub ** 3)], -1)
    birk = np.asarray(tab.birk)
    hw[..., 0, :] = np.where(birk[..., None], hb, hw[..., 0, :])
    flag = np.asarray(tab.exact).astype(np.int32) | (birk.astype(np.int32) << 1)
    return KernelTable(hw=hw, flag=flag)


class MovingTable(NamedTuple):
    """Where delays or graphs move, the per-step tables of one call (Tv steps from its
    first, Tv = 0 where nothing moves), made by the JAX step's own functions
    (steps.moving_tables): the graph index of each step, each step's delays in steps at
    the RK4 stage abscissae (their look-up made in the kernel as pack.stage_lookup makes
    it; (S, 0, N, 3) where no delay moves), the breaks (bit 2: v' may jump at t_n; (S, 0,
    N) where nothing jumps) and per sample bit 0 its delays move, bit 1 its own v' may
    jump (BatchArrays.kinks)."""

    graph: Any         # (S, Tv) int32
    r: Any             # (S, Tv or 0, N, 3)
    flag: Any          # (S, Tv or 0, N) int32
    vary: Any          # (S,) int32


class KernelCall(NamedTuple):
    """A compiled kernel for one batch (static under jit): its FFI target, the devices the
    batch is sharded over and the threads of each call (:func:`plan`)."""

    target: "Target"
    n_dev: int
    plan: Plan


class KernelInputs(NamedTuple):
    """What one kernel call reads (leading axis: sample, but n, steps and K): the state at
    step n, the history ring, the first step n >= 2 and the steps per output, the graph,
    the delay tables and the kernel's own, the per-step tables of moving delays and
    switching graphs (:class:`MovingTable`), the real agents' mask, the gain, the
    divergence threshold, the diverged flags, t_sync's last violation so far and its
    threshold tol e(0). :data:`FFI_ARGS` names its fields."""

    state: Any         # integrate.StepState
    buf: Any
    n: Any
    steps: Any
    graph: Any         # pack.Graph
    delays: Any        # pack.DelayTable
    table: Any         # KernelTable
    moving: Any        # MovingTable
    valid: Any
    K: Any
    thr: Any
    div: Any
    last_bad: Any      # (S,) int32: last step k with e(t_k) >= tol e(0) (scan.Carry)
    sync_thr: Any      # (S,) tol e(0)


class KernelOut(NamedTuple):
    """What a call returns: state and history after its steps (diverged samples frozen at
    zero), the sync error e (S, n_out) after each output (NaN once diverged), the outputs
    y (S, n_out, N, p), (S, 0, N, p) unless recorded, the diverged flags (S,) and
    t_sync's last violation after the call (S,)."""

    state: Any
    buf: Any
    e: Any
    y: Any
    div: Any
    last_bad: Any


class FfiArg(NamedTuple):
    """One argument of the kernel's FFI call. ``role``: "in", "inout" (aliased to a result
    of the same shape), "out" (a result) or "attr"; ``dtype``: "T" (the batch's float
    type), "S32" (int32), or an attribute's C++ type; ``source``: where the Python call
    takes it from (a path into :class:`KernelInputs`, or a KernelOut field for "out");
    ``per_type``: one buffer per agent type (the C++ names get the type's index)."""

    name: str
    role: str
    dtype: str
    source: str
    doc: str
    per_type: bool = False


#: The kernel's FFI arguments in call order: inputs (the in/out ones first, so input k is
#: aliased to result k), then results, then attributes. Shapes per sample s of S, N agents
#: (all types, padded), L ring slots, E edges, q inputs per agent, n protocol states.
FFI_ARGS = (
    FfiArg("x", "inout", "T", "state.x", "agents of type k: states (S, slots_k, order_k)",
           per_type=True),
    FfiArg("xhat", "inout", "T", "state.xhat", "observer states xhat (S, N, n)"),
    FfiArg("chi", "inout", "T", "state.chi", "protocol states chi (S, N, n)"),
    FfiArg("buf", "inout", "T", "buf", "history ring (S, N, L, 2q or 3q): v, h v', h v'^-"),
    FfiArg("last", "inout", "S32", "last_bad", "t_sync's last step k violating it (S,)"),
    FfiArg("n", "in", "S32", "n", "the first step of the call, n >= 2 (1,)"),
    FfiArg("base", "in", "S32", "delays.base", "history interval per stage query (S, N, 3)"),
    FfiArg("hw", "in", "T", "table.hw", "history weights per stage query (S, N, 3, 4)"),
    FfiArg("flag", "in", "S32", "table.flag", "bit 0: tau = 0, bit 1: 0 < tau <= h (S, N)"),
    FfiArg("u", "in", "T", "delays.u", "local coordinate per stage query (S, N, 3)"),
    FfiArg("arrive", "in", "S32", "delays.arrive", "the arrival step, -1: none (S, N)"),
    FfiArg("aw", "in", "T", "delays.arrive_w", "arrival step's input weights (S, N, 3, 4)"),
    FfiArg("nsteps", "in", "S32", "steps", "steps per output, >= 0 (1,)"),
    FfiArg("src", "in", "S32", "graph.src", "edge senders, sorted by receiver (S, G, E)"),
    FfiArg("dst", "in", "S32", "graph.dst", "edge receivers, ascending (S, G, E)"),
    FfiArg("wgt", "in", "T", "graph.w", "edge weights a_ij (S, G, E)"),
    FfiArg("deg", "in", "T", "graph.deg", "in-degrees sum_j a_ij (S, G, N)"),
    FfiArg("gidx", "in", "S32", "moving.graph", "the graph of each step of the call (S, Tv)"),
    FfiArg("vr", "in", "T", "moving.r", "moving delays in steps at each stage's t, per step "
           "(S, Tv, N, 3)"),
    FfiArg("vflag", "in", "S32", "moving.flag", "bit 2: v' may jump at t_n, per step "
           "(S, Tv, N)"),
    FfiArg("vary", "in", "S32", "moving.vary", "bit 0: delays move, bit 1: own v' may jump "
           "(S,)"),
    FfiArg("K", "in", "T", "K", "the protocol gain, v = -K chi (q, n)"),
    FfiArg("thr", "in", "T", "thr", "divergence threshold GROWTH max(size(0), 1) (S,)"),
    FfiArg("div_in", "in", "S32", "div", "diverged before the call (S,)"),
    FfiArg("valid", "in", "S32", "valid", "real (not padded) agents (S, N)"),
    FfiArg("sthr", "in", "T", "sync_thr", "t_sync's threshold tol e(0) (S,)"),
    FfiArg("e", "out", "T", "e", "sync error after each output, NaN: diverged (S, nout)"),
    FfiArg("y", "out", "T", "y", "outputs y (S, nout, N, p), or (S, 0, N, p)"),
    FfiArg("div", "out", "S32", "div", "diverged after the call (S,)"),
    FfiArg("h", "attr", "double", "h", "the step"),
    FfiArg("threads", "attr", "int64_t", "threads", "threads of the call"),
    FfiArg("team", "attr", "int64_t", "team", "threads per sample (divides threads)"),
    FfiArg("model", "attr", "std::string_view", "model", "the model's key (kernel.build)"),
)


class Target(NamedTuple):
    """A built kernel (:func:`build`): the FFI target of its binding (one per number of
    agent types and precision), the model's key (the call's attribute ``model``) and the
    precision."""

    name: str
    model: str
    dtype: str


def args_h(nt: int) -> str:
    """``jaxsync_args.h``: the number of agent types and the struct Args of the FFI
    arguments (:data:`FFI_ARGS`: per buffer its data and shape; per attribute its value),
    which the binding fills and the model's kernel reads."""
    L = [GENERATED.format(by="ffi.py", what="the FFI arguments' struct, from kernel.FFI_ARGS"),
         "",
         f"constexpr int NT = {nt};   // agent types",
         "",
         "template <typename T>",
         "struct Args : Sizes<NT> {"]
    for a in FFI_ARGS:
        if a.role == "attr":
            L.append(f"  {a.dtype} {a.name};   // {a.doc}")
            continue
        ct = "T" if a.dtype == "T" else "int32_t"
        const = "const " if a.role == "in" else ""
        dim = "[NT]" if a.per_type else ""
        L.append(f"  // {a.role}: {a.doc}")
        L.append(f"  {const}{ct}* {a.name}{dim}; Dims {a.name}_dims{dim};")
    L.append("};")
    return lines(L)


def _ffi_type(a: FfiArg) -> str:
    el = "DT" if a.dtype == "T" else "ffi::S32"
    return f"ffi::{'Buffer' if a.role == 'in' or a.role == 'inout' else 'ResultBuffer'}<{el}>"


def ffi_h(nt: int, dtype: str = "float64") -> str:
    """``jaxsync_ffi.h``: the FFI handler of ``dtype``, Regular64 (float64) or Regular32
    (float32), its arguments, binding and comments made from :data:`FFI_ARGS`; it runs
    the model the attribute ``model`` names. One precision per build: XLA's FFI templates
    take most of a build's time for each handler."""
    params, binds, chain = [], [], []
    ins = [a for a in FFI_ARGS if a.role in ("in", "inout")]
    res = [a for a in FFI_ARGS if a.role in ("inout", "out")]
    attrs = [a for a in FFI_ARGS if a.role == "attr"]

    def names(a: FfiArg, suffix: str = "") -> list[tuple[str, str]]:
        if a.per_type:
            return [(f"{a.name}{k}{suffix}", f"[{k}]") for k in range(nt)]
        return [(a.name + suffix, "")]

    for a in ins:
        for nm, idx in names(a):
            params.append(f"{_ffi_type(a)} {nm},   // {a.role}: {a.doc}")
            chain.append(f"      .template Arg<{_ffi_type(a)}>()   // {nm}")
            if a.role == "in":
                binds.append(f"  bind_in(a.{a.name}{idx}, a.{a.name}_dims{idx}, {nm});")
            else:
                binds.append(f"  bind_inout(a.{a.name}{idx}, a.{a.name}_dims{idx}, {nm}, "
                             f"{nm}_out);")
    for a in res:
        sfx = "_out" if a.role == "inout" else ""
        for nm, idx in names(a, sfx):
            ty = f"ffi::ResultBuffer<{'DT' if a.dtype == 'T' else 'ffi::S32'}>"
            params.append(f"{ty} {nm},   // result: {a.doc}")
            chain.append(f"      .template Ret<ffi::Buffer<{ty.split('<', 1)[1]}>()   // {nm}")
            if a.role == "out":
                binds.append(f"  bind_out(a.{a.name}{idx}, a.{a.name}_dims{idx}, {nm});")
    for k, a in enumerate(attrs):
        params.append(f"{a.dtype} {a.name}{',' if k < len(attrs) - 1 else ''}   // {a.doc}")
        chain.append(f'      .template Attr<{a.dtype}>("{a.name}")')
        binds.append(f"  a.{a.name} = {a.name};")
    chain[-1] += ";"
    L = [GENERATED.format(by="ffi.py", what="the FFI handler, from kernel.FFI_ARGS"),
         "",
         "// One call of the kernel: the arguments bound to Args, then the model's entry.",
         "template <ffi::DataType DT>",
         "static ffi::Error Impl("]
    L += ["    " + t for t in params]
    L += ["    ) {", "  Args<ffi::NativeType<DT>> a;"] + binds
    L += ["  return call(a.model, a);", "}", ""]
    L += ["// The binding of Impl: the same arguments in the same order.",
          "template <ffi::DataType DT>",
          "static auto binding() {",
          "  return ffi::Ffi::Bind()"] + chain + ["}", ""]
    bits, ty = PRECISION[dtype]
    L += [f"XLA_FFI_DEFINE_HANDLER_SYMBOL(Regular{bits}, Impl<ffi::{ty}>, "
          f"binding<ffi::{ty}>());"]
    return lines(L)


def _expand(arg: FfiArg, value) -> list:
    """The values of one FFI argument: one per agent type for a per-type one."""
    return list(value) if arg.per_type else [value]


def kernel_outputs(target: Target, ins: KernelInputs, n_out: int, h: float, record_y: bool,
                   p: int, plan: Plan = Plan(1, 1)) -> KernelOut:
    """``n_out`` (static) outputs of ``ins.steps`` (traced, >= 0) RK4 steps each from step
    ``ins.n >= 2`` (traced) of every sample (leading axis) by the compiled kernel, with
    scan.scan_outputs' per-output work done in the kernel too: after each output a sample
    whose state leaves [-thr, thr] (per sample, ``GROWTH max(size(0), 1)``) or is not
    finite is set to zero, state and history, and flagged. The state and buffer returned
    are those integrate.rk4_step would give after as many calls (and the freezes); see
    :class:`KernelOut`, p: the outputs per agent. ``plan``: the threads of this call's
    samples (:func:`plan`). ``target``: the model's built kernel (:func:`build`), in the
    batch's precision. The call's arguments are :data:`FFI_ARGS`."""
    import jax
    import jax.numpy as jnp

    from ..integrate import StepState
    CALLS["traced"] += 1
    dt = ins.buf.dtype
    if jnp.dtype(dt) != jnp.dtype(target.dtype):
        raise ValueError(f"the kernel was built for {target.dtype}, the batch is {dt}")
    S, N = ins.buf.shape[:2]
    nth, team = plan
    cast = {"T": dt, "S32": jnp.int32}
    args = []
    for a in FFI_ARGS:
        if a.role in ("in", "inout"):
            for v in _expand(a, attrgetter(a.source)(ins)):
                v = jnp.asarray(v, cast[a.dtype])
                args.append(v.reshape(1) if v.ndim == 0 else v)
    n_alias = sum(len(_expand(a, attrgetter(a.source)(ins)))
                  for a in FFI_ARGS if a.role == "inout")
    out_shapes = {"e": (S, n_out), "y": (S, n_out if record_y else 0, N, p), "div": (S,)}
    outs = [jax.ShapeDtypeStruct(v.shape, v.dtype) for v in args[:n_alias]]
    outs += [jax.ShapeDtypeStruct(out_shapes[a.source], cast[a.dtype])
             for a in FFI_ARGS if a.role == "out"]
    attr_values = {"h": np.float64(h), "threads": np.int64(nth), "team": np.int64(team),
                   "model": target.model}
    attrs = {a.name: attr_values[a.source] for a in FFI_ARGS if a.role == "attr"}
    call = jax.ffi.ffi_call(target.name, outs,
                            input_output_aliases={k: k for k in range(n_alias)},
                            vmap_method="sequential")
    res = list(call(*args, **attrs))
    got = {}
    for a in FFI_ARGS:
        if a.role in ("inout", "out"):
            k = len(_expand(a, attrgetter(a.source)(ins))) if a.role == "inout" else 1
            vals, res = res[:k], res[k:]
            got[a.source] = tuple(vals) if a.per_type else vals[0]
    state = StepState(x=got["state.x"], xhat=got["state.xhat"], chi=got["state.chi"])
    return KernelOut(state=state, buf=got["buf"], e=got["e"], y=got["y"],
                     div=got["div"] != 0, last_bad=got["last_bad"])
