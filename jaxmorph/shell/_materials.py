"""Pluggable shell material laws: an energy density of the Green–Lagrange strain in the lamina frame.

The element hands each law, at every integration point, the Green–Lagrange strain `E` `(3, 3)`
expressed in the orthonormal lamina frame `(e1, e2, e3)` (rows of `frame`, e3 along the shell
director), the frame itself (global components) and the interpolated orientation tensor `a`
`(3, 3)` (global components). `E[2, 2]` is *not* computed by the shell kinematics (the director
is inextensible); the law must eliminate it by the plane-stress condition σ33 = 0 — by static
condensation for a linear law, by a local solve for a hyperelastic one (the Neo-Hookean law of a
later issue plugs in here without touching the element). The law returns the strain energy per
unit reference volume (MPa = mJ/mm³).

Material fields may be scalars (one material) or arrays with a leading axis of length M, one
value per element (e.g. a two-phase pattern); the element vmaps over elements.
"""

import abc
from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..materials import (
    TransverselyIsotropic,
    rotation_coefficients,
    stiffness_tensor,
)
from .._checks import check_range


class AbstractShellMaterial(eqx.Module):
    """A shell material law. Subclasses implement `energy_density(E, frame, a)`.

    `native_law` (class attribute): the compiled CPU element kernel's name for the law
    (`shell.native_status`): `"linear"` for a quadratic energy whose `prepare` data is its
    constant `(5, 5)` tangent `D` (stress `D ε`), `"neohookean"` for
    `verify.NeoHookeanShell`, `"laminate"` for `verify.StripeLaminate` (its `native_data`),
    `"general"` (default) for any other law, whose stress and tangent
    the kernel takes from `stress_and_tangent_prepared` in JAX.
    """

    native_law: ClassVar[str] = "general"

    @abc.abstractmethod
    def energy_density(self, E, frame, a):
        """Strain energy per reference volume (MPa).

        **Arguments:**
        - `E`: `(3, 3)` Green–Lagrange strain in the lamina frame; `E[2, 2]` undetermined
          (plane stress is the law's job).
        - `frame`: `(3, 3)` lamina frame, rows `(e1, e2, e3)` in global components.
        - `a`: `(3, 3)` fibre orientation tensor in global components (ignored by isotropic laws).
        """


    def stress_and_tangent(self, eps, frame, a):
        """`(s, C)`: `∂W/∂ε` `(5,)` and `∂²W/∂ε²` `(5, 5)` at the shell Voigt strain `ε`
        `(E11, E22, 2E12, 2E13, 2E23)`. Default: one forward-over-reverse AD pass through
        `energy_density`; laws with a closed form may override it (the element's tangent)."""
        W = lambda e: self.energy_density(shell_voigt_to_lamina(e), frame, a)
        g = jax.grad(W)
        C, s = jax.jacfwd(lambda e: (lambda v: (v, v))(g(e)), has_aux=True)(eps)
        return s, C

    # Precomputation hook. The element calls `prepare` once per parameter set at every
    # integration point (through `shell.prepare`) and `stress_and_tangent_prepared` at every
    # Newton iteration. Laws whose frame/orientation-dependent work can be done once (SVK: the
    # rotated, condensed stiffness) override both; the defaults keep `(frame, a)` and call
    # `stress_and_tangent`, so a new law needs only `energy_density`.

    def prepare(self, frame, a):
        """Per-point data depending only on the reference configuration and the parameters
        (differentiable in them). Default: `(frame, a)` unchanged."""
        return (frame, a)

    def stress_and_tangent_prepared(self, eps, data):
        """`stress_and_tangent` from `prepare`'s `data` at shell Voigt strain `eps` `(5,)`."""
        frame, a = data
        return self.stress_and_tangent(eps, frame, a)

    def energy_density_prepared(self, eps, data):
        """`energy_density` (MPa) at shell Voigt strain `eps` `(5,)` from `prepare`'s `data`."""
        frame, a = data
        return self.energy_density(shell_voigt_to_lamina(eps), frame, a)


