// The RK4 stages of jaxsync's compiled CPU kernel (included by rk4_kernel.cc): the loops
// over agents and blocks, the RK4 stages and weights and the dispatch over agent types.
// The model enters only through the generated jaxsync_model.h (kernel/codegen.py): per
// agent type k a struct Agent<k> (its order O, the zero pattern BW of b_j = C A^j B and
// the straight-line functions y, cax, cabw, dx of its matrices) and the protocol's
// proto_dxhat, proto_dchi.
//
// Per RK4 stage and block of agents, two loops (structure of arrays, so the compiler
// vectorises them over agents) do everything local: per agent type, the agent
// x' = A_k x + B_k w: the next stage's graph column y = C_k x from x_n and the stage inputs
// so far, and at stage 4 the step (type_stage: no stage state is stored); for all types
// alike (proto), the protocol (`pscp-con`: xhat' = A xhat + B zh2 + F (zeta - C xhat),
// chi' = A chi + B w + xhat - zh1), its RK4 sum and next stage state, the history write of
// t_n (stage 1; where the ring keeps h v'(t^-), its third block, at stage 4 that of
// t_{n+1}), the next stage's own input v = -K chi and chi columns. The graph sum
// sum_j a_ij (Z_i - Z_j) is the only loop across agents (graph in rk4_kernel.cc), the
// delayed inputs a pass of their own (delay_pass).
//
// An agent's components are written out (each, below), so that every loop over agents is
// one loop of straight-line code; each sum is summed in the order the generated code and
// these templates write it (no FP contraction under -std=c++17).

// f(0), f(1), ..., f(N - 1) in this order, each index a compile-time constant
// (std::integral_constant): an agent's components as straight-line code.
template <typename F, int... I>
JAXSYNC_INLINE void each_(F&& f, std::integer_sequence<int, I...>) {
  (f(std::integral_constant<int, I>()), ...);
}
template <int N, typename F> JAXSYNC_INLINE void each(F&& f) {
  each_(f, std::make_integer_sequence<int, N>());
}

// v[j] = a[j * N + i] for j < M: one agent's components of a structure-of-arrays array.
template <int M, typename T>
JAXSYNC_INLINE void load(T* v, const T* a, int64_t N, int64_t i) {
  each<M>([&](auto j) { v[j] = a[j * N + i]; });
}

// The protocol gain K (v = -K chi, row-major q x n), read from the call's input once per
// loop: the tuner changes K, not the kernel.
template <typename T> struct Gain {
  T k[NQ][NP];
  explicit Gain(const T* K) {
    each<NQ>([&](auto r) { each<NP>([&](auto j) { k[r][j] = K[r * NP + j]; }); });
  }
};

// out = -K v, each row summed over the columns in order.
template <typename T>
JAXSYNC_INLINE void minus_K(const Gain<T>& K, const T* v, T* out) {
  each<NQ>([&](auto r) {
    T s = K.k[r][0] * v[0];
    each<NP - 1>([&](auto j) { s = s + K.k[r][j + 1] * v[j + 1]; });
    out[r] = -s;
  });
}

// The next stage's chi graph columns of agent i and its own input v = -K chi (into W, for
// the delay pass), from the next-stage values ch.
template <typename T>
JAXSYNC_INLINE void next_protocol(const Ctx<T>& c, const Gain<T>& K, int64_t i, const T* ch) {
  T vw[NQ];
  minus_K(K, ch, vw);
  T* zi = c.Z + i * NZP;
  each<NP>([&](auto j) { zi[NY + j] = ch[j]; });
  each<NQ>([&](auto j) { c.W[j * c.N + i] = vw[j]; });
}

// The next stage's y graph columns y = C_k x of agent i of type Ag from next-stage x.
template <typename Ag, typename T>
JAXSYNC_INLINE void next_y(const Ctx<T>& c, int64_t i, const T* x) {
  T yy[NY];
  Ag::y(x, yy);
  T* zi = c.Z + i * NZP;
  each<NY>([&](auto l) { zi[l] = yy[l]; });
}

