// The MITC3 element residual and tangent from prepared reference data, as an XLA FFI custom
// call on CPU: the same arithmetic as `_element_prepared` in `_model.py` (the JAX version is
// the reference; `tests/test_native_element.py` compares them to round-off), one loop over
// elements with fixed-size stack arrays, so no per-element intermediate ever leaves the cache.
//
// Per element (row-major float64, leading axes flattened to the element count M):
//   De (3, 5) increments (ux, uy, uz, alpha, beta) per node; x0 (3, 3) converged positions;
//   triads (3, 3, 3) rows (t1, t2, d0) per node; Lam (6, 5, 6, 6) symmetric Gram strain maps;
//   w (6,) quadrature weights; m (3, 3) nodal moments (already times the load factor);
//   p () pressure (MPa); and one of
//   - linear law (`jaxmorph_mitc3_linear`, St. Venant–Kirchhoff): Qref (6, 6) reference Gram
//     matrix and D (6, 5, 5) constant plane-stress matrices, stress s = D eps computed here;
//   - Neo-Hookean (`jaxmorph_mitc3_neohookean`, verify.NeoHookeanShell): Qref (6, 6) and
//     (C10, D1, sqrt k) (3,), the plane-stress law evaluated here (attribute `steps`: its
//     local Newton steps);
//   - stripe laminate (`jaxmorph_mitc3_laminate`, verify.StripeLaminate): Qref (6, 6) and
//     (T (6, 5, 5) stripe rotations, C10, D1, sqrt k of the stiff and of the soft phase, the
//     stiff fraction, the phases' local Newton steps, the jump's Newton steps) (160,);
//   - general law (`jaxmorph_mitc3_general`): s (6, 5) stresses and C (6, 5, 5) tangents
//     computed by the law in JAX from the strains.
//   scatter (15, 15) int32 positions of the element tangent's entries in the sparse values (only
//   the mesh's M elements have rows; padding rows beyond them are skipped).
// Outputs: r (3, 5) element residual (zero on padding rows), values (nnz,) the assembled
// tangent Σ_e Pₑᵀ Kₑ Pₑ in the sparsity pattern (node-major element DOFs).
// Attributes: `closed` pressure as the potential of the enclosed volume (1) or follower (0);
// `rows`, `elements` the padded row count and the mesh's element count per problem; `tangent`
// (0: the residuals only, `values` unused).

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <memory>
#include <mutex>
#include <thread>
#include <utility>
#include <vector>

#include "xla/ffi/api/ffi.h"

namespace ffi = xla::ffi;

