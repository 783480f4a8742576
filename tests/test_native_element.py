"""The compiled CPU element kernel (`shell._native`, an XLA FFI custom call): the same residual
and assembled tangent as the JAX element for every law kind (SVK, Neo-Hookean, the stripe
laminate, a law it does not know), open and closed surfaces, nodal moments, padded element
rows; under `vmap`; its derivatives those of the JAX element; a clear fallback where it cannot
be built."""

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmorph import materials, mesh, shell
from jaxmorph.shell import _native
from jaxmorph.verify import NeoHookeanShell, StripeLaminate, modulus_ratio_materials, two_phase

OK, REASON = shell.native_status()
needs_kernel = pytest.mark.skipif(not OK, reason=f"compiled kernel unavailable: {REASON}")


class _ADLaw(shell.StVenantKirchhoff):
    """SVK through the default AD stress/tangent: a law the kernel does not know ("general")."""

    native_law = "general"

    def prepare(self, frame, a):
        return (frame, a)

    def stress_and_tangent_prepared(self, eps, data):
        return shell.AbstractShellMaterial.stress_and_tangent(self, eps, *data)


def _tube(law, n_circ=9):
    m = mesh.closed_tube(20.0, 4.0, n_circ)
    X = np.asarray(m.points)
    fr = np.asarray(mesh.node_frames(m))
    ang = 0.3 + 0.04 * X[:, 2]
    a = materials.fibre_orientation_tensor(
        jnp.asarray(np.cos(ang)[:, None] * fr[:, 0] + np.sin(ang)[:, None] * fr[:, 1]))
    mat = {"svk": shell.StVenantKirchhoff(materials.rule_of_mixtures()),
           "nh": two_phase(np.arange(m.n_elements) % 2),
           "nh-scalar": NeoHookeanShell.of(materials.STIFF),
           "laminate": StripeLaminate.of(*modulus_ratio_materials(20.0), 0.4),
           "general": _ADLaw(materials.rule_of_mixtures())}[law]
    return m, a, mat


@functools.lru_cache(maxsize=None)
def _problem(law):
    m, a, mat = _tube(law)
    assert m.n_elements > 128 and m.n_elements % 128  # padded rows beyond the mesh's
    model = shell.ShellModel.build(m, [shell.clamped("clamped")])
    rng = np.random.default_rng(1)
    params = model.init_params(mat, 0.4, a=a, pressure=2e-3,
                               moments=1e-3 * rng.normal(size=(m.n_nodes, 3)))
    state = model.initial_state(params)
    scale = 0.05 if law.startswith("nh") or law == "laminate" else 0.1
    delta = jnp.asarray(scale * rng.normal(size=model.n_dofs) * np.tile([1, 1, 1, 2, 2], m.n_nodes))
    return law, model, params, state, delta


_res = eqx.filter_jit(lambda model, state, params, lam, delta, kernel:
                      shell.residual(model, state, params, lam, delta, kernel=kernel))
_rt = eqx.filter_jit(lambda model, state, params, lam, delta, kernel:
                     shell.residual_and_tangent(model, state, params, lam, delta, kernel=kernel))


@needs_kernel
@pytest.mark.parametrize("law,closed", [("svk", True), ("svk", False), ("nh", True),
                                        ("nh", False), ("nh-scalar", True), ("laminate", True),
                                        ("general", True)])
def test_native_equals_jax_element(law, closed):
    """Residual and assembled tangent of the compiled kernel equal the JAX element's to
    round-off (follower pressure on an open surface, the volume potential on a closed one;
    per-element and scalar Neo-Hookean constants; the print's stripe laminate, its damped
    jump solve in C++; a law the kernel does not know)."""
    law, model, params, state, delta = _problem(law)
    if not closed:
        model = shell.ShellModel.build(model.mesh, [shell.clamped("clamped")], closed=False)
    lam = jnp.asarray(0.7)
    R1, K1 = _rt(model, state, params, lam, delta, "native")
    R0, K0 = _rt(model, state, params, lam, delta, "jax")
    np.testing.assert_allclose(R1, R0, rtol=0, atol=1e-13 * np.abs(R0).max())
    np.testing.assert_allclose(K1, K0, rtol=0, atol=1e-13 * np.abs(K0).max())
    # "auto" is the kernel on this CPU; the values do not depend on how the elements were
    # shared among threads (element tangents in parallel, the scatter in element order)
    R2, K2 = _rt(model, state, params, lam, delta, "auto")
    np.testing.assert_array_equal(K2, K1)
    np.testing.assert_array_equal(R2, R1)
    # the residual alone: the same arithmetic as the tangent's, bit for bit
    Rn = _res(model, state, params, lam, delta, "native")
    np.testing.assert_array_equal(Rn, R1)
    np.testing.assert_allclose(Rn, _res(model, state, params, lam, delta, "jax"), rtol=0,
                               atol=1e-13 * np.abs(R0).max())


