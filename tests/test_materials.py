"""Transversely isotropic and Neo-Hookean materials against closed forms and independent checks."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from jaxmorph import materials as mat


def _rotation(q):
    q = np.asarray(q, float)
    q = q / np.linalg.norm(q)
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


quaternions = st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(
    lambda q: np.linalg.norm(q) > 0.1)
E1 = np.diag([1.0, 0.0, 0.0])


def test_seed_rule_of_mixtures(composite):
    assert float(composite.E1) == pytest.approx(61.35, abs=5e-3)
    assert float(composite.E2) == pytest.approx(1.3920, abs=5e-5)


def test_fibre_along_e1_reproduces_voigt_matrix_exactly(composite):
    B = mat.rotation_coefficients(composite)
    V = mat.tensor_to_voigt(mat.stiffness_tensor(B, jnp.asarray(E1)))
    ref = mat.voigt_matrix(composite)
    np.testing.assert_allclose(V, ref, rtol=1e-14, atol=1e-12)
    c = mat.tensor_components(composite)
    # The structure of S1: C1133 = C1122, C3333 = C2222, C1313 = C1212, C2323 = (C2222-C2233)/2.
    assert V[0, 2] == pytest.approx(float(c.C1122), rel=1e-14)
    assert V[2, 2] == pytest.approx(float(c.C2222), rel=1e-14)
    assert V[4, 4] == pytest.approx(float(c.C1212), rel=1e-14)
    assert V[3, 3] == pytest.approx(float((c.C2222 - c.C2233) / 2), rel=1e-14)


def test_isotropic_special_case_is_lame():
    E, nu = 200.0, 0.3
    V = mat.voigt_matrix(mat.isotropic(E, nu))
    lam, mu = E * nu / ((1 + nu) * (1 - 2 * nu)), E / (2 * (1 + nu))
    ref = np.zeros((6, 6))
    ref[:3, :3] = lam
    ref[np.arange(3), np.arange(3)] += 2 * mu
    ref[np.arange(3, 6), np.arange(3, 6)] = mu
    np.testing.assert_allclose(V, ref, rtol=1e-12)


@settings(max_examples=25, deadline=None)
@given(quaternions)
def test_rotating_a_equals_rotating_the_tensor(composite, q):
    R = _rotation(q)
    B = mat.rotation_coefficients(composite)
    C_of_rotated_a = mat.stiffness_tensor(B, jnp.asarray(R @ E1 @ R.T))
    rotated_C = mat.rotate_tensor(mat.stiffness_tensor(B, jnp.asarray(E1)), jnp.asarray(R))
    np.testing.assert_allclose(C_of_rotated_a, rotated_C, rtol=0, atol=1e-11)


@settings(max_examples=25, deadline=None)
@given(quaternions)
def test_symmetries_and_positive_definiteness(composite, q):
    R = _rotation(q)
    C = np.asarray(mat.stiffness_tensor(mat.rotation_coefficients(composite), R @ E1 @ R.T))
    np.testing.assert_allclose(C, C.transpose(1, 0, 2, 3), atol=1e-12)  # minor
    np.testing.assert_allclose(C, C.transpose(0, 1, 3, 2), atol=1e-12)  # minor
    np.testing.assert_allclose(C, C.transpose(2, 3, 0, 1), atol=1e-12)  # major
    V = np.asarray(mat.tensor_to_voigt(C))
    assert np.linalg.eigvalsh(V).min() > 0


def test_batched_stiffness_matches_one_by_one(composite):
    rng = np.random.default_rng(0)
    n = rng.normal(size=(7, 3))
    a = mat.fibre_orientation_tensor(n)
    B = mat.rotation_coefficients(composite)
    batched = mat.stiffness_tensor(B, a)
    assert batched.shape == (7, 3, 3, 3, 3)
    for k in range(7):
        np.testing.assert_allclose(batched[k], mat.stiffness_tensor(B, a[k]), atol=1e-12)


def test_closed_form_dC_da_matches_autodiff(composite):
    B = mat.rotation_coefficients(composite)
    a = mat.fibre_orientation_tensor(jnp.array([0.3, -0.5, 0.8]))
    auto = jax.jacfwd(lambda x: mat.stiffness_tensor(B, x))(a)
    closed = mat.stiffness_tensor_jacobian(B, a)
    np.testing.assert_allclose(closed, auto, rtol=1e-13, atol=1e-11)
    da = jnp.asarray(np.random.default_rng(1).normal(size=(4, 3, 3)))
    jvp = jax.vmap(lambda d: jax.jvp(lambda x: mat.stiffness_tensor(B, x), (a,), (d,))[1])(da)
    np.testing.assert_allclose(mat.stiffness_tensor_jvp(B, jnp.broadcast_to(a, da.shape), da),
                               jvp, atol=1e-11)


def _independent_plane_stress(C_local):
    """σ33 = 0 by inverting the 6×6 compliance without its 33 row and column."""
    V = np.asarray(mat.tensor_to_voigt(C_local))  # order 11 22 33 23 13 12
    S = np.linalg.inv(V)
    keep = [0, 1, 5, 4, 3]  # -> shell order 11 22 12 13 23
    return np.linalg.inv(S[np.ix_(keep, keep)])


@pytest.mark.parametrize("fibre", [(1.0, 0.0, 0.0), (0.6, 0.8, 0.0), (0.3, -0.5, 0.8)])
def test_plane_stress_matches_independent_elimination(composite, fibre):
    B = mat.rotation_coefficients(composite)
    C = mat.stiffness_tensor(B, mat.fibre_orientation_tensor(jnp.asarray(fibre)))
    R = _rotation([0.9, 0.2, -0.3, 0.4])  # an arbitrary lamina frame (rows = local axes)
    got = mat.plane_stress_in_frame(C, jnp.asarray(R))
    ref = _independent_plane_stress(mat.to_local_frame(C, jnp.asarray(R)))
    np.testing.assert_allclose(got, ref, rtol=1e-10, atol=1e-10)


def test_plane_stress_isotropic_closed_form():
    E, nu = 10.0, 0.3
    C = mat.stiffness_tensor(mat.rotation_coefficients(mat.isotropic(E, nu)), jnp.asarray(E1))
    D = np.asarray(mat.plane_stress(C))
    f = E / (1 - nu**2)
    np.testing.assert_allclose(D[:3, :3], f * np.array([[1, nu, 0], [nu, 1, 0], [0, 0, (1 - nu) / 2]]),
                               rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.diag(D)[3:], E / (2 * (1 + nu)), rtol=1e-12)


@pytest.mark.parametrize("kwargs, match", [
    (dict(Ef=-1.0), "Ef"), (dict(Em=0.0), "Em"), (dict(Vf=1.5), "Vf"), (dict(Vf=-0.1), "Vf"),
])
def test_rule_of_mixtures_rejects_bad_input(kwargs, match):
    with pytest.raises(ValueError, match=match):
        mat.rule_of_mixtures(**kwargs)


def test_indefinite_poisson_ratios_rejected():
    with pytest.raises(ValueError, match="indefinite"):
        mat.from_engineering(10.0, 1.0, 0.3, nu23=1.0)
    with pytest.raises(ValueError, match="indefinite"):
        mat.from_engineering(1.0, 10.0, 0.49)  # 2 nu12² E2/E1 > 1 - nu23
    with pytest.raises(ValueError, match="E2"):
        mat.from_engineering(10.0, -1.0, 0.3)


@pytest.mark.parametrize("a, match", [
    (np.array([[1.0, 0.2, 0], [0, 0, 0], [0, 0, 0]]), "not symmetric"),
    (np.diag([1.0, -0.2, 0.0]), "positive semidefinite"),
    (np.diag([1.0, 0.5, 0.0]), "trace"),
])
def test_orientation_tensor_admissibility(a, match):
    with pytest.raises(ValueError, match=match):
        mat.check_orientation_tensor(a)


def test_orientation_tensor_check_accepts_rank_one_and_skips_tracers():
    a = mat.fibre_orientation_tensor(jnp.array([[1.0, 2.0, 3.0], [0.0, 1.0, 0.0]]))
    assert mat.check_orientation_tensor(a) is a
    jax.jit(mat.check_orientation_tensor)(a)  # traced: no check, no error


# ---------------------------------------------------------------- Neo-Hookean


def test_neo_hookean_zero_energy_and_stress_at_identity():
    E0 = jnp.zeros((3, 3))
    for m in (mat.STIFF, mat.SOFT):
        assert float(mat.neo_hookean_energy_green(m, E0)) == pytest.approx(0.0, abs=1e-15)
        np.testing.assert_allclose(mat.second_piola_kirchhoff(m, E0), 0.0, atol=1e-14)


def test_neo_hookean_small_strain_tangent_is_linear_elasticity():
    m = mat.STIFF
    tangent = jax.hessian(lambda e: mat.neo_hookean_energy_green(m, e))(jnp.zeros((3, 3)))
    # Symmetrise over the 9 independent components to the minor-symmetric tensor.
    sym = 0.25 * (tangent + tangent.transpose(1, 0, 2, 3) + tangent.transpose(0, 1, 3, 2)
                  + tangent.transpose(1, 0, 3, 2))
    mu, K = float(m.mu), float(m.K)
    lam = K - 2 * mu / 3
    d = np.eye(3)
    ref = lam * np.einsum("ij,kl->ijkl", d, d) + mu * (
        np.einsum("ik,jl->ijkl", d, d) + np.einsum("il,jk->ijkl", d, d))
    np.testing.assert_allclose(sym, ref, rtol=1e-10, atol=1e-12)


def test_neo_hookean_uniaxial_against_closed_form():
    # Stretch λ along 1 with lateral stretch s: energy from the definition with Ī1 = J^(-2/3) I1.
    m = mat.SOFT
    lam, s = 1.3, 0.9
    C = jnp.diag(jnp.array([lam**2, s**2, s**2]))
    J = lam * s * s
    ref = float(m.C10) * ((lam**2 + 2 * s**2) * J ** (-2 / 3) - 3) + (J - 1) ** 2 / float(m.D1)
    assert float(mat.neo_hookean_energy(m, C)) == pytest.approx(ref, rel=1e-13)


def test_presets_give_documented_moduli():
    assert float(mat.STIFF.mu) == pytest.approx(1.286, rel=1e-12)
    assert float(mat.STIFF.K) == pytest.approx(2 / 0.15544, rel=1e-12)
    assert float(mat.SOFT.mu) == pytest.approx(0.02134, rel=1e-12)
    assert float(mat.SOFT.K) == pytest.approx(2 / 9.375, rel=1e-12)
    for m in (mat.STIFF, mat.SOFT):  # both nu ≈ 0.45 (model.md §5)
        assert float(m.nu) == pytest.approx(0.45, abs=0.005)
    assert float(mat.STIFF.mu / mat.SOFT.mu) == pytest.approx(60.26, abs=0.01)


def test_conversions_round_trip():
    m = mat.from_E_nu(3.0, 0.45)
    E, nu = mat.mu_K_to_E_nu(m.mu, m.K)
    assert float(E) == pytest.approx(3.0, rel=1e-13)
    assert float(nu) == pytest.approx(0.45, rel=1e-13)
    m2 = mat.from_mu_K(m.mu, m.K)
    assert float(m2.C10) == pytest.approx(float(m.C10), rel=1e-14)
    assert float(m2.D1) == pytest.approx(float(m.D1), rel=1e-14)
    with pytest.raises(ValueError, match="-1 < nu < 0.5"):
        mat.from_E_nu(1.0, 0.5)
    with pytest.raises(ValueError, match="C10"):
        mat.NeoHookean(-1.0, 1.0)


def test_plane_stress_derivative_closed_form_matches_autodiff(composite):
    B = mat.rotation_coefficients(composite)
    R = jnp.asarray(_rotation([0.3, -0.4, 0.8, 0.2]))
    a = mat.fibre_orientation_tensor(jnp.array([0.2, 0.7, -0.4]))
    da = jnp.asarray(np.random.default_rng(5).normal(size=(3, 3)))
    f = lambda x: mat.plane_stress(mat.to_local_frame(mat.stiffness_tensor(B, x), R))
    _, auto = jax.jvp(f, (a,), (da,))
    Cl = mat.to_local_frame(mat.stiffness_tensor(B, a), R)
    dCl = mat.to_local_frame(mat.stiffness_tensor_jvp(B, a, da), R)
    np.testing.assert_allclose(mat.plane_stress_jvp(Cl, dCl), auto, rtol=1e-12, atol=1e-10)


def test_laminate_constants_are_the_prints_parallel_and_series_moduli():
    """The print of two Neo-Hookeans as a composite: `Ef`, `Em` the phases' small-strain E
    (closed form from μ = 2 C10, K = 2/D1), so `rule_of_mixtures` gives the laminate's
    parallel (area mean) and series (harmonic mean) moduli; bad fractions refused."""
    c = mat.laminate_constants(mat.STIFF, mat.SOFT, 0.3)
    for key, m in (("Ef", mat.STIFF), ("Em", mat.SOFT)):
        mu, K = 2 * float(m.C10), 2 / float(m.D1)
        assert c[key] == pytest.approx(9 * K * mu / (3 * K + mu), rel=1e-14)
    assert c["Vf"] == 0.3 and c["nu"] == pytest.approx(0.4516, abs=1e-4)
    t = mat.rule_of_mixtures(**c)
    assert float(t.E1) == pytest.approx(0.3 * c["Ef"] + 0.7 * c["Em"], rel=1e-14)
    assert float(t.E2) == pytest.approx(1 / (0.3 / c["Ef"] + 0.7 / c["Em"]), rel=1e-14)
    s7 = mat.laminate_constants()
    assert (s7["Ef"], s7["Em"]) == pytest.approx((3.7336, 0.061954), rel=1e-4)
    for bad in (0.0, 1.0, -0.2):
        with pytest.raises(ValueError, match="fraction must be in"):
            mat.laminate_constants(fraction=bad)
