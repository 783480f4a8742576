"""Transversely isotropic elasticity of a unidirectional fibre composite (seed S2, Eqs. S1–S6).

Index conventions: 4th-order tensors are `(..., 3, 3, 3, 3)` arrays `C[i, j, k, l]`; Voigt
matrices are `(..., 6, 6)` in the order (11, 22, 33, 23, 13, 12) with engineering shear strains,
so `V[I, J] = C[i, j, k, l]` without factors. Moduli in MPa.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._checks import check_positive, check_range, concrete
from .._host_arrays import as_float, traced

VOIGT_PAIRS = ((0, 0), (1, 1), (2, 2), (1, 2), (0, 2), (0, 1))
_VOIGT_INDEX = np.array([[0, 5, 4], [5, 1, 3], [4, 3, 2]])


class TransverselyIsotropic(eqx.Module):
    """Engineering constants of a transversely isotropic solid, fibre along local axis 1.

    **Fields** (MPa, dimensionless for Poisson's ratios):
    - `E1`: Young's modulus along the fibre.
    - `E2`: Young's modulus across the fibre (isotropic plane 2–3).
    - `nu12`: major Poisson's ratio (strain in 2 from stress in 1).
    - `nu23`: Poisson's ratio in the isotropic plane.
    - `G12`: longitudinal shear modulus.

    Construct it with `from_engineering` or `rule_of_mixtures`; construction validates the
    constants when they are concrete (positive moduli, positive definite stiffness).
    """

    E1: jax.Array
    E2: jax.Array
    nu12: jax.Array
    nu23: jax.Array
    G12: jax.Array

    def __check_init__(self):
        where = "TransverselyIsotropic: "
        for name in ("E1", "E2", "G12"):
            check_positive(name, getattr(self, name), where)
        vals = [concrete(getattr(self, n)) for n in ("E1", "E2", "nu12", "nu23", "G12")]
        if any(v is None for v in vals):
            return
        E1, E2, nu12, nu23, G12 = vals
        nu21 = nu12 * E2 / E1
        A = 1.0 + nu23
        B = 1.0 - nu23 - 2.0 * nu21 * nu12
        if np.any(A <= 0) or np.any(B <= 0) or np.any(1.0 - nu21 * nu12 <= 0):
            raise ValueError(
                f"{where}Poisson's ratios nu12={np.ravel(nu12)[:3].tolist()}, "
                f"nu23={np.ravel(nu23)[:3].tolist()} make the stiffness indefinite: need "
                "nu23 > -1 and 1 - nu23 - 2 nu12² E2/E1 > 0 (for E2/E1 = "
                f"{np.ravel(E2 / E1)[:3].tolist()})."
            )


def from_engineering(E1, E2, nu12, nu23=None, G12=None):
    """Constants from engineering moduli (MPa).

    `nu23` defaults to `nu12` (fibre and matrix share one Poisson's ratio, as in the seed), and
    `G12` defaults to `E2 / (2 (1 + nu21))` with `nu21 = nu12 E2 / E1` (Eq. S3).
    """
    # Host numbers in NumPy (the same IEEE operations as eager jnp, without compiling a
    # program per operation); traced ones in jnp.
    xp = jnp if traced(E1, E2, nu12, nu23, G12) else np
    E1, E2, nu12 = (xp.asarray(x, dtype=float) for x in (E1, E2, nu12))
    nu23 = nu12 if nu23 is None else xp.asarray(nu23, dtype=float)
    if G12 is None:
        nu21 = nu12 * E2 / E1
        G12 = E2 / (2.0 * (1.0 + nu21))
    return TransverselyIsotropic(*(as_float(x) for x in (E1, E2, nu12, nu23, G12)))


def rule_of_mixtures(Ef=122.0, Em=0.7, Vf=0.5, nu=0.49):
    """Unidirectional composite from fibre and matrix moduli (Eq. S4), one shared Poisson's ratio.

    Defaults are the seed's design values (Ef = 122 MPa, Em = 0.7 MPa, Vf = 0.5) and ν = 0.49
    (the 2024 follow-up's value; the 2023 paper does not state it). They give E1 = 61.35 MPa and
    E2 ≈ 1.3920 MPa.
    """
    check_positive("Ef", Ef, "rule_of_mixtures: ")
    check_positive("Em", Em, "rule_of_mixtures: ")
    check_range("Vf", Vf, 0.0, 1.0, "rule_of_mixtures: ")
    xp = jnp if traced(Ef, Em, Vf) else np  # as in `from_engineering`
    Ef, Em, Vf = (xp.asarray(x, dtype=float) for x in (Ef, Em, Vf))
    E1 = Vf * Ef + (1.0 - Vf) * Em
    E2 = 1.0 / (Vf / Ef + (1.0 - Vf) / Em)
    return from_engineering(E1, E2, nu)


def isotropic(E, nu):
    """An isotropic solid in the same representation (E1 = E2, G12 = E / (2(1+ν)))."""
    return from_engineering(E, E, nu, nu)


class TensorComponents(eqx.Module):
    """The independent components C1111, C2222, C1122, C2233, C1212, C2323 (MPa), Eq. S2."""

    C1111: jax.Array
    C2222: jax.Array
    C1122: jax.Array
    C2233: jax.Array
    C1212: jax.Array
    C2323: jax.Array


def tensor_components(m: TransverselyIsotropic) -> TensorComponents:
    """Eq. S2: stiffness components in the material frame (fibre along 1)."""
    nu21 = m.nu12 * m.E2 / m.E1
    A = 1.0 + m.nu23
    B = 1.0 - m.nu23 - 2.0 * nu21 * m.nu12
    C1111 = (1.0 - m.nu23) * m.E1 / B
    C2222 = (1.0 - nu21 * m.nu12) * m.E2 / (A * B)
    C1122 = m.nu12 * m.E2 / B
    C2233 = (m.nu23 + nu21 * m.nu12) * m.E2 / (A * B)
    C2323 = (C2222 - C2233) / 2.0
    return TensorComponents(C1111, C2222, C1122, C2233, m.G12, C2323)


def voigt_matrix(m: TransverselyIsotropic) -> jax.Array:
    """The 6×6 Voigt stiffness of Eq. S1 in the material frame, order (11, 22, 33, 23, 13, 12)."""
    c = tensor_components(m)
    z = jnp.zeros_like(c.C1111)
    rows = [
        [c.C1111, c.C1122, c.C1122, z, z, z],
        [c.C1122, c.C2222, c.C2233, z, z, z],
        [c.C1122, c.C2233, c.C2222, z, z, z],
        [z, z, z, c.C2323, z, z],
        [z, z, z, z, c.C1212, z],
        [z, z, z, z, z, c.C1212],
    ]
    return jnp.stack([jnp.stack(r, axis=-1) for r in rows], axis=-2)


class RotationCoefficients(eqx.Module):
    """B1..B5 of Eq. S6 (MPa): the coefficients of the orientation-tensor form (Eq. S5)."""

    B1: jax.Array
    B2: jax.Array
    B3: jax.Array
    B4: jax.Array
    B5: jax.Array


def rotation_coefficients(m: TransverselyIsotropic) -> RotationCoefficients:
    """Eq. S6."""
    c = tensor_components(m)
    return RotationCoefficients(
        B1=c.C1111 + c.C2222 - 2.0 * c.C1122 - 4.0 * c.C1212,
        B2=c.C1122 - c.C2233,
        B3=c.C1212 + (c.C2233 - c.C2222) / 2.0,
        B4=c.C2233,
        B5=(c.C2222 - c.C2233) / 2.0,
    )


def _outer(x, y):
    """`x_ij y_kl` as `(..., 3, 3, 3, 3)` for `x`, `y` of shape `(..., 3, 3)` (either
    unbatched): a broadcast product, which traces in microseconds where `jnp.einsum` plans a
    contraction at every trace."""
    return x[..., :, :, None, None] * y[..., None, None, :, :]


def _cross(x, y):
    """`x_ik y_jl` as `(..., 3, 3, 3, 3)` (shapes as `_outer`)."""
    return x[..., :, None, :, None] * y[..., None, :, None, :]


def _affine_part(B: RotationCoefficients, a):
    """Terms of Eq. S5 linear in `a` (B2, B3) for `a` of shape (..., 3, 3)."""
    d = jnp.eye(3, dtype=a.dtype)
    t2 = _outer(a, d) + _outer(d, a)
    # a_ik δ_jl + a_il δ_jk + a_jk δ_il + a_jl δ_ik
    t3 = _cross(a, d) + _cross(a, d).swapaxes(-1, -2) + _cross(d, a).swapaxes(-1, -2) + _cross(d, a)
    return _bc(B.B2) * t2 + _bc(B.B3) * t3


def _bc(b):
    """Broadcast a coefficient (scalar or of the batch shape) against (..., 3, 3, 3, 3)."""
    b = jnp.asarray(b)
    return b.reshape(b.shape + (1, 1, 1, 1))


def isotropic_part(B: RotationCoefficients, dtype=float):
    """The `a`-independent terms of Eq. S5 (B4, B5), shape (3, 3, 3, 3)."""
    d = jnp.eye(3, dtype=dtype)
    t4 = _outer(d, d)
    t5 = _cross(d, d) + _cross(d, d).swapaxes(-1, -2)
    return _bc(B.B4) * t4 + _bc(B.B5) * t5


def stiffness_tensor(B: RotationCoefficients, a) -> jax.Array:
    """Eq. S5: the stiffness for orientation tensor(s) `a`.

    **Arguments:**
    - `B`: coefficients from `rotation_coefficients` (scalars, or arrays matching the batch).
    - `a`: orientation tensor(s), shape `(..., 3, 3)`, symmetric; `a = n⊗n` for a unit fibre `n`.

    **Returns:** `C`, shape `(..., 3, 3, 3, 3)` in MPa, in the frame in which `a` is expressed.
    """
    a = jnp.asarray(a)
    return (
        _bc(B.B1) * _outer(a, a)
        + _affine_part(B, a)
        + isotropic_part(B, a.dtype)
    )


def stiffness_tensor_jvp(B: RotationCoefficients, a, da) -> jax.Array:
    """Closed-form directional derivative `∂C/∂a : da` of Eq. S5 (used by the hand-written adjoint).

    C is affine in `a` except for `B1 a⊗a`, so
    `dC = B1 (da⊗a + a⊗da) + B2 (da⊗δ + δ⊗da) + B3 (da_ik δ_jl + …)`. Shapes as `stiffness_tensor`.
    """
    a, da = jnp.asarray(a), jnp.asarray(da)
    quad = _outer(da, a) + _outer(a, da)
    return _bc(B.B1) * quad + _affine_part(B, da)


def stiffness_tensor_jacobian(B: RotationCoefficients, a) -> jax.Array:
    """`∂C_ijkl/∂a_mn` in closed form, shape `(..., 3, 3, 3, 3, 3, 3)` (components of `a` independent)."""
    a = jnp.asarray(a)
    basis = jnp.eye(9, dtype=a.dtype).reshape(9, 3, 3)
    jac = jax.vmap(lambda e: stiffness_tensor_jvp(B, a, jnp.broadcast_to(e, a.shape)), out_axes=-1)(basis)
    return jac.reshape(jac.shape[:-1] + (3, 3))


def tensor_to_voigt(C) -> jax.Array:
    """(..., 3, 3, 3, 3) -> (..., 6, 6) in the order (11, 22, 33, 23, 13, 12)."""
    idx = np.array(VOIGT_PAIRS)
    return C[..., idx[:, 0][:, None], idx[:, 1][:, None], idx[:, 0][None, :], idx[:, 1][None, :]]


def voigt_to_tensor(V) -> jax.Array:
    """(..., 6, 6) -> (..., 3, 3, 3, 3), the inverse of `tensor_to_voigt` for minor-symmetric C."""
    I = _VOIGT_INDEX
    return V[..., I[:, :, None, None], I[None, None, :, :]]


def rotate_tensor(C, R) -> jax.Array:
    """`C'_ijkl = R_ip R_jq R_kr R_ls C_pqrs` for rotation(s) R of shape (..., 3, 3)."""
    return jnp.einsum("...ip,...jq,...kr,...ls,...pqrs->...ijkl", R, R, R, R, C)


def fibre_orientation_tensor(n) -> jax.Array:
    """`a = n⊗n / |n|²` for fibre vector(s) `n` of shape (..., 3); rank one, unit trace."""
    n = jnp.asarray(n)
    return jnp.einsum("...i,...j->...ij", n, n) / jnp.sum(n * n, axis=-1)[..., None, None]


def check_orientation_tensor(a, atol=1e-8, where="orientation tensor a"):
    """Raise `ValueError` unless `a` (..., 3, 3) is symmetric, positive semidefinite, and has
    trace ≤ 1 (the admissible set of Section 3 of the model; `a = n⊗n` has trace 1).

    Skipped when `a` is traced. Returns `a` unchanged so it can be used inline.
    """
    v = concrete(a)
    if v is None:
        return a
    if v.shape[-2:] != (3, 3):
        raise ValueError(f"{where} must have shape (..., 3, 3), got {v.shape}")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{where} has non-finite entries")
    flat = v.reshape(-1, 3, 3)
    asym = np.abs(flat - np.swapaxes(flat, -1, -2)).max(axis=(-1, -2))
    if np.any(asym > atol):
        i = int(np.argmax(asym))
        raise ValueError(f"{where} is not symmetric at index {i} (|a - aᵀ| = {asym[i]:.3g})")
    eig = np.linalg.eigvalsh(0.5 * (flat + np.swapaxes(flat, -1, -2)))
    if np.any(eig[:, 0] < -atol):
        i = int(np.argmin(eig[:, 0]))
        raise ValueError(
            f"{where} is not positive semidefinite at index {i} (smallest eigenvalue "
            f"{eig[i, 0]:.3g}); admissible tensors are a = n⊗n or convex mixtures of them"
        )
    tr = np.trace(flat, axis1=-2, axis2=-1)
    if np.any(tr > 1.0 + atol):
        i = int(np.argmax(tr))
        raise ValueError(f"{where} has trace {tr[i]:.6g} > 1 at index {i}; admissible: tr a ≤ 1")
    return a
