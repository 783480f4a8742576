"""Reaction–diffusion through diffrax (`simulate(..., integrator="diffrax")`) against the
hand-written steppers, and the linear-stage root finder of the IMEX (KenCarp4) path."""

import jax.numpy as jnp
import numpy as np
import optimistix as optx
import pytest

from jaxmorph import mesh, turing as T
from jaxmorph.turing._diffrax import LinearStageSolver

MODEL = T.TuringModel(diffusion=T.Diffusion(l_u=0.1, l_v=0.1))


@pytest.fixture(scope="module")
def tube_op():
    m = mesh.closed_tube(80.0, 5.0, n_circ=12)
    fibre = T.helical_fibres(m, np.pi / 4)
    op = T.surface_operator(m, fibre, MODEL)
    return op, T.initial_state(op.n_nodes, MODEL.kinetics, seed=0), m, fibre


def test_diffrax_euler_is_the_hand_stepper_at_fixed_step(tube_op):
    op, x0, *_ = tube_op
    dt = T.stable_time_step(op, MODEL.kinetics)
    kw = dict(scheme="explicit", dt=dt, t_max=300 * dt, chunk=120, tol=0.0)
    hand = T.simulate(op, MODEL.kinetics, x0, **kw)
    dfx = T.simulate(op, MODEL.kinetics, x0, integrator="diffrax", **kw)
    assert hand.steps == dfx.steps == 300 and dfx.integrator == "diffrax"
    assert abs(hand.t - dfx.t) < 1e-9 * hand.t
    # the state has moved: the comparison is not between two copies of x0
    assert float(np.max(np.abs(hand.U - np.asarray(x0[0])))) > 1e-3
    np.testing.assert_allclose(dfx.U, hand.U, rtol=0, atol=1e-10)
    np.testing.assert_allclose(dfx.V, hand.V, rtol=0, atol=1e-10)


def test_kencarp_reaches_the_steady_pattern_of_the_imex_stepper(tube_op):
    op, x0, m, fibre = tube_op
    hand = T.simulate(op, MODEL.kinetics, x0, scheme="imex", dt=2.0, t_max=5000.0, t_min=1000.0,
                      tol=1e-5)
    # through the pattern stage's entry point (same defaults, same seeded noise)
    run = T.run_pattern(m, fibre, MODEL, integrator="diffrax")
    dfx = run["result"]
    assert dfx.summary()["integrator"] == "diffrax"
    assert hand.converged and dfx.converged and not dfx.diverged
    assert dfx.t >= 1000.0 and dfx.solver == "cg"
    # a steady state by the independent measure, and a pattern (not the homogeneous state)
    x = jnp.stack([jnp.asarray(dfx.U), jnp.asarray(dfx.V)])
    assert float(T.steady_residual(op, MODEL.kinetics, x)) < 1e-5
    assert float(np.std(dfx.U)) > 0.5
    # the same pattern as the hand-written IMEX-Euler run from the same noise
    assert np.corrcoef(dfx.U, hand.U)[0, 1] > 0.9999
    assert float(np.max(np.abs(dfx.U - hand.U))) < 1e-2 * float(np.ptp(hand.U))
    # adaptive: far fewer (accepted) steps than the fixed-dt run
    assert dfx.steps < hand.steps


def _stage_root(op, g, start=0.0):
    solver = LinearStageSolver(op, T.imex_factory(op, "cg")[0])
    sol = optx.root_find(lambda k, _: g(k), solver, jnp.full((2, op.n_nodes), start),
                         throw=False, max_steps=4)
    return sol


def test_linear_stage_solver_solves_the_affine_stage_in_one_step(tube_op):
    op, *_ = tube_op
    b = jnp.sin(jnp.arange(2 * op.n_nodes, dtype=jnp.float64).reshape(2, -1))
    c = 3.7  # the stage's gamma * h, unknown to the solver
    g = lambda k: k - c * T.diffusion_rate(op, k) - b  # noqa: E731  (I + c M⁻¹K) k = b
    sol = _stage_root(op, g)
    assert sol.result == optx.RESULTS.successful and int(sol.stats["num_steps"]) == 1
    assert float(jnp.max(jnp.abs(g(sol.value)))) < 1e-8 * float(jnp.max(jnp.abs(b)))
    # a Jacobian of another form (here 1.3 I at k = 1) is refused: diffrax then rejects the step
    bad = lambda k: k + 0.1 * k**3 - b  # noqa: E731
    assert _stage_root(op, bad, start=1.0).result != optx.RESULTS.successful


def test_bad_integrator_and_grid_operator_are_refused(tube_op):
    op, *_ = tube_op
    with pytest.raises(ValueError, match="integrator must be one of"):
        T.simulate(op, MODEL.kinetics, integrator="scipy", t_max=1.0)
    grid = T.periodic_grid(8, 8, 8.0, 8.0)
    fib = jnp.tile(jnp.array([1.0, 0.0, 0.0]), (grid.n_nodes, 1))
    gop = T.grid_operator(T.surface_operator(grid, fib, MODEL), grid)
    with pytest.raises(ValueError, match="GridOperator"):
        T.simulate(gop, MODEL.kinetics, integrator="diffrax", scheme="explicit", dt=0.01,
                   t_max=0.1)
