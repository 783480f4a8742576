"""One interface for all optimisers: MMA, GCMMA and optax methods (projection + augmented
Lagrangian) interchangeable through `minimize`; host loop == jitted while loop; stopping rules;
callbacks; history buffers."""

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from jaxmorph.optim import (
    MMA,
    OptaxMethod,
    Stopping,
    make_fun,
    make_optimiser,
    minimize,
    run_host,
    solve,
)
from test_mma import BEAM_F, BEAM_X, TOY_X, beam, beam_constraint, beam_objective

X0 = jnp.full(5, 5.0)


@pytest.mark.parametrize(
    "method,options,max_iter",
    [
        ("mma", None, 50),
        ("gcmma", None, 80),
        ("adam", dict(learning_rate=0.05), 3000),
        ("lbfgs", None, 300),
    ],
)
def test_methods_interchangeable_on_beam(method, options, max_iter):
    sol = minimize(beam_objective, X0, 1.0, 10.0, constraints=beam_constraint, method=method,
                   options=options, max_iter=max_iter, kkt_tol=1e-6)
    assert bool(sol.converged), (method, int(sol.iterations), float(sol.kkt))
    # every method reaches the closed-form optimum; the optax ones to the accuracy their
    # KKT tolerance implies (constraint curvature ~ 1, so |dx| ~ kkt)
    np.testing.assert_allclose(np.asarray(sol.x), BEAM_X, atol=2e-5)
    np.testing.assert_allclose(float(sol.f), BEAM_F, rtol=1e-5)
    assert float(jnp.max(sol.g)) < 1e-5


def test_optax_transformation_and_bounds_projection():
    # the minimiser of sum (x - t)^2 with t outside the box is the projection of t
    t = jnp.array([2.0, -3.0, 0.25])
    sol = minimize(lambda x: jnp.sum((x - t) ** 2), jnp.zeros(3), -1.0, 1.0,
                   method=optax.sgd(0.1), max_iter=500, kkt_tol=1e-10)
    assert bool(sol.converged)
    np.testing.assert_allclose(np.asarray(sol.x), [1.0, -1.0, 0.25], atol=1e-10)


def test_host_loop_equals_while_loop():
    opt = MMA()
    stop = Stopping(max_iter=12, kkt_tol=0.0)
    a = jax.jit(lambda x: solve(opt, beam, x, 1.0, 10.0, stop))(X0)
    seen = []
    b = run_host(opt, beam, X0, 1.0, 10.0, stop, callback=lambda s: seen.append(int(s.iteration)))
    assert seen == list(range(1, 13))
    assert int(a.iterations) == int(b.iterations) == 12
    np.testing.assert_allclose(np.asarray(a.x), np.asarray(b.x), rtol=1e-12)
    np.testing.assert_allclose(np.asarray(a.state.history.f), np.asarray(b.state.history.f),
                               rtol=1e-12)


def test_callback_stops_and_history():
    opt = MMA()
    sol = run_host(opt, beam, X0, 1.0, 10.0, Stopping(max_iter=40),
                   callback=lambda s: int(s.iteration) >= 3)
    assert int(sol.iterations) == 3 and not bool(sol.converged)
    h = sol.state.history
    assert h.f.shape == (41,)
    assert np.all(np.isfinite(np.asarray(h.f[:4]))) and np.all(np.isnan(np.asarray(h.f[4:])))
    # history entries are the recorded states: f at the end, step = max |x_k - x_{k-1}|
    assert float(h.f[3]) == float(sol.f)
    assert float(h.step[3]) == float(sol.state.step) > 0


def test_stopping_rules():
    # relative objective change stops MMA on the beam long before the KKT test would
    sol = minimize(beam_objective, X0, 1.0, 10.0, constraints=beam_constraint, max_iter=100,
                   kkt_tol=0.0, ftol=1e-4)
    n = int(sol.iterations)
    f = np.asarray(sol.state.history.f)
    assert bool(sol.converged) and 1 < n < 20
    assert abs(f[n] - f[n - 1]) <= 1e-4 * abs(f[n - 1])
    viol = np.asarray(sol.state.history.violation)
    for k in range(1, n):  # it stopped at the first iterate that met the rule
        assert abs(f[k] - f[k - 1]) > 1e-4 * abs(f[k - 1]) or viol[k] > 1e-6
    # the iteration cap
    sol = minimize(beam_objective, X0, 1.0, 10.0, constraints=beam_constraint, max_iter=2,
                   kkt_tol=0.0)
    assert int(sol.iterations) == 2 and not bool(sol.converged)


