"""MITC3 shell: rotations, tangent vs finite differences, rigid-body modes, patch test, inputs."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmorph import materials, mesh, shell
from jaxmorph.shell import _newton


# ---------------------------------------------------------------------------------- rotations

def _expm_skew(theta):
    W = jnp.array([[0.0, -theta[2], theta[1]], [theta[2], 0.0, -theta[0]], [-theta[1], theta[0], 0.0]])
    return jax.scipy.linalg.expm(W)


@pytest.mark.parametrize("scale", [0.0, 1e-3, 0.7, np.pi, 2 * np.pi])
def test_rotation_matrix_is_the_exponential_map(scale):
    th = scale * jnp.array([0.48, -0.6, 0.64])
    R = shell.rotation_matrix(th)
    np.testing.assert_allclose(R, _expm_skew(th), atol=1e-13)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-14)


def test_director_map_smooth_at_zero():
    """Gradient and Hessian of the director map at θ = 0 equal those of the exact exponential
    (the Newton tangent is always evaluated there)."""
    triad = mesh.frames_from_normals(jnp.array([0.3, -0.2, 0.93]), jnp.array([1.0, 0.0, 0.0]))

    def ours(ab):
        return shell.rotate_director(triad, ab[0], ab[1])

    def exact(ab):
        return _expm_skew(ab[0] * triad[0] + ab[1] * triad[1]) @ triad[2]

    ours3 = jax.jit(lambda ab: (ours(ab), jax.jacfwd(ours)(ab), jax.hessian(ours)(ab)))
    exact3 = jax.jit(lambda ab: (exact(ab), jax.jacfwd(exact)(ab), jax.hessian(exact)(ab)))
    for ab in [jnp.zeros(2), jnp.array([3e-3, -2e-3]), jnp.array([0.9, 1.3])]:
        (v, j, h), (ve, je, he) = ours3(ab), exact3(ab)
        np.testing.assert_allclose(v, ve, atol=1e-14)
        np.testing.assert_allclose(j, je, atol=1e-12)
        np.testing.assert_allclose(h, he, atol=1e-10)


def test_triad_update_full_turn():
    """Rotating a triad in 16 increments about a tangent axis by 2π returns it exactly."""
    tri = mesh.frames_from_normals(jnp.array([[0.0, 0.0, 1.0]]), jnp.array([1.0, 0.0, 0.0]))
    t = tri
    for _ in range(16):
        t = shell.rotate_triad(t, jnp.array([0.0]), jnp.array([2 * np.pi / 16]))
    np.testing.assert_allclose(t, tri, atol=1e-13)
    half = tri
    for _ in range(8):
        half = shell.rotate_triad(half, jnp.array([0.0]), jnp.array([np.pi / 8]))
    np.testing.assert_allclose(half[0, 2], [0.0, 0.0, -1.0], atol=1e-13)


# ------------------------------------------------------------------------- shared small problem

@pytest.fixture(scope="module")
def panel():
    """A free, doubly curved-ish panel (cylindrical, 3 × 3) with a composite material and a
    non-uniform fibre field (rank-one, tangent)."""
    m = mesh.cylindrical_panel(radius=5.0, length=4.0, theta_range=(0.0, 1.2), n_circ=4, n_axial=3)
    model = shell.ShellModel.build(m, [])
    X = np.asarray(m.points)
    th = np.arctan2(X[:, 1], X[:, 0])
    ang = 0.3 + 0.8 * X[:, 2] / 4.0
    n = np.cos(ang)[:, None] * np.array([0.0, 0.0, 1.0]) + np.sin(ang)[:, None] * np.stack(
        [-np.sin(th), np.cos(th), 0 * th], 1)
    a = materials.fibre_orientation_tensor(jnp.asarray(n))
    params = model.init_params(shell.StVenantKirchhoff(materials.rule_of_mixtures()), 0.3, a=a,
                               pressure=1e-3, forces=1e-4 * np.ones((m.n_nodes, 3)),
                               moments=2e-4 * np.ones((m.n_nodes, 3)))
    return m, model, params


_constrained = eqx.filter_jit(lambda problem, state, lam, delta: problem.constrained(state, lam, delta))


def _tangent(model, state, params, lam, delta):
    """Residual and dense tangent through the production Newton kernel (one compile per shape;
    with no constraints its Dirichlet step is the identity)."""
    from jaxmorph import linalg

    problem = shell.ShellProblem.of(model, params, linalg.DenseLU(model.pattern))
    _, Kv, _ = _constrained(problem, state, jnp.asarray(lam), delta)
    R, _ = _newton._free_residual(model, state, params, jnp.asarray(lam), delta)
    return np.asarray(R), np.asarray(linalg.to_dense(model.pattern, Kv))


def test_tangent_matches_finite_differences(panel):
    """K·v equals the central difference of the residual at a large, random increment (finite
    rotations, nodal moments and the open-surface follower pressure included)."""
    m, model, params = panel
    state = model.initial_state(params)
    rng = np.random.default_rng(0)
    delta = jnp.asarray(rng.normal(size=model.n_dofs) * np.tile([0.2, 0.2, 0.2, 0.4, 0.4], m.n_nodes))
    R, K = _tangent(model, state, params, 1.0, delta)
    res = lambda d: np.asarray(_newton._free_residual(model, state, params, jnp.asarray(1.0), d)[0])
    for k in range(3):
        v = jnp.asarray(rng.normal(size=model.n_dofs))
        h = 1e-6
        fd = (res(delta + h * v) - res(delta - h * v)) / (2 * h)
        np.testing.assert_allclose(K @ np.asarray(v), fd, rtol=1e-6, atol=1e-6 * np.abs(fd).max())
    # the open-surface follower pressure and the moments make K non-symmetric
    assert np.abs(K - K.T).max() > 1e-6 * np.abs(K).max()


def test_residual_is_gradient_of_energy_without_follower_load(panel):
    m, model, params0 = panel
    params = eqx_replace(params0, pressure=jnp.asarray(0.0), moments=jnp.zeros_like(params0.moments))
    state = model.initial_state(params)
    rng = np.random.default_rng(1)
    delta = jnp.asarray(rng.normal(size=model.n_dofs) * 0.1)
    lam = jnp.asarray(0.7)
    g = jax.jit(jax.grad(lambda d: shell.total_energy(model, state, params, lam, d)))(delta)
    R, K = _tangent(model, state, params, lam, delta)
    np.testing.assert_allclose(g, R, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(K, K.T, atol=1e-9 * np.abs(K).max())


def eqx_replace(params, **kw):
    import equinox as eqx

    return eqx.tree_at(lambda p: [getattr(p, k) for k in kw], params, list(kw.values()))


def test_rigid_body_modes(panel):
    """The tangent of the free, unloaded panel has exactly six zero eigenvalues (three
    translations, three rotations; no spurious mode), and a finite rigid rotation of the
    reference state stores no energy and leaves the residual zero."""
    m, model, params0 = panel
    params = eqx_replace(params0, pressure=jnp.asarray(0.0), forces=jnp.zeros_like(params0.forces),
                         moments=jnp.zeros_like(params0.moments))
    state = model.initial_state(params)
    zero = jnp.zeros(model.n_dofs)
    _, K = _tangent(model, state, params, 1.0, zero)
    ev = np.linalg.eigvalsh(K)
    small = np.abs(ev) < 1e-8 * np.abs(ev).max()
    assert small.sum() == 6, ev[:8]
    assert ev[6] > 1e-6 * ev.max()
    # A finite rigid motion: rotate positions and triads by 1.1 rad about an oblique axis.
    Q = shell.rotation_matrix(1.1 * jnp.array([0.36, 0.48, 0.8]))
    rot = shell.ShellState(x=state.x @ Q.T + jnp.array([1.0, -2.0, 0.5]),
                           triads=jnp.einsum("ij,nkj->nki", Q, state.triads))
    assert abs(float(jax.jit(shell.strain_energy)(model, rot, params))) < 1e-20
    R, _ = _tangent(model, rot, params, 1.0, zero)
    assert np.abs(R).max() < 1e-10


def test_membrane_patch_test(membrane_patch):
    """A distorted flat patch whose boundary is moved by a homogeneous deformation (5 % stretch
    and shear, displacement control) reproduces it exactly at the interior nodes, with
    constant strain."""
    m, X, interior, F, bcs = membrane_patch
    model = shell.ShellModel.build(m, bcs)
    params = model.init_params(shell.StVenantKirchhoff(materials.rule_of_mixtures()), 0.1,
                               a=materials.fibre_orientation_tensor(jnp.array([0.6, 0.8, 0.0])))
    res = shell.solve(model, params, n_steps=2, rtol=1e-11)
    np.testing.assert_allclose(res.state.x, X @ F.T, atol=1e-11)
    np.testing.assert_allclose(res.state.directors, np.tile([0.0, 0.0, 1.0], (m.n_nodes, 1)), atol=1e-10)
    S, frames, Sg = shell.element_stresses(model, res.state, params)
    np.testing.assert_allclose(Sg, np.broadcast_to(Sg[0], Sg.shape), atol=1e-9 * np.abs(Sg).max())
    # Green strain of the homogeneous deformation, through the material law
    E = 0.5 * (F.T @ F - np.eye(3))
    C = materials.stiffness_tensor(materials.rotation_coefficients(materials.rule_of_mixtures()),
                                   params.a[0])
    D = np.asarray(materials.plane_stress_in_frame(C, jnp.eye(3)))
    eps = np.array([E[0, 0], E[1, 1], 2 * E[0, 1], 0.0, 0.0])
    s = D @ eps
    np.testing.assert_allclose([Sg[0, 0, 0], Sg[0, 1, 1], Sg[0, 0, 1]], s[:3], rtol=1e-9)


def test_converged_state_has_zero_residual_and_kept_factorisation(panel):
    """After `solve`, R(Δ = 0; state*, params) = 0 (the implicit-differentiation identity) and the
    kept factorisation solves with the tangent at the solution."""
    m, model, params0 = panel
    bcs = [shell.clamped("bottom")]
    model = shell.ShellModel.build(m, bcs)
    params = eqx_replace(params0, pressure=jnp.asarray(1e-3))
    res = shell.solve(model, params, n_steps=2)
    zero = jnp.zeros(model.n_dofs)
    R = np.asarray(_newton._free_residual(model, res.state, params, jnp.asarray(res.load_factor), zero)[0])
    r0 = res.history[0].residual_norms[0]
    assert np.linalg.norm(R) < 1e-8 * r0
    b = jnp.asarray(np.random.default_rng(0).normal(size=model.n_dofs))
    x = res.solver.solve(res.factorisation, b)
    from jaxmorph import linalg
    np.testing.assert_allclose(linalg.matvec(model.pattern, res.tangent, x), b, atol=1e-8)
    y = res.solver.solve_transpose(res.factorisation, b)
    np.testing.assert_allclose(np.asarray(linalg.to_dense(model.pattern, res.tangent)).T @ np.asarray(y),
                               b, atol=1e-8)
    assert [h.converged for h in res.history] == [True, True]
    assert res.load_factors == [0.5, 1.0]


def test_cutback_and_convergence_error():
    """A step too large for `max_iter` is cut back; an impossible problem raises
    `ConvergenceError` carrying the last converged state."""
    m = mesh.flat_sheet(10.0, 1.0, 4, 2)  # the patch test's shapes: shares its compiled kernels
    model = shell.ShellModel.build(m, [shell.clamped("x0")])
    params = model.init_params(shell.StVenantKirchhoff(materials.isotropic(1.2e6, 0.0)), 0.1,
                               forces=shell.line_load(m, "x1", total=(0.0, 0.0, 4.0)))
    res = shell.solve(model, params, load_factors=[1.0], max_iter=6)
    assert res.load_factor == 1.0
    assert any(not h.converged for h in res.history) and len(res.load_factors) > 1
    with pytest.raises(shell.ConvergenceError) as err:
        shell.solve(model, params, load_factors=[1.0], max_iter=1, max_cutbacks=2)
    assert err.value.last_load_factor == 0.0
    np.testing.assert_allclose(err.value.last_state.x, m.points)
    assert "cutbacks" in str(err.value)


def test_bad_input_raises():
    m = mesh.flat_sheet(1.0, 1.0, 1, 1)
    with pytest.raises(ValueError, match="unknown node set"):
        shell.ShellModel.build(m, [shell.clamped("nope")])
    with pytest.raises(ValueError, match="unknown DOF"):
        shell.fix("x0", ("uq",))
    with pytest.raises(ValueError, match="symmetry axis"):
        shell.symmetry("x0", "w")
    model = shell.ShellModel.build(m, [shell.clamped("x0")])
    with pytest.raises(ValueError, match="thickness"):
        model.init_params(shell.StVenantKirchhoff(materials.isotropic(1.0, 0.3)), -1.0)
    with pytest.raises(ValueError, match="AbstractShellMaterial"):
        model.init_params(materials.isotropic(1.0, 0.3), 1.0)
    with pytest.raises(ValueError, match="shear_correction"):
        shell.StVenantKirchhoff(materials.isotropic(1.0, 0.3), shear_correction=0.0)
    with pytest.raises(ValueError, match="rtol"):
        shell.solve(model, model.init_params(shell.StVenantKirchhoff(materials.isotropic(1.0, 0.3)), 1.0),
                    rtol=-1.0)
    with pytest.raises(ValueError, match="predictor"):
        shell.solve(model, model.init_params(shell.StVenantKirchhoff(materials.isotropic(1.0, 0.3)), 1.0),
                    predictor="quadratic")
    with pytest.raises(ValueError, match="parallel"):
        shell.ShellModel.build(m, [shell.symmetry("x0", "z")])


def test_svk_plane_stress_matrix_matches_materials():
    """The shell law's 6 × 6 rotation shortcut equals `plane_stress_in_frame` of the full S5
    tensor, and its closed-form stress/tangent equal AD of its energy density."""
    mat = shell.StVenantKirchhoff(materials.rule_of_mixtures())
    F = mesh.frames_from_normals(jnp.array([0.3, -0.4, 0.8]), jnp.array([1.0, 0.2, 0.0]))
    a = materials.fibre_orientation_tensor(jnp.array([0.2, 0.7, 0.3]))
    C = materials.stiffness_tensor(materials.rotation_coefficients(mat.constants), a)
    np.testing.assert_allclose(mat.plane_stress_matrix(F, a), materials.plane_stress_in_frame(C, F),
                               rtol=1e-12, atol=1e-12 * 60)
    eps = jnp.array([1e-2, -3e-3, 4e-3, 1e-3, -2e-3])
    s, D = mat.stress_and_tangent(eps, F, a)
    s_ad, D_ad = shell.AbstractShellMaterial.stress_and_tangent(mat, eps, F, a)
    np.testing.assert_allclose(s, s_ad, rtol=1e-12)
    np.testing.assert_allclose(D, D_ad, rtol=1e-12, atol=1e-12)


def test_init_params_inside_jit():
    # A user's objective that builds its parameters (the README example under `jax.jit`): the
    # directors came from NumPy and failed on a tracer; now the same values as eagerly.
    m = mesh.closed_tube(12.0, 3.0, 6, n_axial=3)
    model = shell.ShellModel.build(m, [shell.clamped("clamped")])
    law = shell.StVenantKirchhoff(materials.rule_of_mixtures())
    a = jnp.broadcast_to(jnp.diag(jnp.array([0.6, 0.3, 0.1])), (m.n_nodes, 3, 3))
    make = lambda a: model.init_params(law, thickness=0.4, a=a, pressure=0.01)
    eager, jitted = make(a), jax.jit(make)(a)
    for x, y in zip(jax.tree.leaves(eager), jax.tree.leaves(jitted)):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=0, atol=1e-15)

