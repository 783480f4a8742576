"""GCMMA (Svanberg 2007, Section 4): feasible, monotone iterates on the 5-segment beam, the
published optima, the conservative inner loop actually exercised, and the inner-loop invariant.
"""

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from jaxmorph.optim import GCMMA, MMA, Stopping, solve
from test_mma import BEAM_F, BEAM_X, TOY_LAM, TOY_X, beam, toy, truss, truss_compliances

_solve = eqx.filter_jit(solve)


def test_beam_feasible_monotone_to_optimum():
    sol = _solve(GCMMA(), beam, jnp.full(5, 5.0), 1.0, 10.0, Stopping(max_iter=60, kkt_tol=1e-6))
    assert bool(sol.converged)
    n = int(sol.iterations)
    h = sol.state.history
    viol = np.asarray(h.violation[: n + 1])
    f = np.asarray(h.f[: n + 1])
    # x0 = 5 lies on the constraint boundary (sum alpha / 125 = 1); every iterate stays feasible
    # up to the conservativity slack (0.5 * epsimin) and the subproblem accuracy
    assert viol.max() <= 1e-7, viol.max()
    # conservative approximations make the objective decrease monotonically, up to the slack
    # the conservativity test allows (f(x^) <= f~(x^) + 0.5 * epsimin = 5e-8)
    assert np.all(np.diff(f) <= 0.5 * GCMMA().epsimin), np.diff(f).max()
    assert np.sum(np.diff(f) < 0) >= 5
    np.testing.assert_allclose(np.asarray(sol.x), BEAM_X, atol=2e-5)
    np.testing.assert_allclose(float(sol.f), BEAM_F, rtol=1e-6)


def test_beam_mma_is_not_feasible_gcmma_is():
    # the contrast the reference describes: same start, MMA leaves the feasible set
    stop = Stopping(max_iter=5, kkt_tol=0.0)
    mma = _solve(MMA(), beam, jnp.full(5, 5.0), 1.0, 10.0, stop)
    gc = _solve(GCMMA(), beam, jnp.full(5, 5.0), 1.0, 10.0, stop)
    assert float(jnp.max(mma.state.history.violation)) > 1e-2
    assert float(jnp.max(gc.state.history.violation)) <= 1e-7


def test_inner_loop_runs_and_counts_evaluations():
    # each inner iteration costs one evaluation of fun: n_evals = 1 + sum(inner + 1)
    opt = GCMMA()
    s = opt.init(beam, jnp.full(5, 5.0), 1.0, 10.0)
    step = eqx.filter_jit(opt.update)
    inner = []
    for _ in range(8):
        s = step(beam, s)
        inner.append(int(s.method.inner_iterations))
        assert int(s.n_evals) == 1 + sum(i + 1 for i in inner)
    assert max(inner) >= 1, "the beam needs the inner loop (non-conservative first trials)"


def test_toy_and_truss():
    sol = _solve(GCMMA(), toy, jnp.array([4.0, 3.0, 2.0]), 0.0, 5.0,
                 Stopping(max_iter=60, kkt_tol=1e-6))
    assert bool(sol.converged)
    np.testing.assert_allclose(np.asarray(sol.x), TOY_X, atol=1e-6)
    np.testing.assert_allclose(np.asarray(sol.state.method.lam), TOY_LAM, atol=1e-5)
    opt = GCMMA(a=jnp.array([1.0, 1.0, 1.0, 0.0]), d=0.0)
    sol = _solve(opt, truss, jnp.ones(3), 0.001, 3.0, Stopping(max_iter=100, kkt_tol=1e-6))
    assert bool(sol.converged)
    np.testing.assert_allclose(np.asarray(sol.x), [0.75, 1.5, 0.75], atol=1e-5)
    np.testing.assert_allclose(np.asarray(truss_compliances(sol.x)), 8 / 9, atol=1e-6)


def _wall(x):
    # a bowl whose minimum (x = 4) lies beyond a region where the objective cannot be
    # evaluated (+inf for x_0 > 3.5, gradient 0: what a failed equilibrium returns in a design)
    f, df = jnp.sum((x - 4.0) ** 2), 2.0 * (x - 4.0)
    ok = x[0] <= 3.5
    return jnp.where(ok, f, jnp.inf), jnp.where(ok, df, 0.0)


def test_unevaluable_trial_points_shorten_the_step_and_are_never_accepted():
    from jaxmorph.optim import make_fun

    fun = make_fun(_wall, jac=True)
    sol = _solve(GCMMA(), fun, jnp.full(2, 1.0), 0.0, 5.0, Stopping(max_iter=30, kkt_tol=0.0))
    n = int(sol.iterations)
    f = np.asarray(sol.state.history.f[: n + 1])
    assert np.all(np.isfinite(f)) and np.all(np.diff(f) <= 1e-12)
    x = np.asarray(sol.x)
    # the iterate walks up to the edge of the evaluable region and stays inside it (the failed
    # trials carry no information, so it cannot find the way round the wall for x_1 alone)
    assert 3.3 < x[0] <= 3.5, x
    assert float(sol.f) < float(_wall(jnp.full(2, 3.3))[0])
    assert int(sol.state.n_evals) > n + 1  # trial points were rejected on the way
