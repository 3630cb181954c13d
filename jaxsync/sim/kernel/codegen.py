"""The kernel's code generation: one closed loop's part of the C++ (NumPy network.Params),
its sizes and precision (``jaxsync_model.h``) and its per-type stage loops with the
matrices as literals, their zeros skipped (the compensated agents are sparse), except the
protocol gain K, an input (so tuning, which changes only K, reuses one build)
(``jaxsync_stages.h``).

Each RK4 stage runs in blocks of BLK agents (so what one pass writes and the next reads
stays in L1): the block's graph sums (a loop over the receiver-sorted edge list with 8
columns per row), one loop over the block's agents of its type and one protocol loop
shared by the types, both in structure-of-arrays layout that the compiler vectorises, then
the block's delayed inputs (vectorised: reused or gathered, ``delay_pass``).
"""

from __future__ import annotations

import numpy as np

#: Agents per block of an RK4 stage (the template's ``stage``): a block's graph sums, its
#: agents' type and protocol loops and its delayed inputs run one after the other, so what
#: one pass writes and the next reads stays in L1 (docs/performance-notes.md, "The
#: compiled kernel").
BLK = 128

#: the width the generated C++ is folded to (:func:`fold`)
WIDTH = 100

def _lit(v: float) -> str:
    return f"T({float(v)!r})"


def _affine(lhs: str, terms: list[tuple[np.ndarray, str]], sign: float = 1.0,
            decl: str = "const T ") -> list[str]:
    """Lines ``{lhs}{r} = sum_k M_k[r, c] * {vec_k}{c}`` (zeros skipped) for every row r:
    straight-line code on scalars named by prefix and index (x3, dh0, ...)."""
    rows = terms[0][0].shape[0]
    out = []
    for r in range(rows):
        parts = []
        for M, vec in terms:
            for c in range(M.shape[1]):
                a = sign * float(M[r, c])
                if a == 1.0:
                    parts.append(f"{vec}{c}")
                elif a == -1.0:
                    parts.append(f"-{vec}{c}")
                elif a != 0.0:
                    parts.append(f"{_lit(a)} * {vec}{c}")
        out.append(f"    {decl}{lhs}{r} = {' + '.join(parts) if parts else 'T(0)'};")
    return out


def _minus_K(lhs: str, vec: str, q: int, n: int, decl: str = "const T ") -> list[str]:
    """Lines ``{lhs}{r} = -sum_c K[r, c] {vec}{c}`` with K read at run time (the scalars
    kK<r>_<c>, loaded once per loop): the tuner changes K, not the kernel."""
    return [f"    {decl}{lhs}{r} = -(" + " + ".join(f"kK{r}_{c} * {vec}{c}" for c in range(n))
            + ");" for r in range(q)]


def _load_K(q: int, n: int) -> str:
    return "  " + " ".join(f"const T kK{r}_{c} = c.K[{r * n + c}];"
                           for r in range(q) for c in range(n))


def _next_y(Ck: np.ndarray, py: int, xv: str) -> list[str]:
    """Code for the next stage's y graph columns y = C_k x of agent i (into its row zi of
    Z, declared by the caller) from next-stage values ``xv``."""
    return (_affine("yy", [(np.asarray(Ck, float), xv)])
            + [f"    zi[{j}] = yy{j};" for j in range(py)])


