// The compiled CPU kernel of jaxsync (jaxsync/sim/kernel/): the RK4 steps n >= 2 of
// integrate.rk4_step for every sample of a batch and a whole chunk of outputs, called from
// the JAX scan through XLA's FFI (kernel.kernel_outputs) by way of the binding's library
// (rk4_binding.cc), which calls jaxsync_entry below.
//
// This file and rk4_stages.h (the RK4 stages: the loops over agents and blocks, the
// weights, the dispatch over agent types) are the part every closed loop shares. The
// kernel package generates the rest per closed loop into two includes: jaxsync_args.h
// (the struct Args of the FFI arguments, from kernel.FFI_ARGS, shared with the binding)
// and jaxsync_model.h (the model: its sizes, precision and per-type matrices as
// straight-line functions, kernel/codegen.py). It includes no XLA header: the binding is
// a library of its own, built once for all closed loops with as many agent types.
// Layouts: per sample, structure of arrays ([component][agent]) inside a call, the ring
// buffer buf[agent][slot] = (v, h v') agent-major.

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <memory>
#include <thread>
#include <type_traits>
#include <utility>
#include <vector>

#include "rk4_shared.h"
#include "jaxsync_args.h"

// the template helpers and the generated model functions, inlined into the stage loops
#define JAXSYNC_INLINE static inline __attribute__((always_inline))
#define JAXSYNC_MODEL static inline __attribute__((always_inline))
// agent type K's model (specialised in jaxsync_model.h)
template <int K> struct Agent;
#include "jaxsync_model.h"

// Per sample: the tables and scratch every stage loop reads (Ctx), and per agent type the
// state at t_n (x0) and the next one (xa), structure of arrays
// ([component][agent]); the protocol's xhat (h*) and chi (c*) likewise over all agents.
template <typename T> struct Ctx {
  int64_t N, L, n, nm;               // agents, buffer slots, step n and its slot n mod L
  T h;
  const T* K;                        // the protocol gain, v = -K chi (row-major q x n)
  const int32_t* base; const T* hw; const int32_t* flag;
  const T* u; const int32_t* arrive; const T* aw;
  T* buf; T* W; T* Z; const T* G;   // Z: the graph columns this stage writes
  T* S;                              // the agents' stage scratch (see type_stage)
  const T* Zr;                       // those the previous stage wrote (its delayed inputs)
  const int32_t* from;               // stage 1 of steps >= from takes stage 4's input
  const int32_t* bq; const T* uq;  // base, u at c = 1/2, 1 (see Team)
  int64_t SW;                        // ring columns per slot: 2 NQ, or 3 NQ (jumps)
  bool jumps;                        // the ring keeps h v'(t_k^-) too (third block)
  bool own;                          // this sample's own v' may jump (its arrivals cross)
  const int32_t* brk;                // step n's flags (bit 2: v' may jump at t_n), or null
  int32_t* xm; T* xc;                // crossing agents of step n, their w_2, w_3, w_4
};
static inline int64_t wrap(int64_t k, int64_t L) { int64_t r = k % L; return r < 0 ? r + L : r; }

template <typename T> struct Ptr {
  T* x0; T* xa; T* h0; T* hs; T* ha; T* c0; T* cs; T* ca;
};

// Delayed input of agent i at stage abscissa CI (0: c = 0, 1: c = 1/2, 2: c = 1) from the
// ring buffer buf[agent][slot] = (v, h v') (agent-major): the cubic Hermite of the interval
// [t_{n+base}, t_{n+base+1}] with weights hw[i][CI] (extrapolated for delays below one
// step); at CI = 0 with 0 < tau <= h ("birk", flag bit 1) the cubic through
// v(t_{n-2}), v(t_{n-1}), v'(t_{n-1}), v(t_n) (= vnow), weights of
// (v(t_{n-1}), h v'(t_{n-1}), v(t_n), v(t_{n-2})); tau = 0 (bit 0): vnow, the stage's own.
template <typename T, int CI>
static inline void delayed(const Ctx<T>& c, int64_t i, int64_t nm, const T* vnow, T* w) {
  const int32_t f = c.flag[i];
  const T* cw = c.hw + (i * 3 + CI) * 4;
  int64_t k0 = nm + c.base[i * 3 + CI];      // -L < base < 0 (checked on entry)
  k0 += k0 < 0 ? c.L : 0;
  const int64_t k1 = k0 + 1 == c.L ? 0 : k0 + 1;
  const T* g0 = c.buf + (i * c.L + k0) * c.SW;
  const T* g1 = c.buf + (i * c.L + k1) * c.SW;
  // the interval's end slope: h v'(t_k^-) where the ring keeps it, but past the end
  // (u > 1: extrapolation into the current step) the right one (integrate._end_slope)
  const T* e1 = g1 + ((c.jumps && !(c.u[i * 3 + CI] > T(1))) ? 2 * NQ : NQ);
  for (int j = 0; j < NQ; ++j) {
    T v = cw[0] * g0[j] + cw[1] * g0[NQ + j];
    if (CI == 0) {
      const int64_t km = k0 == 0 ? c.L - 1 : k0 - 1;
      const T* gm = c.buf + (i * c.L + km) * c.SW;
      const T vb = v + cw[2] * vnow[j] + cw[3] * gm[j];
      v = (f & 2) ? vb : v + (cw[2] * g1[j] + cw[3] * e1[j]);   // as at CI = 2
    } else {
      v += cw[2] * g1[j] + cw[3] * e1[j];
    }
    w[j] = (f & 1) ? vnow[j] : v;
  }
}

