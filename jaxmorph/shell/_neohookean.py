"""The compressible Neo-Hookean law of seed S7 as a shell material (plane stress by a local solve).

`U = C10 (Ī1 − 3) + (J − 1)²/D1` (seed S7, Eq. 17; model.md §5) of the right Cauchy–Green tensor
`C = I + 2E`. The shell kinematics leave the thickness strain `E33` undetermined; plane stress
`S33 = ∂U/∂E33 = 0` fixes it. With the in-plane/transverse-shear part of `C` given, `det C` is affine
in `c = C33` (`det C = α c − β`), so the condition is a scalar equation in `c`, solved at every
integration point by a fixed number of Newton steps from the incompressible guess `J = 1`
(`c₀ = (1 + β)/α`). Differentiability: the converged `c*` is held fixed (`stop_gradient`) and one
more Newton step is taken *with* derivatives, `c = c* − U'(c*)/U''(c*)`. At `U'(c*) = 0` this
carries the exact implicit derivative `dc/dE = −U'_E/U''`, so the energy, its gradient and its
Hessian (the condensed plane-stress tangent `U_EE − U_cE²/U_cc`) are exact to the local solve's
convergence — the Newton loop is never differentiated.
"""

from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._checks import check_positive, check_range
from ..materials import SOFT, STIFF, NeoHookean
from ._materials import AbstractShellMaterial


def _energy_c(C10, D1, a11, a22, a12, a13, a23, c):
    """Neo-Hookean energy density (MPa) as a function of `c = C33` for fixed other components."""
    alpha = a11 * a22 - a12 * a12
    beta = a11 * a23 * a23 - 2.0 * a12 * a13 * a23 + a22 * a13 * a13
    J2 = alpha * c - beta
    J = jnp.sqrt(J2)
    I1bar = (a11 + a22 + c) / jnp.cbrt(J2)
    return C10 * (I1bar - 3.0) + (J - 1.0) ** 2 / D1


_dU = jax.grad(_energy_c, argnums=7)
_d2U = jax.grad(_dU, argnums=7)


def _energy_derivatives(C10, D1, z):
    """Closed-form gradient `(6,)` and Hessian `(6, 6)` of the energy w.r.t.
    `z = (C11, C22, C12, C13, C23, C33)` (shear components already scaled by √k).

    `W = f(I, J²)` with `I = C11 + C22 + C33`, `J² = det C`, `f = C10 (I J^(-2/3) − 3) + (J − 1)²/D1`:
    `∇W = f_I ∇I + f_J ∇J²`, `∇²W = f_IJ (∇I ∇J²ᵀ + ∇J² ∇Iᵀ) + f_JJ ∇J² ∇J²ᵀ + f_J ∇²J²`
    (`f_II = 0`; `∇J²` is the cofactor of `C`, `∇²J²` linear in `z`).
    """
    a11, a22, a12, a13, a23, c = (z[..., k] for k in range(6))
    J2 = (a22 * c - a23 * a23) * a11 - a12 * (a12 * c - a23 * a13) + a13 * (a12 * a23 - a22 * a13)
    I = a11 + a22 + c
    j13 = 1.0 / jnp.cbrt(J2)  # J^(-2/3); cbrt and sqrt, not pow (pow dominated the law's cost)
    j43 = j13 / J2
    jm1 = 1.0 / jnp.sqrt(J2)  # 1/J
    f_I = C10 * j13
    f_J = -C10 / 3.0 * I * j43 + (1.0 - jm1) / D1
    f_IJ = -C10 / 3.0 * j43
    f_JJ = 4.0 / 9.0 * C10 * I * j43 / J2 + 0.5 * jm1 / J2 / D1
    dJ = jnp.stack([a22 * c - a23 * a23, a11 * c - a13 * a13, 2.0 * (a13 * a23 - a12 * c),
                    2.0 * (a12 * a23 - a22 * a13), 2.0 * (a12 * a13 - a11 * a23),
                    a11 * a22 - a12 * a12], -1)
    zero = jnp.zeros_like(c)
    ddJ = jnp.stack([
        jnp.stack([zero, c, zero, zero, -2.0 * a23, a22], -1),
        jnp.stack([c, zero, zero, -2.0 * a13, zero, a11], -1),
        jnp.stack([zero, zero, -2.0 * c, 2.0 * a23, 2.0 * a13, -2.0 * a12], -1),
        jnp.stack([zero, -2.0 * a13, 2.0 * a23, -2.0 * a22, 2.0 * a12, zero], -1),
        jnp.stack([-2.0 * a23, zero, 2.0 * a13, 2.0 * a12, -2.0 * a11, zero], -1),
        jnp.stack([a22, a11, -2.0 * a12, zero, zero, zero], -1)], -2)
    dI = jnp.asarray([1.0, 1.0, 0.0, 0.0, 0.0, 1.0], z.dtype)
    g = f_I[..., None] * dI + f_J[..., None] * dJ
    cross = dI[:, None] * dJ[..., None, :]
    H = (f_IJ[..., None, None] * (cross + jnp.swapaxes(cross, -1, -2))
         + f_JJ[..., None, None] * dJ[..., :, None] * dJ[..., None, :] + f_J[..., None, None] * ddJ)
    return g, H


