"""Thin-wall theory of a pressurised, closed-end, helically wound fibre tube.

A long thin cylinder (radius `R`, wall `t`) closed at both ends and loaded by internal pressure
`p` carries, far from its ends, the statically determinate membrane resultants

    N_z = p R / 2,    N_θ = p R,    N_zθ = 0          (N/mm; free tip: no end torque)

(equilibrium of a cap and of a half ring). A single lamina whose fibres make the angle `α` with
the axis is a symmetric laminate (coupling matrix B = 0, classical lamination theory), so the
mid-surface strains are `ε = A⁻¹ N` with `A = t · D(α)` and `D` the plane-stress stiffness in the
(z, θ) frame. The lamina is anisotropic in that frame (`D₁₃, D₂₃ ≠ 0` for 0 < α < 90°): pressure
also produces the shear strain `γ_zθ`, which on the cylinder is a twist rate `dφ/dz = γ_zθ / R`
(from `γ_zθ = ∂u_θ/∂z` for an axisymmetric deformation). Axisymmetry gives no bending.

`D` is built with the same Eq. S5 tensor as the shell (`materials.stiffness_tensor` of the
orientation tensor `a = n ⊗ n`, condensed with `plane_stress_in_frame`), so theory and FE share
their constitutive law and differ only by the shell kinematics (bending, end effects, finite
strain, facets).

Netting analysis (fibres carry everything, matrix nothing) gives the limit: fibre tension
`T` per unit width along `n` balances `N_z = T cos² α`, `N_θ = T sin² α`, so `tan² α = N_θ / N_z = 2`,
`α* = arctan √2 = 54.74°` — the "magic angle" of filament-wound pressure vessels. Two windings:

- `"balanced"` (±α, the filament-winding standard): the fibre population `n± = cos α e_z ±
  sin α e_θ` with orientation tensor `a = ½ (n₊⊗n₊ + n₋⊗n₋)` (its second moment, the quantity the
  S5 law takes). `D₁₃ = D₂₃ = 0`: no twist, and the axial strain changes sign near α* (a
  fibre-dominated tube contracts below it and extends above it) — the classical check.
- `"single"` (one helix, `a = n₊⊗n₊`, the paper's rank-one fibre field): the shear coupling lets
  the tube twist instead, and the extension stays positive at every angle; the twist rate peaks
  between 45° and 60° and vanishes at 0° and 90°.
"""

import jax.numpy as jnp
import numpy as np

from .. import materials
from ..materials import TransverselyIsotropic

MAGIC_ANGLE_DEG = float(np.degrees(np.arctan(np.sqrt(2.0))))


def netting_angle() -> float:
    """The netting-analysis equilibrium angle `arctan √2` (degrees, 54.7356…)."""
    return MAGIC_ANGLE_DEG


WINDINGS = ("single", "balanced")


def _check_winding(winding):
    if winding not in WINDINGS:
        raise ValueError(f"winding must be one of {WINDINGS}, got {winding!r}")


def membrane_stiffness(angle_deg, constants: TransverselyIsotropic, winding="single"):
    """Plane-stress stiffness `D (..., 3, 3)` (MPa; order zz, θθ, engineering zθ) of a lamina
    with fibres `n = cos α e_z + sin α e_θ` (`winding="single"`) or the ±α population
    (`"balanced"`), `α = angle_deg` (any shape), in the (e_z, e_θ) frame."""
    _check_winding(winding)
    al = jnp.radians(jnp.asarray(angle_deg, jnp.float64))
    B = materials.rotation_coefficients(constants)
    # Local frame at θ = 0: e1 = e_z, e2 = e_θ = e_y, e3 = e1 × e2 = −e_x (the sign of e3 does
    # not enter the in-plane block).
    frame = jnp.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])

    def one(a_):
        n = jnp.stack([jnp.zeros_like(a_), jnp.sin(a_), jnp.cos(a_)])
        m = jnp.stack([jnp.zeros_like(a_), -jnp.sin(a_), jnp.cos(a_)])
        a = jnp.outer(n, n) if winding == "single" else 0.5 * (jnp.outer(n, n) + jnp.outer(m, m))
        C = materials.stiffness_tensor(B, a)
        return materials.plane_stress_in_frame(C, frame)[:3, :3]

    return jnp.vectorize(one, signature="()->(3,3)")(al)


def thin_wall_tube(angle_deg, constants: TransverselyIsotropic, pressure, radius, thickness,
                   winding="single"):
    """Membrane (classical lamination) response of the pressurised closed-end helical tube.

    **Arguments:** `angle_deg` scalar or `(B,)` fibre angle from the axis (degrees, turning
    towards `+e_θ`, counter-clockwise about `+z`); `constants` (MPa); `pressure` (MPa);
    `radius`, `thickness` (mm); `winding` `"single"` or `"balanced"` (module docstring).

    **Returns:** dict of arrays shaped like `angle_deg`: `axial_strain` ε_z, `hoop_strain` ε_θ,
    `shear_strain` γ_zθ, `twist_rate_deg_per_mm` (= γ_zθ / R in degrees per mm, positive
    counter-clockwise about +z looking down the axis from the tip), `bend_deg` (0: axisymmetric).
    """
    for name, v in (("pressure", pressure), ("radius", radius), ("thickness", thickness)):
        if not (np.isfinite(v) and v > 0):
            raise ValueError(f"thin_wall_tube: {name} must be finite and > 0, got {v!r}")
    D = membrane_stiffness(angle_deg, constants, winding)
    N = jnp.array([pressure * radius / 2.0, pressure * radius, 0.0])
    eps = jnp.linalg.solve(thickness * D, jnp.broadcast_to(N, D.shape[:-1])[..., None])[..., 0]
    return {
        "axial_strain": eps[..., 0],
        "hoop_strain": eps[..., 1],
        "shear_strain": eps[..., 2],
        "twist_rate_deg_per_mm": jnp.degrees(eps[..., 2] / radius),
        "bend_deg": jnp.zeros_like(eps[..., 0]),
    }


def zero_extension_angle(constants: TransverselyIsotropic, winding="balanced", lo=30.0, hi=80.0,
                         tol=1e-10):
    """The fibre angle (degrees) in `[lo, hi]` where the membrane axial strain of the closed
    pressurised tube changes sign (bisection; the sign is pressure- and size-free). Raises
    `ValueError` when there is none (e.g. `winding="single"`: free twist, no sign change)."""
    f = lambda a: float(thin_wall_tube(a, constants, 1.0, 1.0, 1.0, winding)["axial_strain"])
    flo, fhi = f(lo), f(hi)
    if flo * fhi > 0:
        raise ValueError(f"zero_extension_angle: no sign change of the axial strain in "
                         f"[{lo}, {hi}] degrees")
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        if f(mid) * flo > 0:
            lo, flo = mid, f(mid)
        else:
            hi = mid
    return 0.5 * (lo + hi)
