// Explicit reaction–diffusion steps on a P1 surface operator, as an XLA FFI custom call on CPU:
// `steps` forward-Euler steps x ← x + dt (−M⁻¹K x + R(x)) of `_dynamics.euler_step` (the JAX
// version is the reference; `tests/test_turing_native.py` compares them to round-off), with
// temporal blocking.
//
// Why: one step streams the operator (per node its neighbour indices and two coefficients per
// neighbour) and the state; at 1e5 nodes that is ~14 MB per step, more than the L2 cache, so a
// step-at-a-time sweep runs at the L3's bandwidth (`benchmarks/README.md`, "The mesh RD step").
// The operator arrives prepared by `_native.prepare` (host side, once per operator and step):
// rows renumbered by a bandwidth-reducing order (reverse Cuthill–McKee: every neighbour of row
// p lies within p ± b), the off-diagonal coefficients pre-scaled by −dt/m_i, the diagonal and
// the linear decay folded into one factor per row and species, and rows taken in pairs (one
// 4-lane multiply-add per neighbour slot: U and V of two rows). `levels` steps are taken in one
// sweep as a wavefront: level k computes a row once level k − 1 has computed the rows up to one
// bandwidth past it. The rows between the first and the last front, about levels·b + chunk of
// them, stay in L2, so the operator is read from memory once per `levels` steps. Every level
// has its own state buffer: no row is computed twice, and any `levels` gives the same bits.
//
// Inputs (row-major; N nodes, Np = N rounded up to even blocked rows, J slots):
//   x (2, N) f64 state (U, V) in the mesh's order; order (N,) int32 blocked row p ↦ node
//   order[p]; col (Np/2, J, 2) int32 neighbour rows of the pair's two rows (padding: the row
//   itself, coefficient 0); coef (Np/2, J, 4) f64 −dt K_s[i, j]/m_i as (U, V) of the first row,
//   then of the second; self (Np, 2) f64 1 − dt K_s[i, i]/m_i − dt d_s; kin (8,) f64
//   (a_u, a_v, b_u, b_v, c_u, c_v, F_max, G_max); dt () f64.
// Outputs: x_new (2, N) after `steps` steps, x_prev (2, N) after `steps` − 1 (the caller's
// steady-state measure max|x_new − x_prev| / dt).
// Attributes: `steps` ≥ 1; `levels` 1–8 steps per sweep; `bandwidth` b; `chunk` rows (even)
// of the first level per round.

#include <algorithm>
#include <cstdint>
#include <cstdlib>
#include <vector>

#include "xla/ffi/api/ffi.h"

namespace ffi = xla::ffi;