class NeoHookeanShell(AbstractShellMaterial):
    """Compressible Neo-Hookean shell law with plane stress through the thickness stretch.

    **Fields:**
    - `C10` (MPa), `D1` (1/MPa): scalars, or `(M,)` arrays (one value per element, e.g. a
      two-phase pattern: `two_phase`).
    - `shear_correction`: factor `k` on the transverse shear (default 5/6, applied as `√k` on
      the transverse shear strains before the energy is evaluated, as `shell.StVenantKirchhoff`
      does; exact for small shear strains, a documented approximation at large ones).
    - `newton_steps` (static): local Newton steps for `S33 = 0` (default 12; from `J = 1` the
      iteration converges to round-off in ≤ 6 steps for the S7 materials up to 100 % stretch).
    """

    C10: jax.Array
    D1: jax.Array
    shear_correction: float | jax.Array = 5.0 / 6.0
    newton_steps: int = eqx.field(static=True, default=12)
    native_law: ClassVar[str] = "neohookean"  # the compiled shell kernel evaluates this law

    def __check_init__(self):
        check_positive("C10", self.C10, "NeoHookeanShell: ")
        check_positive("D1", self.D1, "NeoHookeanShell: ")
        check_range("shear_correction", self.shear_correction, 1e-6, 1.0, "NeoHookeanShell: ")
        if int(self.newton_steps) < 1:
            raise ValueError(f"NeoHookeanShell: newton_steps must be ≥ 1, got {self.newton_steps}")

    @classmethod
    def of(cls, material: NeoHookean, **kw) -> "NeoHookeanShell":
        """The shell law of a `materials.NeoHookean` (e.g. `STIFF`, `SOFT`)."""
        return cls(jnp.asarray(material.C10, jnp.float64), jnp.asarray(material.D1, jnp.float64), **kw)

    def thickness_stretch_squared(self, E):
        """`C33` solving `S33 = 0` for a lamina strain `E` `(3, 3)` (its `E[2, 2]` ignored)."""
        return self._solve_c(*self._components(E))

    def _components(self, E):
        sk = jnp.sqrt(jnp.asarray(self.shear_correction, E.dtype))
        a11 = 1.0 + 2.0 * E[0, 0]
        a22 = 1.0 + 2.0 * E[1, 1]
        a12 = 2.0 * E[0, 1]
        a13 = 2.0 * sk * E[0, 2]
        a23 = 2.0 * sk * E[1, 2]
        return a11, a22, a12, a13, a23

    def _solve_c(self, a11, a22, a12, a13, a23):
        C10, D1 = jnp.asarray(self.C10), jnp.asarray(self.D1)
        alpha = a11 * a22 - a12 * a12
        beta = a11 * a23 * a23 - 2.0 * a12 * a13 * a23 + a22 * a13 * a13
        c_min = beta / alpha  # det C > 0 requires c > β/α
        c0 = (1.0 + beta) / alpha

        def step(c, _):
            # closed-form S33 and its derivative: W_c = f_I + f_J α, W_cc = 2 f_IJ α + f_JJ α²
            J2 = alpha * c - beta
            j13 = 1.0 / jnp.cbrt(J2)
            j43 = j13 / J2
            jm1 = 1.0 / jnp.sqrt(J2)
            I = a11 + a22 + c
            g = C10 * j13 + alpha * (-C10 / 3.0 * I * j43 + (1.0 - jm1) / D1)
            h = (-2.0 / 3.0 * C10 * j43 * alpha
                 + alpha * alpha * (4.0 / 9.0 * C10 * I * j43 / J2 + 0.5 * jm1 / J2 / D1))
            cn = c - g / h
            # Stay in det C > 0 (halfway to the bound if a step overshoots it).
            cn = jnp.where((cn > c_min) & (h > 0), cn, 0.5 * (c + c_min))
            return cn, None

        c, _ = jax.lax.scan(step, c0, None, length=int(self.newton_steps))
        return c

    def stress_and_tangent(self, eps, frame=None, a=None):
        """`(s (5,), C (5, 5))` at shell Voigt strain `eps` in closed form (isotropic: `frame`,
        `a` unused). With `y = (C11, C22, C12, √k C13, √k C23) = y₀ + A ε`,
        `A = diag(2, 2, 1, √k, √k)`, and `c*` solving `W_c = 0`: `s = Aᵀ W_y`,
        `C = Aᵀ (W_yy − W_yc W_ycᵀ / W_cc) A` (the condensed plane-stress tangent). `c` enters
        as one differentiated Newton step from the stopped solution, as in `energy_density`,
        so derivatives of `s` w.r.t. the material constants are exact too."""
        sk = jnp.sqrt(jnp.asarray(self.shear_correction, eps.dtype))
        y = jnp.stack([1.0 + 2.0 * eps[0], 1.0 + 2.0 * eps[1], eps[2], sk * eps[3], sk * eps[4]])
        C10, D1 = jnp.asarray(self.C10), jnp.asarray(self.D1)
        cs = jax.lax.stop_gradient(self._solve_c(*jax.lax.stop_gradient(tuple(y))))
        g, H = _energy_derivatives(C10, D1, jnp.concatenate([y, cs[None]]))
        c = cs - g[5] / H[5, 5]
        g, H = _energy_derivatives(C10, D1, jnp.concatenate([y, c[None]]))
        A = jnp.stack([2.0, 2.0, 1.0, sk, sk])
        Wyy = H[:5, :5] - H[:5, 5, None] * H[None, 5, :5] / H[5, 5]
        return A * g[:5], A[:, None] * Wyy * A[None, :]

    def native_constants(self):
        """`(..., 3)` `(C10, D1, √k)` for the compiled shell kernel (`shell.native_status`)."""
        sk = jnp.sqrt(jnp.asarray(self.shear_correction, jnp.float64))
        return jnp.stack(jnp.broadcast_arrays(jnp.asarray(self.C10), jnp.asarray(self.D1), sk), -1)

    def prepare(self, frame, a):
        """Nothing to precompute per point (isotropic; the constants are the law's fields)."""
        return ()

    def stress_and_tangent_prepared(self, eps, data):
        return self.stress_and_tangent(eps)

    def energy_density(self, E, frame, a):
        comps = self._components(E)
        C10, D1 = jnp.asarray(self.C10), jnp.asarray(self.D1)
        cs = jax.lax.stop_gradient(self._solve_c(*jax.lax.stop_gradient(comps)))
        # One differentiated Newton step: exact implicit derivatives of c(E) at the solution.
        c = cs - _dU(C10, D1, *comps, cs) / _d2U(C10, D1, *comps, cs)
        return _energy_c(C10, D1, *comps, c)