// The delayed input of stage ST of step n for agent i (W holds its own v on entry), also
// into its graph columns: the Hermite value (delayed), 0 before the arrival (query
// t_n + c h - tau < 0; at c = 1 also = 0: the left limit), and in the arrival step
// (t_n < tau < t_{n+1}, n >= 1) the moment-matched stage inputs of
// pack._arrival_weights from v, h v' at t_0 and t_1 (stage 1: w_1 = 0).
template <typename T, int ST>
static inline void delay_one(const Ctx<T>& c, int64_t n, int64_t nm, int64_t i) {
  constexpr int CI = ST == 0 ? 0 : (ST == 3 ? 2 : 1);
  T vv[NQ], ww[NQ];
  for (int j = 0; j < NQ; ++j) vv[j] = c.W[j * c.N + i];
  delayed<T, CI>(c, i, nm, vv, ww);
  const T tq = T(n + c.base[i * 3 + CI]) + c.u[i * 3 + CI];
  const bool before = CI == 2 ? tq <= T(0) : tq < T(0);
  if (before)
    for (int j = 0; j < NQ; ++j) ww[j] = T(0);
  if (ST > 0 && n == c.arrive[i]) {
    const T* cw = c.aw + (i * 3 + (ST - 1)) * 4;
    const T* s0 = c.buf + i * c.L * c.SW; const T* s1 = s0 + c.SW;
    for (int j = 0; j < NQ; ++j)
      ww[j] = cw[0] * s0[j] + cw[1] * s0[NQ + j] + cw[2] * s1[j] + cw[3] * s1[NQ + j];
  }
  for (int j = 0; j < NQ; ++j) { c.W[j * c.N + i] = ww[j]; c.Z[i * NZP + NY + NP + j] = ww[j]; }
}

// delayed() at CI = 1, 2 (no small-delay case there) and the before-arrival 0 of
// delay_one for agents i0 <= i < i1, component j (buf and zw offset by j): one loop of
// gathers from the ring buffer (its own function: the __restrict parameters tell GCC that
// the gathers do not alias the stores). Tables: base bq and u (Team); the Hermite weights
// are computed from u as kernel.tables computes hw (fewer loads than reading them).
// With J (a ring of 3 NQ columns per slot, SW) the interval's end slope is h v'(t_k^-)
// but past the end (u > 1), as in delayed().
template <typename T, int CI, bool J>
__attribute__((noinline)) static void lookup(
    const T* __restrict buf, const int32_t* __restrict bq, const T* __restrict uq,
    const int32_t* __restrict fl, T* __restrict w, T* __restrict zw,
    int64_t i0, int64_t i1, int64_t L, int64_t nm, int64_t n, int64_t SW) {
  for (int64_t i = i0; i < i1; ++i) {
    int64_t k0 = nm + bq[i];
    k0 += k0 < 0 ? L : 0;
    const int64_t k1 = k0 + 1 == L ? 0 : k0 + 1;
    const int64_t a0 = (i * L + k0) * SW, a1 = (i * L + k1) * SW;
    const T u = uq[i], u2 = u * u, u3 = u * u * u;   // kernel.tables' hw
    const int64_t e1 = a1 + (J && !(u > T(1)) ? 2 * NQ : NQ);
    const T v = (T(2) * u3 - T(3) * u2 + T(1)) * buf[a0] + (u3 - T(2) * u2 + u) * buf[a0 + NQ]
        + (T(-2) * u3 + T(3) * u2) * buf[a1] + (u3 - u2) * buf[e1];
    const T tq = T(n + bq[i]) + u;
    const bool before = CI == 2 ? tq <= T(0) : tq < T(0);
    const T o = before ? T(0) : ((fl[i] & 1) ? w[i] : v);
    w[i] = o; zw[i * NZP] = o;
  }
}

#include "rk4_crossing.h"