namespace {

constexpr double kSmall = 1e-4;   // _rotations._SMALL: cos(sqrt(s)) by its series below
constexpr double kSeries = 1e-2;  // _rotations._SERIES: sinc derivatives by their series below

inline void cross(const double* a, const double* b, double* c) {
  c[0] = a[1] * b[2] - a[2] * b[1];
  c[1] = a[2] * b[0] - a[0] * b[2];
  c[2] = a[0] * b[1] - a[1] * b[0];
}

// Director d = c d0 + f v, its Jacobian J[i][k] and Hessian H[i][k][l] (director_derivatives).
inline void director(const double* tri, double al, double be, double* d, double J[3][2],
                     double H[3][2][2]) {
  const double s = al * al + be * be;
  double f, f1, f2;
  if (s < kSeries) {
    f = 1.0 - s / 6.0 + s * s / 120.0 - s * s * s / 5040.0 + s * s * s * s / 362880.0;
    f1 = -1.0 / 6.0 + s / 60.0 - s * s / 1680.0 + s * s * s / 90720.0 - s * s * s * s / 7983360.0;
    f2 = 1.0 / 60.0 - s / 840.0 + s * s / 30240.0 - s * s * s / 1995840.0 +
         s * s * s * s / 207567360.0;
  } else {
    const double r = std::sqrt(s);
    f = std::sin(r) / r;
    f1 = (std::cos(r) - f) / (2.0 * s);
    f2 = (-0.5 * f - 3.0 * f1) / (2.0 * s);
  }
  const double c = s < kSmall ? 1.0 - s / 2.0 + s * s / 24.0 - s * s * s / 720.0
                              : std::cos(std::sqrt(s));
  const double c1 = -0.5 * f, c2 = -0.5 * f1;
  const double* t1 = tri;
  const double* t2 = tri + 3;
  const double* d0 = tri + 6;
  for (int i = 0; i < 3; ++i) {
    const double v = be * t1[i] - al * t2[i];
    const double lin = c1 * d0[i] + f1 * v;
    const double curv = c2 * d0[i] + f2 * v;
    d[i] = c * d0[i] + f * v;
    J[i][0] = 2.0 * al * lin - f * t2[i];
    J[i][1] = 2.0 * be * lin + f * t1[i];
    H[i][0][0] = 2.0 * lin + 4.0 * al * al * curv - 4.0 * al * f1 * t2[i];
    H[i][1][1] = 2.0 * lin + 4.0 * be * be * curv + 4.0 * be * f1 * t1[i];
    H[i][0][1] = H[i][1][0] = 4.0 * al * be * curv + 2.0 * f1 * (al * t1[i] - be * t2[i]);
  }
}

// Gradient g (6) and Hessian H (6, 6) of the Neo-Hookean energy in z = (C11, C22, C12, C13,
// C23, C33) (shear already scaled by sqrt(k)): `_energy_derivatives` of shell/_neohookean.py.
inline void nh_derivatives(double C10, double D1, const double* z, double* g, double H[6][6]) {
  const double a11 = z[0], a22 = z[1], a12 = z[2], a13 = z[3], a23 = z[4], c = z[5];
  const double J2 = (a22 * c - a23 * a23) * a11 - a12 * (a12 * c - a23 * a13) +
                    a13 * (a12 * a23 - a22 * a13);
  const double I = a11 + a22 + c;
  const double j13 = 1.0 / std::cbrt(J2);
  const double j43 = j13 / J2;
  const double jm1 = 1.0 / std::sqrt(J2);
  const double f_I = C10 * j13;
  const double f_J = -C10 / 3.0 * I * j43 + (1.0 - jm1) / D1;
  const double f_IJ = -C10 / 3.0 * j43;
  const double f_JJ = 4.0 / 9.0 * C10 * I * j43 / J2 + 0.5 * jm1 / J2 / D1;
  const double dJ[6] = {a22 * c - a23 * a23,           a11 * c - a13 * a13,
                        2.0 * (a13 * a23 - a12 * c),   2.0 * (a12 * a23 - a22 * a13),
                        2.0 * (a12 * a13 - a11 * a23), a11 * a22 - a12 * a12};
  const double ddJ[6][6] = {{0.0, c, 0.0, 0.0, -2.0 * a23, a22},
                            {c, 0.0, 0.0, -2.0 * a13, 0.0, a11},
                            {0.0, 0.0, -2.0 * c, 2.0 * a23, 2.0 * a13, -2.0 * a12},
                            {0.0, -2.0 * a13, 2.0 * a23, -2.0 * a22, 2.0 * a12, 0.0},
                            {-2.0 * a23, 0.0, 2.0 * a13, 2.0 * a12, -2.0 * a11, 0.0},
                            {a22, a11, -2.0 * a12, 0.0, 0.0, 0.0}};
  const double dI[6] = {1.0, 1.0, 0.0, 0.0, 0.0, 1.0};
  for (int i = 0; i < 6; ++i) {
    g[i] = f_I * dI[i] + f_J * dJ[i];
    for (int j = 0; j < 6; ++j)
      H[i][j] = f_IJ * (dI[i] * dJ[j] + dJ[i] * dI[j]) + f_JJ * dJ[i] * dJ[j] + f_J * ddJ[i][j];
  }
}

// Plane-stress Neo-Hookean stress s (5) and condensed tangent C (5, 5) at shell Voigt strain
// eps: `NeoHookeanShell.stress_and_tangent` (S33 = 0 by `steps` Newton steps on c = C33 from
// J = 1, then one more step, as the JAX law takes it with derivatives).
inline void nh_law(double C10, double D1, double sk, int64_t steps, const double* eps, double* s,
                   double* C) {
  double y[6] = {1.0 + 2.0 * eps[0], 1.0 + 2.0 * eps[1], eps[2], sk * eps[3], sk * eps[4], 0.0};
  const double a11 = y[0], a22 = y[1], a12 = y[2], a13 = y[3], a23 = y[4];
  const double alpha = a11 * a22 - a12 * a12;
  const double beta = a11 * a23 * a23 - 2.0 * a12 * a13 * a23 + a22 * a13 * a13;
  const double c_min = beta / alpha;
  double c = (1.0 + beta) / alpha;
  // W_c = f_I + f_J α and W_cc = 2 f_IJ α + f_JJ α² at c (det C = α c − β).
  auto step = [&](double cc) {
    const double J2 = alpha * cc - beta;
    const double j13 = 1.0 / std::cbrt(J2);
    const double j43 = j13 / J2;
    const double jm1 = 1.0 / std::sqrt(J2);
    const double I = a11 + a22 + cc;
    const double gc = C10 * j13 + alpha * (-C10 / 3.0 * I * j43 + (1.0 - jm1) / D1);
    const double hc = -2.0 / 3.0 * C10 * j43 * alpha +
                      alpha * alpha * (4.0 / 9.0 * C10 * I * j43 / J2 + 0.5 * jm1 / J2 / D1);
    return std::make_pair(gc, hc);
  };
  for (int64_t it = 0; it < steps; ++it) {
    const auto [gc, hc] = step(c);
    const double cn = c - gc / hc;
    const double c_next = (cn > c_min && hc > 0.0) ? cn : 0.5 * (c + c_min);
    // Converged to round-off: the remaining steps would move c by round-off only.
    const bool done = std::fabs(c_next - c) <= 1e-15 * std::fabs(c);
    c = c_next;
    if (done) break;
  }
  // One more Newton step from the stopped c (the JAX law's differentiated step).
  const auto [gc, hc] = step(c);
  y[5] = c - gc / hc;
  double g[6], H[6][6];
  nh_derivatives(C10, D1, y, g, H);
  const double A[5] = {2.0, 2.0, 1.0, sk, sk};
  for (int i = 0; i < 5; ++i) {
    s[i] = A[i] * g[i];
    for (int j = 0; j < 5; ++j) C[5 * i + j] = A[i] * (H[i][j] - H[i][5] * H[5][j] / H[5][5]) * A[j];
  }
}

// The fine laminate of two Neo-Hookean phases on the stripe axes (`StripeLaminate`,
// shell/_laminate.py): at rotated strain e = T eps the phases share E_tt, g_t3 and jump by
// delta in J = (E_nn, g_tn, g_n3) (e_s = e + (1 - phi) P delta, e_f = e - phi P delta); delta
// equalises the phases' J tractions by the JAX law's damped Newton steps from 0 (`_solve_jump`:
// each step halved until |r| falls with finite phases; stop once the step is round-off or no
// halving helps), then one full step (the JAX law's differentiated step) where converged. Stress
// s' = phi s_s + (1 - phi) s_f, tangent C' = A - phi (1 - phi) B H^-1 B^T (symmetrised),
// returned on the lamina axes: s = T^T s', C = T^T C' T. `c` = (C10, D1, sqrt k) stiff, soft,
// phi, stiff steps, soft steps, jump steps.
constexpr int kJump[3] = {1, 2, 4};
constexpr int kHalvings = 20;        // _laminate._HALVINGS
constexpr double kFinalStep = 1e-10;  // _laminate._FINAL_STEP

// x = H^-1 b for a 3 x 3 H (cofactors).
inline void solve3(const double H[3][3], const double* b, double* x) {
  const double c00 = H[1][1] * H[2][2] - H[1][2] * H[2][1];
  const double c01 = H[1][2] * H[2][0] - H[1][0] * H[2][2];
  const double c02 = H[1][0] * H[2][1] - H[1][1] * H[2][0];
  const double inv = 1.0 / (H[0][0] * c00 + H[0][1] * c01 + H[0][2] * c02);
  const double Hi[3][3] = {
      {c00, H[0][2] * H[2][1] - H[0][1] * H[2][2], H[0][1] * H[1][2] - H[0][2] * H[1][1]},
      {c01, H[0][0] * H[2][2] - H[0][2] * H[2][0], H[0][2] * H[1][0] - H[0][0] * H[1][2]},
      {c02, H[0][1] * H[2][0] - H[0][0] * H[2][1], H[0][0] * H[1][1] - H[0][1] * H[1][0]}};
  for (int i = 0; i < 3; ++i) x[i] = inv * (Hi[i][0] * b[0] + Hi[i][1] * b[1] + Hi[i][2] * b[2]);
}

inline double norm3(const double* v) { return std::sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]); }