def test_absolute_objective_change_ends_a_run_falling_to_zero():
    # Adam on a quadratic whose minimum is 0: f falls by factors, so no relative change is ever
    # below 1e-4 within the budget; the absolute part (1e-8) stops it at the first iterate with
    # |f_k - f_{k-1}| <= 1e-4 |f_{k-1}| + 1e-8
    def quad(x):
        return jnp.sum((x - jnp.arange(1.0, 5.0)) ** 2)

    kw = dict(method="adam", options={"learning_rate": 0.1}, max_iter=300, kkt_tol=0.0, ftol=1e-4)
    rel = minimize(quad, jnp.full(4, 3.0), 0.0, 6.0, **kw)
    assert int(rel.iterations) == 300 and not bool(rel.converged) and float(rel.f) < 1e-12
    sol = minimize(quad, jnp.full(4, 3.0), 0.0, 6.0, fatol=1e-8, **kw)
    n = int(sol.iterations)
    f = np.asarray(sol.state.history.f)
    assert bool(sol.converged) and n < 300
    tol = lambda k: 1e-4 * abs(f[k - 1]) + 1e-8  # noqa: E731
    assert abs(f[n] - f[n - 1]) <= tol(n)
    assert all(abs(f[k] - f[k - 1]) > tol(k) for k in range(1, n))
    with pytest.raises(ValueError, match="fatol must be >= 0"):
        Stopping(fatol=-1.0)


def test_jac_true_and_vmap_over_starts():
    def obj(x):
        return beam_objective(x), jnp.full(5, 0.0624)

    def con(x):
        return beam_constraint(x), (-3.0 * jnp.array([61.0, 37.0, 19.0, 7.0, 1.0]) / x**4)[None]

    sol = minimize(obj, X0, 1.0, 10.0, constraints=con, jac=True, max_iter=50)
    np.testing.assert_allclose(np.asarray(sol.x), BEAM_X, atol=2e-5)
    fun = make_fun(obj, con, jac=True)
    x0s = jnp.stack([X0, jnp.full(5, 8.0)])
    out = jax.jit(jax.vmap(lambda x: solve(MMA(), fun, x, 1.0, 10.0, Stopping(max_iter=50))))(x0s)
    assert bool(jnp.all(out.converged))
    np.testing.assert_allclose(np.asarray(out.x), np.stack([BEAM_X, BEAM_X]), atol=2e-5)


def test_make_optimiser_and_bad_options():
    assert isinstance(make_optimiser("adam", dict(learning_rate=0.1, penalty=5.0)), OptaxMethod)
    assert make_optimiser("gcmma", dict(move=0.3)).move == 0.3
    with pytest.raises(ValueError, match="bad option"):
        make_optimiser("mma", dict(movelimit=0.3))
    with pytest.raises(ValueError, match="optax methods only"):
        make_optimiser("mma", dict(penalty=1.0))
    with pytest.raises(ValueError, match="loop"):
        minimize(beam_objective, X0, 1.0, 10.0, loop="gpu")
    with pytest.raises(ValueError, match="host"):
        minimize(beam_objective, X0, 1.0, 10.0, callback=print)
    with pytest.raises(ValueError, match="penalty"):
        OptaxMethod(optax.adam(1e-2), penalty=-1.0)
    # MMA needs finite bounds; optax methods do not
    with pytest.raises(ValueError, match="finite"):
        minimize(beam_objective, X0, constraints=beam_constraint)
    sol = minimize(lambda x: jnp.sum((x - 1.0) ** 2), jnp.zeros(2), method="lbfgs", max_iter=50)
    np.testing.assert_allclose(np.asarray(sol.x), 1.0, atol=1e-6)


def test_toy_with_augmented_lagrangian_adam():
    from test_mma import C1, C2

    sol = minimize(lambda x: jnp.sum(x**2), jnp.array([4.0, 3.0, 2.0]), 0.0, 5.0,
                   constraints=lambda x: jnp.stack([jnp.sum((x - C1) ** 2) - 9.0,
                                                    jnp.sum((x - C2) ** 2) - 9.0]),
                   method="adam", options=dict(learning_rate=0.02), max_iter=4000, kkt_tol=1e-6)
    assert bool(sol.converged)
    np.testing.assert_allclose(np.asarray(sol.x), TOY_X, atol=1e-5)


