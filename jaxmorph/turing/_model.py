"""The anisotropic Kondo-type reaction–diffusion model (seed S4; Tanaka et al. 2024, Eqs. 9–12).

    ∂U/∂t = ∇·(D_u ∇U) + F(U, V) − d_u U,   F = clip(a_u U + b_u V + c_u, 0, F_max)
    ∂V/∂t = ∇·(D_v ∇V) + G(U, V) − d_v V,   G = clip(a_v U + b_v V + c_v, 0, G_max)
    D_s = (L_s − W_s) a + W_s I   (in the tangent plane of the surface)

U is the stiff phase, V the soft one. Lengths of the model are in *model units*; one model unit
is `TuringModel.length_unit` mm (default 10 mm = the radius of the default tube, which puts the
stripe period of the seed parameters, ≈ 0.4 model units, at ≈ 4 mm: ~16 stripes around the
default tube, the regime of the paper's Figure S2).

**Eq. 12, two readings** (`Diffusion.reading`, see model.md §4):
- `"lateral"` (default): `L_s = l_s²`, `W_s = (w_s w)²` — longitudinal diffusion O(1), lateral
  diffusion `(w_s w)²`, "w is the magnitude of lateral diffusion". Stripes follow `a`, their pitch
  scales with w (S4, Figure S2, S5).
- `"literal"`: the printed `L_s = l_s² W_s`, `W_s = (w_s w)²`. With the seed `l_u = l_v = 1` it
  gives `L = W`: isotropic diffusion, so the pattern cannot follow the orientation field.
"""

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .._checks import check_positive
from .._host_arrays import as_float

READINGS = ("lateral", "literal")


class Kinetics(eqx.Module):
    """Clamped linear ("linear model with saturation") kinetics; seed S4 values as defaults.

    The paper does not print the clamps; `F_max = 0.23`, `G_max = 0.50` are the published values
    of the same model family (Miyazawa, Okamoto & Kondo, Nat. Commun. 1:66, 2010). Without the
    clamps the linear model diverges. Rates are per model time unit.
    """

    a_u: float = 0.08
    b_u: float = -0.08
    c_u: float = 0.04
    d_u: float = 0.03
    a_v: float = 0.1
    b_v: float = 0.0
    c_v: float = -0.15
    d_v: float = 0.08
    F_max: float = 0.23
    G_max: float = 0.50

    def __check_init__(self):
        check_positive("d_u", self.d_u, "Kinetics: ")
        check_positive("d_v", self.d_v, "Kinetics: ")
        check_positive("F_max", self.F_max, "Kinetics: ")
        check_positive("G_max", self.G_max, "Kinetics: ")


class Diffusion(eqx.Module):
    """Diffusion parameters of Eq. 12 (seed S4 values as defaults) and the reading of Eq. 12.

    **Fields:** `l_u`, `l_v` (anisotropy magnitudes), `w_u2 = w_u²`, `w_v2 = w_v²` (pitch
    parameters of U and V), `w` (magnitude of lateral diffusion), `reading` (`"lateral"` or
    `"literal"`, static). Diffusivities come out in model-length² per model time.
    """

    l_u: float = 1.0
    l_v: float = 1.0
    w_u2: float = 0.02
    w_v2: float = 0.5
    w: float = 0.05
    reading: str = eqx.field(default="lateral", static=True)

    def __check_init__(self):
        if self.reading not in READINGS:
            raise ValueError(f"Diffusion.reading must be one of {READINGS}, got {self.reading!r}")
        for name in ("l_u", "l_v", "w_u2", "w_v2", "w"):
            check_positive(name, getattr(self, name), "Diffusion: ")

    def coefficients(self):
        """`(L_u, W_u, L_v, W_v)`: longitudinal (along `a`) and lateral diffusivities."""
        W_u = self.w_u2 * self.w**2
        W_v = self.w_v2 * self.w**2
        if self.reading == "literal":  # Eq. 12 as printed
            return self.l_u**2 * W_u, W_u, self.l_v**2 * W_v, W_v
        return self.l_u**2, W_u, self.l_v**2, W_v  # w = magnitude of lateral diffusion


class TuringModel(eqx.Module):
    """Kinetics + diffusion + the length of one model unit in mm (`length_unit`, default 10)."""

    kinetics: Kinetics = Kinetics()
    diffusion: Diffusion = Diffusion()
    length_unit: float = 10.0

    def __check_init__(self):
        check_positive("length_unit", self.length_unit, "TuringModel: ")


def reaction(kin: Kinetics, U, V):
    """`(R_u, R_v)` reaction terms of the clamped kinetics (any matching shapes)."""
    F = jnp.clip(kin.a_u * U + kin.b_u * V + kin.c_u, 0.0, kin.F_max)
    G = jnp.clip(kin.a_v * U + kin.b_v * V + kin.c_v, 0.0, kin.G_max)
    return F - kin.d_u * U, G - kin.d_v * V