inline void laminate_law(const double* c, const double* T, const double* eps, double* s_out,
                         double* C_out) {
  const double phi = c[6];
  const int64_t steps_s = static_cast<int64_t>(c[7]), steps_f = static_cast<int64_t>(c[8]);
  const int64_t jump_steps = static_cast<int64_t>(c[9]);
  double e[5];
  for (int i = 0; i < 5; ++i) {
    double v = 0.0;
    for (int j = 0; j < 5; ++j) v += T[5 * i + j] * eps[j];
    e[i] = v;
  }
  double ss[5], sf[5], Cs[25], Cf[25];
  // The phases at jump d: stresses, tangents, the mismatch r and its Jacobian H; whether finite.
  auto phases = [&](const double* d, double* r, double H[3][3]) {
    double es[5], ef[5];
    std::memcpy(es, e, sizeof(e));
    std::memcpy(ef, e, sizeof(e));
    for (int k = 0; k < 3; ++k) {
      es[kJump[k]] += (1.0 - phi) * d[k];
      ef[kJump[k]] -= phi * d[k];
    }
    nh_law(c[0], c[1], c[2], steps_s, es, ss, Cs);
    nh_law(c[3], c[4], c[5], steps_f, ef, sf, Cf);
    bool finite = true;
    for (int i = 0; i < 3; ++i) {
      r[i] = ss[kJump[i]] - sf[kJump[i]];
      finite = finite && std::isfinite(r[i]);
      for (int j = 0; j < 3; ++j) {
        H[i][j] = (1.0 - phi) * Cs[5 * kJump[i] + kJump[j]] + phi * Cf[5 * kJump[i] + kJump[j]];
        finite = finite && std::isfinite(H[i][j]);
      }
    }
    return finite;
  };
  double delta[3] = {0.0, 0.0, 0.0}, r[3], H[3][3];
  phases(delta, r, H);
  for (int64_t it = 0; it < jump_steps; ++it) {
    double dd[3];
    solve3(H, r, dd);
    if (norm3(dd) <= 1e-15 * (1.0 + norm3(delta))) break;
    const double r_norm = norm3(r);
    bool ok = false;
    double t = 1.0;
    for (int j = 0; j < kHalvings && !ok; ++j, t *= 0.5) {
      double cand[3], rc[3], Hc[3][3];
      for (int k = 0; k < 3; ++k) cand[k] = delta[k] - t * dd[k];
      if (phases(cand, rc, Hc) && norm3(rc) < r_norm) {
        ok = true;
        std::memcpy(delta, cand, sizeof(cand));
        std::memcpy(r, rc, sizeof(rc));
        std::memcpy(H, Hc, sizeof(Hc));
      }
    }
    if (!ok) break;
  }
  {  // one full step from the stopped jump (r, H are the phases' at it) where it converged
    double dd[3];
    solve3(H, r, dd);
    if (norm3(dd) <= kFinalStep * (1.0 + norm3(delta)))
      for (int k = 0; k < 3; ++k) delta[k] -= dd[k];
  }
  phases(delta, r, H);
  double sl[5], Cl[5][5], B[5][3], X[3][5];
  for (int i = 0; i < 5; ++i) {
    sl[i] = phi * ss[i] + (1.0 - phi) * sf[i];
    for (int k = 0; k < 3; ++k) B[i][k] = Cs[5 * i + kJump[k]] - Cf[5 * i + kJump[k]];
  }
  for (int j = 0; j < 5; ++j) {  // X = H^-1 B^T, column by column
    const double bj[3] = {B[j][0], B[j][1], B[j][2]};
    double xj[3];
    solve3(H, bj, xj);
    for (int k = 0; k < 3; ++k) X[k][j] = xj[k];
  }
  for (int i = 0; i < 5; ++i)
    for (int j = 0; j < 5; ++j)
      Cl[i][j] = phi * Cs[5 * i + j] + (1.0 - phi) * Cf[5 * i + j] -
                 phi * (1.0 - phi) * (B[i][0] * X[0][j] + B[i][1] * X[1][j] + B[i][2] * X[2][j]);
  double Cy[5][5];
  for (int i = 0; i < 5; ++i)
    for (int j = 0; j < 5; ++j) Cy[i][j] = 0.5 * (Cl[i][j] + Cl[j][i]);
  // Back to the lamina axes: s = T^T s', C = T^T C' T.
  double CT[5][5];
  for (int i = 0; i < 5; ++i)
    for (int j = 0; j < 5; ++j) {
      double v = 0.0;
      for (int k = 0; k < 5; ++k) v += Cy[i][k] * T[5 * k + j];
      CT[i][j] = v;
    }
  for (int i = 0; i < 5; ++i) {
    double v = 0.0;
    for (int k = 0; k < 5; ++k) v += T[5 * k + i] * sl[k];
    s_out[i] = v;
    for (int j = 0; j < 5; ++j) {
      double w = 0.0;
      for (int k = 0; k < 5; ++k) w += T[5 * k + i] * CT[k][j];
      C_out[5 * i + j] = w;
    }
  }
}

