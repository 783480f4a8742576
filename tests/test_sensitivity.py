"""Gradient-check suite: implicit-differentiation autodiff vs the hand-written adjoint vs central
finite differences, for every objective and orientation parameterisation, in the linear regime
(a slightly pressurised composite tube) and the strongly nonlinear one (a composite strip rolled
by an end moment through a large rotation)."""

import equinox as eqx
import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmorph import linalg, materials, mesh, shell
from jaxmorph import sensitivity as S
from jaxmorph.design import (EnclosedVolume, NodeDisplacement, NodeDistance, TargetPositions,
                             orientation)
from jaxmorph.testing import check_gradient

# Tight Newton tolerances: the finite differences divide the solve error by the step.
OPTS = S.NewtonOptions(n_steps=4, rtol=1e-13, atol=1e-13, max_iter=30, stall_rtol=1e-7)
PARAMETERISATIONS = ["tensor", "tensor-projected", "vector", "double-angle", "angle"]
FD_STEPS = (1e-3, 1e-4, 1e-5)


class Problem:
    """A model, its parameters, compiled forward / autodiff / hand-written kernels, objectives."""

    def __init__(self, m, bcs, params_fn, objectives, theta):
        self.mesh = m
        self.model = shell.ShellModel.build(m, bcs)
        self.solver = linalg.DenseLU(self.model.pattern)
        self.frames = mesh.node_frames(m, reference=(1.0, 0.0, 0.0) if not m.closed else (0, 0, 1.0))
        self.params = params_fn(self.model)
        self.objectives = objectives
        self.theta = theta
        model, solver = self.model, self.solver

        @eqx.filter_jit
        def forward(a, params, guess=None):
            return S.equilibrium(eqx.tree_at(lambda p: p.a, params, a), model, solver, OPTS,
                                 guess)

        @eqx.filter_jit
        def autodiff(a, params, state_bar):  # (∂state/∂a)ᵀ state_bar via implicit differentiation
            _, vjp = jax.vjp(lambda aa: forward(aa, params), a)
            return vjp(state_bar)[0]

        @eqx.filter_jit
        def hand(a, params, state, state_bar):
            p = eqx.tree_at(lambda q: q.a, params, a)
            fact = S.tangent_factorisation(p, model, solver, state)
            lam = S.adjoint_vector(model, state, solver, fact, state_bar)
            return -S.orientation_cotangent(model, p, state, lam)

        self.forward, self.autodiff, self.hand = forward, autodiff, hand
        self._cache = {}

    def state(self, a):
        """Converged state for orientation tensors `a`; after the first, warm-started from it
        (finite-difference neighbours converge in a few Newton iterations)."""
        key = np.asarray(a).tobytes()
        if key not in self._cache:
            guess = next(iter(self._cache.values())) if self._cache else None
            self._cache[key] = self.forward(a, self.params, guess)
        return self._cache[key]

    def gradients(self, par, x, objective):
        """(autodiff, hand-written) gradients of `objective` w.r.t. the design `x`."""
        a, a_vjp = jax.vjp(lambda y: par.tensor(y, self.frames), x)
        st = self.state(a)
        st_bar = jax.grad(objective)(st, self.params)
        g_auto = a_vjp(self.autodiff(a, self.params, st_bar))[0]
        g_hand = par.tensor_vjp(x, self.frames, self.hand(a, self.params, st, st_bar))
        return g_auto, g_hand

    def value(self, par, objective):
        return lambda x: objective(self.state(par.tensor(x, self.frames)), self.params)


@pytest.fixture(scope="module")
def tube():
    m = mesh.closed_tube(20.0, 4.0, 10, n_axial=5)
    composite = shell.StVenantKirchhoff(materials.rule_of_mixtures())
    z = np.asarray(m.points[:, 2])
    # A target well away from the (tiny) linear-regime deformation, so the mismatch gradient is
    # not a cancellation of two nearly equal terms.
    target = np.asarray(m.points)[np.asarray(m.node_sets["tip_ring"])] + np.array([0.5, 0.2, 0.3])
    objectives = {
        "tip displacement": NodeDisplacement(m, "tip_center", (0.3, 0.2, 1.0)),
        "node distance": NodeDistance(m, "line_0", "line_180"),
        "target mismatch": TargetPositions(m, "tip_ring", target),
        "enclosed volume": EnclosedVolume(m),
    }
    return Problem(m, [shell.clamped("clamped")],
                   lambda model: model.init_params(composite, thickness=0.4, pressure=2e-5),
                   objectives, jnp.asarray(0.6 + 0.4 * np.sin(z / 7.0)))


