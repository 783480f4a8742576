"""MMA (Svanberg 2007) on the published examples: toy problem, 5-segment cantilever beam, three-bar
min-max truss; subproblem solvers against each other; jit, vmap, float32 handling, bad input.

Reference values: /work/shared/reference/validation.md (Svanberg's examples, closed forms).
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmorph.optim import (
    MMA,
    Evaluation,
    Stopping,
    Subproblem,
    make_fun,
    minimize,
    solve,
    solve_dual,
    solve_interior_point,
)

# ---- problems -------------------------------------------------------------------------------

C1 = jnp.array([5.0, 2.0, 1.0])
C2 = jnp.array([3.0, 4.0, 3.0])


def toy(x):
    """Svanberg's toy problem with analytic gradients."""
    f = jnp.sum(x**2)
    g = jnp.stack([jnp.sum((x - C1) ** 2) - 9.0, jnp.sum((x - C2) ** 2) - 9.0])
    return Evaluation(f, g, 2.0 * x, jnp.stack([2.0 * (x - C1), 2.0 * (x - C2)]))


TOY_X = np.array([2.01751859, 1.78001144, 1.23750715])
TOY_F = 8.770245902792
TOY_LAM = np.array([0.42623975, 0.75957309])

ALPHA = jnp.array([61.0, 37.0, 19.0, 7.0, 1.0])


def beam_objective(x):
    return 0.0624 * jnp.sum(x)


def beam_constraint(x):
    return jnp.array([jnp.sum(ALPHA / x**3) - 1.0])


beam = make_fun(beam_objective, beam_constraint)
_S = np.sum(np.array([61.0, 37.0, 19.0, 7.0, 1.0]) ** 0.25)
BEAM_X = _S ** (1 / 3) * np.array([61.0, 37.0, 19.0, 7.0, 1.0]) ** 0.25
BEAM_F = 0.0624 * _S ** (4 / 3)