namespace {

typedef double v4d __attribute__((vector_size(32)));  // (U, V) of two consecutive rows
typedef double v2d __attribute__((vector_size(16)));  // (U, V) of one row

inline v2d load2(const double* p) {
  v2d v;
  __builtin_memcpy(&v, p, sizeof v);
  return v;
}
inline v4d load4(const double* p) {
  v4d v;
  __builtin_memcpy(&v, p, sizeof v);
  return v;
}
inline v4d pair(const double* lo, const double* hi) {  // two 16-byte loads, one insert
  return __builtin_shufflevector(load2(lo), load2(hi), 0, 1, 2, 3);
}

struct Kinetics {
  v4d a, b, c, hi;  // per lane: (·_u, ·_v, ·_u, ·_v)
  double dt;
};

struct Layout {
  int64_t rows, slots;  // Np, J
  const int32_t* col;
  const double* coef;
  const double* self;
};

// Rows 2q and 2q + 1 of one level.
template <int kJ>
inline void pair_update(int64_t q, const Layout& L, const double* __restrict src,
                        double* __restrict dst, const Kinetics& k) {
  const int64_t J = kJ > 0 ? kJ : L.slots;
  const int32_t* c = L.col + 2 * q * J;
  const double* w = L.coef + 4 * q * J;
  // Two partial sums: the neighbour products are independent; one running sum would chain
  // their multiply-adds.
  v4d acc0 = {0.0, 0.0, 0.0, 0.0}, acc1 = acc0;
  int64_t s = 0;
  for (; s + 2 <= J; s += 2) {
    acc0 += load4(w + 4 * s) * pair(src + 2 * c[2 * s], src + 2 * c[2 * s + 1]);
    acc1 += load4(w + 4 * s + 4) * pair(src + 2 * c[2 * s + 2], src + 2 * c[2 * s + 3]);
  }
  if (s < J) acc0 += load4(w + 4 * s) * pair(src + 2 * c[2 * s], src + 2 * c[2 * s + 1]);
  const v4d x = load4(src + 4 * q);
  const v4d xu = __builtin_shufflevector(x, x, 0, 0, 2, 2);
  const v4d xv = __builtin_shufflevector(x, x, 1, 1, 3, 3);
  v4d r = k.a * xu + k.b * xv + k.c;
  const v4d zero = {0.0, 0.0, 0.0, 0.0};
  r = r < zero ? zero : r;
  r = r > k.hi ? k.hi : r;
  const v4d out = load4(L.self + 4 * q) * x + (acc0 + acc1) + k.dt * r;
  __builtin_memcpy(dst + 4 * q, &out, sizeof out);
}

template <int kJ>
void sweep(const Layout& L, int64_t levels, int64_t b, int64_t chunk, double* const* buf,
           const Kinetics& k) {
  const int64_t Np = L.rows;
  int64_t front[9] = {Np, 0, 0, 0, 0, 0, 0, 0, 0};  // rows done per level (even)
  while (front[levels] < Np) {
    for (int64_t l = 1; l <= levels; ++l) {
      int64_t upto;
      if (l == 1) {
        upto = std::min(Np, front[1] + chunk);
      } else if (front[l - 1] == Np) {
        upto = Np;
      } else {  // rows p with p + b < front[l − 1], whole pairs
        upto = std::max<int64_t>(0, (front[l - 1] - b - 1) & ~int64_t(1));
      }
      const double* src = buf[l - 1];
      double* dst = buf[l];
      for (int64_t q = front[l] / 2; q < upto / 2; ++q) pair_update<kJ>(q, L, src, dst, k);
      front[l] = std::max(front[l], upto);
    }
  }
}

ffi::Error Run(ffi::Buffer<ffi::F64> x, ffi::Buffer<ffi::S32> order, ffi::Buffer<ffi::S32> col,
               ffi::Buffer<ffi::F64> coef, ffi::Buffer<ffi::F64> self, ffi::Buffer<ffi::F64> kin,
               ffi::Buffer<ffi::F64> dt, ffi::ResultBuffer<ffi::F64> x_new,
               ffi::ResultBuffer<ffi::F64> x_prev, int64_t steps, int64_t levels,
               int64_t bandwidth, int64_t chunk) {
  const int64_t N = static_cast<int64_t>(order.element_count());
  const int64_t Np = N + (N & 1);
  const int64_t J = N > 0 ? static_cast<int64_t>(col.element_count()) / Np : 0;
  if (N == 0 || J == 0 || col.element_count() != static_cast<size_t>(Np * J) ||
      coef.element_count() != static_cast<size_t>(2 * Np * J) ||
      self.element_count() != static_cast<size_t>(2 * Np) ||
      x.element_count() != static_cast<size_t>(2 * N) || kin.element_count() != 8 ||
      dt.element_count() != 1 || x_new->element_count() != static_cast<size_t>(2 * N) ||
      x_prev->element_count() != static_cast<size_t>(2 * N)) {
    return ffi::Error::InvalidArgument("jaxmorph_rd_explicit: inconsistent array sizes");
  }
  if (steps < 1 || levels < 1 || levels > 8 || bandwidth < 0 || chunk < 2 || (chunk & 1)) {
    return ffi::Error::InvalidArgument(
        "jaxmorph_rd_explicit: need steps >= 1, 1 <= levels <= 8, bandwidth >= 0, even chunk");
  }
  const int32_t* ord = order.typed_data();
  const int32_t* cl = col.typed_data();
  for (int64_t e = 0; e < Np * J; ++e) {
    if (cl[e] < 0 || cl[e] >= Np) {
      return ffi::Error::InvalidArgument("jaxmorph_rd_explicit: neighbour row out of range");
    }
    const int64_t p = (e / (2 * J)) * 2 + (e & 1);
    if (std::abs(cl[e] - p) > bandwidth) {
      return ffi::Error::InvalidArgument("jaxmorph_rd_explicit: a neighbour lies beyond the bandwidth");
    }
  }
  for (int64_t p = 0; p < N; ++p) {
    if (ord[p] < 0 || ord[p] >= N) {
      return ffi::Error::InvalidArgument("jaxmorph_rd_explicit: order index out of range");
    }
  }
  const double* kv = kin.typed_data();
  Kinetics k;
  k.a = v4d{kv[0], kv[1], kv[0], kv[1]};
  k.b = v4d{kv[2], kv[3], kv[2], kv[3]};
  k.c = v4d{kv[4], kv[5], kv[4], kv[5]};
  k.hi = v4d{kv[6], kv[7], kv[6], kv[7]};
  k.dt = dt.typed_data()[0];
  const Layout L{Np, J, cl, coef.typed_data(), self.typed_data()};

  levels = std::min(levels, steps);
  thread_local std::vector<double> s_state;  // grow-only: no page faults per call
  if (s_state.size() < static_cast<size_t>(2 * Np * (levels + 1))) s_state.resize(2 * Np * (levels + 1));
  double* buf[9];
  for (int64_t l = 0; l <= levels; ++l) buf[l] = s_state.data() + 2 * Np * l;
  const double* x_ = x.typed_data();
  for (int64_t p = 0; p < N; ++p) {
    buf[0][2 * p] = x_[ord[p]];
    buf[0][2 * p + 1] = x_[N + ord[p]];
  }
  if (Np > N) buf[0][2 * N] = buf[0][2 * N + 1] = 0.0;  // the padding row (no one reads it)
  int64_t left = steps, last = 0;
  while (left > 0) {
    const int64_t t = std::min(levels, left);
    switch (J) {
      case 6: sweep<6>(L, t, bandwidth, chunk, buf, k); break;
      case 7: sweep<7>(L, t, bandwidth, chunk, buf, k); break;
      case 8: sweep<8>(L, t, bandwidth, chunk, buf, k); break;
      default: sweep<0>(L, t, bandwidth, chunk, buf, k); break;
    }
    left -= t;
    last = t;
    if (left > 0) std::swap(buf[0], buf[t]);
  }
  const double* xn = buf[last];
  const double* xp = buf[last - 1];
  double* on = x_new->typed_data();
  double* op = x_prev->typed_data();
  for (int64_t p = 0; p < N; ++p) {
    const int64_t i = ord[p];
    on[i] = xn[2 * p];
    on[N + i] = xn[2 * p + 1];
    op[i] = xp[2 * p];
    op[N + i] = xp[2 * p + 1];
  }
  return ffi::Error::Success();
}

}  // namespace

XLA_FFI_DEFINE_HANDLER_SYMBOL(JaxmorphRdExplicit, Run,
                              ffi::Ffi::Bind()
                                  .Arg<ffi::Buffer<ffi::F64>>()
                                  .Arg<ffi::Buffer<ffi::S32>>()
                                  .Arg<ffi::Buffer<ffi::S32>>()
                                  .Arg<ffi::Buffer<ffi::F64>>()
                                  .Arg<ffi::Buffer<ffi::F64>>()
                                  .Arg<ffi::Buffer<ffi::F64>>()
                                  .Arg<ffi::Buffer<ffi::F64>>()
                                  .Ret<ffi::Buffer<ffi::F64>>()
                                  .Ret<ffi::Buffer<ffi::F64>>()
                                  .Attr<int64_t>("steps")
                                  .Attr<int64_t>("levels")
                                  .Attr<int64_t>("bandwidth")
                                  .Attr<int64_t>("chunk"));