// The delayed inputs of stage ST of step n for agents i0 <= i < i1 (delay_one), a pass
// of its own (per-agent buffer reads would keep the stage loops from vectorising).
// Without REUSE (the first stage of a call): a scalar loop. Stages 2 and 4: lookup, a
// vectorised loop of gathers, and delay_one for the arrival step. Two of a step's four
// passes take the previous pass's values (its graph columns, Zr) in a vectorised loop
// and recompute only the exceptions: stage 3 queries the point stage 2
// does (c = 1/2, the same history), so it takes stage 2's input but for tau = 0 (its own
// value) and the arrival step; stage 1 of step n + 1 queries t_{n+1} - tau as stage 4 of
// step n did and takes its input from step c.from[i] on (the look-ups agree entry for
// entry: same interval, u and weights, not a small delay; the query past 0, where stage
// 4 has its left limit 0) but in the step after the arrival (stage 4's was the arrival's).
template <typename T, int ST, bool REUSE>
static void delay_pass(const Ctx<T>& c, int64_t n, int64_t i0, int64_t i1) {
  const int64_t nm = wrap(n, c.L);
  const T* __restrict zr = c.Zr + NY + NP;
  T* __restrict zw = c.Z + NY + NP;
  const int32_t* __restrict fl = c.flag; const int32_t* __restrict ar = c.arrive;
  const int32_t* __restrict fr = c.from; const int32_t n32 = (int32_t)n;
  const int32_t* __restrict xm = c.xm;         // the crossings of step n - 1 (jumps)
  if (REUSE && ST == 2) {
    for (int j = 0; j < NQ; ++j) {
      T* __restrict w = c.W + j * c.N;
      for (int64_t i = i0; i < i1; ++i) {
        const T own = w[i], prev = zr[i * NZP + j];   // both loaded: the loop vectorises
        const T v = (fl[i] & 1) ? own : prev;
        w[i] = v; zw[i * NZP + j] = v;
      }
    }
    for (int64_t i = i0; i < i1; ++i)
      if (ar[i] == n) delay_one<T, ST>(c, n, nm, i);
    if (c.jumps)
      for (int64_t i = i0; i < i1; ++i)
        if (c.xm[i]) set_input(c, i, c.xc + (i * 3 + 1) * NQ);
  } else if (REUSE && ST == 0 && c.jumps) {   // nor after a crossing (stage 4's was C_4)
    for (int j = 0; j < NQ; ++j) {
      T* __restrict w = c.W + j * c.N;
      for (int64_t i = i0; i < i1; ++i) {
        const bool take = (n32 >= fr[i]) & (n32 - 1 != ar[i]) & (xm[i] == 0);
        const T own = w[i], prev = zr[i * NZP + j];
        const T v = take ? prev : own;
        w[i] = v; zw[i * NZP + j] = v;
      }
    }
    for (int64_t i = i0; i < i1; ++i)
      if (n32 < fr[i] || n32 - 1 == ar[i] || xm[i]) delay_one<T, ST>(c, n, nm, i);
  } else if (REUSE && ST == 0) {
    for (int j = 0; j < NQ; ++j) {
      T* __restrict w = c.W + j * c.N;
      for (int64_t i = i0; i < i1; ++i) {
        const bool take = (n32 >= fr[i]) & (n32 - 1 != ar[i]);   // no branch
        const T own = w[i], prev = zr[i * NZP + j];
        const T v = take ? prev : own;
        w[i] = v; zw[i * NZP + j] = v;
      }
    }
    for (int64_t i = i0; i < i1; ++i)
      if (n32 < fr[i] || n32 - 1 == ar[i]) delay_one<T, ST>(c, n, nm, i);
  } else if (REUSE) {        // stages 2, 4: delayed() at CI = 1, 2 as one gathering loop
    constexpr int CI = ST == 3 ? 2 : 1;
    const int64_t N = c.N;
    for (int j = 0; j < NQ; ++j)
      if (c.jumps)
        lookup<T, CI, true>(c.buf + j, c.bq + (CI - 1) * N, c.uq + (CI - 1) * N, fl,
                            c.W + j * N, zw + j, i0, i1, c.L, nm, n, c.SW);
      else
        lookup<T, CI, false>(c.buf + j, c.bq + (CI - 1) * N, c.uq + (CI - 1) * N, fl,
                             c.W + j * N, zw + j, i0, i1, c.L, nm, n, c.SW);
    for (int64_t i = i0; i < i1; ++i)
      if (ar[i] == n) delay_one<T, ST>(c, n, nm, i);
    if (c.jumps)                              // the step's crossings (integrate._crossing)
      for (int64_t i = i0; i < i1; ++i) {
        if (ST == 1) crossing<T>(c, n, nm, i);
        if (c.xm[i]) set_input(c, i, c.xc + (i * 3 + (ST == 1 ? 0 : 2)) * NQ);
      }
  } else {
    for (int64_t i = i0; i < i1; ++i) delay_one<T, ST>(c, n, nm, i);
  }
}

#include "rk4_stages.h"

// G_i = deg_i Z_i - sum_{e in row i} a_e Z_{src_e} for rows i0 <= i < i1 (into G's rows
// i - i0: one block of a stage): rows of NZP columns (padding is 0)
template <typename T>
static void graph(int64_t i0, int64_t i1, const int64_t* rp, const int32_t* src, const T* wg,
                  const T* dg, const T* __restrict Z, T* __restrict G) {
  for (int64_t i = i0; i < i1; ++i) {
    T acc[NZP];
    for (int j = 0; j < NZP; ++j) acc[j] = dg[i] * Z[i * NZP + j];
    for (int64_t e = rp[i]; e < rp[i + 1]; ++e) {
      const T ae = wg[e]; const T* zj = Z + (int64_t)src[e] * NZP;
      for (int j = 0; j < NZP; ++j) acc[j] -= ae * zj[j];
    }
    for (int j = 0; j < NZP; ++j) G[(i - i0) * NZP + j] = acc[j];
  }
}

