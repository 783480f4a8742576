// Explicit reaction–diffusion steps on a P1 surface operator, as an XLA FFI custom call on CPU:
// `steps` forward-Euler steps x ← x + dt (−M⁻¹K x + R(x)) of `_dynamics.euler_step` (the JAX
// version is the reference; `tests/test_turing_native.py` compares them to round-off), with
// temporal blocking.
//
// The operator arrives prepared by `_native.prepare` (host side, once per operator and step):
// rows in an order whose neighbours lie within p ± b (the bandwidth), the off-diagonal
// coefficients pre-scaled by −dt/m_i, the diagonal and the linear decay folded into one factor
// per row and species, and rows taken in blocks of four: the (U, V) of a block is one 8-lane
// vector, and one multiply-add per neighbour slot updates all four rows. Where the block's four
// rows read their slot's neighbours at one common offset (a structured wall: a tube's rings in
// order), a slot is one 64-byte load ("contiguous" blocks); elsewhere four 16-byte loads.
//
// `levels` steps are taken in one sweep as a wavefront: level k computes a block once level
// k − 1 has computed every row within b of it, each level at most `chunk` rows per round. The
// operator rows between the first and the last front, about levels · b + chunk, stay cached,
// so the operator is read from memory once per `levels` steps. The sweep's input and output
// are whole arrays; an intermediate level lives in a window of W rows (a power of two ≥ 2b +
// chunk + 8, row r at r mod W), so its stores stay in cache too. No row is computed twice and
// the arithmetic of a row does not depend on the blocking: any `levels` gives the same bits.
//
// Inputs (row-major; N nodes, Np = N rounded up to a multiple of 4, Nb = Np/4, J slots):
//   x (2, N) f64 state (U, V) in the mesh's order; order (N,) int32 blocked row p ↦ node
//   order[p]; base (Nb, J) int32 the first of the four rows a contiguous block reads in each
//   slot (lane l reads base + l); gcol (Ng, J, 4) int32 the row each lane reads, for the Ng
//   blocks that gather (padding: the row itself, coefficient 0); gindex (Nb,) int32 −1 for a
//   contiguous block, else its index in gcol; coef (Nb, J, 8) f64 −dt K_s[i, j]/m_i as (U, V)
//   of the block's rows; self (Np, 2) f64 1 − dt K_s[i, i]/m_i − dt d_s; kin (8,) f64 (a_u,
//   a_v, b_u, b_v, c_u, c_v, F_max, G_max); dt () f64.
// Outputs: x_new (2, N) after `steps` steps, x_prev (2, N) after `steps` − 1 (the caller's
// steady-state measure max|x_new − x_prev| / dt).
// Attributes: `steps` ≥ 1; `levels` 1–16 steps per sweep; `bandwidth` b (the largest
// |col − row|); `chunk` rows (a multiple of 4) of a level per round.

#include <algorithm>
#include <cstdint>
#include <cstdlib>
#include <vector>

#include "xla/ffi/api/ffi.h"

namespace ffi = xla::ffi;

