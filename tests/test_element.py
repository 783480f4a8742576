"""The prepared element kernel: closed-form director derivatives, `shell.prepare` (equal results
with and without it, differentiable in the parameters), SVK and Neo-Hookean fast paths against
plain AD."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmorph import materials, mesh, shell
from jaxmorph.verify import NeoHookeanShell


@pytest.mark.parametrize("ab", [(0.0, 0.0), (3e-3, -2e-3), (0.06, 0.07), (0.11, -0.02),
                                (0.9, 1.3), (2.0, -2.5)])
def test_director_derivatives_match_ad(ab):
    """Closed-form first and second derivatives of the Rodrigues director map equal AD of
    `rotate_director`, on both sides of the series switch-overs (φ² = 1e-4, 1e-2)."""
    (d, J, H), (d_ad, J_ad, H_ad) = _director_forms(jnp.asarray(ab))
    np.testing.assert_allclose(d, d_ad, atol=1e-15)
    np.testing.assert_allclose(J, J_ad, atol=1e-14)
    np.testing.assert_allclose(H, H_ad, atol=1e-13)


@jax.jit
def _director_forms(z):
    """The closed forms and AD (`jax.jacfwd`, `jax.hessian`) of the director map at `z`: one
    program for every `z`."""
    triad = mesh.frames_from_normals(jnp.array([0.3, -0.2, 0.93]), jnp.array([1.0, 0.0, 0.0]))
    f = lambda z: shell.rotate_director(triad, z[0], z[1])  # noqa: E731
    return shell.director_derivatives(triad, z[0], z[1]), (f(z), jax.jacfwd(f)(z), jax.hessian(f)(z))


def _panel(law):
    m = mesh.cylindrical_panel(radius=5.0, length=4.0, theta_range=(0.0, 1.2), n_circ=4, n_axial=3)
    X = np.asarray(m.points)
    th = np.arctan2(X[:, 1], X[:, 0])
    ang = 0.3 + 0.8 * X[:, 2] / 4.0
    n = np.cos(ang)[:, None] * np.array([0.0, 0.0, 1.0]) + np.sin(ang)[:, None] * np.stack(
        [-np.sin(th), np.cos(th), 0 * th], 1)
    a = materials.fibre_orientation_tensor(jnp.asarray(n))
    if law == "svk":
        mat = shell.StVenantKirchhoff(materials.rule_of_mixtures())
    else:  # a two-phase pattern: per-element material fields
        from jaxmorph.verify import two_phase

        mat = two_phase(np.arange(m.n_elements) % 2)
    return m, a, mat


@pytest.fixture(scope="module", params=["svk", "nh"])
def problem(request):
    m, a, mat = _panel(request.param)
    model = shell.ShellModel.build(m, [])
    params = model.init_params(mat, 0.3, a=a, pressure=1e-3, moments=2e-4 * np.ones((m.n_nodes, 3)))
    state = model.initial_state(params)
    rng = np.random.default_rng(0)
    scale = 0.2 if request.param == "svk" else 0.05
    delta = jnp.asarray(scale * rng.normal(size=model.n_dofs) * np.tile([1, 1, 1, 2, 2], m.n_nodes))
    return request.param, model, params, state, delta


def test_prepared_given_or_not_is_identical(problem):
    """`prepared=shell.prepare(model, params)` passed in gives the same residual and tangent as
    computing it inside, and both equal the plain-AD reference (closed and open surfaces)."""
    law, model, params, state, delta = problem
    lam = jnp.asarray(0.8)
    pe = jax.jit(shell.prepare)(model, params)
    assert isinstance(pe, shell.PreparedElements)
    Mp = len(shell.padded_rows(model.mesh.n_elements))
    assert pe.strain_map.shape == (Mp, 6, 5, 6, 6) and pe.weights.shape == (Mp, 6)
    R0 = jax.jit(shell.residual)(model, state, params, lam, delta)
    R1 = jax.jit(shell.residual)(model, state, params, lam, delta, prepared=pe)
    (R2, K2) = jax.jit(shell.residual_and_tangent)(model, state, params, lam, delta)
    (R3, K3) = jax.jit(shell.residual_and_tangent)(model, state, params, lam, delta, prepared=pe)
    scale = np.abs(R0).max()
    np.testing.assert_allclose(R1, R0, rtol=0, atol=1e-14 * scale)
    np.testing.assert_allclose(R2, R0, rtol=0, atol=1e-14 * scale)
    np.testing.assert_allclose(R3, R0, rtol=0, atol=1e-14 * scale)
    np.testing.assert_allclose(K3, K2, rtol=0, atol=1e-14 * np.abs(K2).max())
    Ra, Ka = jax.jit(shell.residual_and_tangent_ad)(model, state, params, lam, delta)
    np.testing.assert_allclose(R3, Ra, rtol=0, atol=1e-12 * scale)
    np.testing.assert_allclose(K3, Ka, rtol=0, atol=1e-11 * np.abs(Ka).max())
    closed = shell.ShellModel.build(model.mesh, [], closed=True)
    Rc, Kc = jax.jit(shell.residual_and_tangent)(closed, state, params, lam, delta, prepared=pe)
    Rca, Kca = jax.jit(shell.residual_and_tangent_ad)(closed, state, params, lam, delta)
    np.testing.assert_allclose(Rc, Rca, rtol=0, atol=1e-12 * np.abs(Rca).max())
    np.testing.assert_allclose(Kc, Kca, rtol=0, atol=1e-11 * np.abs(Kca).max())


def test_chunked_elements_with_a_remainder(problem, monkeypatch):
    """Elements mapped in chunks with the count padded to whole chunks (`shell.padded_rows`):
    with chunks of 5 for the panel's 24 triangles, residual and tangent equal the plain-AD
    reference, and the residual's gradient w.r.t. the orientation (through `prepare`) equals
    the one-chunk (unpadded) one."""
    from jaxmorph.shell import _model

    law, model, params, state, delta = problem
    lam = jnp.asarray(0.8)
    M = model.mesh.n_elements
    w = jnp.asarray(np.random.default_rng(3).normal(size=model.n_dofs))
    J = lambda a: w @ shell.residual(model, state, eqx.tree_at(lambda p: p.a, params, a), lam, delta)
    g_one = jax.jit(jax.grad(J))(params.a)  # M <= _CHUNK: one vmap, no padding
    monkeypatch.setattr(_model, "_CHUNK", 5)
    rows = shell.padded_rows(M)
    assert M % 5 and len(rows) == 5 * (-(-M // 5)) and rows[-1] == M - 1
    pe = jax.jit(lambda p: shell.prepare(model, p))(params)  # fresh functions: traced anew
    assert pe.strain_map.shape[0] == len(rows)
    R, K = jax.jit(lambda p, e: shell.residual_and_tangent(model, state, p, lam, delta, e))(params, pe)
    Ra, Ka = jax.jit(shell.residual_and_tangent_ad)(model, state, params, lam, delta)
    np.testing.assert_allclose(R, Ra, rtol=0, atol=1e-12 * np.abs(Ra).max())
    np.testing.assert_allclose(K, Ka, rtol=0, atol=1e-11 * np.abs(Ka).max())
    g = jax.jit(jax.grad(lambda a: J(a)))(params.a)
    np.testing.assert_allclose(g, g_one, rtol=0, atol=1e-13 * max(np.abs(g_one).max(), 1e-300))


@pytest.mark.parametrize("field", ["a", "X"])
def test_vjp_through_prepare_matches_finite_differences(problem, field):
    """The VJP of the residual w.r.t. the orientation `a` and the reference coordinates `X`,
    through `prepare` (called inside the differentiated function), equals a central finite
    difference along a random direction."""
    law, model, params, state, delta = problem
    lam = jnp.asarray(0.8)
    rng = np.random.default_rng(7)
    w = jnp.asarray(rng.normal(size=model.n_dofs))
    base = getattr(params, field)
    dirn = jnp.asarray(rng.normal(size=base.shape))
    if field == "a":
        dirn = 0.5 * (dirn + jnp.swapaxes(dirn, -1, -2))

    def J(v):
        p = eqx.tree_at(lambda q: getattr(q, field), params, v)
        # the state moves with X so that the increment acts on the same reference geometry
        st = shell.ShellState(x=p.X if field == "X" else state.x, triads=state.triads)
        return w @ shell.residual(model, st, p, lam, delta, prepared=shell.prepare(model, p))

    g = jax.jit(jax.grad(J))(base)
    if law == "nh" and field == "a":
        # an isotropic law: the orientation must not enter the residual at all
        assert not np.any(np.asarray(g)), np.abs(np.asarray(g)).max()
        return
    h = 1e-5 if field == "a" else 1e-6
    Jj = jax.jit(J)
    fd = (Jj(base + h * dirn) - Jj(base - h * dirn)) / (2 * h)
    np.testing.assert_allclose(jnp.sum(g * dirn), fd, rtol=1e-6)


def test_svk_prepared_law_matches_unprepared():
    mat = shell.StVenantKirchhoff(materials.rule_of_mixtures())
    F = mesh.frames_from_normals(jnp.array([0.3, -0.4, 0.8]), jnp.array([1.0, 0.2, 0.0]))
    a = materials.fibre_orientation_tensor(jnp.array([0.2, 0.7, 0.3]))
    eps = jnp.array([1e-2, -3e-3, 4e-3, 1e-3, -2e-3])
    data = mat.prepare(F, a)
    s, C = mat.stress_and_tangent_prepared(eps, data)
    s0, C0 = mat.stress_and_tangent(eps, F, a)
    np.testing.assert_allclose(s, s0, rtol=1e-14)
    np.testing.assert_allclose(C, C0, rtol=1e-14)
    np.testing.assert_allclose(mat.energy_density_prepared(eps, data),
                               mat.energy_density(shell.shell_voigt_to_lamina(eps), F, a), rtol=1e-14)


@pytest.mark.parametrize("eps", [[1e-2, -3e-3, 4e-3, 1e-3, -2e-3], [0.4, -0.2, 0.3, 0.1, -0.15]])
def test_neo_hookean_closed_form_stress_and_tangent(eps):
    """The closed-form plane-stress stress and condensed tangent of `NeoHookeanShell` equal AD of
    its energy density (the default `stress_and_tangent`), and the stress's derivative w.r.t.
    `C10` (through the differentiated local Newton step) equals a finite difference."""
    # the central difference's step: 1.6e-4 of C10 (0.643); truncation (h²) ≈ 5e-9 of the
    # slope, the local Newton's round-off in s over 2h below that (at h = 1e-6 the round-off
    # alone, ≈ 1e-16 / 1e-6, reached 1.7e-7 of the slope in the jitted program)
    s, C, s_ad, C_ad, dsdc, fd = _neo_hookean_forms(jnp.asarray(eps), 1e-4)
    np.testing.assert_allclose(s, s_ad, rtol=1e-12, atol=1e-14 * np.abs(s_ad).max())
    np.testing.assert_allclose(C, C_ad, rtol=1e-12, atol=1e-14 * np.abs(C_ad).max())
    np.testing.assert_allclose(dsdc, fd, rtol=1e-7)


@jax.jit
def _neo_hookean_forms(eps, h):
    """The closed forms, AD of the energy density, ∂s/∂C10 by `jax.jacfwd` and its central
    difference: one program for both strains (eager, ≈ 280 one-op programs)."""
    mat = NeoHookeanShell.of(materials.STIFF)
    s, C = mat.stress_and_tangent_prepared(eps, mat.prepare(jnp.eye(3), jnp.eye(3)))
    s_ad, C_ad = shell.AbstractShellMaterial.stress_and_tangent(mat, eps, jnp.eye(3), jnp.eye(3))
    f = lambda c10: NeoHookeanShell(c10, mat.D1).stress_and_tangent(eps)[0]  # noqa: E731
    fd = (f(mat.C10 + h) - f(mat.C10 - h)) / (2 * h)
    return s, C, s_ad, C_ad, jax.jacfwd(f)(mat.C10), fd