// Does any state entry of a sample leave [-thr, thr] (or is not finite)? batch.py's
// divergence test: max |entry| > GROWTH max(size(0), 1), or not finite.
template <typename T>
static int out_of(const T* __restrict v, int64_t m, T thr) {
  int bad = 0;                               // an int (not bool) flag: the loop vectorises
  for (int64_t r = 0; r < m; ++r) bad |= !(std::abs(v[r]) <= thr);
  return bad;
}
template <typename T>
static bool diverged(const Ptr<T>* p, const int64_t* M, int64_t N, T thr) {
  int bad = out_of<T>(p[0].h0, N * NP, thr) | out_of<T>(p[0].c0, N * NP, thr);
  for (int k = 0; k < NT; ++k) bad |= out_of<T>(p[k].x0, M[k] * ORD[k], thr);
  return bad != 0;
}

// The sync error of metrics.sync_error: max over output components of
// max_i y_i - min_i y_i over the sample's valid agents.
template <typename T>
static T sync_error(const T* Y, const int32_t* valid, int64_t N) {
  T hi[NY], lo[NY];
  for (int j = 0; j < NY; ++j) { hi[j] = -std::numeric_limits<T>::infinity();
                                 lo[j] = std::numeric_limits<T>::infinity(); }
  for (int64_t i = 0; i < N; ++i)
    if (valid[i])
      for (int j = 0; j < NY; ++j) { hi[j] = std::max(hi[j], Y[i * NY + j]);
                                     lo[j] = std::min(lo[j], Y[i * NY + j]); }
  T e = -std::numeric_limits<T>::infinity();
  for (int j = 0; j < NY; ++j) {
    const T d = hi[j] - lo[j];
    if (d != d) return d;                    // NaN propagates, as in jnp.max
    e = std::max(e, d);
  }
  return e;
}

// A reusable barrier for the threads of one team (spinning, then yielding).
struct Barrier {
  std::atomic<int> count{0}, gen{0};
  int n;
  explicit Barrier(int n_) : n(n_) {}
  void wait() {
    if (n == 1) return;
    const int g = gen.load(std::memory_order_acquire);
    if (count.fetch_add(1, std::memory_order_acq_rel) == n - 1) {
      count.store(0, std::memory_order_relaxed);
      gen.store(g + 1, std::memory_order_release);
    } else {
      for (int spin = 0; gen.load(std::memory_order_acquire) == g;)
        if (spin < 200000) ++spin; else std::this_thread::yield();
    }
  }
};

// What the threads of one team share while they run one sample: the scratch arrays
// (state and next state per type; state, stage state and RK4 sum for xhat, chi; the
// agents' stage scratch S (see type_stage in rk4_stages.h); delayed inputs W; two
// sets of graph columns Z, written by one stage and read by the next one's graph sum;
// outputs Y; the receiver-sorted edges' row starts; the per-agent look-up tables) and the
// flag. The graph sums are per thread and block (run_sample's gblk).
//
// Where delays move, the look-up of the step (install): tb, tu, thw, tfl as the call's
// base, u, hw, flag of one step, and tar (no arrival step: -1). Where v' may jump, the
// crossing agents of the step (xm) and their inputs (xc).
template <typename T> struct Team {
  std::vector<T> X, P, W, S, Z, Y;
  std::vector<int64_t> rp;            // per graph of the sample, its rows' first edges
  std::vector<int32_t> from, bq;      // bq, uq: base, u at CI = 1, 2 as [CI - 1][agent]
  std::vector<T> uq;
  std::vector<int32_t> tb, tfl, tar, xm;
  std::vector<T> tu, thw, xc;
  Barrier bar;
  std::atomic<int> dead{0};
  Team(int64_t nx, int64_t N, int n, int64_t G) : X(2 * nx), P(6 * N * NP), W(N * NQ),
      S(N * (2 * NY + 3 * NQ)),
      Z(2 * N * NZP, T(0)), Y(N * NY), rp(G * (N + 1)), from(N), bq(2 * N),
      uq(2 * N), tb(3 * N), tfl(N), tar(N, -1), xm(N, 0), tu(3 * N), thw(12 * N),
      xc(3 * N * NQ), bar(n) {}
};