namespace {

constexpr int64_t kW = 4;  // rows per block: (U, V) of four rows fill one 8-lane vector
constexpr int64_t kMaxLevels = 16;

typedef double v8d __attribute__((vector_size(64)));  // (U, V) of the block's four rows
typedef double v4d __attribute__((vector_size(32)));
typedef double v2d __attribute__((vector_size(16)));  // (U, V) of one row

inline v2d load2(const double* p) {
  v2d v;
  __builtin_memcpy(&v, p, sizeof v);
  return v;
}
inline v8d load8(const double* p) {
  v8d v;
  __builtin_memcpy(&v, p, sizeof v);
  return v;
}
// Four rows' (U, V) from anywhere: four 16-byte loads and three inserts.
inline v8d gather4(const double* src, const int32_t* c, int64_t m) {
  const v4d lo = __builtin_shufflevector(load2(src + 2 * (c[0] & m)), load2(src + 2 * (c[1] & m)),
                                         0, 1, 2, 3);
  const v4d hi = __builtin_shufflevector(load2(src + 2 * (c[2] & m)), load2(src + 2 * (c[3] & m)),
                                         0, 1, 2, 3);
  return __builtin_shufflevector(lo, hi, 0, 1, 2, 3, 4, 5, 6, 7);
}

struct Kinetics {
  v8d a, b, c, hi;  // per lane: (·_u, ·_v) repeated
  double dt;
};

struct Layout {
  int64_t rows, slots;  // Np, J
  const int32_t* base;    // (Nb, J) first row of each slot's four-row read
  const int32_t* gcol;    // (Ng, J, 4) each lane's row, for the blocks that gather
  const int32_t* gindex;  // (Nb,) −1: contiguous; else the block's index in gcol
  const double* coef;
  const double* self;
};

// One level's state: a whole (Np, 2) array (mask ~0), or a window of W rows (W a power of
// two, mask W − 1) holding row r at r & mask, with rows 0 … 3 mirrored after the window so a
// four-row read that starts near its end needs no wrap.
struct Level {
  double* p;
  int64_t mask;
  int64_t mirror;  // W for a window, 0 for a whole array
};

// Blocks q = qa … qb − 1 (rows 4q … 4q + 3) of one level. A contiguous block's slot s reads
// rows base + 0 … base + 3 (its four rows share the neighbour offset of that slot): one
// 64-byte load, no gather. Its own function (not inlined into the sweep) with the slot loop
// unrolled: then the layout's pointers, the masks and the kinetics stay in registers; inlined,
// the compiler reloaded them from the stack and the Level structs at every block (≈ 90
// instructions per block against ≈ 55; measured 1.1–1.3× on 1e4–1e5-node tubes).
template <int kJ>
__attribute__((noinline)) void block_range(int64_t qa, int64_t qb, const Layout L,
                                           const Level in, const Level out, const Kinetics k) {
  const int64_t J = kJ > 0 ? kJ : L.slots;
  const double* __restrict src = in.p;
  double* __restrict dst = out.p;
  const int64_t m = in.mask, mo = out.mask, mirror = out.mirror;
  const int32_t* __restrict gindex = L.gindex;
  const int32_t* __restrict base = L.base;
  const int32_t* __restrict gcol = L.gcol;
  const double* __restrict coef = L.coef;
  const double* __restrict self = L.self;
  const v8d ka = k.a, kb = k.b, kc = k.c, khi = k.hi;
  const double dt = k.dt;
  const v8d zero = {0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0};
  for (int64_t q = qa; q < qb; ++q) {
    const double* w = coef + 2 * kW * q * J;
    const int32_t g = gindex[q];
    // Two partial sums (even and odd slots, in slot order): the neighbour products are
    // independent; one running sum would chain their multiply-adds.
    v8d acc0 = zero, acc1 = zero;
    if (g < 0) {
      const int32_t* c = base + q * J;
#pragma GCC unroll 16
      for (int64_t s = 0; s < J; ++s) {
        const v8d t = load8(w + 8 * s) * load8(src + 2 * (c[s] & m));
        if (s % 2 == 0) acc0 += t; else acc1 += t;
      }
    } else {
      const int32_t* c = gcol + kW * g * J;
#pragma GCC unroll 16
      for (int64_t s = 0; s < J; ++s) {
        const v8d t = load8(w + 8 * s) * gather4(src, c + 4 * s, m);
        if (s % 2 == 0) acc0 += t; else acc1 += t;
      }
    }
    const v8d x = load8(src + 2 * ((kW * q) & m));
    const v8d xu = __builtin_shufflevector(x, x, 0, 0, 2, 2, 4, 4, 6, 6);
    const v8d xv = __builtin_shufflevector(x, x, 1, 1, 3, 3, 5, 5, 7, 7);
    v8d r = ka * xu + kb * xv + kc;
    r = r < zero ? zero : r;
    r = r > khi ? khi : r;
    const v8d res = load8(self + 2 * kW * q) * x + (acc0 + acc1) + dt * r;
    const int64_t at = (kW * q) & mo;
    __builtin_memcpy(dst + 2 * at, &res, sizeof res);
    if (mirror && at == 0) __builtin_memcpy(dst + 2 * mirror, &res, sizeof res);
  }
}

// One sweep of `levels` steps from lev[0] to lev[levels]. Each level advances at most `chunk`
// rows per round and computes a row once the level before has computed every row within the
// bandwidth b of it, so level l − 1 runs at most b + 4 rows ahead of level l, and the rows of
// level l − 1 that are still to be read span at most 2b + chunk + 4: a window of W ≥ 2b +
// chunk + 8 rows holds them.
template <int kJ>
void sweep(const Layout& L, int64_t levels, int64_t b, int64_t chunk, const Level* lev,
           const Kinetics& k) {
  const int64_t Np = L.rows;
  int64_t front[kMaxLevels + 1] = {Np};  // rows done per level (whole blocks)
  while (front[levels] < Np) {
    for (int64_t l = 1; l <= levels; ++l) {
      int64_t upto;
      if (front[l - 1] == Np) {
        upto = Np;
      } else {  // rows p with p + b < front[l − 1], whole blocks
        upto = std::max<int64_t>(0, (front[l - 1] - b - 1) & ~(kW - 1));
      }
      upto = std::min(upto, front[l] + chunk);
      if (upto > front[l]) block_range<kJ>(front[l] / kW, upto / kW, L, lev[l - 1], lev[l], k);
      front[l] = std::max(front[l], upto);
    }
  }
}

ffi::Error Run(ffi::Buffer<ffi::F64> x, ffi::Buffer<ffi::S32> order, ffi::Buffer<ffi::S32> base,
               ffi::Buffer<ffi::S32> gcol, ffi::Buffer<ffi::S32> gindex,
               ffi::Buffer<ffi::F64> coef, ffi::Buffer<ffi::F64> self, ffi::Buffer<ffi::F64> kin,
               ffi::Buffer<ffi::F64> dt, ffi::ResultBuffer<ffi::F64> x_new,
               ffi::ResultBuffer<ffi::F64> x_prev, int64_t steps, int64_t levels,
               int64_t bandwidth, int64_t chunk) {
  const int64_t N = static_cast<int64_t>(order.element_count());
  const int64_t Np = (N + kW - 1) / kW * kW;
  const int64_t Nb = Np / kW;
  const int64_t J = N > 0 ? static_cast<int64_t>(base.element_count()) / Nb : 0;
  const int64_t Ng = J > 0 ? static_cast<int64_t>(gcol.element_count()) / (kW * J) : 0;
  if (N == 0 || J == 0 || base.element_count() != static_cast<size_t>(Nb * J) ||
      gcol.element_count() != static_cast<size_t>(Ng * kW * J) ||
      gindex.element_count() != static_cast<size_t>(Nb) ||
      coef.element_count() != static_cast<size_t>(2 * Np * J) ||
      self.element_count() != static_cast<size_t>(2 * Np) ||
      x.element_count() != static_cast<size_t>(2 * N) || kin.element_count() != 8 ||
      dt.element_count() != 1 || x_new->element_count() != static_cast<size_t>(2 * N) ||
      x_prev->element_count() != static_cast<size_t>(2 * N)) {
    return ffi::Error::InvalidArgument("jaxmorph_rd_explicit: inconsistent array sizes");
  }
  if (steps < 1 || levels < 1 || levels > kMaxLevels || bandwidth < 0 || chunk < kW || chunk % kW) {
    return ffi::Error::InvalidArgument(
        "jaxmorph_rd_explicit: need steps >= 1, 1 <= levels <= 16, bandwidth >= 0, chunk a "
        "multiple of 4");
  }
  const int32_t* ord = order.typed_data();
  const int32_t* bs = base.typed_data();
  const int32_t* gc = gcol.typed_data();
  const int32_t* gi = gindex.typed_data();
  // Every read inside the rows and within the bandwidth (the wavefront's premise).
  auto bad_read = [&](int64_t row, int64_t p) {
    return row < 0 || row >= Np || std::abs(row - p) > bandwidth;
  };
  for (int64_t q = 0; q < Nb; ++q) {
    const int64_t g = gi[q];
    if (g < -1 || g >= Ng) {
      return ffi::Error::InvalidArgument("jaxmorph_rd_explicit: gather index out of range");
    }
    for (int64_t s = 0; s < J; ++s) {
      for (int64_t l = 0; l < kW; ++l) {
        const int64_t row = g < 0 ? bs[q * J + s] + l : gc[(g * J + s) * kW + l];
        if (bad_read(row, kW * q + l)) {
          return ffi::Error::InvalidArgument(
              "jaxmorph_rd_explicit: a read lies outside the rows or beyond the bandwidth");
        }
      }
    }
  }
  const double* kv = kin.typed_data();
  Kinetics k;
  k.a = v8d{kv[0], kv[1], kv[0], kv[1], kv[0], kv[1], kv[0], kv[1]};
  k.b = v8d{kv[2], kv[3], kv[2], kv[3], kv[2], kv[3], kv[2], kv[3]};
  k.c = v8d{kv[4], kv[5], kv[4], kv[5], kv[4], kv[5], kv[4], kv[5]};
  k.hi = v8d{kv[6], kv[7], kv[6], kv[7], kv[6], kv[7], kv[6], kv[7]};
  k.dt = dt.typed_data()[0];
  const Layout L{Np, J, bs, gc, gi, coef.typed_data(), self.typed_data()};

  levels = std::min(levels, steps);
  // Whole arrays for the sweep's input, its output and (last sweep) the state one step before
  // the end; a window per intermediate level (where it is smaller than the whole).
  int64_t W = 4;
  while (W < 2 * bandwidth + chunk + 8) W *= 2;
  const bool windowed = W < Np;
  const int64_t win = windowed ? 2 * (W + kW) : 2 * Np;  // doubles per intermediate level
  // Grow-only (no page faults per call) and 64-byte aligned: a block's (U, V) is one cache
  // line; malloc's 16-byte alignment would split every block load and store across two.
  thread_local std::vector<double> s_state;
  const size_t need = static_cast<size_t>(3 * 2 * Np + (levels - 1) * win) + 8;
  if (s_state.size() < need) s_state.resize(need);
  double* mem = s_state.data();
  mem += (8 - (reinterpret_cast<uintptr_t>(mem) / sizeof(double)) % 8) % 8;
  double* cur = mem;             // the sweep's input
  double* nxt = mem + 2 * Np;   // its output
  double* prv = mem + 4 * Np;   // the last sweep's level t − 1
  double* mid = mem + 6 * Np;   // intermediate levels
  const double* x_ = x.typed_data();
  for (int64_t p = 0; p < N; ++p) {
    cur[2 * p] = x_[ord[p]];
    cur[2 * p + 1] = x_[N + ord[p]];
  }
  for (int64_t p = N; p < Np; ++p) cur[2 * p] = cur[2 * p + 1] = 0.0;  // padding rows
  int64_t left = steps;
  const double* xp = cur;
  while (left > 0) {
    const int64_t t = std::min(levels, left);
    const bool final_sweep = t == left;
    Level lev[kMaxLevels + 1];
    lev[0] = Level{cur, ~int64_t(0), 0};
    for (int64_t l = 1; l < t; ++l) {
      lev[l] = windowed ? Level{mid + (l - 1) * win, W - 1, W}
                        : Level{mid + (l - 1) * win, ~int64_t(0), 0};
    }
    if (final_sweep && t >= 2) lev[t - 1] = Level{prv, ~int64_t(0), 0};
    lev[t] = Level{nxt, ~int64_t(0), 0};
    switch (J) {
      case 6: sweep<6>(L, t, bandwidth, chunk, lev, k); break;
      case 7: sweep<7>(L, t, bandwidth, chunk, lev, k); break;
      case 8: sweep<8>(L, t, bandwidth, chunk, lev, k); break;
      case 9: sweep<9>(L, t, bandwidth, chunk, lev, k); break;
      default: sweep<0>(L, t, bandwidth, chunk, lev, k); break;
    }
    left -= t;
    if (final_sweep) xp = t >= 2 ? prv : cur;
    std::swap(cur, nxt);
  }
  const double* xn = cur;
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
                                  .Arg<ffi::Buffer<ffi::F64>>()   // x
                                  .Arg<ffi::Buffer<ffi::S32>>()   // order
                                  .Arg<ffi::Buffer<ffi::S32>>()   // base
                                  .Arg<ffi::Buffer<ffi::S32>>()   // gcol
                                  .Arg<ffi::Buffer<ffi::S32>>()   // gindex
                                  .Arg<ffi::Buffer<ffi::F64>>()   // coef
                                  .Arg<ffi::Buffer<ffi::F64>>()   // self
                                  .Arg<ffi::Buffer<ffi::F64>>()   // kin
                                  .Arg<ffi::Buffer<ffi::F64>>()   // dt
                                  .Ret<ffi::Buffer<ffi::F64>>()
                                  .Ret<ffi::Buffer<ffi::F64>>()
                                  .Attr<int64_t>("steps")
                                  .Attr<int64_t>("levels")
                                  .Attr<int64_t>("bandwidth")
                                  .Attr<int64_t>("chunk"));