enum class Law { kLinear, kGeneral, kNeoHookean, kLaminate };

// One element. Law kLinear: `a` = Qref (6, 6), `b` = D (6, 5, 5); kGeneral: `a` = s (6, 5),
// `b` = C (6, 5, 5); kNeoHookean: `a` = Qref (6, 6), `b` = (C10, D1, sqrt k); kLaminate:
// `a` = Qref (6, 6), `b` = (T (6, 5, 5), the laminate's 10 constants).
template <Law kLaw>
inline void element(const double* De, const double* x0, const double* tri, const double* Lam,
                    const double* w, const double* a_in, const double* b_in, const double* m,
                    double p, bool closed, int64_t steps, double* r_out, double* K_out) {
  double x[3][3], d[3][3], Jd[3][3][2], Hd[3][3][2][2], q[6][3];
  for (int n = 0; n < 3; ++n) {
    for (int i = 0; i < 3; ++i) x[n][i] = x0[3 * n + i] + De[5 * n + i];
    director(tri + 9 * n, De[5 * n + 3], De[5 * n + 4], d[n], Jd[n], Hd[n]);
  }
  for (int i = 0; i < 3; ++i) {
    const double mean = (x[0][i] + x[1][i] + x[2][i]) / 3.0;
    for (int n = 0; n < 3; ++n) {
      q[n][i] = x[n][i] - mean;
      q[3 + n][i] = d[n][i];
    }
  }

  // Stresses (times the weights): s[p][k]; tangents C[p][k][l].
  double sw[6][5];
  double C_nh[150];
  const double* C = (kLaw == Law::kNeoHookean || kLaw == Law::kLaminate) ? C_nh : b_in;
  if (kLaw == Law::kGeneral) {
    for (int pt = 0; pt < 6; ++pt)
      for (int k = 0; k < 5; ++k) sw[pt][k] = w[pt] * a_in[5 * pt + k];
  } else {
    const double* Qref = a_in;
    double dQ[6][6];
    for (int a = 0; a < 6; ++a)
      for (int b = 0; b < 6; ++b)
        dQ[a][b] = q[a][0] * q[b][0] + q[a][1] * q[b][1] + q[a][2] * q[b][2] - Qref[6 * a + b];
    for (int pt = 0; pt < 6; ++pt) {
      double eps[5], s[5];
      for (int k = 0; k < 5; ++k) {
        const double* L = Lam + 36 * (5 * pt + k);
        double e = 0.0;
        for (int ab = 0; ab < 36; ++ab) e += L[ab] * (&dQ[0][0])[ab];
        eps[k] = e;
      }
      if (kLaw == Law::kLinear) {
        for (int k = 0; k < 5; ++k) {
          double v = 0.0;
          for (int l = 0; l < 5; ++l) v += C[25 * pt + 5 * k + l] * eps[l];
          s[k] = v;
        }
      } else if (kLaw == Law::kLaminate) {
        laminate_law(b_in + 150, b_in + 25 * pt, eps, s, C_nh + 25 * pt);
      } else {
        nh_law(b_in[0], b_in[1], b_in[2], steps, eps, s, C_nh + 25 * pt);
      }
      for (int k = 0; k < 5; ++k) sw[pt][k] = w[pt] * s[k];
    }
  }

  // G2 = 2 Σ_pk w_p s_pk Λ_pk (= G + Gᵀ), g = G2 q.
  double G2[6][6] = {};
  for (int pk = 0; pk < 30; ++pk) {
    const double c = 2.0 * (&sw[0][0])[pk];
    const double* L = Lam + 36 * pk;
    for (int ab = 0; ab < 36; ++ab) (&G2[0][0])[ab] += c * L[ab];
  }
  double g[6][3];
  for (int a = 0; a < 6; ++a)
    for (int i = 0; i < 3; ++i) {
      double v = 0.0;
      for (int b = 0; b < 6; ++b) v += G2[a][b] * q[b][i];
      g[a][i] = v;
    }

  // Pressure residual and its Jacobian in the positions, Kp[a][i][b][j].
  const double cp = -p / 6.0;
  double pr[3][3], Kp[3][3][3][3] = {};
  double S[3][3][3];  // skew of x_b
  for (int b = 0; b < 3; ++b) {
    const double* v = x[b];
    S[b][0][0] = 0.0;   S[b][0][1] = -v[2]; S[b][0][2] = v[1];
    S[b][1][0] = v[2];  S[b][1][1] = 0.0;   S[b][1][2] = -v[0];
    S[b][2][0] = -v[1]; S[b][2][1] = v[0];  S[b][2][2] = 0.0;
  }
  if (closed) {
    for (int a = 0; a < 3; ++a) {
      double c3[3];
      cross(x[(a + 1) % 3], x[(a + 2) % 3], c3);
      for (int i = 0; i < 3; ++i) pr[a][i] = cp * c3[i];
      const int b1 = (a + 1) % 3, b2 = (a + 2) % 3;
      for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j) {
          Kp[a][i][b1][j] = -cp * S[b2][i][j];
          Kp[a][i][b2][j] = cp * S[b1][i][j];
        }
    }
  } else {
    double e1[3], e2[3], nrm[3];
    for (int i = 0; i < 3; ++i) {
      e1[i] = x[1][i] - x[0][i];
      e2[i] = x[2][i] - x[0][i];
    }
    cross(e1, e2, nrm);
    for (int a = 0; a < 3; ++a)
      for (int i = 0; i < 3; ++i) pr[a][i] = cp * nrm[i];
    for (int b = 0; b < 3; ++b) {
      double u[3];
      const int prv = (b + 2) % 3, nxt = (b + 1) % 3;
      for (int i = 0; i < 3; ++i) u[i] = x[prv][i] - x[nxt][i];
      const double dn[3][3] = {{0.0, -u[2], u[1]}, {u[2], 0.0, -u[0]}, {-u[1], u[0], 0.0}};
      for (int a = 0; a < 3; ++a)
        for (int i = 0; i < 3; ++i)
          for (int j = 0; j < 3; ++j) Kp[a][i][b][j] = cp * dn[i][j];
    }
  }

  // Residual: translations g_x + pressure; rotations gᵀ J − m·(d × J).
  for (int n = 0; n < 3; ++n) {
    for (int i = 0; i < 3; ++i) r_out[5 * n + i] = g[n][i] + pr[n][i];
    for (int k = 0; k < 2; ++k) {
      double jk[3], dxj[3], v = 0.0;
      for (int i = 0; i < 3; ++i) jk[i] = Jd[n][i][k];
      cross(d[n], jk, dxj);
      for (int i = 0; i < 3; ++i) v += g[3 + n][i] * Jd[n][i][k] - m[3 * n + i] * dxj[i];
      r_out[5 * n + 3 + k] = v;
    }
  }
  if (!K_out) return;

  // Material part Σ_p B̃_pᵀ (w_p C_p) B̃_p with B̃_p (5, 15): B = 2 Λ q, director columns
  // through J. Upper triangle accumulated, mirrored at the end.
  double K[15][15] = {};
  for (int pt = 0; pt < 6; ++pt) {
    double Bt[5][15];
    for (int k = 0; k < 5; ++k) {
      const double* L = Lam + 36 * (5 * pt + k);
      double B[6][3];
      for (int a = 0; a < 6; ++a)
        for (int i = 0; i < 3; ++i) {
          double v = 0.0;
          for (int b = 0; b < 6; ++b) v += L[6 * a + b] * q[b][i];
          B[a][i] = 2.0 * v;
        }
      for (int n = 0; n < 3; ++n) {
        for (int i = 0; i < 3; ++i) Bt[k][5 * n + i] = B[n][i];
        for (int l = 0; l < 2; ++l)
          Bt[k][5 * n + 3 + l] =
              B[3 + n][0] * Jd[n][0][l] + B[3 + n][1] * Jd[n][1][l] + B[3 + n][2] * Jd[n][2][l];
      }
    }
    double CB[5][15];
    const double* Cp = C + 25 * pt;
    for (int k = 0; k < 5; ++k)
      for (int j = 0; j < 15; ++j) {
        double v = 0.0;
        for (int l = 0; l < 5; ++l) v += Cp[5 * k + l] * Bt[l][j];
        CB[k][j] = w[pt] * v;
      }
    for (int i = 0; i < 15; ++i)
      for (int j = i; j < 15; ++j) {
        double v = 0.0;
        for (int k = 0; k < 5; ++k) v += Bt[k][i] * CB[k][j];
        K[i][j] += v;
      }
  }
  for (int i = 0; i < 15; ++i)
    for (int j = 0; j < i; ++j) K[i][j] = K[j][i];
  // (The laws' tangents C are symmetric — SVK's D, the Neo-Hookean condensed Hessian, the
  // laminate's symmetrised C' — so the mirrored product equals the JAX reference's full one
  // to round-off.)

  // Geometric stiffness (G2 ⊗ I₃) in the 15 DOFs.
  for (int n = 0; n < 3; ++n)
    for (int mm = 0; mm < 3; ++mm) {
      const double gxx = G2[n][mm], gxd = G2[n][3 + mm], gdx = G2[3 + n][mm],
                   gdd = G2[3 + n][3 + mm];
      for (int i = 0; i < 3; ++i) K[5 * n + i][5 * mm + i] += gxx;
      for (int i = 0; i < 3; ++i)
        for (int l = 0; l < 2; ++l) {
          K[5 * n + i][5 * mm + 3 + l] += gxd * Jd[mm][i][l];
          K[5 * n + 3 + l][5 * mm + i] += gdx * Jd[n][i][l];
        }
      for (int k = 0; k < 2; ++k)
        for (int l = 0; l < 2; ++l)
          K[5 * n + 3 + k][5 * mm + 3 + l] +=
              gdd * (Jd[n][0][k] * Jd[mm][0][l] + Jd[n][1][k] * Jd[mm][1][l] +
                     Jd[n][2][k] * Jd[mm][2][l]);
    }
  // Pressure stiffness on the translations.
  for (int a = 0; a < 3; ++a)
    for (int i = 0; i < 3; ++i)
      for (int b = 0; b < 3; ++b)
        for (int j = 0; j < 3; ++j) K[5 * a + i][5 * b + j] += Kp[a][i][b][j];
  // Node-diagonal rotation block: curvature of the director map and the moments' stiffness,
  // Σ_i g_i ∂²d_i − m·(∂_l d × ∂_k d + d × ∂_kl d).
  for (int n = 0; n < 3; ++n)
    for (int k = 0; k < 2; ++k)
      for (int l = 0; l < 2; ++l) {
        double jl[3], jk[3], hkl[3], jxj[3], dxh[3];
        for (int i = 0; i < 3; ++i) {
          jl[i] = Jd[n][i][l];
          jk[i] = Jd[n][i][k];
          hkl[i] = Hd[n][i][k][l];
        }
        cross(jl, jk, jxj);
        cross(d[n], hkl, dxh);
        double v = 0.0;
        for (int i = 0; i < 3; ++i) v += g[3 + n][i] * hkl[i] - m[3 * n + i] * (jxj[i] + dxh[i]);
        K[5 * n + 3 + k][5 * n + 3 + l] += v;
      }
  std::memcpy(K_out, &K[0][0], sizeof(K));
}