// The look-up of one step for agents i0 <= i < i1 of a sample whose delays move, from
// the step's delays in steps r (N, 3) at the stage abscissae c = 0, 1/2, 1 (the law's
// own, steps.moving_tables): pack.stage_lookup (r snapped to the grid within 1e-9
// relative; base = min(floor(c - r), -1), u = c - r - base) and schedules.step_delays'
// flags (tau = 0 at every stage of a real agent; stage 1 of 0 < tau <= h), then the
// tables kernel.tables makes of constant delays.
template <typename T>
static void install(Team<T>& tm, int64_t N, const T* vr, const int32_t* valid, int64_t i0,
                    int64_t i1) {
  for (int64_t i = i0; i < i1; ++i) {
    T bs[3], us[3];
    bool zero = true;
    for (int ci = 0; ci < 3; ++ci) {
      T r = vr[i * 3 + ci];
      const T rr = std::nearbyint(r);
      r = std::abs(r - rr) < T(1e-9) * std::max(T(1), r) ? rr : r;
      const T q = T(0.5 * ci) - r;
      bs[ci] = std::min(std::floor(q), T(-1));
      us[ci] = q - bs[ci];
      zero = zero && r == T(0);
    }
    const bool exact = zero && valid[i], birk = bs[0] == T(-1) && !exact;
    tm.tfl[i] = (int32_t)exact | ((int32_t)birk << 1);
    for (int ci = 0; ci < 3; ++ci) {
      const T u = us[ci], u2 = u * u, u3 = u * u * u;
      tm.tb[i * 3 + ci] = (int32_t)bs[ci]; tm.tu[i * 3 + ci] = u;
      T* w = tm.thw.data() + (i * 3 + ci) * 4;
      if (ci == 0 && birk) {
        w[0] = T(1) - u2; w[1] = u - u3; w[2] = T(0.5) * (u2 + u3); w[3] = T(0.5) * (u2 - u3);
      } else {
        w[0] = T(2) * u3 - T(3) * u2 + T(1); w[1] = u3 - T(2) * u2 + u;
        w[2] = T(-2) * u3 + T(3) * u2; w[3] = u3 - u2;
      }
      if (ci > 0) { tm.bq[(ci - 1) * N + i] = (int32_t)bs[ci]; tm.uq[(ci - 1) * N + i] = u; }
    }
  }
}