@pytest.fixture(scope="module")
def strip():
    L, b = 10.0, 1.0
    m = mesh.flat_sheet(L, b, 10, 2)
    composite = shell.StVenantKirchhoff(materials.rule_of_mixtures())
    tip = np.asarray(m.node_sets["x1"])
    moments = np.zeros((m.n_nodes, 3))
    moments[tip, 1] = -0.01 / len(tip)  # about −y: the strip curls up towards +z (~95°)
    objectives = {
        "tip displacement": NodeDisplacement(m, "x1", (-1.0, 0.0, 0.6)),
        "node distance": NodeDistance(m, "x0", "x1"),
        "target mismatch": TargetPositions(m, "x1", np.tile([[6.0, 0.5, 5.0]], (len(tip), 1))
                                           + np.c_[np.zeros(len(tip)), np.linspace(-.5, .5, len(tip)), np.zeros(len(tip))]),
    }
    x = np.asarray(m.points[:, 0])
    return Problem(m, [shell.clamped("x0")],
                   lambda model: model.init_params(composite, thickness=0.5, moments=moments),
                   objectives, jnp.asarray(0.1 + 0.3 * x / L))


def _design(problem, name):
    par = orientation(name)
    return par, par.from_angle(problem.theta, problem.frames)


def test_strip_is_strongly_nonlinear(strip):
    par, x = _design(strip, "angle")
    st = strip.state(par.tensor(x, strip.frames))
    tip = np.asarray(strip.mesh.node_sets["x1"])
    d = np.asarray(st.directors[tip]).mean(0)
    rotation = np.arccos(np.clip(d[2], -1, 1))  # initial director +z
    assert rotation > 1.0  # > 57°: large rotation, far from the linear regime
    u = np.asarray(st.x[tip] - strip.params.X[tip]).mean(0)
    assert np.linalg.norm(u) > 1.0  # and a tip displacement of 10 % of the length and more


def test_tube_is_in_the_linear_regime(tube):
    # Doubling the (tiny) pressure doubles the tip displacement vector, to 0.1 %.
    par, x = _design(tube, "angle")
    a = par.tensor(x, tube.frames)
    tip = np.asarray(tube.mesh.node_sets["tip_center"])
    u1 = np.asarray(tube.state(a).x[tip] - tube.params.X[tip])
    p2 = eqx.tree_at(lambda p: p.pressure, tube.params, 2 * tube.params.pressure)
    u2 = np.asarray(tube.forward(a, p2).x[tip] - tube.params.X[tip])
    assert np.linalg.norm(u2 - 2 * u1) <= 1e-3 * np.linalg.norm(2 * u1)


@pytest.mark.parametrize("name", PARAMETERISATIONS)
@pytest.mark.parametrize("which", ["tube", "strip"])
def test_autodiff_equals_hand_written_adjoint(request, which, name):
    problem = request.getfixturevalue(which)
    par, x = _design(problem, name)
    for label, obj in problem.objectives.items():
        g_auto, g_hand = problem.gradients(par, x, obj)
        rel = float(jnp.linalg.norm(g_auto - g_hand) / jnp.linalg.norm(g_auto))
        assert rel <= 1e-8, (label, rel)


@pytest.mark.parametrize("name", PARAMETERISATIONS)
@pytest.mark.parametrize("which", ["tube", "strip"])
def test_gradients_match_central_differences(request, which, name):
    problem = request.getfixturevalue(which)
    par, x = _design(problem, name)
    for label, obj in problem.objectives.items():
        g_auto, g_hand = problem.gradients(par, x, obj)
        f = problem.value(par, obj)
        for g in (g_auto, g_hand):
            rep = check_gradient(f, x, grad=g, steps=FD_STEPS, n_directions=1, seed=7)
            assert rep.passed(1e-5), f"{which}/{name}/{label}\n{rep}"