// The protocol's stage ST (0 .. 3) of agents i0 <= i < i1 (the same for every agent
// type): xhat, chi, their RK4 sum and next stage state, at stage 1 the history slot of t_n
// (v_n, h v'(t_n)), v = -K chi, and the next stage's chi columns and own input v.
template <typename T, int ST>
static void proto(const Ctx<T>& c, const Ptr<T>& p, int64_t i0, int64_t i1) {
  const T* H = ST == 0 ? p.h0 : p.hs;
  const T* Cc = ST == 0 ? p.c0 : p.cs;
  const T cst = ST == 0 ? c.h / 2 : (ST == 1 ? c.h / 2 : c.h);     // next stage's step
  const T wt = (ST == 0 || ST == 3) ? c.h / 6 : c.h / 3;           // RK4 weight
  const int64_t N = c.N;
  const Gain<T> K(c.K);
#pragma GCC ivdep
  for (int64_t i = i0; i < i1; ++i) {
    T xh[NP], ch[NP], w[NQ], g[NZ], dh[NP], dc[NP];
    each<NP>([&](auto j) { xh[j] = H[j * N + i]; ch[j] = Cc[j * N + i]; });
    load<NQ>(w, c.W, N, i);
    each<NZ>([&](auto j) { g[j] = c.G[(i - i0) * NZP + j]; });
    proto_dxhat(xh, g, dh);
    proto_dchi(ch, w, xh, g, dc);
    if (ST == 0) {   // history slot of t_n: (v_n, h v'(t_n)), v = -K chi
      T hv[NQ], hm[NQ];
      minus_K(K, ch, hv);
      minus_K(K, dc, hm);
      T* slot = c.buf + (i * c.L + c.nm) * c.SW;
      each<NQ>([&](auto j) { slot[j] = hv[j]; slot[NQ + j] = c.h * hm[j]; });
      // where v' may jump at t_n (bit 2) the third block keeps h v'(t_n^-), else h v'(t_n)
      if (c.jumps && !(c.brk[i] & 4))
        each<NQ>([&](auto j) { slot[2 * NQ + j] = c.h * hm[j]; });
    }
    if (ST == 3 && c.jumps) {   // h v'(t_{n+1}^-) from stage 4, into the next slot
      T hm[NQ];
      minus_K(K, dc, hm);
      T* slot = c.buf + (i * c.L + (c.nm + 1 == c.L ? 0 : c.nm + 1)) * c.SW;
      each<NQ>([&](auto j) { slot[2 * NQ + j] = c.h * hm[j]; });
    }
    T ah[NP], ac[NP];                // the RK4 sums (at stage 1 the state is loaded)
    each<NP>([&](auto j) {
      ah[j] = (ST == 0 ? xh[j] : p.ha[j * N + i]) + wt * dh[j]; p.ha[j * N + i] = ah[j]; });
    each<NP>([&](auto j) {
      ac[j] = (ST == 0 ? ch[j] : p.ca[j * N + i]) + wt * dc[j]; p.ca[j * N + i] = ac[j]; });
    if (ST < 3) {                    // the next stage's state
      T sh[NP], sc[NP];
      each<NP>([&](auto j) {
        sh[j] = (ST == 0 ? xh[j] : p.h0[j * N + i]) + cst * dh[j]; p.hs[j * N + i] = sh[j];
      });
      each<NP>([&](auto j) {
        sc[j] = (ST == 0 ? ch[j] : p.c0[j * N + i]) + cst * dc[j]; p.cs[j * N + i] = sc[j];
      });
      next_protocol(c, K, i, sc);
    } else {                         // the step's end: stage 1 inputs of the next step
      next_protocol(c, K, i, ac);
    }
  }
}

// r + s b_j w of output row L, or r where row L of b_j is zero (the term is left out).
template <typename Ag, int J, int L, typename T>
JAXSYNC_INLINE T add_bw(T r, T s, const T (*bw)[NY]) {
  if constexpr (Ag::BW[J][L]) return r + s * bw[J][L]; else return r;
}
// r + b_j w of output row L, or r likewise.
template <typename Ag, int J, int L, typename T>
JAXSYNC_INLINE T add_bw(T r, const T (*bw)[NY]) {
  if constexpr (Ag::BW[J][L]) return r + bw[J][L]; else return r;
}