def _type_stage(k: int, A: np.ndarray, B: np.ndarray, C: np.ndarray, q: int,
                py: int) -> list[str]:
    """The stage function ``stage_k<T, ST>`` of agent type k (x' = A x + B w, y = C x).

    Only y couples an agent to the others, so stages 1 to 3 write just the next stage's y,
    from x_n and the stage inputs w_1 .. w_s so far, by the RK4 stages written out
    (X_2 = x + h/2 k_1, X_3 = x + h/2 k_2, X_4 = x + h k_3, k_s = A X_s + B w_s) with
    r_j = C A^j x and b_j = C A^j B:

        y(X_2) = r_0 + h/2 (r_1 + b_0 w_1)
        y(X_3) = r_0 + h/2 (r_1 + b_0 w_2) + h^2/4 (r_2 + b_1 w_1)
        y(X_4) = r_0 + h (r_1 + b_0 w_3) + h^2/2 (r_2 + b_1 w_2) + h^3/4 (r_3 + b_2 w_1)

    (stage 1 writes y(X_2) and the w_1 parts of the other two into the scratch S, stages 2
    and 3 add theirs; S also keeps w_1 .. w_3). Stage 4 runs the step's four RK4 stages on
    x_n and w_1 .. w_4 in registers: x_{n+1} = x + h/6 (k_1 + 2 k_2 + 2 k_3 + k_4), summed
    in that order, and writes y = C x_{n+1}. So x_{n+1} is summed as the stage-by-stage RK4
    of integrate.rk4_step sums it, and the stage outputs y agree with it to rounding (they
    are summed by powers of h), without storing a stage state per agent and stage.
    """
    o = A.shape[0]
    CA = [C]
    for _ in range(3):
        CA.append(CA[-1] @ A)
    b = [CA[j] @ B for j in range(3)]
    Y3, Y4, WS = 0, py, 2 * py                 # scratch rows: y3 part, y4 part, w_1..w_3

    def ld_w(name: str, s: int) -> list[str]:       # w_s from the scratch
        return [f"      const T {name}{j} = c.S[{WS + (s - 1) * q + j} * N + i];"
                for j in range(q)]

    def st_w(s: int) -> list[str]:
        return [f"      c.S[{WS + (s - 1) * q + j} * N + i] = w{j};" for j in range(q)]

    def aff(lhs, terms):
        return ["  " + t for t in _affine(lhs, terms)]

    L = [f"template <typename T, int ST> static void stage_{k}(const Ctx<T>& c, "
         f"const Ptr<T>& p, int64_t off, int64_t M, int64_t r0, int64_t r1) {{",
         "  const int64_t N = c.N;",
         "  const T h = c.h, h2 = c.h / 2, h3 = c.h / 3, h6 = c.h / 6;",
         "  const T hh2 = c.h * c.h / 2, hh4 = c.h * c.h / 4, hhh4 = c.h * c.h * c.h / 4;",
         "#pragma GCC ivdep\n  for (int64_t r = r0; r < r1; ++r) {",
         "    const int64_t i = off + r;",
         "    T* zi = c.Z + i * NZP;"]
    L += [f"    const T w{j} = c.W[{j} * N + i];" for j in range(q)]
    def bw(j: int, l: int) -> str:                  # " + b_j w" for output l, or nothing
        return f" + bw{j}_{l}" if np.any(b[j][l] != 0) else ""

    def aff_b(js: range) -> list[str]:              # the b_j w rows that are not zero
        return [t for j in js for l, t in enumerate(aff(f"bw{j}_", [(b[j], "w")]))
                if bw(j, l)]

    L.append("    if constexpr (ST == 0) {")
    L += [f"      const T x{j} = p.x0[{j} * M + r];" for j in range(o)]
    for j in range(4):
        L += aff(f"ra{j}_", [(CA[j], "x")])
    L += aff_b(range(3))
    L += [f"      zi[{l}] = ra0_{l} + h2 * (ra1_{l}{bw(0, l)});" for l in range(py)]
    L += [f"      c.S[{Y3 + l} * N + i] = ra0_{l} + h2 * ra1_{l} + hh4 * (ra2_{l}{bw(1, l)});"
          for l in range(py)]
    L += [f"      c.S[{Y4 + l} * N + i] = ra0_{l} + h * ra1_{l} + hh2 * ra2_{l}"
          f" + hhh4 * (ra3_{l}{bw(2, l)});" for l in range(py)]
    L += st_w(1)
    L.append("    } else if constexpr (ST == 1) {")
    L += aff_b(range(2))
    L += [f"      zi[{l}] = c.S[{Y3 + l} * N + i]"
          + (f" + h2 * bw0_{l};" if bw(0, l) else ";") for l in range(py)]
    L += [f"      c.S[{Y4 + l} * N + i] += hh2 * bw1_{l};" for l in range(py) if bw(1, l)]
    L += st_w(2)
    L.append("    } else if constexpr (ST == 2) {")
    L += aff_b(range(1))
    L += [f"      zi[{l}] = c.S[{Y4 + l} * N + i]"
          + (f" + h * bw0_{l};" if bw(0, l) else ";") for l in range(py)]
    L += st_w(3)
    L.append("    } else {          // the step: x_{n+1}, and y(x_{n+1}) for stage 1 of the next")
    L += [f"      const T x{j} = p.x0[{j} * M + r];" for j in range(o)]
    L += ld_w("wa", 1) + ld_w("wb", 2) + ld_w("wc", 3)
    L += aff("k1_", [(A, "x"), (B, "wa")])
    L += [f"      const T s2_{j} = x{j} + h2 * k1_{j};" for j in range(o)]
    L += aff("k2_", [(A, "s2_"), (B, "wb")])
    L += [f"      const T s3_{j} = x{j} + h2 * k2_{j};" for j in range(o)]
    L += aff("k3_", [(A, "s3_"), (B, "wc")])
    L += [f"      const T s4_{j} = x{j} + h * k3_{j};" for j in range(o)]
    L += aff("k4_", [(A, "s4_"), (B, "w")])
    L += [f"      const T ax{j} = ((x{j} + h6 * k1_{j}) + h3 * k2_{j}) + h3 * k3_{j}"
          f" + h6 * k4_{j}; p.xa[{j} * M + r] = ax{j};" for j in range(o)]
    L += ["  " + t for t in _next_y(C, py, "ax")]
    L.append("    }\n  }\n}")
    return L