def two_phase(phase, stiff: NeoHookean = STIFF, soft: NeoHookean = SOFT, **kw) -> NeoHookeanShell:
    """Per-element Neo-Hookean law from a thresholded pattern.

    **Arguments:** `phase` `(M,)` int or bool (1 = stiff, 0 = soft); `stiff`, `soft` the two
    `materials.NeoHookean` (default the seed S7 presets `STIFF`, `SOFT`).
    **Returns:** `NeoHookeanShell` with `(M,)` fields.
    """
    ph = np.asarray(phase)
    if ph.ndim != 1 or not np.all(np.isin(ph, (0, 1))):
        raise ValueError(f"phase must be a 1-D array of 0 (soft) / 1 (stiff), got shape {ph.shape} "
                         f"and values {np.unique(ph)[:5].tolist()}")
    s = ph.astype(bool)
    C10 = np.where(s, float(stiff.C10), float(soft.C10))
    D1 = np.where(s, float(stiff.D1), float(soft.D1))
    return NeoHookeanShell(jnp.asarray(C10), jnp.asarray(D1), **kw)


def modulus_ratio_materials(ratio, stiff: NeoHookean = STIFF):
    """The S10 study's pair: the stiff material and a soft one `ratio` times softer (same ν)."""
    check_positive("ratio", ratio, "modulus_ratio_materials: ")
    return stiff, stiff.scaled(1.0 / float(ratio))