// A grow-only scratch buffer for the element tangents (a fresh one per call would pay its
// page faults every Newton iteration), one call at a time.
std::mutex& ScratchMutex() {
  static std::mutex m;
  return m;
}
std::vector<double>& Scratch() {
  static std::vector<double> v;
  return v;
}

// `work(lo, hi)` over [0, n) in chunks, on the caller and up to the pool's threads. Chunks are
// claimed from a shared counter, so the caller finishes alone if no pool thread ever starts;
// it returns once every claimed chunk is done. A task that starts late finds no chunk left and
// touches only the shared counters, which it keeps alive (shared_ptr).
template <typename F>
void ParallelFor(ffi::ThreadPool& pool, int64_t n, const F& work) {
  constexpr int64_t kChunk = 64;
  const int64_t chunks = (n + kChunk - 1) / kChunk;
  const int64_t helpers = std::min<int64_t>(std::max<int64_t>(pool.num_threads(), 1), chunks) - 1;
  if (helpers <= 0) {
    work(0, n);
    return;
  }
  struct Shared {
    std::atomic<int64_t> next{0}, done{0};
  };
  auto sh = std::make_shared<Shared>();
  // A task references `work` only while it holds a claimed chunk (the caller waits for those);
  // afterwards it exits through the counters alone.
  auto task = [sh, n, chunks, work_ptr = &work]() {
    for (int64_t c; (c = sh->next.fetch_add(1)) < chunks;) {
      (*work_ptr)(c * kChunk, std::min(n, (c + 1) * kChunk));
      sh->done.fetch_add(1, std::memory_order_release);
    }
  };
  for (int64_t t = 0; t < helpers; ++t) {
    auto copy = task;
    pool.Schedule(std::move(copy));
  }
  task();
  while (sh->done.load(std::memory_order_acquire) < chunks) std::this_thread::yield();
}