// Thread `tid` of a team of `nth` runs sample s: per agent type its share of that type's
// agents r0[k] <= r < r1[k] (contiguous, so every loop stays one vectorised loop), one
// barrier after each RK4 stage (the next graph sum reads every agent's columns); thread 0
// does the per-output divergence test, y and sync error between two barriers. Only the
// sample's own agents are stepped: network.pack puts each type's real agents first in its
// slots and the padded ones after them (zero state, which stepping keeps at zero; the
// padded edges, weight 0, run from slot 0 to the last slot). The padded slots' state, graph
// columns and inputs are zeroed in the team's scratch, which held the previous sample
// (a stale Inf there would make a weight-0 edge's term NaN), and the results keep them
// as they came.
template <typename T>
static void run_sample(Args<T>& a, int64_t s, int64_t n0, int64_t steps, T h, Team<T>& tm,
                       int tid, int nth, const int64_t* off, int64_t nx) {
  const int64_t N = a.N, E = a.E, L = a.L;
  const int32_t* vs = a.valid + s * N;
  int64_t r0[NT], r1[NT], used[NT];          // used[k]: slots up to the last real agent
  for (int k = 0; k < NT; ++k) {
    int64_t m = a.slots[k];
    while (m > 0 && !vs[off[k] + m - 1]) --m;
    used[k] = m;
    r0[k] = m * tid / nth;
    r1[k] = m * (tid + 1) / nth;
  }
  tm.bar.wait();                             // the team's scratch is free
  Ptr<T> p[NT];
  int64_t xo = 0;
  for (int k = 0; k < NT; ++k) {
    const int64_t M = a.slots[k], o = ORD[k];
    p[k].x0 = tm.X.data() + xo; p[k].xa = tm.X.data() + nx + xo;
    T* P = tm.P.data();
    p[k].h0 = P; p[k].hs = P + N * NP; p[k].ha = P + 2 * N * NP;
    p[k].c0 = P + 3 * N * NP; p[k].cs = P + 4 * N * NP; p[k].ca = P + 5 * N * NP;
    const T* xk = a.x[k] + s * M * o;
    for (int64_t r = r0[k]; r < r1[k]; ++r)
      for (int64_t j = 0; j < o; ++j) p[k].x0[j * M + r] = xk[r * o + j];
    xo += M * o;
  }
  T* xh = a.xhat + s * N * NP; T* ch = a.chi + s * N * NP;
  for (int k = 0; k < NT; ++k)
    for (int64_t i = off[k] + r0[k]; i < off[k] + r1[k]; ++i)
      for (int j = 0; j < NP; ++j) { p[0].h0[j * N + i] = xh[i * NP + j];
                                     p[0].c0[j * N + i] = ch[i * NP + j]; }
  // the sample's graphs (G of them: a schedule's; the step's from gidx) and, where delays
  // or graphs move (Tv > 0), its per-step tables
  const int64_t G = a.src_dims.d[1], Tv = a.gidx_dims.d[1];
  const bool moving = Tv > 0, varies = moving && (a.vary[s] & 1);
  const int32_t* src = a.src + s * G * E;
  const T* wg = a.wgt + s * G * E; const T* dg = a.deg + s * G * N;
  const int64_t* rp = tm.rp.data();
  auto use_graph = [&](int64_t g) {
    src = a.src + (s * G + g) * E; wg = a.wgt + (s * G + g) * E; dg = a.deg + (s * G + g) * N;
    rp = tm.rp.data() + g * (N + 1);
  };
  auto install_step = [&](int64_t t) {        // this thread's agents, step t of the call
    if (!varies) return;
    const T* vr = a.vr + (s * Tv + t) * N * 3;
    for (int k = 0; k < NT; ++k) install<T>(tm, N, vr, vs, off[k] + r0[k], off[k] + r1[k]);
  };
  if (tid == 0) {
    for (int64_t g = 0; g < G; ++g) {
      const int32_t* dst = a.dst + (s * G + g) * E;
      int64_t* r = tm.rp.data() + g * (N + 1);
      for (int64_t i = 0, e = 0; i <= N; ++i) { while (e < E && dst[e] < i) ++e; r[i] = e; }
    }
    const int32_t* bs = a.base + s * N * 3; const T* us = a.u + s * N * 3;
    const T* hs = a.hw + s * N * 12; const int32_t* fs = a.flag + s * N;
    for (int64_t i = 0; i < N; ++i)              // contiguous, for delay_pass
      for (int ci = 1; ci < 3; ++ci) {
        tm.bq[(ci - 1) * N + i] = bs[i * 3 + ci]; tm.uq[(ci - 1) * N + i] = us[i * 3 + ci];
      }
    for (int64_t i = 0; i < N; ++i) {            // see delay_pass
      const int64_t b = bs[i * 3];
      const bool fuse = fs[i] == 0 && bs[i * 3 + 2] == b + 1 && us[i * 3 + 2] == us[i * 3]
          && std::equal(hs + i * 12, hs + i * 12 + 4, hs + i * 12 + 8);
      tm.from[i] = std::numeric_limits<int32_t>::max();
      const T ui = us[i * 3];
      if (!fuse || !(ui >= T(0) && ui < T(2))) continue;
      int64_t f = std::max<int64_t>(0, -b);    // the first step whose query is past 0
      for (int t = 0; t < 4 && f > 0 && T(f - 1 + b) + ui > T(0); ++t) --f;
      for (int t = 0; t < 4 && !(T(f + b) + ui > T(0)); ++t) ++f;
      if (T(f + b) + ui > T(0) && (f == 0 || !(T(f - 1 + b) + ui > T(0)))) tm.from[i] = (int32_t)f;
    }
    // where delays move, stage 1 makes its own look-up (each step's table is its own);
    // where v' may jump, stage 1 after a crossing too (delay_pass)
    if (varies) std::fill(tm.from.begin(), tm.from.end(), std::numeric_limits<int32_t>::max());
    tm.dead = a.div_in[s] != 0;
    for (int k = 0; k < NT; ++k) {             // the padded slots: zero, never stepped
      const int64_t M = a.slots[k], i0 = off[k] + used[k], i1 = off[k] + M;
      for (int64_t j = 0; j < ORD[k]; ++j)
        for (int64_t r = used[k]; r < M; ++r) p[k].x0[j * M + r] = p[k].xa[j * M + r] = T(0);
      for (int64_t j = 0; j < 6 * NP; ++j)
        std::fill(tm.P.data() + j * N + i0, tm.P.data() + j * N + i1, T(0));
      for (int64_t j = 0; j < NQ; ++j)
        std::fill(tm.W.data() + j * N + i0, tm.W.data() + j * N + i1, T(0));
      for (int64_t h2 = 0; h2 < 2; ++h2)     // both sets of graph columns
        std::fill(tm.Z.data() + (h2 * N + i0) * NZP, tm.Z.data() + (h2 * N + i1) * NZP, T(0));
    }
  }
  Ctx<T> c{};                                // Zr is set per stage (sweep)
  c.N = N; c.L = L; c.h = h; c.K = a.K; c.base = a.base + s * N * 3; c.hw = a.hw + s * N * 12;
  c.flag = a.flag + s * N; c.buf = a.buf + s * L * N * a.SW; c.W = tm.W.data();
  c.SW = a.SW; c.jumps = moving && a.SW == 3 * NQ; c.own = moving && (a.vary[s] & 2);
  c.brk = nullptr; c.xm = tm.xm.data(); c.xc = tm.xc.data();
  c.S = tm.S.data();
  alignas(64) T gblk[BLK * NZP];            // the graph sums of one block (stage)
  c.G = gblk;
  c.u = a.u + s * N * 3; c.arrive = a.arrive + s * N; c.aw = a.aw + s * N * 12;
  c.from = tm.from.data(); c.bq = tm.bq.data(); c.uq = tm.uq.data();
  if (varies) {
    c.base = tm.tb.data(); c.u = tm.tu.data(); c.hw = tm.thw.data(); c.flag = tm.tfl.data();
    c.arrive = tm.tar.data();                  // a moving delay has no arrival step
  }
  T* Zw = tm.Z.data(); T* Zr = tm.Z.data() + N * NZP;   // written / read by the graph sum
  tm.bar.wait();
  bool dead = tm.dead;
  auto sweep = [&](auto st) {                // one stage: graph sum, stage loops, barrier
    constexpr int ST = decltype(st)::value;
    c.Z = Zw; c.Zr = Zr;
    stage<T, ST>(c, p, off, a.slots, r0, r1, [&](int64_t i0, int64_t i1) {
      graph<T>(i0, i1, rp, src, wg, dg, Zr, gblk); });
    std::swap(Zw, Zr);
    tm.bar.wait();
  };
  if (steps > 0 && a.nout > 0 && !dead) {
    install_step(0);
    c.n = n0; c.nm = wrap(n0, L); c.Z = Zw; prologue<T>(c, p, off, a.slots, r0, r1);
    std::swap(Zw, Zr);
    tm.bar.wait();
  }
  const T thr = a.thr[s], sthr = a.sthr[s];
  int32_t last = a.last[s];                  // t_sync's last violation (thread 0's)
  for (int64_t k_out = 0; k_out < a.nout; ++k_out) {
    const int64_t n1 = n0 + k_out * steps;
    for (int64_t step = 0; step < steps && !dead; ++step) {
      c.n = n1 + step; c.nm = wrap(c.n, L);
      const int64_t t = k_out * steps + step;   // the step's row of the call's tables
      if (moving) {
        if (c.jumps) c.brk = a.vflag + (s * Tv + t) * N;
        use_graph(a.gidx[s * Tv + t]);
      }
      sweep(std::integral_constant<int, 0>()); sweep(std::integral_constant<int, 1>());
      sweep(std::integral_constant<int, 2>());
      // stage 4's sweep computes stage 1's inputs of the next step: its look-up
      if (t + 1 < a.nout * steps) install_step(t + 1);
      sweep(std::integral_constant<int, 3>());
      for (int k = 0; k < NT; ++k) {            // the new state (types), RK4 sum (protocol)
        std::swap(p[k].x0, p[k].xa); std::swap(p[k].h0, p[k].ha); std::swap(p[k].c0, p[k].ca);
      }
      // t_sync at the step's resolution (scan.tracked): the sync error at t_{n+1}, from
      // the new state, which the next step's stages only read
      if (tid == 0) {
        output<T>(p, off, a.slots, tm.Y.data());
        if (sync_error<T>(tm.Y.data(), a.valid + s * N, N) >= sthr) last = (int32_t)(c.n + 1);
      }
    }
    if (tid == 0) {
      if (!dead && diverged<T>(p, a.slots, N, thr)) {      // frozen at zero from here
        dead = true;
        for (int k = 0; k < NT; ++k) std::fill(p[k].x0, p[k].x0 + a.slots[k] * ORD[k], T(0));
        std::fill(p[0].h0, p[0].h0 + N * NP, T(0)); std::fill(p[0].c0, p[0].c0 + N * NP, T(0));
        std::fill(c.buf, c.buf + L * N * a.SW, T(0));
      }
      T* ys = a.record_y ? a.y + (s * a.nout + k_out) * N * NY : tm.Y.data();
      if (dead) {
        std::fill(ys, ys + N * NY, T(0));
        a.e[s * a.nout + k_out] = std::numeric_limits<T>::quiet_NaN();
      } else {
        output<T>(p, off, a.slots, ys);
        a.e[s * a.nout + k_out] = sync_error<T>(ys, a.valid + s * N, N);
      }
      tm.dead = dead;
    }
    if (nth > 1) { tm.bar.wait(); dead = tm.dead; }
  }
  if (tid == 0) { a.div[s] = dead; a.last[s] = last; }
  for (int k = 0; k < NT; ++k) {
    const int64_t M = a.slots[k], o = ORD[k];
    T* xk = a.x[k] + s * M * o;
    for (int64_t r = r0[k]; r < r1[k]; ++r)
      for (int64_t j = 0; j < o; ++j) xk[r * o + j] = p[k].x0[j * M + r];
  }
  for (int k = 0; k < NT; ++k)
    for (int64_t i = off[k] + r0[k]; i < off[k] + r1[k]; ++i)
      for (int j = 0; j < NP; ++j) { xh[i * NP + j] = p[0].h0[j * N + i];
                                     ch[i * NP + j] = p[0].c0[j * N + i]; }
}

