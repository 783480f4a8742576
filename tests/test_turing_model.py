"""Turing stage, model and discretisation: linear stability (validation.md), the P1 operator
against closed forms and an independent NumPy finite-difference implementation, the explicit
stability bound, the two readings of Eq. 12."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmorph import mesh, turing as T

SEED = T.Kinetics()
X_AXIS = np.array([1.0, 0.0, 0.0])


def _const(n, v):
    return jnp.tile(jnp.asarray(v, dtype=jnp.float64), (n, 1))


def test_seed_linear_stability_matches_validation():
    # validation.md, "Reaction–diffusion": w = 0.05, isotropic D_u = W_u, D_v = W_v.
    Lu, Wu, Lv, Wv = T.Diffusion().coefficients()
    assert Wu == pytest.approx(5.0e-5, rel=1e-12) and Wv == pytest.approx(1.25e-3, rel=1e-12)
    assert T.homogeneous_state(SEED) == pytest.approx((3.8, 2.875), rel=1e-12)
    np.testing.assert_allclose(T.jacobian(SEED), [[0.05, -0.08], [0.10, -0.08]], atol=1e-15)
    ls = T.linear_stability(SEED, Wu, Wv)
    assert ls["trace"] == pytest.approx(-0.03, abs=1e-12)
    assert ls["det"] == pytest.approx(0.004, abs=1e-12)
    assert ls["fastest_wavelength"] == pytest.approx(0.376, abs=5e-4)
    assert ls["growth_rate"] == pytest.approx(0.0182, abs=1e-4)
    assert ls["band"] == pytest.approx((0.214, 0.729), abs=1e-3)
    # stable without diffusion, and below the critical ratio W_v/W_u ≈ 9.33 no band
    assert T.linear_stability(SEED, Wu, 9.0 * Wu)["band"] is None
    assert T.linear_stability(SEED, Wu, 9.6 * Wu)["band"] is not None


@pytest.fixture(scope="module")
def iso_grid():
    # periodic strip 8 fastest wavelengths long, 16 nodes per wavelength; literal Eq. 12 with
    # l = 1 is isotropic, so this is the setting of the validation numbers.
    lam = 2 * np.pi / 16.708  # ≈ 0.376, the fastest wavelength
    g = T.periodic_grid(128, 4, 8 * lam, 4 * 8 * lam / 128)
    model = T.TuringModel(diffusion=T.Diffusion(reading="literal"), length_unit=1.0)
    op = T.surface_operator(g, _const(g.n_nodes, X_AXIS), model)
    return g, op, lam


def test_p1_operator_is_the_five_point_symbol(iso_grid):
    g, op, lam = iso_grid
    h = g.lx / g.nx
    x = np.asarray(g.points)[:, 0]
    K = np.asarray(T.to_dense_stiffness(op))
    m = np.asarray(op.mass)
    for mode in (1, 5, 8, 30):
        k = 2 * np.pi * mode / g.lx
        u = np.cos(k * x)
        sym = 4.0 / h**2 * np.sin(k * h / 2) ** 2  # 5-point symbol, right-triangle P1 + lumping
        np.testing.assert_allclose(K[0] @ u / m, sym * 5e-5 * u, atol=1e-12 * sym)
        np.testing.assert_allclose(K[1] @ u / m, sym * 1.25e-3 * u, atol=1e-12 * sym)
    np.testing.assert_allclose(K.sum(axis=-1), 0.0, atol=1e-12)  # conservative
    np.testing.assert_allclose(K, np.swapaxes(K, 1, 2), atol=1e-15)


def test_discrete_linearised_system_reproduces_growth_and_band(iso_grid):
    g, op, lam = iso_grid
    K = np.asarray(T.to_dense_stiffness(op))
    m = np.asarray(op.mass)
    n = g.n_nodes
    J = np.asarray(T.jacobian(SEED))
    A = np.block([[J[0, 0] * np.eye(n) - K[0] / m[:, None], J[0, 1] * np.eye(n)],
                  [J[1, 0] * np.eye(n), J[1, 1] * np.eye(n) - K[1] / m[:, None]]])
    ev = np.linalg.eigvals(A)
    # fastest mode: wavelength lx/8 ≈ 0.376 on this grid
    assert ev.real.max() == pytest.approx(0.0182, abs=2e-4)
    # unstable band [0.214, 0.729] admits modes lx/m for m = 5 … 14, each as cos and sin
    assert int(np.sum(ev.real > 1e-9)) == 20


def test_power_iteration_and_gershgorin_bound_lambda_max():
    sheet = mesh.flat_sheet(10.0, 8.0, 12, 10)
    ang = np.radians(30)
    op = T.surface_operator(sheet, _const(sheet.n_nodes, [np.cos(ang), np.sin(ang), 0.0]),
                            T.TuringModel(length_unit=1.0))
    K = np.asarray(T.to_dense_stiffness(op))
    m = np.asarray(op.mass)
    exact = [np.linalg.eigvalsh(K[s] / np.sqrt(np.outer(m, m))).max() for s in range(2)]
    est = T.max_eigenvalue(op)
    np.testing.assert_allclose(est, exact, rtol=1e-6)
    assert np.all(T.gershgorin_bound(op) >= np.asarray(exact) * (1 - 1e-12))


@pytest.fixture(scope="module")
def small_sheet():
    sheet = mesh.flat_sheet(20.0, 15.0, 16, 12)
    model = T.TuringModel(diffusion=T.Diffusion(reading="literal"), length_unit=10.0)
    op = T.surface_operator(sheet, _const(sheet.n_nodes, X_AXIS), model)
    return sheet, op


def test_explicit_step_above_bound_blows_up_below_does_not(small_sheet):
    _, op = small_sheet
    dt_c = T.critical_time_step(op)
    hi = T.simulate(op, scheme="explicit", dt=1.1 * dt_c, t_max=600 * dt_c, tol=0.0, chunk=100)
    lo = T.simulate(op, scheme="explicit", dt=0.9 * dt_c, t_max=600 * dt_c, tol=0.0, chunk=100)
    assert hi.diverged
    assert not lo.diverged and np.all(np.isfinite(lo.U)) and np.abs(lo.U).max() < 10.0
    assert T.stable_time_step(op) == pytest.approx(0.9 * dt_c)


def test_literal_eq12_with_l1_is_exactly_isotropic():
    key = jax.random.PRNGKey(3)
    n = jax.random.normal(key, (50, 3))
    normal = jax.random.normal(jax.random.PRNGKey(4), (50, 3))
    normal = normal / jnp.linalg.norm(normal, axis=-1, keepdims=True)
    a = jax.vmap(jnp.outer)(n, n) / jnp.sum(n * n, -1)[:, None, None]
    Lu, Wu, Lv, Wv = T.Diffusion(reading="literal").coefficients()
    assert Lu == Wu and Lv == Wv
    nn = normal / jnp.linalg.norm(normal, axis=-1, keepdims=True)  # as diffusion_tensor does
    P = jnp.eye(3) - nn[:, :, None] * nn[:, None, :]
    assert jnp.array_equal(T.diffusion_tensor(Lu, Wu, a, normal), Wu * P)
    # the operator does not see the fibres at all
    sheet = mesh.flat_sheet(10.0, 10.0, 6, 6)
    model = T.TuringModel(diffusion=T.Diffusion(reading="literal"))
    f1 = jax.random.normal(jax.random.PRNGKey(5), (sheet.n_nodes, 3))
    op1 = T.surface_operator(sheet, f1, model)
    op2 = T.surface_operator(sheet, _const(sheet.n_nodes, X_AXIS), model)
    np.testing.assert_allclose(op1.stiff, op2.stiff, rtol=0, atol=1e-18)
    # … while the lateral reading does
    lat = T.TuringModel()
    assert np.abs(T.surface_operator(sheet, f1, lat).stiff
                  - T.surface_operator(sheet, _const(sheet.n_nodes, X_AXIS), lat).stiff).max() > 1e-3


def test_tangent_projection_on_a_curved_surface():
    # a fibre with a normal component is projected into the plane and renormalised
    normal = jnp.array([[0.0, 0.0, 1.0]])
    n = jnp.array([[1.0, 0.0, 1.0]])
    a = jnp.einsum("ei,ej->eij", n, n) / 2.0
    at = T.tangent_orientation(a, normal)
    np.testing.assert_allclose(at[0], np.diag([1.0, 0.0, 0.0]), atol=1e-15)
    D = T.diffusion_tensor(1.0, 0.01, a, normal)
    np.testing.assert_allclose(D[0], np.diag([1.0, 0.01, 0.0]), atol=1e-15)


def _numpy_reference(U, V, kin, D, h, dt, steps):
    """Plain NumPy explicit Euler, 5-point stencil with axis-aligned D = diag(Dxx, Dyy)."""
    (Dux, Duy), (Dvx, Dvy) = D
    hx, hy = h

    def lap(X, Dx, Dy):
        return (Dx * (np.roll(X, 1, 0) - 2 * X + np.roll(X, -1, 0)) / hx**2
                + Dy * (np.roll(X, 1, 1) - 2 * X + np.roll(X, -1, 1)) / hy**2)

    for _ in range(steps):
        F = np.clip(kin.a_u * U + kin.b_u * V + kin.c_u, 0.0, kin.F_max)
        G = np.clip(kin.a_v * U + kin.b_v * V + kin.c_v, 0.0, kin.G_max)
        U, V = (U + dt * (lap(U, Dux, Duy) + F - kin.d_u * U),
                V + dt * (lap(V, Dvx, Dvy) + G - kin.d_v * V))
    return U, V


def test_explicit_solver_matches_independent_numpy_stencil():
    nx, ny = 24, 20
    model = T.TuringModel(diffusion=T.Diffusion(l_u=0.05, l_v=0.1), length_unit=1.0)
    g = T.periodic_grid(nx, ny, 1.2, 1.0)
    op = T.surface_operator(g, _const(g.n_nodes, X_AXIS), model)
    x0 = T.initial_state(g.n_nodes, SEED, seed=7, amplitude=0.2)
    dt = T.stable_time_step(op)
    res = T.simulate(op, SEED, x0, scheme="explicit", dt=dt, t_max=300 * dt, tol=0.0, chunk=64)
    Lu, Wu, Lv, Wv = model.diffusion.coefficients()
    x0 = np.asarray(x0)
    U, V = _numpy_reference(x0[0].reshape(nx, ny), x0[1].reshape(nx, ny), SEED,
                            ((Lu, Wu), (Lv, Wv)), (1.2 / nx, 1.0 / ny), dt, res.steps)
    assert res.steps == 300
    np.testing.assert_allclose(res.U, U.ravel(), atol=1e-11)
    np.testing.assert_allclose(res.V, V.ravel(), atol=1e-11)
    # the grid path (ghost-zone blocks of stencil passes) against the same reference
    rg = T.simulate(T.grid_operator(op, g), SEED, x0, scheme="explicit", dt=dt, t_max=300 * dt,
                    tol=0.0, chunk=64)
    assert rg.steps == 300
    np.testing.assert_allclose(rg.U, U.ravel(), atol=1e-11)
    np.testing.assert_allclose(rg.V, V.ravel(), atol=1e-11)


def test_imex_solvers_agree_and_fixed_point_is_the_steady_equation():
    sheet = mesh.flat_sheet(10.0, 10.0, 14, 14)
    op = T.surface_operator(sheet, _const(sheet.n_nodes, X_AXIS), T.TuringModel(length_unit=1.0))
    runs = {s: T.simulate(op, SEED, solver=s, t_max=300.0, tol=0.0, chunk=100, seed=2,
                          amplitude=0.3)
            for s in ("dense", "klu", "cg")}
    for s in ("klu", "cg"):
        np.testing.assert_allclose(runs[s].U, runs["dense"].U, atol=1e-8)
        assert runs[s].solver == s
    # run to steady state: K x = M R(x) holds there, independent of dt
    r = T.simulate(op, SEED, t_max=20000.0, tol=1e-10, seed=2, amplitude=0.3)
    assert r.converged
    x = jnp.stack([jnp.asarray(r.U), jnp.asarray(r.V)])
    Ru, Rv = T.reaction(SEED, x[0], x[1])
    resid = -op.apply(x) + op.mass * jnp.stack([Ru, Rv])
    assert float(jnp.max(jnp.abs(resid / op.mass))) < 1e-8


def test_initial_noise_is_reproducible():
    a = T.initial_state(100, SEED, seed=4)
    b = T.initial_state(100, SEED, seed=4)
    c = T.initial_state(100, SEED, seed=5)
    assert jnp.array_equal(a, b) and not jnp.array_equal(a, c)
    np.testing.assert_allclose(jnp.mean(a, axis=1), [3.8, 2.875], rtol=5e-3)
    assert float(jnp.max(jnp.abs(a[0] / 3.8 - 1))) <= 0.01


def test_bad_input_is_rejected_with_clear_errors():
    with pytest.raises(ValueError, match="reading"):
        T.Diffusion(reading="printed")
    with pytest.raises(ValueError, match="w"):
        T.Diffusion(w=-1.0)
    with pytest.raises(ValueError, match="length_unit"):
        T.TuringModel(length_unit=0.0)
    sheet = mesh.flat_sheet(1.0, 1.0, 2, 2)
    with pytest.raises(ValueError, match="orientation"):
        T.surface_operator(sheet, jnp.ones((3, 3)))
    with pytest.raises(ValueError, match="non-zero"):
        T.surface_operator(sheet, jnp.zeros((sheet.n_nodes, 3)))
    op = T.surface_operator(sheet, _const(sheet.n_nodes, X_AXIS))
    with pytest.raises(ValueError, match="scheme"):
        T.simulate(op, scheme="rk4")
    with pytest.raises(ValueError, match="solver"):
        T.simulate(op, solver="lu", t_max=1.0)
    with pytest.raises(ValueError, match="outside the clamps"):
        T.homogeneous_state(T.Kinetics(F_max=0.05))


def test_grid_stencil_operator_equals_the_mesh_operator():
    for ang in (0.0, 0.6):  # axis-aligned and oblique fibres (7-point stencil)
        g = T.periodic_grid(20, 16, 1.0, 0.8)
        op = T.surface_operator(g, _const(g.n_nodes, [np.cos(ang), np.sin(ang), 0.0]),
                                T.TuringModel(length_unit=1.0))
        go = T.grid_operator(op, g)
        assert go.coef.shape[-2:] == (1, 1)  # uniform stencil stored once
        x = T.initial_state(g.n_nodes, SEED, seed=3, amplitude=0.3)
        np.testing.assert_allclose(go.apply(x), op.apply(x), atol=1e-13)
        np.testing.assert_allclose(go.diagonal(), op.diagonal(), atol=1e-13)
        r1 = T.simulate(op, scheme="explicit", t_max=20.0, tol=0.0)
        r2 = T.simulate(go, scheme="explicit", dt=r1.dt, t_max=20.0, tol=0.0)
        np.testing.assert_allclose(r2.U, r1.U, atol=1e-10)


def test_grid_halo_and_ghost_zone_blocks_equal_the_mesh_operator_steps():
    # Grid explicit path: periodic halo, blocks of GRID_BLOCK steps whose valid region shrinks,
    # a last block of the remaining steps (chunk lengths 1, < block, = block + 1, several
    # blocks), block width clamped by a narrow grid (ny = 5 < GRID_BLOCK), a spatially varying
    # oblique field (per-node 7-point stencil) and a per-node mass array: all against the
    # SurfaceOperator's explicit steps.
    nx, ny = 11, 5
    g = T.periodic_grid(nx, ny, 0.55, 0.25)
    th = 2 * np.pi * np.asarray(g.points[:, 0]) / 0.55 + 0.4
    fib = jnp.stack([jnp.cos(th), jnp.sin(th), jnp.zeros_like(th)], axis=1)
    model = T.TuringModel(diffusion=T.Diffusion(w=0.3), length_unit=1.0)
    op = T.surface_operator(g, fib, model)
    go = T.grid_operator(op, g)
    assert go.coef.shape == (2, 7, nx, ny) and go.grid_mass.shape == (1, 1)
    X = np.arange(3 * nx * ny, dtype=float).reshape(3, nx, ny)
    np.testing.assert_array_equal(go.halo(jnp.asarray(X), 4),
                                  np.pad(X, ((0, 0), (4, 4), (4, 4)), mode="wrap"))
    with pytest.raises(ValueError, match="halo width"):
        go.halo(jnp.asarray(X), ny + 1)
    # the same operator with its (uniform) mass stored per node: the (nx, ny) mass branch
    go_m = T.GridOperator(go.coef, go.mass, go.mass.reshape(nx, ny), go.offsets, go.shape)
    x0 = T.initial_state(g.n_nodes, SEED, seed=2, amplitude=0.3)
    dt = T.stable_time_step(op)
    for chunk, n_steps in ((1, 3), (3, 3), (9, 9), (7, 40)):
        kw = dict(scheme="explicit", dt=dt, t_max=n_steps * dt, tol=0.0, chunk=chunk)
        r_mesh = T.simulate(op, SEED, x0, **kw)
        for gop in (go, go_m):
            r = T.simulate(gop, SEED, x0, **kw)
            assert r.steps == r_mesh.steps == n_steps
            np.testing.assert_allclose(r.U, r_mesh.U, atol=1e-12)
            np.testing.assert_allclose(r.V, r_mesh.V, atol=1e-12)
            np.testing.assert_allclose(r.residual, r_mesh.residual, rtol=1e-9)


def test_slot_unrolled_apply_equals_the_dense_stiffness_product():
    # SurfaceOperator.apply's slot-unrolled padded-row product is K x with the assembled
    # matrix (curved, closed mesh with rows of different lengths, so padding slots are
    # exercised; the dense matrix is scattered from the layout, not computed by apply)
    tube = mesh.closed_tube(length=20.0, radius=5.0, n_circ=12)
    fib = jnp.tile(jnp.array([0.3, 0.2, 1.0]), (tube.n_nodes, 1))
    op = T.surface_operator(tube, fib, T.TuringModel(length_unit=5.0))
    nbr = np.asarray(op.nbr)
    assert (nbr == np.arange(tube.n_nodes)[None]).sum(axis=0).max() > 1  # padded rows
    x = T.initial_state(tube.n_nodes, SEED, seed=4, amplitude=0.5)
    ref = jnp.einsum("sij,sj->si", T.to_dense_stiffness(op), x)
    np.testing.assert_allclose(op.apply(x), ref, rtol=0,
                               atol=1e-13 * float(jnp.abs(ref).max()))