def _next_protocol(n: int, q: int, py: int, cv: str) -> list[str]:
    """Code for the next stage's chi graph columns of agent i (declaring its row zi of Z)
    and its own input v = -K chi (into W, for the delay pass), from next-stage values
    ``cv``."""
    L = _minus_K("vw", cv, q, n)
    L.append("    T* zi = c.Z + i * NZP;")
    L += [f"    zi[{py + j}] = {cv}{j};" for j in range(n)]
    L += [f"    c.W[{j} * c.N + i] = vw{j};" for j in range(q)]
    return L


def _next_inputs(Ck: np.ndarray, n: int, q: int, py: int, xv: str,
                 cv: str) -> list[str]:
    """Both: all next-stage graph columns (y, chi) and the own input of agent i."""
    return _next_protocol(n, q, py, cv) + _next_y(Ck, py, xv)


def fold(line: str, width: int = WIDTH) -> list[str]:
    """A generated line of C++ as lines of at most ``width`` characters where it can be
    broken: statements one per line, then a sum after its ``+`` signs or an argument list
    after its commas (continuation lines indented 4 more). C++ ignores the line breaks, so
    the code (and its order of floating-point operations) is the same. A comment or
    preprocessor line stays as it is."""
    if len(line) <= width or "//" in line or line.lstrip().startswith("#"):
        return [line]
    ind = line[:len(line) - len(line.lstrip())]
    stmts = line.strip().split("; ")
    if len(stmts) > 1:
        out = []
        for k, t in enumerate(stmts):
            out += fold(ind + (t if k == len(stmts) - 1 else t + ";"), width)
        return out
    for sep, lead in ((" + ", "+ "), (", ", "")):
        parts = line.split(sep)
        if len(parts) < 2:
            continue
        out, cur = [], parts[0]
        for part in parts[1:]:
            if len(cur) + len(sep) + len(part) <= width:
                cur += sep + part
            else:
                out.append(cur + sep.rstrip() if not lead else cur)
                cur = ind + "    " + lead + part
        return out + [cur]
    return [line]


def lines(chunks: list[str]) -> str:
    """Generated chunks (each one or more lines) as folded text (:func:`_fold`)."""
    return "\n".join(f for c in chunks for ln in c.split("\n") for f in fold(ln)) + "\n"


GENERATED = "// Generated by jaxsync/sim/kernel/{by}: {what}."