template <Law kLaw>
ffi::Error Run(ffi::ThreadPool pool, ffi::Buffer<ffi::F64> De, ffi::Buffer<ffi::F64> x0, ffi::Buffer<ffi::F64> tri,
               ffi::Buffer<ffi::F64> Lam, ffi::Buffer<ffi::F64> w, ffi::Buffer<ffi::F64> a,
               ffi::Buffer<ffi::F64> b, ffi::Buffer<ffi::F64> m, ffi::Buffer<ffi::F64> p,
               ffi::Buffer<ffi::S32> scatter, ffi::ResultBuffer<ffi::F64> r,
               ffi::ResultBuffer<ffi::F64> values, int64_t closed, int64_t steps, int64_t rows,
               int64_t elements, int64_t tangent) {
  // Leading axes: a batch (vmap) of B problems, each of `rows` element rows (padded) of which
  // the first `elements` are the mesh's (the rows of `scatter`), assembled into nnz values each
  // (`tangent`; else only the residuals).
  const int64_t Mp_all = static_cast<int64_t>(p.element_count());
  const int64_t Mp = rows, M = elements;
  const int64_t B = Mp > 0 ? Mp_all / Mp : 0;
  const int64_t nnz = B > 0 ? static_cast<int64_t>(values->element_count()) / B : 0;
  const int64_t a_size = kLaw == Law::kGeneral ? 30 : 36;
  const int64_t b_size = kLaw == Law::kNeoHookean ? 3 : kLaw == Law::kLaminate ? 160 : 150;
  if (B == 0 || Mp_all != B * Mp || M > Mp || De.element_count() != 15 * Mp_all ||
      x0.element_count() != 9 * Mp_all || tri.element_count() != 27 * Mp_all ||
      Lam.element_count() != 1080 * Mp_all || w.element_count() != 6 * Mp_all ||
      a.element_count() != a_size * Mp_all || b.element_count() != b_size * Mp_all ||
      m.element_count() != 9 * Mp_all || r->element_count() != 15 * Mp_all ||
      (tangent && (scatter.element_count() != 225 * M * B ||
                   static_cast<int64_t>(values->element_count()) != nnz * B))) {
    return ffi::Error::InvalidArgument("jaxmorph_mitc3: inconsistent per-element array sizes");
  }
  const double* De_ = De.typed_data();
  const double* x0_ = x0.typed_data();
  const double* tri_ = tri.typed_data();
  const double* Lam_ = Lam.typed_data();
  const double* w_ = w.typed_data();
  const double* a_ = a.typed_data();
  const double* b_ = b.typed_data();
  const double* m_ = m.typed_data();
  const double* p_ = p.typed_data();
  const int32_t* sc_ = scatter.typed_data();
  double* r_ = r->typed_data();
  double* v_ = values->typed_data();
  std::memset(v_, 0, sizeof(double) * values->element_count());
  std::memset(r_, 0, sizeof(double) * r->element_count());
  if (tangent) {
    for (int64_t k = 0; k < 225 * M * B; ++k) {
      if (sc_[k] < 0 || sc_[k] >= nnz) {
        return ffi::Error::InvalidArgument("jaxmorph_mitc3: scatter index out of range");
      }
    }
  }
  // Phase 1, in parallel over chunks of elements on XLA's intra-op thread pool: residuals
  // and element tangents (into a scratch buffer). Phase 2, serial, in element order: the
  // scatter into the values — the same sums in the same order for any number of threads.
  const int64_t total = B * M;
  std::unique_lock<std::mutex> hold(ScratchMutex());
  std::vector<double>& Ke_all = Scratch();
  if (tangent && static_cast<int64_t>(Ke_all.size()) < 225 * total) Ke_all.resize(225 * total);
  double* Ke_ = Ke_all.data();
  auto work = [&](int64_t lo, int64_t hi) {
    for (int64_t i = lo; i < hi; ++i) {
      const int64_t bt = i / M, j = i % M, e = Mp * bt + j;
      element<kLaw>(De_ + 15 * e, x0_ + 9 * e, tri_ + 27 * e, Lam_ + 1080 * e, w_ + 6 * e,
                    a_ + a_size * e, b_ + b_size * e, m_ + 9 * e, p_[e], closed != 0, steps,
                    r_ + 15 * e, tangent ? Ke_ + 225 * i : nullptr);
    }
  };
  ParallelFor(pool, total, work);
  if (tangent) {
    for (int64_t i = 0; i < total; ++i) {
      double* vb = v_ + nnz * (i / M);
      const int32_t* idx = sc_ + 225 * i;
      const double* Ke = Ke_ + 225 * i;
      for (int k = 0; k < 225; ++k) vb[idx[k]] += Ke[k];
    }
  }
  return ffi::Error::Success();
}

}  // namespace