def test_gradients_wrt_pressure_material_and_coordinates(tube):
    """`jax.grad` through the equilibrium w.r.t. pressure, a modulus and node coordinates."""
    par, x = _design(tube, "angle")
    a = par.tensor(x, tube.frames)
    obj = tube.objectives["tip displacement"]
    model, solver = tube.model, tube.solver
    base = tube.state(a)

    def J(q, guess=None):
        p, E1, X = q
        params = eqx.tree_at(lambda r: (r.a, r.pressure, r.material.constants.E1, r.X),
                             tube.params, (a, p, E1, X))
        return obj(S.equilibrium(params, model, solver, OPTS, guess), params)

    q0 = (tube.params.pressure, tube.params.material.constants.E1, tube.params.X)
    g = jax.jit(jax.grad(J))(q0)
    flat, unravel = jax.flatten_util.ravel_pytree(q0)
    g_flat = jax.flatten_util.ravel_pytree(g)[0]
    f = jax.jit(lambda v: J(unravel(v), base))  # warm-started finite-difference solves
    scale = np.concatenate([[1e-5], [1.0], np.full(flat.size - 2, 0.1)])  # per-variable units
    rep = check_gradient(lambda v: f(flat + scale * v), jnp.zeros_like(flat), grad=g_flat * scale,
                         steps=FD_STEPS, n_directions=2, seed=3)
    assert rep.passed(1e-5), str(rep)
    assert float(g[0]) != 0.0 and float(g[1]) != 0.0


def test_vmap_over_designs_matches_one_by_one(tube):
    par, x = _design(tube, "angle")
    xs = jnp.stack([x, x + 0.3])
    model, solver, params = tube.model, tube.solver, tube.params

    def tip(xx):
        st = S.equilibrium(eqx.tree_at(lambda p: p.a, params, par.tensor(xx, tube.frames)),
                           model, solver, OPTS)
        return tube.objectives["tip displacement"](st, params)

    batched = jax.jit(jax.vmap(jax.value_and_grad(tip)))(xs)
    for k in range(2):
        f = tube.value(par, tube.objectives["tip displacement"])
        assert float(batched[0][k]) == pytest.approx(float(f(xs[k])), rel=1e-10)
        g_auto, _ = tube.gradients(par, xs[k], tube.objectives["tip displacement"])
        np.testing.assert_allclose(batched[1][k], g_auto, rtol=1e-8, atol=1e-14)


def test_failed_equilibrium_raises_instead_of_returning_nan(tube):
    model, solver = tube.model, tube.solver
    bad = S.NewtonOptions(n_steps=1, max_iter=1, max_halvings=0, rtol=1e-13)
    par, x = _design(tube, "angle")
    params = eqx.tree_at(lambda p: (p.a, p.pressure), tube.params, (par.tensor(x, tube.frames), 0.05))
    with pytest.raises(Exception, match="equilibrium: Newton could not reach load factor 1"):
        jax.block_until_ready(eqx.filter_jit(S.equilibrium)(params, model, solver, bad))


# ----------------------------------------------------------------- the public checking utility


def test_check_gradient_accepts_a_right_and_rejects_a_wrong_gradient():
    f = lambda x: jnp.sum(jnp.sin(x) * x**2)
    x = jnp.linspace(-1.0, 2.0, 7)
    good = check_gradient(f, x)
    assert good.passed(1e-8)
    assert np.all((good.best_step >= 1e-6) & (good.best_step <= 1e-3))
    wrong = check_gradient(f, x, grad=jax.grad(f)(x) * (1 + 1e-3))
    assert not wrong.passed(1e-5)
    assert "best" in str(good)
    with pytest.raises(ValueError, match="shape"):
        check_gradient(f, x, grad=jnp.zeros(3))


class _QuadraticLaw(shell.AbstractShellMaterial):
    """A law with only an energy (the default `prepare` and AD stress path)."""

    mu: jax.Array

    def energy_density(self, E, frame, a):
        return self.mu * (jnp.sum(E * E) + 3.0 * jnp.sum(a * E) ** 2)