// Per sample: nout outputs of `steps` RK4 steps each from step n0 (>= 2 where steps > 0),
// t_sync's last violation updated after every step; after each output, the divergence
// test (a diverged sample's state and history are set to 0 and it is not stepped again:
// its zero state would stay zero), its y (if recorded) and its sync error (NaN once
// diverged), as scan.scan_outputs does for the JAX step.
// `threads` threads in teams of `team`: the teams take the samples in turn, a team's
// threads split each sample's agents (team 1: one thread per sample).
template <typename T>
static const char* run(Args<T>& a, int64_t n0, int64_t steps, T h, int64_t threads,
                       int64_t team) {
  const int64_t N = a.N, E = a.E, L = a.L;
  if (steps < 0 || (steps > 0 && a.nout > 0 && n0 < 2))
    return "jaxsync kernel: steps 0 and 1 belong to the JAX step";
  if (L < 2) return "jaxsync kernel: history buffer too short";
  if (threads < 1 || team < 1 || threads % team)
    return "jaxsync kernel: threads must be a multiple of team";
  int64_t off[NT + 1]; off[0] = 0;
  for (int k = 0; k < NT; ++k) off[k + 1] = off[k] + a.slots[k];
  if (off[NT] != N) return "jaxsync kernel: agent count mismatch";
  for (int64_t i = 0; i < a.S * N * 3; ++i)        // every history read stays in the buffer
    if (a.base[i] < 1 - L || a.base[i] > -1)
      return "jaxsync kernel: a delay exceeds the history buffer";
  const int64_t G = a.src_dims.d[1], Tv = a.gidx_dims.d[1];
  for (int64_t s = 0; s < a.S * G; ++s)
    for (int64_t e = 0; e < E; ++e) {
      const int32_t sj = a.src[s * E + e], di = a.dst[s * E + e];
      if (sj < 0 || sj >= N || di < 0 || di >= N || (e && di < a.dst[s * E + e - 1]))
        return "jaxsync kernel: edges not sorted by receiver";
    }
  if (Tv > 0) {                              // delays or graphs that move: per-step tables
    if (Tv < a.nout * steps || a.vary_dims.count != a.S
        || (a.SW == 3 * NQ && a.vflag_dims.count != a.S * Tv * N))
      return "jaxsync kernel: the per-step tables do not cover the call";
    for (int64_t k = 0; k < a.S * Tv; ++k)
      if (a.gidx[k] < 0 || a.gidx[k] >= G) return "jaxsync kernel: no such graph";
    for (int64_t s = 0; s < a.S; ++s) {
      if (!(a.vary[s] & 1)) continue;
      if (a.vr_dims.count != a.S * Tv * N * 3)
        return "jaxsync kernel: the per-step delay tables do not cover the call";
      // every history read of a real agent stays in the buffer: 0 <= r <= L - 1 (base
      // >= 1 - L; a padded agent's law values are harmless ones, never read)
      const T* vr = a.vr + s * Tv * N * 3;
      const int32_t* vs = a.valid + s * N;
      int bad = 0;
      for (int64_t k = 0; k < Tv * N * 3; ++k)
        bad |= vs[(k / 3) % N] && !(vr[k] >= T(0) && vr[k] <= T(L - 1));
      if (bad) return "jaxsync kernel: a delay exceeds the history buffer";
    }
  }
  int64_t nx = 0; for (int k = 0; k < NT; ++k) nx += a.slots[k] * ORD[k];
  const int64_t teams = std::max<int64_t>(1, std::min<int64_t>(threads / team, a.S));
  std::vector<std::unique_ptr<Team<T>>> tms;
  for (int64_t t = 0; t < teams; ++t)
    tms.emplace_back(new Team<T>(nx, N, (int)team, a.src_dims.d[1]));
  auto work = [&](int64_t t, int tid) {
    for (int64_t s = t; s < a.S; s += teams)
      run_sample<T>(a, s, n0, steps, h, *tms[t], tid, (int)team, off, nx);
  };
  // start every thread before any works: if one cannot be started, the others are sent
  // home and the main thread runs every sample alone (no barrier waits for a missing one)
  std::atomic<int> go{0};                    // 0 wait, 1 work, 2 return
  std::vector<std::thread> pool;
  bool started = true;
  try {
    for (int64_t w = 1; w < teams * team; ++w)
      pool.emplace_back([&, w] {
        int g;
        while ((g = go.load(std::memory_order_acquire)) == 0) std::this_thread::yield();
        if (g == 1) work(w / team, (int)(w % team));
      });
  } catch (const std::exception&) {
    started = false;
  }
  go.store(started ? 1 : 2, std::memory_order_release);
  if (started) work(0, 0);
  for (auto& th : pool) th.join();
  if (!started) {
    Team<T> one(nx, N, 1, a.src_dims.d[1]);
    for (int64_t s = 0; s < a.S; ++s) run_sample<T>(a, s, n0, steps, h, one, 0, 1, off, nx);
  }
  return nullptr;
}