#define JAXMORPH_BIND                                                                    \
  ffi::Ffi::Bind()                                                                       \
      .Ctx<ffi::ThreadPool>()                                                            \
      .Arg<ffi::Buffer<ffi::F64>>()                                                      \
      .Arg<ffi::Buffer<ffi::F64>>()                                                      \
      .Arg<ffi::Buffer<ffi::F64>>()                                                      \
      .Arg<ffi::Buffer<ffi::F64>>()                                                      \
      .Arg<ffi::Buffer<ffi::F64>>()                                                      \
      .Arg<ffi::Buffer<ffi::F64>>()                                                      \
      .Arg<ffi::Buffer<ffi::F64>>()                                                      \
      .Arg<ffi::Buffer<ffi::F64>>()                                                      \
      .Arg<ffi::Buffer<ffi::F64>>()                                                      \
      .Arg<ffi::Buffer<ffi::S32>>()                                                      \
      .Ret<ffi::Buffer<ffi::F64>>()                                                      \
      .Ret<ffi::Buffer<ffi::F64>>()                                                      \
      .Attr<int64_t>("closed")                                                           \
      .Attr<int64_t>("steps")                                                            \
      .Attr<int64_t>("rows")                                                             \
      .Attr<int64_t>("elements")                                                         \
      .Attr<int64_t>("tangent")

XLA_FFI_DEFINE_HANDLER_SYMBOL(JaxmorphMitc3Linear, Run<Law::kLinear>, JAXMORPH_BIND);
XLA_FFI_DEFINE_HANDLER_SYMBOL(JaxmorphMitc3General, Run<Law::kGeneral>, JAXMORPH_BIND);
XLA_FFI_DEFINE_HANDLER_SYMBOL(JaxmorphMitc3NeoHookean, Run<Law::kNeoHookean>, JAXMORPH_BIND);
XLA_FFI_DEFINE_HANDLER_SYMBOL(JaxmorphMitc3Laminate, Run<Law::kLaminate>, JAXMORPH_BIND);
