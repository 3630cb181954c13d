// The steps that cross a breakpoint of the history, in jaxsync's compiled CPU kernel
// (included by rk4_kernel.cc before delay_pass): where v' may jump on the step grid
// (switching graphs, delays that jump) the ring keeps both one-sided derivatives of v,
// and a step whose query t - tau_i crosses a slot where they differ integrates the two
// Hermite cubics' moments exactly, as integrate._crossing does for the JAX step.

// Agent i's stage input w (and its graph columns) set to w[0 .. NQ).
template <typename T>
static inline void set_input(const Ctx<T>& c, int64_t i, const T* w) {
  for (int j = 0; j < NQ; ++j) { c.W[j * c.N + i] = w[j]; c.Z[i * NZP + NY + NP + j] = w[j]; }
}

// 3-point Gauss-Legendre nodes and weights on [0, 1] (integrate._GAUSS)
static const double GAUSS_X[3] = {0.5 - 0.5 * 0.7745966692414834, 0.5,
                                  0.5 + 0.5 * 0.7745966692414834};
static const double GAUSS_W[3] = {5.0 / 18.0, 8.0 / 18.0, 5.0 / 18.0};

// Does agent i's query t - tau_i cross a breakpoint of its history inside step n (a ring
// of 3 NQ columns)? integrate._crossing: a slot t_k (k = n + base_0 + 1) where the two
// one-sided derivatives differ, or t_k = 0 where the sample's own v' may jump, between
// the queries at c = 0 and c = 1 (delays of at least one step), not the arrival step.
// Then c.xm[i] = 1 and c.xc[i] the stage inputs w_2, w_3, w_4 that make RK4 integrate the
// moments mu_j = int_0^1 (1 - theta)^j / j! w (j = 0, 1, 2) of the two Hermite cubics
// exactly (Gauss sums on each), given stage 1's input w_1 (the scratch S of type_stage).
template <typename T>
static void crossing(const Ctx<T>& c, int64_t n, int64_t nm, int64_t i) {
  c.xm[i] = 0;
  const int64_t b0 = c.base[i * 3], b2 = c.base[i * 3 + 2], ks = b0 + 1;
  const T u0 = c.u[i * 3], u2 = c.u[i * 3 + 2];
  if (!(b0 <= -2 && u0 > T(0) && b2 == ks && u2 > T(0)) || n + ks < 0 || n == c.arrive[i])
    return;
  const T* ga = c.buf + (i * c.L + wrap(nm + b0, c.L)) * c.SW;
  const T* gk = c.buf + (i * c.L + wrap(nm + ks, c.L)) * c.SW;
  const T* gb = c.buf + (i * c.L + wrap(nm + ks + 1, c.L)) * c.SW;
  bool kink = n + ks == 0 && c.own;
  for (int j = 0; j < NQ; ++j) kink |= gk[NQ + j] != gk[2 * NQ + j];
  if (!kink) return;
  const T rate = (T(b2) + u2) - (T(b0) + u0);       // d(query) / d(theta), about 1
  const T cut = std::min(std::max((T(1) - u0) / rate, T(0)), T(1));   // the crossing
  const bool a_on = n + b0 >= 0;                      // else before 0: nothing
  T mu[3][NQ] = {};
  for (int piece = 0; piece < 2; ++piece) {
    const T lo = piece ? cut : T(0), width = piece ? T(1) - cut : cut;
    const bool on = piece ? true : a_on;
    const T* g0 = piece ? gk : ga; const T* g1 = piece ? gb : gk;
    const T shift = piece ? T(1) : T(0);
    for (int q = 0; q < 3; ++q) {
      const T th = lo + width * T(GAUSS_X[q]);
      const T uu = u0 + th * rate - shift, uu2 = uu * uu, uu3 = uu * uu * uu;
      const T om = T(1) - th, wq = width * T(GAUSS_W[q]);
      for (int j = 0; j < NQ; ++j) {
        const T v = (T(2) * uu3 - T(3) * uu2 + T(1)) * g0[j]
            + (uu3 - T(2) * uu2 + uu) * g0[NQ + j] + (T(-2) * uu3 + T(3) * uu2) * g1[j]
            + (uu3 - uu2) * g1[2 * NQ + j];
        const T val = (on ? v : T(0)) * wq;
        mu[0][j] += val; mu[1][j] += om * val; mu[2][j] += T(0.5) * om * om * val;
      }
    }
  }
  T* x = c.xc + i * 3 * NQ;
  for (int j = 0; j < NQ; ++j) {
    const T w1 = c.S[(2 * NY + j) * c.N + i];      // type_stage's row WS + j
    const T w2 = T(12) * mu[2][j] - w1;
    const T w3 = T(6) * mu[1][j] - w1 - w2;
    x[j] = w2; x[NQ + j] = w3; x[2 * NQ + j] = T(6) * mu[0][j] - w1 - T(2) * w2 - T(2) * w3;
  }
  c.xm[i] = 1;
}