@needs_kernel
@pytest.mark.parametrize("law", ["svk", "general"])
def test_native_under_vmap(law):
    """A batch of increments and load factors in one vmapped call equals one call each."""
    law, model, params, state, delta = _problem(law)
    deltas = jnp.stack([delta, 0.5 * delta, -0.3 * delta])
    lams = jnp.asarray([0.2, 0.7, 1.0])
    f = jax.jit(jax.vmap(lambda l, d: shell.residual_and_tangent(model, state, params, l, d,
                                                                 kernel="native")))
    Rb, Kb = f(lams, deltas)
    for i in range(3):
        R, K = _rt(model, state, params, lams[i], deltas[i], "native")
        np.testing.assert_allclose(Rb[i], R, rtol=0, atol=1e-14 * np.abs(R).max())
        np.testing.assert_allclose(Kb[i], K, rtol=0, atol=1e-14 * np.abs(K).max())


@needs_kernel
@pytest.mark.parametrize("law", ["svk", "nh"])
def test_native_derivatives_are_the_jax_elements(law):
    """`jax.grad` through the tangent w.r.t. the parameters (thickness, pressure) and the
    increment: the kernel's derivative rule is the JAX element's, and equals a central
    difference of the kernel's own values."""
    law, model, params, state, delta = _problem(law)
    w = jnp.asarray(np.random.default_rng(5).normal(size=model.pattern.nnz))
    lam = jnp.asarray(0.7)

    def J(t, p, kernel):
        pp = eqx.tree_at(lambda q: (q.thickness, q.pressure), params, (t, p))
        _, K = shell.residual_and_tangent(model, state, pp, lam, delta, kernel=kernel)
        return w @ K

    t0, p0 = jnp.asarray(0.4), jnp.asarray(2e-3)
    g1 = jax.jit(jax.grad(lambda t, p: J(t, p, "native"), argnums=(0, 1)))(t0, p0)
    g0 = jax.jit(jax.grad(lambda t, p: J(t, p, "jax"), argnums=(0, 1)))(t0, p0)
    for a, b in zip(g1, g0):
        np.testing.assert_allclose(a, b, rtol=1e-12)
    Jn = jax.jit(lambda t: J(t, p0, "native"))
    h = 1e-5
    fd = (Jn(t0 + h) - Jn(t0 - h)) / (2 * h)
    np.testing.assert_allclose(g1[0], fd, rtol=1e-6)
    # reverse mode through the residual w.r.t. the orientation (the design gradient's VJP)
    v = jnp.asarray(np.random.default_rng(6).normal(size=model.n_dofs))
    Ja = lambda a, kernel: v @ shell.residual(model, state, eqx.tree_at(lambda q: q.a, params, a),
                                              lam, delta, kernel=kernel)
    ga1 = jax.jit(jax.grad(lambda a: Ja(a, "native")))(params.a)
    ga0 = jax.jit(jax.grad(lambda a: Ja(a, "jax")))(params.a)
    np.testing.assert_allclose(ga1, ga0, rtol=0, atol=1e-12 * np.abs(ga0).max())


def test_native_refused_for_mitc3plus_and_bad_kernel_names():
    m, a, mat = _tube("svk")
    model = shell.ShellModel.build(m, [shell.clamped("clamped")], element="mitc3+")
    params = model.init_params(mat, 0.4, a=a, pressure=2e-3)
    state = model.initial_state(params)
    d = jnp.zeros(model.n_dofs)
    with pytest.raises(ValueError, match="kernel='native' needs the MITC3 element"):
        shell.residual_and_tangent(model, state, params, 0.5, d, kernel="native")
    with pytest.raises(ValueError, match="kernel must be 'auto', 'jax' or 'native'"):
        shell.residual_and_tangent(model, state, params, 0.5, d, kernel="fortran")
    with pytest.raises(ValueError, match="residual: kernel='native' needs the MITC3"):
        shell.residual(model, state, params, 0.5, d, kernel="native")
    assert not _native.use_native("mitc3+")


def test_missing_compiler_falls_back_with_one_warning(monkeypatch, tmp_path):
    """Without a C++ compiler the build reports why, `use_native` warns once and the tangent
    comes from the JAX element."""
    from jaxmorph import native

    raw = native._load.__wrapped__
    build = lambda: raw(_native._SOURCE, tuple(_native._SYMBOLS.items()))
    monkeypatch.setattr(native, "_compiler", lambda: None)
    monkeypatch.setenv(native.DIR_ENV, str(tmp_path))
    ok, reason = build()
    assert not ok and "no C++ compiler" in reason
    monkeypatch.setattr(native, "_load", lambda source, targets: (ok, reason))
    monkeypatch.setattr(native, "_warned", set())
    with pytest.warns(RuntimeWarning, match="compiled shell kernel.*unavailable.*no C\\+\\+ compiler"):
        assert not _native.use_native("mitc3")
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert not _native.use_native("mitc3")  # once only
    monkeypatch.setenv(native.ENV, "off")
    assert build() == (False, "disabled by JAXMORPH_NATIVE=off")
