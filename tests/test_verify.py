"""Verification stage: Neo-Hookean shell law, volume control, analytic thin-wall inflation, bend angle.

References: validation.md "Inflation, Neo-Hookean, thin wall" (incompressible membrane curves);
small-strain limit of the plane-stress law (E/(1−ν²) from μ, K); the bend angle of rigid motions.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmorph import materials, mesh, sensitivity, shell, verify
from jaxmorph.materials._neohookean import from_mu_K, mu_K_to_E_nu

MU, KAPPA = 1.0, 1000.0  # nearly incompressible (ν = 0.4995) for the incompressible references
R, H = 10.0, 0.2  # R/H = 50


@pytest.fixture(scope="module")
def nh():
    return verify.NeoHookeanShell.of(from_mu_K(MU, KAPPA))


def _E(e11, e22, e12=0.0, e13=0.0, e23=0.0):
    return jnp.array([[e11, e12, e13], [e12, e22, e23], [e13, e23, 0.0]])


def test_plane_stress_solved(nh):
    """S33 = ∂U/∂E33 = 0 at the solved thickness stretch, for stiff and soft S7 presets too."""
    solve = jax.jit(lambda law, E: law.thickness_stretch_squared(E))
    pk2 = jax.jit(materials._neohookean.second_piola_kirchhoff)
    for law in (nh, verify.NeoHookeanShell.of(materials.STIFF), verify.NeoHookeanShell.of(materials.SOFT)):
        for E in (_E(0.3, 0.3), _E(1.5, -0.2, 0.3, 0.05, -0.02), _E(-0.1, 0.05)):
            c = solve(law, E)
            mat = materials.NeoHookean(law.C10, law.D1)
            Cg = jnp.eye(3) + 2.0 * E.at[2, 2].set(0.5 * (c - 1.0))
            k = jnp.sqrt(5.0 / 6.0)
            Cg = Cg.at[0, 2].multiply(k).at[2, 0].multiply(k).at[1, 2].multiply(k).at[2, 1].multiply(k)
            S = pk2(mat, 0.5 * (Cg - jnp.eye(3)))
            assert abs(float(S[2, 2])) < 1e-10 * max(1.0, float(jnp.max(jnp.abs(S))))


def test_incompressible_thickness(nh):
    """Nearly incompressible: C33 → 1/(λ1² λ2²) (to O(μ/K))."""
    l1, l2 = 1.4, 1.1
    c = nh.thickness_stretch_squared(_E(0.5 * (l1 ** 2 - 1), 0.5 * (l2 ** 2 - 1)))
    assert abs(float(c) * (l1 * l2) ** 2 - 1.0) < 5e-3


def test_small_strain_plane_stress_modulus():
    """Small strains: U = ½ E/(1−ν²) (ε11² + ε22² + 2ν ε11 ε22) + ½ G γ12² (isotropic plane stress)."""
    law = verify.NeoHookeanShell.of(materials.STIFF)
    Ey, nu = mu_K_to_E_nu(float(materials.STIFF.mu), float(materials.STIFF.K))
    G = Ey / (2 * (1 + nu))
    f = lambda v: law.energy_density(_E(v[0], v[1], 0.5 * v[2]), jnp.eye(3), jnp.eye(3) / 3)
    Hs = jax.jit(jax.hessian(f))(jnp.zeros(3))
    D = Ey / (1 - nu ** 2)
    ref = np.array([[D, nu * D, 0], [nu * D, D, 0], [0, 0, G]])
    np.testing.assert_allclose(np.asarray(Hs), ref, rtol=1e-8, atol=1e-10)


def test_condensed_tangent_matches_finite_differences(nh):
    """Hessian of the condensed energy (implicit dE33/dE) vs central differences of its gradient."""
    e0 = jnp.array([0.4, 0.1, 0.15, 0.02, -0.03])
    f = lambda v: nh.energy_density(_E(v[0], v[1], v[2], v[3], v[4]), jnp.eye(3), jnp.eye(3) / 3)
    Hs = np.asarray(jax.jit(jax.hessian(f))(e0))
    g = jax.jit(jax.grad(f))
    h = 1e-6
    fd = np.stack([(np.asarray(g(e0.at[i].add(h))) - np.asarray(g(e0.at[i].add(-h)))) / (2 * h)
                   for i in range(5)])
    np.testing.assert_allclose(Hs, fd, rtol=1e-6, atol=1e-8 * np.abs(Hs).max())


def test_bad_input():
    with pytest.raises(ValueError, match="phase"):
        verify.two_phase(np.array([0, 2, 1]))
    with pytest.raises(ValueError, match="C10"):
        verify.NeoHookeanShell(jnp.asarray(-1.0), jnp.asarray(1.0))
    m = mesh.closed_tube(20.0, 5.0, n_circ=8)
    model = shell.ShellModel.build(m, [shell.clamped("clamped")], closed=False)
    with pytest.raises(ValueError, match="closed"):
        verify.inflate_volume(model, model.init_params(verify.NeoHookeanShell.of(materials.SOFT), 0.5), [1.1])


# ------------------------------------------------------------------------------------------
# Thin Neo-Hookean sphere (balloon), octant with symmetry planes, R/H = 50.


@pytest.fixture(scope="module")
def sphere(nh):
    m = verify.sphere_octant(R, n_circ=9)
    model = verify.octant_model(m)
    return m, model, model.init_params(nh, thickness=H)


def _sphere_stretch(x):
    return float(jnp.mean(jnp.linalg.norm(x, axis=1))) / R


def test_sphere_volume_control_through_limit_point(sphere):
    """P̂ = 2(λ⁻¹ − λ⁻⁷) along a volume-controlled path from λ = 1.1 past the maximum to λ = 2;
    the path's pressure maximum is the balloon's limit point P̂ = 1.23946 at λ = 1.383.
    Measured error (this mesh, 74 triangles): ≤ 0.084 %, maximum 1.24024 at λ = 1.389; stated tolerance 0.5 % (O(H/R) = 2 %)."""
    m, model, params = sphere
    lam_t = np.array([1.1, 1.2, 1.3, 1.34, 1.37, 1.39, 1.42, 1.5, 1.75, 2.0])
    path = verify.inflate_volume(model, params, lam_t ** 3)
    lam = np.array([_sphere_stretch(s.x) for s in path.states])
    P = np.array(path.pressures) * R / (MU * H)
    np.testing.assert_allclose(P, verify.membrane_sphere(lam), rtol=5e-3)
    k = int(np.argmax(P))
    assert 0 < k < len(P) - 1  # passed the maximum: pressure falls afterwards
    assert np.all(np.diff(P[k:]) < 0)
    assert abs(P[k] / 1.23946 - 1) < 5e-3
    assert abs(lam[k] - 7 ** (1 / 6)) < 0.03


def test_sphere_arc_length_through_limit_point(sphere):
    """Arc length (`inflate_arclength`) from the volume-controlled λ = 1.1 state, in the
    direction it came from, passes the balloon's limit point on the same curve: every state
    within 0.5 % of P̂ = 2(λ⁻¹ − λ⁻⁷) (the volume-control test's tolerance), the pressure rising
    then falling, and each state one step further along the normal-plane constraint
    `n·Δ = Δs`."""
    m, model, params = sphere
    start = verify.inflate_volume(model, params, np.array([1.05, 1.1]) ** 3)
    dx = np.asarray(start.states[1].x - start.states[0].x)
    direction = np.concatenate([dx, np.zeros((len(dx), 2))], 1).reshape(-1)
    step = 0.4 * float(np.linalg.norm(dx))  # equal steps, λ + 0.02 each near the start
    path = verify.inflate_arclength(model, params, start.states[1], start.pressures[1],
                                    direction, step, max_steps=60, max_increment=1.0,
                                    until=lambda st: _sphere_stretch(st.x) >= 1.6)
    lam = np.array([_sphere_stretch(s.x) for s in path.states])
    P = np.array(path.pressures) * R / (MU * H)
    assert lam[-1] >= 1.6 and np.all(np.diff(lam) > 0)
    np.testing.assert_allclose(P, verify.membrane_sphere(lam), rtol=5e-3)
    k = int(np.argmax(P))
    assert 0 < k < len(P) - 1 and abs(P[k] / 1.23946 - 1) < 5e-3
    # equal steps: each converged state one `step` further along the constraint n·Δ = Δs
    np.testing.assert_allclose(np.diff([0.0] + path.arc_lengths), step, rtol=1e-8)
    with pytest.raises(ValueError, match="positive arc length"):
        verify.inflate_arclength(model, params, start.states[1], start.pressures[1], direction, 0.0)
    with pytest.raises(ValueError, match="non-zero"):
        verify.inflate_arclength(model, params, start.states[1], start.pressures[1],
                                 0.0 * direction, step)


def test_volume_path_handed_to_arc_length_stops_past_the_peak(sphere):
    """The verify pipeline's hand-over (`_follow_arclength`): from two volume-controlled states
    the path goes on by arc length and stops once the followed measure has fallen
    `BEND_DROP_DEG` below its largest value. Measured here by a stand-in for the bend angle
    that peaks where the balloon's pressure does, `30 P̂(λ)` (λ from the state): the path
    passes the limit point (λ = 7^(1/6) = 1.383) and ends within one step of the drop."""
    from jaxmorph.verify._pipeline import BEND_DROP_DEG, _follow_arclength

    m, model, params = sphere
    start = verify.inflate_volume(model, params, np.array([1.2, 1.25]) ** 3)
    states, ps = list(start.states), list(start.pressures)
    measure = lambda st: 30.0 * float(verify.membrane_sphere(_sphere_stretch(st.x)))  # noqa: E731
    lines = []
    _follow_arclength(model, params, states, ps, measure, None, 1.0, 10.0, lines.append)
    values = [measure(st) for st in states]
    k = int(np.argmax(values))
    assert len(states) > 4 and 2 < k < len(states) - 1  # went on, past the peak
    assert abs(_sphere_stretch(states[k].x) - 7 ** (1 / 6)) < 0.03
    assert values[-1] < values[k] - BEND_DROP_DEG <= values[-2]  # stopped at the first drop
    assert all(line.startswith("arc length") for line in lines)
    np.testing.assert_allclose(np.array(ps) * R / (MU * H),
                               verify.membrane_sphere([_sphere_stretch(st.x) for st in states]),
                               rtol=5e-3)


def test_volume_equilibrium_through_the_limit_point_and_its_pressure_gradient(sphere):
    """`sensitivity.volume_equilibrium` (jitted bordered Newton, implicit VJP): at λ = 1.2 the
    host driver's state and pressure (`inflate_volume`, other increments) to round-off; at
    λ = 1.5, past the balloon's limit point (λ = 1.383), the membrane curve P̂ = 2(λ⁻¹ − λ⁻⁷)
    within the volume-control test's 0.5 %. At a fixed volume the uniform sphere's shape does
    not depend on the material and scaling μ and K by s scales the pressure by s: dp/ds = p,
    which the bordered adjoint's pressure row must give."""
    import equinox as eqx

    m, model, params = sphere
    state, p = sensitivity.volume_equilibrium(params, model, 1.2 ** 3)
    host = verify.inflate_volume(model, params, [1.2 ** 3])
    assert abs(float(p) / host.pressures[-1] - 1) < 1e-9
    assert float(jnp.max(jnp.abs(state.x - host.states[-1].x))) < 1e-8 * R
    _, p15 = sensitivity.volume_equilibrium(params, model, 1.5 ** 3)
    assert abs(float(p15) * R / (MU * H) / verify.membrane_sphere(1.5) - 1) < 5e-3
    _, p139 = sensitivity.volume_equilibrium(params, model, 1.39 ** 3)  # at the maximum
    assert float(p15) < float(p139)  # past it: the pressure falls (same compiled solve)

    def pressure(s):
        law = verify.NeoHookeanShell(params.material.C10 * s, params.material.D1 / s)
        q = eqx.tree_at(lambda q: q.material, params, law)
        return sensitivity.volume_equilibrium(q, model, 1.5 ** 3)[1]

    dp = jax.grad(pressure)(jnp.asarray(1.0))
    assert abs(float(dp) / float(p15) - 1) < 1e-9
    with pytest.raises(ValueError, match="closed=True"):
        open_model = shell.ShellModel.build(m, [], closed=False)
        sensitivity.volume_equilibrium(open_model.init_params(params.material, H), open_model, 1.1)


def test_sphere_pressure_control(sphere):
    """Pressure control to P̂(1.1) = 0.791866 reaches λ = 1.1 (0.5 %)."""
    m, model, params = sphere
    p = 0.791866 * MU * H / R
    res = shell.solve(model, params.__class__(**{**params.__dict__, "pressure": jnp.asarray(p)}),
                      n_steps=3)
    assert abs(_sphere_stretch(res.state.x) / 1.1 - 1) < 5e-3


# ------------------------------------------------------------------------------------------
# Closed-end tube, axially free (hemispherical domes), octant, R/H = 50.


def test_closed_end_tube_mid_section():
    """Mid-length section of a closed tube (half-length 3R, domed ends) under volume control:
    hoop stretch λ ≈ 1.2 with P̂ = 1/λ_z − 1/(λ⁴λ_z³) and λ_z from σ_θ = 2σ_z (validation.md:
    P̂(1.2) = 0.527772, λ_z(1.2) = 1.024950). Measured: P̂ +0.50/+0.51/+0.90 %, λ_z +0.04/+0.10/+0.28 % at λ = 1.11/1.23/1.36; tolerance 1.5 %
    (O(H/R) = 2 %). Near the limit point (λ = 1.577) the stiffer domes make the finite tube
    non-uniform (a bulge at mid-length), so the far-field curve is checked below it only."""
    m = verify.tube_octant(R, 3 * R, n_circ=9, n_axial=16)
    model = verify.octant_model(m)
    params = model.init_params(verify.NeoHookeanShell.of(from_mu_K(MU, KAPPA)), thickness=H)
    lams = np.array([1.1, 1.2, 1.3])
    path = verify.inflate_volume(model, params, lams ** 2 * verify.closed_tube_axial_stretch(lams))
    X = np.asarray(m.points)
    mid = np.asarray(m.node_sets["mid_ring"])
    nxt = np.flatnonzero((np.abs(X[:, 2] - X[:, 2][X[:, 2] > 1e-9].min()) < 1e-9)
                         & (np.abs(np.hypot(X[:, 0], X[:, 1]) - R) < 1e-9))
    for s, p in zip(path.states, path.pressures):
        x = np.asarray(s.x)
        lam = np.hypot(x[mid, 0], x[mid, 1]).mean() / R
        lz = x[nxt, 2].mean() / X[nxt, 2].mean()
        assert abs(p * R / (MU * H) / verify.membrane_tube(lam) - 1) < 1.5e-2
        assert abs(lz / verify.closed_tube_axial_stretch(lam) - 1) < 1.5e-2


# ------------------------------------------------------------------------------------------
# Bend angle (S8)


def _rotate_x(points, deg, pivot_z=0.0):
    t = np.radians(deg)
    Rm = np.array([[1, 0, 0], [0, np.cos(t), -np.sin(t)], [0, np.sin(t), np.cos(t)]])
    p = np.asarray(points) - [0, 0, pivot_z]
    return p @ Rm.T + [0, 0, pivot_z]


@pytest.mark.parametrize("deg", [0.0, 30.0, 120.0, 175.0])
def test_bend_angle_of_rigid_tip_rotation(deg):
    m = mesh.closed_tube(40.0, 5.0, n_circ=12)
    X = np.asarray(m.points)
    x = X.copy()
    tip = X[:, 2] > 30.0 - 1e-9
    x[tip] = _rotate_x(X[tip], deg, pivot_z=30.0) + [0.0, 0.0, 0.0]
    a = verify.bend_angle(jnp.asarray(x), jnp.asarray(X), m.node_sets["tip_ring"])
    assert abs(float(a) - deg) < 1e-9
    # Relative to the base: a rigid rotation of the whole tube does not bend it.
    xr = _rotate_x(x, 40.0)
    b = verify.bend_angle(jnp.asarray(xr), jnp.asarray(X), m.node_sets["tip_ring"],
                          m.node_sets["base_ring"])
    assert abs(float(b) - deg) < 1e-9


def test_uniform_tube_does_not_bend():
    """A uniform (1×) clamped closed tube inflates without bending: bend angle < 1e-6°
    (round-off; the two-phase designs bend by tens of degrees at the same pressure)."""
    m = mesh.closed_tube(30.0, 5.0, n_circ=12)
    model = shell.ShellModel.build(m, [shell.clamped("clamped")])
    law = verify.two_phase(np.ones(m.n_elements, int), materials.STIFF, materials.STIFF)
    params = model.init_params(law, thickness=0.5, pressure=0.06)  # P R/(μH) = 0.47
    res = shell.solve(model, params, n_steps=3)
    ang = float(verify.bend_angle(res.state.x, params.X, m.node_sets["tip_ring"]))
    r = np.hypot(*np.asarray(res.state.x)[:, :2].T)
    assert r.max() > 1.1 * 5.0  # it did inflate (hoop stretch > 1.1 at mid-length)
    assert ang < 1e-6


def test_default_pressure_follows_the_geometry():
    # μ_soft t / R with R = 2V/A: a closed cylinder gives R L / (L + R) (the caps' share),
    # a torus its minor radius; halving the radius doubles the pressure, the wall scales it
    from jaxmorph import materials

    soft = materials.SOFT
    mu = 2e3 * float(soft.C10)  # kPa
    for L, R in ((100.0, 10.0), (80.0, 5.0)):
        m = mesh.closed_tube(L, R, n_circ=96)
        p = verify.default_pressure_kpa(m, 1.0, soft)
        assert p == pytest.approx(mu * (L + R) / (R * L), rel=2e-3)
        assert verify.default_pressure_kpa(m, 0.5, soft) == pytest.approx(p / 2)
    ring = mesh.ring_tube(40.0, 8.0, 192, 96)  # polygon error ≈ (π/n)² / 2 per direction
    assert verify.default_pressure_kpa(ring, 1.0, soft) == pytest.approx(mu / 8.0, rel=2e-3)
    # the S7 tube: below its measured pressure maximum (≈ 2.5 kPa)
    assert verify.default_pressure_kpa(mesh.closed_tube(100.0, 10.0, n_circ=32), 1.0, soft) < 2.5
    flat = mesh.flat_sheet(10.0, 10.0, 4, 4)
    with pytest.raises(ValueError, match="closed surface"):
        verify.default_pressure_kpa(flat, 1.0, soft)
