"""MITC3+ element option (jaxmorph/shell/_mitc3plus.py): the fast condensed kernel against AD of
the plain reference energy, zero-energy modes, isotropy. The patch test and the linear and
nonlinear references of ../shared/reference/validation.md are in test_mitc3plus_validation.py."""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmorph import linalg, materials, mesh, shell
from jaxmorph.shell import _mitc3plus as plus
from jaxmorph.shell._element import element_strain_energy


def _element(seed=0, strain=0.05, tilt=0.1):
    """A curved (non-parallel directors), distorted element in a deformed state with finite
    rotations of the directors; composite law with an oblique fibre field."""
    rng = np.random.default_rng(seed)
    X = np.array([[0.0, 0.0, 0.0], [1.2, 0.1, 0.05], [0.3, 0.9, -0.1]])
    n = np.cross(X[1] - X[0], X[2] - X[0])
    n /= np.linalg.norm(n)
    V = n + 0.05 * rng.standard_normal((3, 3))
    V /= np.linalg.norm(V, axis=1, keepdims=True)
    x = X + strain * rng.standard_normal((3, 3))
    d = V + tilt * rng.standard_normal((3, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    fib = np.array([0.6, 0.8, 0.0])
    a = np.broadcast_to(np.outer(fib, fib), (3, 3, 3))
    mat = shell.StVenantKirchhoff(materials.rule_of_mixtures())
    return tuple(map(jnp.asarray, (x, d, X, V))) + (jnp.asarray(0.1), jnp.asarray(a), mat)


def test_fast_kernel_equals_ad_of_reference_energy():
    """Energy, gradient and Hessian of the Gram-matrix kernel (envelope gradient, Schur
    complement) equal the plain reference energy and its AD derivatives through the local
    Newton iterations, to round-off, at a large deformation."""
    x, d, X, V, t, a, mat = _element()
    q = jnp.concatenate([x - x.mean(0), d])
    qref = jnp.concatenate([X - X.mean(0), V])
    U, g, K = jax.jit(lambda q: plus.element_energy_gradient_hessian_plus(q, qref, t, a, mat, True, True))(q)
    f = lambda qq: plus.element_strain_energy_plus(qq[:3], qq[3:], X, V, t, a, mat)
    # Hessian by forward-over-reverse products with random directions (cheaper to compile than
    # the full Hessian); the reference energy, its gradient and the products in one compiled call
    dirs = jnp.asarray(np.stack([np.random.default_rng(k).normal(size=(6, 3)) for k in range(3)]))

    @jax.jit
    def reference(v):
        (UA, gA), (_, HvA) = jax.jvp(jax.value_and_grad(f), (q,), (v,))
        # the bubble: U(q, 0) and ∂U/∂β at the local Newton's β*
        U0 = plus.element_energy_with_bubble(x, d, X, V, t, a, mat, jnp.zeros(2))
        beta = plus.condensed_bubble(x, d, X, V, t, a, mat)
        gb = jax.grad(lambda b: plus.element_energy_with_bubble(x, d, X, V, t, a, mat, b))(beta)
        return UA, gA, HvA, U0, gb

    for k in range(3):
        UA, gA, HvA, U0, gb = reference(dirs[k])
        np.testing.assert_allclose(U, UA, rtol=1e-13)
        np.testing.assert_allclose(g, gA, atol=1e-13 * np.abs(gA).max())
        Kv = jnp.einsum("aibj,bj->ai", K, dirs[k])
        np.testing.assert_allclose(Kv, HvA, atol=1e-12 * np.abs(Kv).max())
    # the bubble is active (the condensed energy is below MITC3's-type unenriched value) ...
    assert U < 0.99 * U0
    # ... and the local Newton has converged: ∂U/∂β = 0 at β*
    assert np.abs(gb).max() < 1e-12 * np.abs(g).max()


def _free_panel(element):
    m = mesh.cylindrical_panel(radius=5.0, length=4.0, theta_range=(0.0, 1.2), n_circ=4, n_axial=3)
    model = shell.ShellModel.build(m, [], element=element)
    fib = np.array([0.0, 0.6, 0.8])
    params = model.init_params(shell.StVenantKirchhoff(materials.rule_of_mixtures()), 0.3,
                               a=materials.fibre_orientation_tensor(jnp.asarray(fib)),
                               pressure=1e-3, forces=1e-4 * np.ones((m.n_nodes, 3)),
                               moments=2e-4 * np.ones((m.n_nodes, 3)))
    return m, model, params


def test_model_residual_and_tangent_equal_plain_ad():
    """`residual_and_tangent` (prepared fast path) equals `residual_and_tangent_ad` (plain AD of
    the reference energy) with element="mitc3+", with follower pressure and moments; and the
    residual is the gradient of `total_energy` without them."""
    m, model, params = _free_panel("mitc3+")
    state = model.initial_state(params)
    rng = np.random.default_rng(0)
    delta = jnp.asarray(rng.normal(size=model.n_dofs) * np.tile([0.05, 0.05, 0.05, 0.1, 0.1], m.n_nodes))
    R, K = jax.jit(shell.residual_and_tangent)(model, state, params, 1.0, delta)
    Ra, Ka = jax.jit(shell.residual_and_tangent_ad)(model, state, params, 1.0, delta)
    np.testing.assert_allclose(R, Ra, atol=1e-12 * np.abs(Ra).max())
    np.testing.assert_allclose(K, Ka, atol=1e-12 * np.abs(Ka).max())
    p0 = model.init_params(params.material, 0.3, a=params.a, forces=params.forces)
    g = jax.jit(jax.grad(lambda dd: shell.total_energy(model, state, p0, 0.7, dd)))(delta)
    R0 = jax.jit(shell.residual)(model, state, p0, 0.7, delta)
    np.testing.assert_allclose(g, R0, atol=1e-11 * np.abs(g).max())
    # and it is a different element from MITC3 (same state)
    _, model3, _ = _free_panel("mitc3")
    R3 = jax.jit(shell.residual)(model3, state, params, 1.0, delta)
    assert np.abs(R3 - R).max() > 1e-3 * np.abs(R).max()


@pytest.mark.parametrize("element", ["mitc3", "mitc3+"])
def test_single_element_zero_energy_modes(element):
    """A free element (curved: non-parallel directors) has exactly six zero-energy modes, for
    both elements, and the smallest non-zero eigenvalue is not spurious."""
    tri = np.array([[0, 1, 2]])
    X = np.array([[0.0, 0.0, 0.0], [1.0, 0.2, 0.0], [0.3, 0.8, 0.1]])
    m = mesh.TriMesh.from_arrays(X, tri, {}, {}, X[:, :2])
    model = shell.ShellModel.build(m, [], element=element)
    params = model.init_params(shell.StVenantKirchhoff(materials.isotropic(1000.0, 0.3)), 0.05,
                               directors=np.array([[0.1, -0.1, 1.0], [-0.1, 0.0, 1.0], [0.0, 0.1, 1.0]]))
    state = model.initial_state(params)
    _, Kv = jax.jit(shell.residual_and_tangent)(model, state, params, 0.0, jnp.zeros(model.n_dofs))
    ev = np.linalg.eigvalsh(np.asarray(linalg.to_dense(model.pattern, Kv)))
    small = np.abs(ev) < 1e-9 * ev.max()
    assert small.sum() == 6, ev[:8]
    assert ev[6] > 1e-9 * ev.max()


def test_free_panel_rigid_modes_and_finite_rigid_rotation():
    """The unloaded free panel's tangent has exactly six zero eigenvalues; a finite rigid
    rotation (1.1 rad, oblique axis) + translation stores no energy and leaves R = 0."""
    m, model, params0 = _free_panel("mitc3+")
    params = model.init_params(params0.material, 0.3, a=params0.a)
    state = model.initial_state(params)
    zero = jnp.zeros(model.n_dofs)
    rt = jax.jit(shell.residual_and_tangent)
    _, Kv = rt(model, state, params, 1.0, zero)
    ev = np.linalg.eigvalsh(np.asarray(linalg.to_dense(model.pattern, Kv)))
    assert (np.abs(ev) < 1e-8 * np.abs(ev).max()).sum() == 6, ev[:8]
    Q = shell.rotation_matrix(1.1 * jnp.array([0.36, 0.48, 0.8]))
    rot = shell.ShellState(x=state.x @ Q.T + jnp.array([1.0, -2.0, 0.5]),
                           triads=jnp.einsum("ij,nkj->nki", Q, state.triads))
    assert abs(float(jax.jit(shell.strain_energy)(model, rot, params))) < 1e-20
    R, _ = rt(model, rot, params, 1.0, zero)  # the residual of the compiled call above
    assert np.abs(R).max() < 1e-10


def test_isotropy_node_numbering():
    """The condensed energy does not depend on the node numbering (all six permutations of a
    deformed, curved element, composite law), and it differs from MITC3's. An odd permutation
    reverses the element's orientation and, as for MITC3, the sign of the volume Jacobian
    (meshes are consistently oriented)."""
    x, d, X, V, t, a, mat = _element(seed=2)
    f = jax.jit(plus.element_strain_energy_plus)
    U, sign = [], []
    for p in map(np.array, itertools.permutations(range(3))):
        U.append(float(f(x[p], d[p], X[p], V[p], t, a[p], mat)))
        sign.append(np.linalg.det(np.eye(3)[p]))
    np.testing.assert_allclose(np.array(U) * np.array(sign), U[0], rtol=1e-12)
    assert U[0] > 0
    assert abs(U[0] / float(jax.jit(element_strain_energy)(x, d, X, V, t, a, mat)) - 1) > 1e-3