def jacobian(kin: Kinetics):
    """`(2, 2)` Jacobian of the unclamped kinetics (valid at the homogeneous state)."""
    return jnp.array([[kin.a_u - kin.d_u, kin.b_u], [kin.a_v, kin.b_v - kin.d_v]])


def homogeneous_state(kin: Kinetics):
    """`(U*, V*)` of the unclamped kinetics; raises if it lies outside the clamps (seed: 3.8,
    2.875 with F* = 0.114, G* = 0.230)."""
    J = np.asarray(jacobian(kin), dtype=float)
    U, V = np.linalg.solve(J, -np.array([kin.c_u, kin.c_v], dtype=float))
    F = kin.a_u * U + kin.b_u * V + kin.c_u
    G = kin.a_v * U + kin.b_v * V + kin.c_v
    if not (0 < F < kin.F_max and 0 < G < kin.G_max and U > 0 and V > 0):
        raise ValueError(f"homogeneous state (U, V) = ({U:.4g}, {V:.4g}) has F = {F:.4g}, "
                         f"G = {G:.4g} outside the clamps (0, F_max), (0, G_max)")
    return float(U), float(V)


def growth_rate(kin: Kinetics, D_u, D_v, k):
    """Largest real part of the eigenvalues of `J − k² diag(D_u, D_v)`: the linear growth rate
    of a plane wave of wavenumber `k` (rad per model length) about the homogeneous state."""
    return _growth_rate(kin, as_float(D_u), as_float(D_v), as_float(k))


@eqx.filter_jit  # the stability scan and its bisections: one program, not one per operation
def _growth_rate(kin, D_u, D_v, k):
    k2 = k**2
    J = jacobian(kin)
    a = J[0, 0] - k2 * D_u
    d = J[1, 1] - k2 * D_v
    tr = a + d
    det = a * d - J[0, 1] * J[1, 0]
    disc = tr**2 / 4 - det
    return tr / 2 + jnp.sqrt(jnp.maximum(disc, 0.0))


def linear_stability(kin: Kinetics, D_u, D_v, k_max=None, n=20001):
    """Linear stability of the homogeneous state for diffusivities `D_u`, `D_v`.

    **Returns:** dict with `fastest_wavelength`, `growth_rate` (per unit time), `band`
    (shortest, longest unstable wavelength, or `None` when no band is unstable), `trace`,
    `det` of J. Wavelengths in model units. The band edges are refined by bisection.
    """
    J = np.asarray(jacobian(kin))
    k_max = k_max or 20.0 * np.sqrt(abs(J).max() / min(D_u, D_v))
    k = np.linspace(k_max / n, k_max, n)
    g = np.asarray(growth_rate(kin, D_u, D_v, k))
    i = int(np.argmax(g))
    out = {"trace": float(np.trace(J)), "det": float(np.linalg.det(J)),
           "growth_rate": float(g[i]), "fastest_wavelength": float(2 * np.pi / k[i]), "band": None}
    if g[i] > 0:
        f = lambda kk: float(growth_rate(kin, D_u, D_v, kk))

        def edge(lo, hi):  # f(lo), f(hi) of opposite signs
            for _ in range(80):
                mid = 0.5 * (lo + hi)
                lo, hi = (mid, hi) if (f(mid) > 0) == (f(lo) > 0) else (lo, mid)
            return 0.5 * (lo + hi)

        pos = np.flatnonzero(g > 0)
        k_lo = edge(k[pos[0] - 1], k[pos[0]]) if pos[0] > 0 else k[0]
        k_hi = edge(k[pos[-1]], k[pos[-1] + 1]) if pos[-1] + 1 < n else k[-1]
        out["band"] = (float(2 * np.pi / k_hi), float(2 * np.pi / k_lo))
    return out


def tangent_orientation(a, normal, eps=1e-12):
    """Project orientation tensor(s) `a` `(..., 3, 3)` onto the tangent plane of unit `normal`
    `(..., 3)` and renormalise to unit trace: `P a P / tr(P a P)`, `P = I − n⊗n`.

    The fibre lies in the tangent plane; the projection removes the small normal component a
    nodal field picks up on a curved, faceted surface. Where `P a P` vanishes (a fibre along the
    normal) the in-plane isotropic `P / 2` is used.
    """
    n = normal / jnp.linalg.norm(normal, axis=-1, keepdims=True)
    P = jnp.eye(3) - n[..., :, None] * n[..., None, :]
    at = P @ a @ P
    tr = jnp.trace(at, axis1=-2, axis2=-1)[..., None, None]
    return jnp.where(tr > eps, at / jnp.where(tr > eps, tr, 1.0), 0.5 * P)


def diffusion_tensor(L, W, a, normal):
    """`(..., 3, 3)` tangent-plane diffusion tensor `(L − W) a_t + W P` (model.md §4), with `a_t`
    the tangent projection of `a` (`tangent_orientation`). For `L = W` it is exactly `W P`."""
    n = normal / jnp.linalg.norm(normal, axis=-1, keepdims=True)
    P = jnp.eye(3) - n[..., :, None] * n[..., None, :]
    return (L - W) * tangent_orientation(a, n) + W * P