// Stage ST (0 .. 3) of the agents r0 <= r < r1 of type Ag (x' = A x + B w, y = C x; slots
// from off, M of them).
//
// Only y couples an agent to the others, so stages 1 to 3 write just the next stage's y,
// from x_n and the stage inputs w_1 .. w_s so far, by the RK4 stages written out
// (X_2 = x + h/2 k_1, X_3 = x + h/2 k_2, X_4 = x + h k_3, k_s = A X_s + B w_s) with
// r_j = C A^j x and b_j = C A^j B:
//
//     y(X_2) = r_0 + h/2 (r_1 + b_0 w_1)
//     y(X_3) = r_0 + h/2 (r_1 + b_0 w_2) + h^2/4 (r_2 + b_1 w_1)
//     y(X_4) = r_0 + h (r_1 + b_0 w_3) + h^2/2 (r_2 + b_1 w_2) + h^3/4 (r_3 + b_2 w_1)
//
// (stage 1 writes y(X_2) and the w_1 parts of the other two into the scratch S, stages 2
// and 3 add theirs; S also keeps w_1 .. w_3). Stage 4 runs the step's four RK4 stages on
// x_n and w_1 .. w_4 in registers: x_{n+1} = x + h/6 (k_1 + 2 k_2 + 2 k_3 + k_4), summed
// in that order, and writes y = C x_{n+1}. So x_{n+1} is summed as the stage-by-stage RK4
// of integrate.rk4_step sums it, and the stage outputs y agree with it to rounding (they
// are summed by powers of h), without storing a stage state per agent and stage.
template <typename T, int ST, typename Ag>
static void type_stage(const Ctx<T>& c, const Ptr<T>& p, int64_t off, int64_t M, int64_t r0,
                       int64_t r1) {
  constexpr int O = Ag::O;
  constexpr int64_t Y3 = 0, Y4 = NY, WS = 2 * NY;   // scratch rows: y3, y4 parts, w_1..w_3
  const int64_t N = c.N;
  const T h = c.h, h2 = c.h / 2, h3 = c.h / 3, h6 = c.h / 6;
  const T hh2 = c.h * c.h / 2, hh4 = c.h * c.h / 4, hhh4 = c.h * c.h * c.h / 4;
#pragma GCC ivdep
  for (int64_t r = r0; r < r1; ++r) {
    const int64_t i = off + r;
    T* zi = c.Z + i * NZP;
    T w[NQ];
    load<NQ>(w, c.W, N, i);
    if constexpr (ST == 0) {
      T x[O], ra[4][NY], bw[3][NY];
      load<O>(x, p.x0, M, r);
      Ag::cax(x, ra);
      Ag::cabw(w, bw);
      each<NY>([&](auto l) { zi[l] = ra[0][l] + h2 * add_bw<Ag, 0, l>(ra[1][l], bw); });
      each<NY>([&](auto l) {
        c.S[(Y3 + l) * N + i] = ra[0][l] + h2 * ra[1][l] + hh4 * add_bw<Ag, 1, l>(ra[2][l], bw);
      });
      each<NY>([&](auto l) {
        c.S[(Y4 + l) * N + i] = ra[0][l] + h * ra[1][l] + hh2 * ra[2][l]
            + hhh4 * add_bw<Ag, 2, l>(ra[3][l], bw);
      });
      each<NQ>([&](auto j) { c.S[(WS + j) * N + i] = w[j]; });
    } else if constexpr (ST == 1) {
      T bw[3][NY];
      Ag::cabw(w, bw);
      each<NY>([&](auto l) { zi[l] = add_bw<Ag, 0, l>(c.S[(Y3 + l) * N + i], h2, bw); });
      each<NY>([&](auto l) {
        if constexpr (Ag::BW[1][l]) c.S[(Y4 + l) * N + i] += hh2 * bw[1][l];
      });
      each<NQ>([&](auto j) { c.S[(WS + NQ + j) * N + i] = w[j]; });
    } else if constexpr (ST == 2) {
      T bw[3][NY];
      Ag::cabw(w, bw);
      each<NY>([&](auto l) { zi[l] = add_bw<Ag, 0, l>(c.S[(Y4 + l) * N + i], h, bw); });
      each<NQ>([&](auto j) { c.S[(WS + 2 * NQ + j) * N + i] = w[j]; });
    } else {          // the step: x_{n+1}, and y(x_{n+1}) for stage 1 of the next
      T x[O], wa[NQ], wb[NQ], wc[NQ];
      load<O>(x, p.x0, M, r);
      load<NQ>(wa, c.S + WS * N, N, i);
      load<NQ>(wb, c.S + (WS + NQ) * N, N, i);
      load<NQ>(wc, c.S + (WS + 2 * NQ) * N, N, i);
      T k1[O], k2[O], k3[O], k4[O], s2[O], s3[O], s4[O], ax[O];
      Ag::dx(x, wa, k1);
      each<O>([&](auto j) { s2[j] = x[j] + h2 * k1[j]; });
      Ag::dx(s2, wb, k2);
      each<O>([&](auto j) { s3[j] = x[j] + h2 * k2[j]; });
      Ag::dx(s3, wc, k3);
      each<O>([&](auto j) { s4[j] = x[j] + h * k3[j]; });
      Ag::dx(s4, w, k4);
      each<O>([&](auto j) {
        ax[j] = ((x[j] + h6 * k1[j]) + h3 * k2[j]) + h3 * k3[j] + h6 * k4[j];
        p.xa[j * M + r] = ax[j];
      });
      next_y<Ag>(c, i, ax);
    }
  }
}

