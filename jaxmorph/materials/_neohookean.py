"""Compressible Neo-Hookean solid (seed S7, Eq. 17): `U = C10 (Ī1 − 3) + (J − 1)² / D1`."""

import equinox as eqx
import jax
import jax.numpy as jnp

from .._checks import check_positive
from .._host_arrays import as_float


class NeoHookean(eqx.Module):
    """Compressible Neo-Hookean constants in Abaqus form.

    **Fields:** `C10` (MPa) and `D1` (1/MPa); `μ = 2 C10`, `K = 2 / D1`.
    """

    C10: jax.Array
    D1: jax.Array

    def __init__(self, C10, D1):
        self.C10 = as_float(C10)
        self.D1 = as_float(D1)

    def __check_init__(self):
        check_positive("C10", self.C10, "NeoHookean: ")
        check_positive("D1", self.D1, "NeoHookean: ")

    @property
    def mu(self):
        """Initial shear modulus μ = 2 C10 (MPa)."""
        return 2.0 * self.C10

    @property
    def K(self):
        """Initial bulk modulus K = 2 / D1 (MPa)."""
        return 2.0 / self.D1

    @property
    def E(self):
        """Initial Young's modulus (MPa)."""
        return mu_K_to_E_nu(self.mu, self.K)[0]

    @property
    def nu(self):
        """Initial Poisson's ratio."""
        return mu_K_to_E_nu(self.mu, self.K)[1]

    def scaled(self, factor):
        """The same material with both moduli multiplied by `factor` (ν unchanged)."""
        return NeoHookean(self.C10 * factor, self.D1 / factor)


def from_mu_K(mu, K) -> NeoHookean:
    """(μ, K) in MPa -> (C10, D1)."""
    check_positive("mu", mu, "from_mu_K: ")
    check_positive("K", K, "from_mu_K: ")
    return NeoHookean(jnp.asarray(mu) / 2.0, 2.0 / jnp.asarray(K))


def from_E_nu(E, nu) -> NeoHookean:
    """(E, ν) -> (C10, D1); requires E > 0 and −1 < ν < 0.5."""
    check_positive("E", E, "from_E_nu: ")
    check_positive("0.5 - nu (need -1 < nu < 0.5)", 0.5 - jnp.asarray(nu), "from_E_nu: ")
    check_positive("1 + nu (need -1 < nu < 0.5)", 1.0 + jnp.asarray(nu), "from_E_nu: ")
    return from_mu_K(*E_nu_to_mu_K(E, nu))


def E_nu_to_mu_K(E, nu):
    """(E, ν) -> (μ, K)."""
    return E / (2.0 * (1.0 + nu)), E / (3.0 * (1.0 - 2.0 * nu))


def mu_K_to_E_nu(mu, K):
    """(μ, K) -> (E, ν)."""
    return 9.0 * K * mu / (3.0 * K + mu), (3.0 * K - 2.0 * mu) / (2.0 * (3.0 * K + mu))


# Seed S7, Table 1.
STIFF = NeoHookean(C10=0.643, D1=0.15544)
SOFT = NeoHookean(C10=0.01067, D1=9.375)


def neo_hookean_energy(material: NeoHookean, Cg) -> jax.Array:
    """Strain energy per unit reference volume (MPa = mJ/mm³) of right Cauchy–Green tensor(s).

    **Arguments:** `Cg` of shape `(..., 3, 3)`, `C = FᵀF`, symmetric positive definite.
    **Returns:** `U` of shape `(...)`, with `Ī1 = J^(-2/3) tr C` and `J = sqrt(det C)`.
    """
    J2 = jnp.linalg.det(Cg)
    J = jnp.sqrt(J2)
    I1bar = jnp.trace(Cg, axis1=-2, axis2=-1) * J2 ** (-1.0 / 3.0)
    return material.C10 * (I1bar - 3.0) + (J - 1.0) ** 2 / material.D1


def neo_hookean_energy_green(material: NeoHookean, E) -> jax.Array:
    """The same energy as a function of the Green–Lagrange strain `E = (C − I)/2`."""
    return neo_hookean_energy(material, jnp.eye(3, dtype=E.dtype) + 2.0 * E)


def second_piola_kirchhoff(material: NeoHookean, E) -> jax.Array:
    """`S = ∂U/∂E` (MPa) for Green–Lagrange strain(s) `E` (..., 3, 3)."""
    f = lambda e: neo_hookean_energy_green(material, e)
    g = jax.grad(f)
    for _ in range(E.ndim - 2):
        g = jax.vmap(g)
    S = g(E)
    return 0.5 * (S + jnp.swapaxes(S, -1, -2))