def model_h(n: int, q: int, py: int, orders: list[int], dtype: str) -> str:
    """``jaxsync_model.h``: the closed loop's sizes and the kernel's precision."""
    nz = py + n + q
    nzp = -(-nz // 8) * 8 if nz > 4 else 4
    nt = len(orders)
    L = [GENERATED.format(by="codegen.py", what="one closed loop's sizes and precision"),
         "",
         "// protocol states, inputs and outputs per agent; graph columns (y, chi, w), "
         "padded",
         f"constexpr int NP = {n}, NQ = {q}, NY = {py}, NZ = {nz}, NZP = {nzp};",
         f"constexpr int64_t BLK = {BLK};   // agents per block of a stage (see stage)",
         f"constexpr int ORD[{nt}] = {{{', '.join(map(str, orders))}}};   "
         "// state order per agent type",
         f"using Real = {'double' if dtype == 'float64' else 'float'};   // the precision"]
    return lines(L)


def stages_h(params) -> str:
    """``jaxsync_stages.h``: the stage functions of one closed loop (NumPy ``params``, a
    network.Params).

    Per RK4 stage and block of agents, two loops (structure of arrays, so the compiler
    vectorises them over agents) do everything local: per agent type k, the agent
    x' = A_k x + B_k w: the next stage's graph column y = C_k x from x_n and the stage
    inputs so far, and at stage 4 the step (``_type_stage``: no stage state is stored);
    for all types alike (``proto``), the protocol (`pscp-con`: xhat' = A xhat + B zh2 +
    F (zeta - C xhat), chi' = A chi + B w + xhat - zh1), its RK4 sum and next stage state,
    the history write of t_n (stage 1), the next stage's own input v = -K chi and chi
    columns. The graph sum sum_j a_ij (Z_i - Z_j) is the only loop across agents (rows of
    8 columns: one vector operation per edge; csrc/rk4_kernel.cc), the delayed inputs a
    pass of their own.
    """
    A, B, C, F = (np.asarray(M, float) for M in (params.A, params.B, params.C, params.F))
    q = np.shape(params.K)[0]          # K itself is an input (the tuner changes it)
    n, py = A.shape[0], C.shape[0]
    nz = py + n + q
    nt = len(params.Ak)
    orders = [np.asarray(a).shape[0] for a in params.Ak]
    L = [GENERATED.format(by="codegen.py", what="one closed loop's stage functions")]
    FC = F @ C
    # the protocol's stage function (the same for every agent type): xhat, chi of agents
    # i0 <= i < i1, their history slot, the next stage's chi columns and own input v
    L.append("template <typename T, int ST> static void proto(const Ctx<T>& c, "
             "const Ptr<T>& p, int64_t i0, int64_t i1) {")
    L.append("  const T* H = ST == 0 ? p.h0 : p.hs;")
    L.append("  const T* Cc = ST == 0 ? p.c0 : p.cs;")
    L.append("  const T cst = ST == 0 ? c.h / 2 : (ST == 1 ? c.h / 2 : c.h);")
    L.append("  const T wt = (ST == 0 || ST == 3) ? c.h / 6 : c.h / 3;")
    L.append("  const int64_t N = c.N;")
    L.append(_load_K(q, n))
    L.append("#pragma GCC ivdep\n  for (int64_t i = i0; i < i1; ++i) {")
    L += [f"    const T h{j} = H[{j} * N + i]; const T c{j} = Cc[{j} * N + i];"
          for j in range(n)]
    L += [f"    const T w{j} = c.W[{j} * N + i];" for j in range(q)]
    L += [f"    const T g{j} = c.G[(i - i0) * NZP + {j}];" for j in range(nz)]
    # zeta = g[0:py], zh1 = g[py:py+n], zh2 = g[py+n:]
    Gz = np.zeros((n, nz)); Gz[:, :py] = F; Gz[:, py + n:] = B
    Gc = np.zeros((n, nz)); Gc[:, py:py + n] = -np.eye(n)
    L += _affine("dh", [(A - FC, "h"), (Gz, "g")])
    L += _affine("dc", [(A, "c"), (B, "w"), (np.eye(n), "h"), (Gc, "g")])
    L.append("    if (ST == 0) {   // history slot of t_n: (v_n, h v'(t_n)), v = -K chi")
    L += _minus_K("hv", "c", q, n)
    L += _minus_K("hm", "dc", q, n)
    L.append("      T* slot = c.buf + (i * c.L + c.nm) * 2 * NQ;")
    L += [f"      slot[{j}] = hv{j}; slot[NQ + {j}] = c.h * hm{j};" for j in range(q)]
    L.append("    }")
    for v, d in (("h", "dh"), ("c", "dc")):     # at stage 1 the state is already loaded
        L += [f"    const T a{v}{j} = (ST == 0 ? {v}{j} : p.{v}a[{j} * N + i])"
              f" + wt * {d}{j}; p.{v}a[{j} * N + i] = a{v}{j};" for j in range(n)]
    L.append("    if (ST < 3) {")
    for v, d in (("h", "dh"), ("c", "dc")):
        L += [f"      const T s{v}{j} = (ST == 0 ? {v}{j} : p.{v}0[{j} * N + i]) + cst * {d}{j}; "
              f"p.{v}s[{j} * N + i] = s{v}{j};" for j in range(n)]
    L += ["  " + t for t in _next_protocol(n, q, py, "sc")]
    L.append("    } else {          // the step's end: stage 1 inputs of the next step")
    L += ["  " + t for t in _next_protocol(n, q, py, "ac")]
    L.append("    }\n  }\n}")
    for k in range(nt):
        o = orders[k]
        Akk, Bkk, Ckk = (np.asarray(M[k], float) for M in (params.Ak, params.Bk, params.Ck))
        # the stage function of agent type k: the next stage's y columns, and at stage 4
        # the step's x (see _type_stage)
        L += _type_stage(k, Akk, Bkk, Ckk, q, py)
        # the inputs of stage 1 from the state (the first step of a call)
        L.append(f"template <typename T> static void prologue_{k}(const Ctx<T>& c, "
                 f"const Ptr<T>& p, int64_t off, int64_t M, int64_t r0, int64_t r1) {{")
        L.append("  const int64_t N = c.N;")
        L.append(_load_K(q, n))
        L.append("  for (int64_t r = r0; r < r1; ++r) {")
        L.append("    const int64_t i = off + r;")
        L += [f"    const T x{j} = p.x0[{j} * M + r];" for j in range(o)]
        L += [f"    const T c{j} = p.c0[{j} * N + i];" for j in range(n)]
        L += _next_inputs(Ckk, n, q, py, "x", "c")
        L.append("  }\n}")
        # the outputs y = C_k x of its agents (rows of NY, packed agent order)
        L.append(f"template <typename T> static void output_{k}(const Ptr<T>& p, "
                 f"int64_t off, int64_t M, T* __restrict Y) {{")
        L.append("  for (int64_t r = 0; r < M; ++r) {")
        L += [f"    const T x{j} = p.x0[{j} * M + r];" for j in range(o)]
        L += _affine("yy", [(Ckk, "x")])
        L += [f"    Y[(off + r) * NY + {j}] = yy{j};" for j in range(py)]
        L.append("  }\n}")
    # the dispatchers. prologue: every type's loop over this thread's agents
    # r0[k] <= r < r1[k] of that type, then their delayed inputs. stage: the same in blocks
    # of BLK agents (graph sum, the type's next y or step, the protocol, the delayed
    # inputs of the block), so the arrays one pass writes and the next reads (G, W, Z)
    # stay in L1
    args = ("const Ctx<T>& c, Ptr<T>* p, const int64_t* off, const int64_t* M, "
            "const int64_t* r0, const int64_t* r1")
    L.append(f"template <typename T> static void prologue({args}) {{")
    L += [f"  prologue_{k}<T>(c, p[{k}], off[{k}], M[{k}], r0[{k}], r1[{k}]);"
          for k in range(nt)]
    L += [f"  delay_pass<T, 0, false>(c, c.n, off[{k}] + r0[{k}], off[{k}] + r1[{k}]);"
          for k in range(nt)]
    L.append("}")
    L.append(f"template <typename T, int ST, typename GF> static void stage({args}, "
             "const GF& graph_rows) {")
    L.append("  const int64_t nd = ST == 3 ? c.n + 1 : c.n;")
    for k in range(nt):
        L.append(f"  for (int64_t b = r0[{k}]; b < r1[{k}]; b += BLK) {{")
        L.append(f"    const int64_t e = std::min(b + BLK, r1[{k}]), i0 = off[{k}] + b, "
                 f"i1 = off[{k}] + e;")
        L.append("    graph_rows(i0, i1);")
        L.append(f"    stage_{k}<T, ST>(c, p[{k}], off[{k}], M[{k}], b, e);")
        L.append("    proto<T, ST>(c, p[0], i0, i1);")
        L.append("    delay_pass<T, (ST + 1) % 4, true>(c, nd, i0, i1);")
        L.append("  }")
    L.append("}")
    L.append("template <typename T> static void output(Ptr<T>* p, const int64_t* off, "
             "const int64_t* M, T* Y) {")
    L += [f"  output_{k}<T>(p[{k}], off[{k}], M[{k}], Y);" for k in range(nt)]
    L.append("}")
    return lines(L)