// The inputs of stage 1 of agents r0 <= r < r1 of type Ag from the state (the first step
// of a call): their chi and y graph columns and own input v = -K chi.
template <typename T, typename Ag>
static void type_prologue(const Ctx<T>& c, const Ptr<T>& p, int64_t off, int64_t M,
                          int64_t r0, int64_t r1) {
  const int64_t N = c.N;
  const Gain<T> K(c.K);
  for (int64_t r = r0; r < r1; ++r) {
    const int64_t i = off + r;
    T x[Ag::O], ch[NP];
    load<Ag::O>(x, p.x0, M, r);
    load<NP>(ch, p.c0, N, i);
    next_protocol(c, K, i, ch);
    next_y<Ag>(c, i, x);
  }
}

// The outputs y = C_k x of the agents of type Ag (rows of Y of NY, packed agent order).
template <typename T, typename Ag>
static void type_output(const Ptr<T>& p, int64_t off, int64_t M, T* __restrict Y) {
  for (int64_t r = 0; r < M; ++r) {
    T x[Ag::O], yy[NY];
    load<Ag::O>(x, p.x0, M, r);
    Ag::y(x, yy);
    each<NY>([&](auto l) { Y[(off + r) * NY + l] = yy[l]; });
  }
}

// The dispatchers over the agent types, each type's agents of this thread
// r0[k] <= r < r1[k] (slots from off[k], M[k] of them). prologue: every type's inputs of
// stage 1, then their delayed inputs. stage: the same in blocks of BLK agents (graph sum,
// the type's next y or step, the protocol, the delayed inputs of the block), so the arrays
// one pass writes and the next reads (G, W, Z) stay in L1.
template <typename T>
static void prologue(const Ctx<T>& c, Ptr<T>* p, const int64_t* off, const int64_t* M,
                     const int64_t* r0, const int64_t* r1) {
  each<NT>([&](auto k) { type_prologue<T, Agent<k>>(c, p[k], off[k], M[k], r0[k], r1[k]); });
  for (int k = 0; k < NT; ++k)
    delay_pass<T, 0, false>(c, c.n, off[k] + r0[k], off[k] + r1[k]);
}

template <typename T, int ST, typename GF>
static void stage(const Ctx<T>& c, Ptr<T>* p, const int64_t* off, const int64_t* M,
                  const int64_t* r0, const int64_t* r1, const GF& graph_rows) {
  const int64_t nd = ST == 3 ? c.n + 1 : c.n;
  each<NT>([&](auto k) {
    for (int64_t b = r0[k]; b < r1[k]; b += BLK) {
      const int64_t e = std::min(b + BLK, r1[k]), i0 = off[k] + b, i1 = off[k] + e;
      graph_rows(i0, i1);
      type_stage<T, ST, Agent<k>>(c, p[k], off[k], M[k], b, e);
      proto<T, ST>(c, p[0], i0, i1);
      delay_pass<T, (ST + 1) % 4, true>(c, nd, i0, i1);
    }
  });
}

template <typename T>
static void output(Ptr<T>* p, const int64_t* off, const int64_t* M, T* Y) {
  each<NT>([&](auto k) { type_output<T, Agent<k>>(p[k], off[k], M[k], Y); });
}