def test_material_virtual_work_gradient_is_the_residual_vjp(tube):
    """`material_virtual_work`'s gradient w.r.t. the orientation and the law's parameters (the
    design gradient's backward pass) equals `jax.vjp` of the residual w.r.t. them, for SVK, the
    per-element Neo-Hookean print law, the print's stripe laminate (its jump solve held, one
    differentiated step) and a law given by its energy alone, at a deformed state."""
    from jaxmorph import verify

    par, x = _design(tube, "angle")
    a = par.tensor(x, tube.frames)
    model = tube.model
    M = tube.mesh.triangles.shape[0]
    laws = {
        "svk": tube.params.material,
        "neo-hookean": verify.NeoHookeanShell(jnp.linspace(0.02, 0.6, M), jnp.full(M, 0.5)),
        "energy only": _QuadraticLaw(jnp.asarray(0.8)),
        "stripe laminate": verify.StripeLaminate.of(*verify.modulus_ratio_materials(20.0), 0.4),
    }
    lam = jnp.where(model.fixed, 0.0,
                    jax.random.normal(jax.random.PRNGKey(1), (model.n_dofs,)))
    one, zero = jnp.asarray(1.0), jnp.zeros(model.n_dofs)
    # the identity holds at any state: one deformed state (the SVK equilibrium) for every law
    state = S.equilibrium(eqx.tree_at(lambda p: (p.a, p.pressure), tube.params, (a, 2e-3)),
                          model, tube.solver, OPTS)
    for name, law in laws.items():
        params = eqx.tree_at(lambda p: (p.a, p.material), tube.params, (a, law))
        params = eqx.tree_at(lambda p: p.pressure, params, 2e-3)
        diff = lambda p: (p.a, p.material)

        def via_residual(q):
            p = eqx.tree_at(diff, params, q)
            return jnp.dot(lam, shell.free_residual(model, state, p, one, zero))

        def via_work(q):
            return shell.material_virtual_work(model, state, eqx.tree_at(diff, params, q), lam)

        # jitted: eager `jax.grad` of the scanned element map compiles ≈ 800 one-op programs
        g_ref = jax.jit(jax.grad(via_residual))(diff(params))
        g = jax.jit(jax.grad(via_work))(diff(params))
        ref_flat = jax.flatten_util.ravel_pytree(g_ref)[0]
        flat = jax.flatten_util.ravel_pytree(g)[0]
        assert float(jnp.max(jnp.abs(ref_flat))) > 1e-6, name
        assert float(jnp.max(jnp.abs(flat - ref_flat))) < 1e-10 * float(jnp.max(jnp.abs(ref_flat))), name
    plus = shell.ShellModel.build(tube.mesh, [shell.clamped("clamped")], element="mitc3+")
    with pytest.raises(ValueError, match="needs the MITC3 element"):
        shell.material_virtual_work(plus, state, params, lam)


def test_two_program_gradient_equals_the_equilibriums(tube):
    """`equilibrium_for_adjoint` (state, info, factorisation, element data) and `converged`
    (a later program: no second solve, the element data held) give `jax.grad` of
    `equilibrium`'s, with and without the forward's `prepared` (the design runner passes it:
    no second `shell.prepare` in its gradient program)."""
    model, solver, params = tube.model, tube.solver, tube.params
    par, x = _design(tube, "angle")
    obj = tube.objectives["target mismatch"]
    with_a = lambda y: eqx.tree_at(lambda p: p.a, params, par.tensor(y, tube.frames))  # noqa: E731

    def J_one(y):
        p = with_a(y)
        return obj(S.equilibrium(p, model, solver, OPTS), p)

    st, info, fact, prepared = S.equilibrium_for_adjoint(with_a(x), model, solver, OPTS)
    assert bool(info.converged)

    def J_two(y, prep):
        p = with_a(y)
        return obj(S.converged(p, model, solver, st, fact, prep), p)

    # jitted, as the design runner runs them (eager `jax.grad` compiles ≈ 350 one-op programs)
    g1 = jax.jit(jax.grad(J_one))(x)
    for prep in (prepared, None):
        g2 = eqx.filter_jit(jax.grad(J_two))(x, prep)
        assert float(jnp.linalg.norm(g2 - g1) / jnp.linalg.norm(g1)) <= 1e-10