@pytest.mark.parametrize("method", ["mma", "gcmma", "adam"])
def test_state_signature_is_stable(method):
    # dtypes, shapes and weak types of the state must not change between iterations, or the
    # jitted update recompiles at every early step (x0 = jnp.full(n, 5.0) is weakly typed)
    opt = make_optimiser(method)
    s0 = opt.init(beam, X0, 1.0, 10.0, history=4)
    s1 = opt.update(beam, s0)

    def sig(s):
        return [(l.shape, l.dtype, l.weak_type) for l in jax.tree.leaves(s)]

    assert sig(s0) == sig(s1)
    assert jax.tree.structure(s0) == jax.tree.structure(s1)


def _counting(fun):
    """`fun` as a `Carried` objective whose carry counts the evaluations it was handed on
    from, and keeps the last evaluated point."""
    from jaxmorph.optim import Carried, Evaluation

    def carried(x, aux):
        n, _ = aux
        e = fun(x)
        return Evaluation(e.f, e.g, e.df, e.dg, aux=(n + 1, x))

    return Carried(carried, (jnp.asarray(0, jnp.int32), jnp.zeros(5)))


@pytest.mark.parametrize("method", ["mma", "gcmma"])
def test_carried_objective_sees_the_carry_of_its_current_iterate(method):
    # the carry advances once per accepted point (the start and each iteration), never from
    # GCMMA's rejected trial points, in the jitted loop, the host loop and under vmap alike
    opt, stop = make_optimiser(method), Stopping(max_iter=8, kkt_tol=0.0)
    fun = _counting(beam)
    a = jax.jit(lambda x: solve(opt, fun, x, 1.0, 10.0, stop))(X0)
    b = run_host(opt, fun, X0, 1.0, 10.0, stop)
    plain = run_host(opt, beam, X0, 1.0, 10.0, stop)
    for s in (a, b):
        n, x_last = s.state.ev.aux
        assert int(n) == int(s.iterations) + 1 == 9
        np.testing.assert_array_equal(np.asarray(x_last), np.asarray(s.x))
        # the carry does not change the iterates
        np.testing.assert_allclose(np.asarray(s.x), np.asarray(plain.x), rtol=1e-12)
    if method == "gcmma":
        assert int(b.n_evals) > 9  # trial points were evaluated, and did not advance the carry
    batch = jax.jit(jax.vmap(lambda x: solve(opt, fun, x, 1.0, 10.0, stop)))(
        jnp.stack([X0, X0 + 1.0]))
    np.testing.assert_array_equal(np.asarray(batch.state.ev.aux[0]), [9, 9])


def test_chunked_host_loop_equals_the_step_loop_and_resumes(tmp_path):
    # chunk = 5: compiled while-loop chunks of 5 iterations between host visits; the same
    # iterates as one step per visit; checkpoints after the chunk that passes a multiple of
    # checkpoint_every, and a resumed chunked run ends where the uninterrupted one does
    opt, stop = MMA(), Stopping(max_iter=12, kkt_tol=0.0)
    steps = run_host(opt, beam, X0, 1.0, 10.0, stop)
    seen = []
    chunked = run_host(opt, beam, X0, 1.0, 10.0, stop, chunk=5,
                       callback=lambda s: seen.append(int(s.iteration)))
    assert seen == [5, 10, 12]
    np.testing.assert_allclose(np.asarray(chunked.x), np.asarray(steps.x), rtol=1e-12)
    np.testing.assert_allclose(np.asarray(chunked.state.history.f),
                               np.asarray(steps.state.history.f), rtol=1e-12)
    from jaxmorph.optim import load_metadata

    ck = tmp_path / "state.npz"

    class Crash(Exception):
        pass

    def crash_at_10(s):
        if int(s.iteration) == 10:
            raise Crash

    with pytest.raises(Crash):
        run_host(opt, beam, X0, 1.0, 10.0, stop, chunk=5, checkpoint=ck, checkpoint_every=3,
                 callback=crash_at_10)
    assert load_metadata(ck)["iteration"] == 10
    resumed = run_host(opt, beam, X0, 1.0, 10.0, stop, chunk=5, checkpoint=ck,
                       checkpoint_every=3, resume=True)
    assert int(resumed.iterations) == 12
    assert np.asarray(resumed.x).tobytes() == np.asarray(chunked.x).tobytes()
    with pytest.raises(ValueError, match="chunk must be an int >= 1"):
        run_host(opt, beam, X0, 1.0, 10.0, stop, chunk=0)