// The sizes of a call from its arguments' shapes, the shapes checked, then run; nullptr,
// or what is wrong with the call.
template <typename T>
static const char* entry(Args<T>& a) {
  a.S = a.buf_dims.d[0];
  a.N = a.buf_dims.d[1];
  a.L = a.buf_dims.d[2];
  a.E = a.src_dims.d[2];
  a.SW = a.buf_dims.d[3];
  if (a.SW != 2 * NQ && a.SW != 3 * NQ) return "jaxsync kernel: the history ring's width";
  a.nout = a.e_dims.d[1];
  a.record_y = a.y_dims.count > 0;
  for (int k = 0; k < NT; ++k) a.slots[k] = a.x_dims[k].d[1];
  if (a.K_dims.count != NQ * NP)
    return "jaxsync kernel: K has the wrong shape";
  if (a.e_dims.d[0] != a.S || a.thr_dims.count != a.S || a.div_in_dims.count != a.S
      || a.sthr_dims.count != a.S || a.last_dims.count != a.S
      || a.valid_dims.count != a.S * a.N
      || (a.record_y && a.y_dims.count != a.S * a.nout * a.N * NY))
    return "jaxsync kernel: output or mask shapes mismatch";
  return run<T>(a, a.n[0], a.nsteps[0], (T)a.h, a.threads, a.team);
}

// The model's entry, called by the binding's FFI handler (rk4_binding.cc) with the call's
// arguments: nullptr on success, else the error (a static string).
extern "C" const char* jaxsync_entry(void* a) { return entry<Real>(*static_cast<Args<Real>*>(a)); }