_R = jnp.array([[1.0, 1 / np.sqrt(2), 0.0], [0.0, 1 / np.sqrt(2), 1.0]])
_LOADS = jnp.array([[1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])


def truss_compliances(x):
    K = (_R * x) @ _R.T
    U = jnp.linalg.solve(K, _LOADS.T)
    return jnp.sum(_LOADS.T * U, axis=0)


truss = make_fun(lambda x: 0.0 * x[0],
                 lambda x: jnp.concatenate([truss_compliances(x), jnp.array([jnp.sum(x) - 3.0])]))

STOP = Stopping(max_iter=30, kkt_tol=1e-6)
_solve = eqx.filter_jit(solve)


def test_closed_forms_consistent():
    # the closed form of the beam satisfies its constraint with equality and gives f*
    assert abs(float(beam_constraint(jnp.asarray(BEAM_X))[0])) < 1e-12
    np.testing.assert_allclose(BEAM_X, [6.01601589, 5.30917386, 4.49432957, 3.50147497,
                                        2.15266533], atol=1e-8)
    assert abs(BEAM_F - 1.3399563606) < 1e-9


def test_toy_first_iterate_and_kkt_history():
    opt = MMA()
    sol = _solve(opt, toy, jnp.array([4.0, 3.0, 2.0]), 0.0, 5.0, Stopping(max_iter=11, kkt_tol=0.0))
    h = sol.state.history
    assert int(sol.iterations) == 11
    # iterate 1 as published: x ~ (2.3903, 1.8057, 0.9929), f0 ~ 9.9599
    np.testing.assert_allclose(float(h.f[1]), 9.9599, atol=1e-4)
    # Svanberg's reference code reaches ||KKT|| ~ 4.3e-7 after 11 iterations
    assert 2e-7 < float(h.kkt[11]) < 1e-6
    assert np.all(np.diff(np.asarray(h.kkt[1:8])) < 0), "KKT residual should fall steadily"
    np.testing.assert_allclose(np.asarray(sol.x), TOY_X, atol=2e-8)
    np.testing.assert_allclose(float(sol.f), TOY_F, rtol=1e-7)
    np.testing.assert_allclose(np.asarray(sol.state.method.lam), TOY_LAM, atol=1e-6)


def test_toy_first_iterate_x():
    opt = MMA()
    s0 = opt.init(toy, jnp.array([4.0, 3.0, 2.0]), 0.0, 5.0)
    s1 = eqx.filter_jit(opt.update)(toy, s0)
    np.testing.assert_allclose(np.asarray(s1.x), [2.3903, 1.8057, 0.9929], atol=1e-4)
    assert s1.x.dtype == jnp.float64


def test_beam_optimum_from_infeasible_iterates():
    sol = _solve(MMA(), beam, jnp.full(5, 5.0), 1.0, 10.0, STOP)
    assert bool(sol.converged)
    np.testing.assert_allclose(np.asarray(sol.x), BEAM_X, atol=2e-5)
    # f within the subproblem's relaxation (epsimin = 1e-7) of the closed form
    np.testing.assert_allclose(float(sol.f), BEAM_F, rtol=1e-6)
    n = int(sol.iterations)
    viol = np.asarray(sol.state.history.violation[: n + 1])
    assert viol.max() > 1e-2, "MMA approaches the beam optimum through infeasible iterates"
    assert viol[-1] < 1e-6


def test_three_bar_truss_min_max():
    # min z + 1000 sum y  s.t.  c_i(x) - z - y_i <= 0 (i=1..3), sum x - 3 <= 0
    opt = MMA(a=jnp.array([1.0, 1.0, 1.0, 0.0]), d=0.0)
    sol = _solve(opt, truss, jnp.ones(3), 0.001, 3.0, Stopping(max_iter=100, kkt_tol=1e-6))
    assert bool(sol.converged)
    np.testing.assert_allclose(np.asarray(sol.x), [0.75, 1.5, 0.75], atol=1e-5)
    np.testing.assert_allclose(np.asarray(truss_compliances(sol.x)), 8 / 9, atol=1e-6)
    np.testing.assert_allclose(float(sol.state.method.z), 8 / 9, atol=1e-6)
    assert float(jnp.max(sol.state.method.y)) < 1e-6


def _random_subproblem(key, n, m, offset=-0.1):
    k = jax.random.split(key, 6)
    x = jax.random.uniform(k[0], (n,), minval=0.2, maxval=0.8)
    low, upp = x - 0.5, x + 0.5
    alpha = jnp.maximum(0.0, low + 0.1 * (x - low))
    beta = jnp.minimum(1.0, upp - 0.1 * (upp - x))
    df = jax.random.normal(k[1], (n,))
    dg = jax.random.normal(k[2], (m, n))

    def pq(d):
        return (upp - x) ** 2 * (1.001 * jnp.maximum(d, 0) + 0.001 * jnp.maximum(-d, 0) + 1e-5), (
            x - low
        ) ** 2 * (0.001 * jnp.maximum(d, 0) + 1.001 * jnp.maximum(-d, 0) + 1e-5)

    p0, q0 = pq(df)
    P, Q = pq(dg)
    gval = 0.3 * jax.random.normal(k[3], (m,)) + offset
    r = gval - (P @ (1 / (upp - x)) + Q @ (1 / (x - low)))
    r0 = jnp.asarray(0.0)
    return Subproblem(p0, q0, P, Q, r0, r, low, upp, alpha, beta, jnp.asarray(1.0),
                      jnp.zeros(m), jnp.full((m,), 1000.0), jnp.ones(m))


@pytest.mark.parametrize("n,m,offset", [(60, 3, -0.1), (60, 3, 50.0)])
def test_dual_subproblem_matches_interior_point(n, m, offset):
    # offset 50: the constraints cannot be met within the move limits, so y > 0 and lam > c
    # (the dual's curvature kink at lam = c is crossed)
    sp = _random_subproblem(jax.random.PRNGKey(n + m), n, m, offset)
    ip = jax.jit(solve_interior_point, static_argnames="epsimin")(sp, epsimin=1e-11)
    du = jax.jit(solve_dual)(sp)
    np.testing.assert_allclose(np.asarray(du.x), np.asarray(ip.x), atol=2e-6)
    np.testing.assert_allclose(np.asarray(du.lam), np.asarray(ip.lam), atol=1e-5)
    # both solutions satisfy the approximated constraints to the relaxation accuracy
    np.testing.assert_allclose(np.asarray(du.y), np.asarray(ip.y), atol=1e-5)
    for s in (ip, du):
        _, g = sp.approximations(s.x)
        assert float(jnp.max(g - s.y)) < 1e-6
    if offset > 0:
        assert float(jnp.min(ip.y)) > 1.0 and float(jnp.min(ip.lam)) > 1000.0


def test_iterates_match_mmapy():
    # independent implementation (Svanberg's MMA in NumPy, an optional peer): same iterates
    mmapy = pytest.importorskip("mmapy")
    n, m, k = 5, 1, 8
    col = lambda v: np.asarray(v, np.float64).reshape(-1, 1)  # noqa: E731
    x = col(np.full(n, 5.0))
    xmin, xmax = col(np.ones(n)), col(np.full(n, 10.0))
    xold1, xold2, low, upp = x.copy(), x.copy(), xmin.copy(), xmax.copy()
    ours = MMA().init(beam, jnp.full(n, 5.0), 1.0, 10.0)
    step = eqx.filter_jit(MMA().update)
    for it in range(1, k + 1):
        ev = beam(jnp.asarray(x[:, 0]))
        out = mmapy.mmasub(m, n, it, x, xmin, xmax, xold1, xold2, float(ev.f), col(ev.df),
                           col(ev.g), np.asarray(ev.dg), low, upp, 1.0, np.zeros((m, 1)),
                           np.full((m, 1), 1000.0), np.ones((m, 1)), move=0.5)
        xold2, xold1, x, low, upp = xold1, x, out[0], out[9], out[10]
        ours = step(beam, ours)
        np.testing.assert_allclose(np.asarray(ours.x), x[:, 0], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(np.asarray(ours.method.lam), out[3][:, 0], rtol=1e-6)


def test_dual_path_on_toy():
    sol = _solve(MMA(subproblem="dual"), toy, jnp.array([4.0, 3.0, 2.0]), 0.0, 5.0, STOP)
    assert bool(sol.converged)
    np.testing.assert_allclose(np.asarray(sol.x), TOY_X, atol=2e-8)
    np.testing.assert_allclose(np.asarray(sol.state.method.lam), TOY_LAM, atol=1e-6)


def test_vmap_each_problem_stops_on_its_own():
    # beams with scaled constraint coefficients: different optima, different iteration counts
    scales = jnp.array([1.0, 0.3, 2.0])

    def one(scale, x0):
        fun = make_fun(beam_objective, lambda x: jnp.array([jnp.sum(scale * ALPHA / x**3) - 1.0]))
        return solve(MMA(), fun, x0, 1.0, 10.0, STOP)

    x0s = jnp.stack([jnp.full(5, 5.0), jnp.full(5, 4.0), jnp.full(5, 7.0)])
    batched = jax.jit(jax.vmap(one))(scales, x0s)
    iters = []
    for i in range(3):
        single = jax.jit(one)(scales[i], x0s[i])
        iters.append(int(single.iterations))
        assert int(batched.iterations[i]) == int(single.iterations)
        np.testing.assert_allclose(np.asarray(batched.x[i]), np.asarray(single.x), rtol=1e-10)
        assert bool(batched.converged[i])
        # closed form of the scaled beam: x_j = (sum (s a)^(1/4))^(1/3) (s a_j)^(1/4)
        sa = float(scales[i]) * np.array([61.0, 37.0, 19.0, 7.0, 1.0])
        xs = np.clip(np.sum(sa**0.25) ** (1 / 3) * sa**0.25, 1.0, 10.0)
        if np.all((xs > 1.0) & (xs < 10.0)):
            np.testing.assert_allclose(np.asarray(single.x), xs, atol=1e-4)
    assert len(set(iters)) > 1, "the batch should contain problems needing different counts"


def test_float32_promoted_with_warning():
    with pytest.warns(UserWarning, match="float64"):
        s = MMA().init(toy, jnp.array([4.0, 3.0, 2.0], jnp.float32), 0.0, 5.0)
    assert s.x.dtype == jnp.float64 and s.lower.dtype == jnp.float64


def test_bad_input():
    with pytest.raises(ValueError, match="finite lower and upper"):
        MMA().init(toy, jnp.ones(3), None, 5.0)
    with pytest.raises(ValueError, match="within"):
        MMA().init(toy, jnp.array([6.0, 1.0, 1.0]), 0.0, 5.0)
    with pytest.raises(ValueError, match="lower < upper"):
        MMA().init(toy, jnp.ones(3), 2.0, 1.0)
    with pytest.raises(ValueError, match="move"):
        MMA(move=1.5)
    with pytest.raises(ValueError, match="subproblem"):
        MMA(subproblem="newton")
    with pytest.raises(ValueError, match="a = 0"):
        MMA(subproblem="dual", a=1.0)
    with pytest.raises(ValueError, match="must return"):
        MMA().init(lambda x: (x, x), jnp.ones(3), 0.0, 5.0)
    with pytest.raises(ValueError, match="unknown method"):
        minimize(beam_objective, jnp.full(5, 5.0), 1.0, 10.0, method="simplex")


def test_unconstrained_m0_gcmma():
    # m = 0 (no constraints): a convex quadratic with its minimum inside the box. Plain MMA
    # ends in a small oscillation here once the asymptotes reach their 0.01 * range bound; the
    # conservative GCMMA converges. The conservativity test is exact (tol 0): with the default
    # slack 0.5 * epsimin = 5e-8 on f ~ |dx|^2, approximations that undershoot by less than the
    # slack are accepted and the iterates wander at |dx| ~ 1e-4.
    target = jnp.array([0.3, -0.2, 0.7])
    sol = minimize(lambda x: jnp.sum((x - target) ** 2), jnp.zeros(3), -1.0, 1.0,
                   method="gcmma", max_iter=60, options=dict(conservative_tol=0.0))
    assert bool(sol.converged)
    assert sol.g.shape == (0,)
    np.testing.assert_allclose(np.asarray(sol.x), np.asarray(target), atol=1e-6)


def test_kkt_residual_at_published_kkt_point():
    # Svanberg's toy problem: at x*, lam* the residual of the extended problem's KKT system is
    # zero up to the 8 published digits; elsewhere it is not
    from jaxmorph.optim import MMAState, kkt_residual

    x = jnp.asarray(TOY_X)
    ev = toy(x)
    lam = jnp.asarray(TOY_LAM)
    zn, z0 = jnp.zeros(3), jnp.zeros(())
    mult = MMAState(xold1=x, xold2=x, low=x, upp=x, y=jnp.zeros(2), z=z0, lam=lam, xsi=zn,
                    eta=zn, mu=1000.0 - lam, zet=jnp.ones(()), s=-ev.g,
                    subproblem_iterations=jnp.zeros((), jnp.int32),
                    inner_iterations=jnp.zeros((), jnp.int32))
    args = (jnp.zeros(3), jnp.full(3, 5.0), jnp.asarray(1.0), jnp.zeros(2), jnp.full(2, 1000.0),
            jnp.ones(2))
    r = float(kkt_residual(ev, x, *args[:2], *args[2:], mult))
    assert r < 1e-7, r
    # at a perturbed point the stationarity row alone is ~ 2e-3 * (1 + sum lam)
    xp = x + 1e-3
    r_off = float(kkt_residual(toy(xp), xp, *args[:2], *args[2:],
                               eqx.tree_at(lambda m: m.s, mult, -toy(xp).g)))
    assert r_off > 1e-3


def _v_shaped(x):
    """`f = Σ sqrt(1e-8 + (x − 0.3)²)`: gradient ±1 except within 1e-4 of the minimum, so MMA
    steps to its move limits every iteration and straddles the minimum (the 2-cycle of the quick
    C design)."""
    r = jnp.sqrt(1e-8 + (x - 0.3) ** 2)
    return Evaluation(jnp.sum(r), jnp.zeros((0,)), (x - 0.3) / r, jnp.zeros((0, x.shape[0])))


@pytest.mark.parametrize("asymin, bound", [(0.01, None), (1e-4, 2e-4)])
def test_asymptote_clamp_sets_the_size_of_the_final_cycle(asymin, bound):
    """With Svanberg's clamp (0.01 of the range) the iterates end in a 2-cycle of step
    (1 − albefa) · 0.01 · range about the minimum; a smaller `asymin` lets it contract."""
    opt = MMA(asymin=asymin, subproblem="dual")
    x0 = jnp.full((3,), -0.8)
    sol = jax.jit(lambda x: solve(opt, _v_shaped, x, -1.0, 1.0, Stopping(max_iter=80)))(x0)
    err = float(jnp.max(jnp.abs(sol.x - 0.3)))
    if bound is None:
        assert err > 2e-3, err  # stuck: |x − 0.3| stays of the order of 0.9 · 0.01 · 2 / 2
    else:
        assert err < bound, err


class _ToyWithValues(eqx.Module):
    """Svanberg's toy problem as an objective that also offers `values` (no gradients)."""

    def __call__(self, x):
        return toy(x)

    def values(self, x):
        ev = toy(x)
        return ev.f, ev.g


def test_gcmma_trial_points_without_gradients():
    """An objective with `values` gets the same GCMMA iterates: the trial points' gradients
    never enter the conservativity test, only the accepted point's (evaluated in full)."""
    from jaxmorph.optim import GCMMA

    x0 = jnp.array([4.0, 3.0, 2.0])
    stop = Stopping(max_iter=8)
    plain = jax.jit(lambda x: solve(GCMMA(), toy, x, 0.0, 5.0, stop))(x0)
    lazy = jax.jit(lambda x: solve(GCMMA(), _ToyWithValues(), x, 0.0, 5.0, stop))(x0)
    np.testing.assert_allclose(lazy.x, plain.x, rtol=1e-12)
    np.testing.assert_allclose(lazy.state.history.f, plain.state.history.f, rtol=1e-12)