def shell_voigt_to_lamina(eps):
    """Shell Voigt `(…, 5)` `(E11, E22, 2E12, 2E13, 2E23)` -> lamina strain `(…, 3, 3)`, E33 = 0."""
    e11, e22, g12, g13, g23 = (eps[..., k] for k in range(5))
    z = jnp.zeros_like(e11)
    return jnp.stack([jnp.stack([e11, g12 / 2, g13 / 2], -1),
                      jnp.stack([g12 / 2, e22, g23 / 2], -1),
                      jnp.stack([g13 / 2, g23 / 2, z], -1)], -2)


def shell_strain_vector(E):
    """`(…, 3, 3)` lamina strain -> shell Voigt `(E11, E22, 2E12, 2E13, 2E23)` (engineering shears)."""
    return jnp.stack([E[..., 0, 0], E[..., 1, 1], 2.0 * E[..., 0, 1], 2.0 * E[..., 0, 2],
                      2.0 * E[..., 1, 2]], -1)


_PAIR_I = np.array([0, 1, 0, 0, 1, 2])  # shell Voigt pairs (11, 22, 12, 13, 23) and 33
_PAIR_J = np.array([0, 1, 1, 2, 2, 2])


class StVenantKirchhoff(AbstractShellMaterial):
    """Anisotropic St. Venant–Kirchhoff: `W = ½ εᵀ D ε`, `S = C : E` (model.md §2).

    `C` is the transversely isotropic tensor rotated by the orientation tensor (Eq. S5, via
    `jaxmorph.materials.stiffness_tensor`), expressed in the lamina frame and condensed to plane
    stress (`plane_stress_in_frame`, σ33 = 0). With isotropic constants (`materials.isotropic`)
    `C` does not depend on `a` and this is the isotropic law.

    **Fields:**
    - `constants`: `TransverselyIsotropic` (MPa).
    - `shear_correction`: factor `k` on the transverse shear stiffness (default 5/6, the usual
      Reissner–Mindlin value; applied as `√k` on the transverse shear strains so that in-plane
      terms are untouched).
    """

    constants: TransverselyIsotropic
    shear_correction: float | jnp.ndarray = 5.0 / 6.0
    native_law: ClassVar[str] = "linear"

    def __check_init__(self):
        check_range("shear_correction", self.shear_correction, 1e-6, 1.0, "StVenantKirchhoff: ")

    def plane_stress_matrix(self, frame, a):
        """`(5, 5)` plane-stress stiffness in the lamina frame, shell Voigt order (MPa).

        Equal to `materials.plane_stress_in_frame(stiffness_tensor(B, a), frame)`, but rotates
        only the 6 × 6 components it needs (pairs 11, 22, 12, 13, 23, 33): `C' = M C Mᵀ` with
        `M_(ij),(pq) = F_ip F_jq`, about ten times cheaper than rotating all 81.
        """
        C = stiffness_tensor(rotation_coefficients(self.constants), a).reshape(9, 9)
        M = (frame[_PAIR_I, :, None] * frame[_PAIR_J, None, :]).reshape(6, 9)
        Cp = M @ C @ M.T
        return Cp[:5, :5] - Cp[:5, 5:] @ Cp[5:, :5] / Cp[5, 5]

    def _scaled_matrix(self, frame, a):
        D = self.plane_stress_matrix(frame, a)
        sk = jnp.sqrt(jnp.asarray(self.shear_correction, D.dtype))
        w = jnp.ones(5, D.dtype).at[3:].set(sk)
        return D * w[:, None] * w[None, :]

    def energy_density(self, E, frame, a):
        eps = shell_strain_vector(E)
        return 0.5 * eps @ self._scaled_matrix(frame, a) @ eps

    def stress_and_tangent(self, eps, frame, a):
        D = self._scaled_matrix(frame, a)
        return D @ eps, D

    def prepare(self, frame, a):
        """The shear-scaled plane-stress matrix `(5, 5)` (MPa) at this point, once per
        parameter set (the orientation only changes between design iterations)."""
        return self._scaled_matrix(frame, a)

    def stress_and_tangent_prepared(self, eps, data):
        return data @ eps, data

    def energy_density_prepared(self, eps, data):
        return 0.5 * eps @ data @ eps
