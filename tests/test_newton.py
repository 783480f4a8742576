"""The one Newton / path-following solver (`jaxmorph.newton`) and its shell adapter.

Generic behaviour on small pure-JAX problems (fast to compile): jit and host drivers agree,
vmap, the failure style (`throw`), a stopping callback, cutbacks only on divergence (a residual
stuck at a round-off floor is accepted). On shells: the slit annular plate of Sze, Liu & Lo
(2004), which the former residual test could not converge (stuck at the float64 floor, cut back
again and again), converges with the defaults and quadratically; the secant predictor saves
iterations on the bench tube; warm starts.
"""

import importlib.util
import pathlib

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmorph import newton, shell
from jaxmorph.newton import RESULTS


# ------------------------------------------------------------------- generic test problems


class Cubic(newton.AbstractProblem):
    """`A x + c x³ = t b` for the total `x = base + u` (SPD `A`, `c ≥ 0`: a unique, smooth
    path). `noise` adds a deterministic residual perturbation of that size that no Newton step
    can remove (a round-off floor), reported as the floor."""

    A: jax.Array
    b: jax.Array
    c: float
    noise: float = 0.0

    def initial(self, base, t, guess):
        return jnp.zeros_like(base) if guess is None else guess

    def linearise(self, base, t, u):
        x = base + u
        R = self.A @ x + self.c * x**3 - t * self.b
        R = R + self.noise * jnp.sin(1e9 * x)
        K = self.A + jnp.diag(3 * self.c * x**2)
        step = jnp.linalg.solve(K, -R)
        return newton.Linearisation(step=step, residual=jnp.linalg.norm(R),
                                    energy=jnp.dot(step, R), floor=jnp.asarray(self.noise))

    def advance(self, base, u):
        return base + u


class Arctan(newton.AbstractProblem):
    """`atan(x − 4 t) = 0`: Newton diverges (|x| overshoots to infinity) when it starts more
    than ~1.39 from the root, so an increment of t above ~0.35 must be cut back."""

    def initial(self, base, t, guess):
        return jnp.zeros_like(base) if guess is None else guess

    def linearise(self, base, t, u):
        z = base + u - 4.0 * t
        R = jnp.arctan(z)
        step = -R * (1 + z**2)
        return newton.Linearisation(step=step, residual=jnp.linalg.norm(R),
                                    energy=jnp.dot(step, R), floor=jnp.asarray(0.0))

    def advance(self, base, u):
        return base + u


def _cubic(noise=0.0, n=6):
    rng = np.random.default_rng(0)
    Q = rng.normal(size=(n, n))
    return Cubic(jnp.asarray(Q @ Q.T + n * np.eye(n)), jnp.asarray(rng.normal(size=n) * 20),
                 2.0, noise)


_solve_jit = eqx.filter_jit(newton.solve)


def test_jit_and_host_drivers_agree_and_converge():
    prob = _cubic()
    path = newton.PathFollower(newton.Newton(rtol=1e-12), n_steps=4)
    x0 = jnp.zeros(6)
    sol = _solve_jit(path, prob, x0, 0.0, 1.0)
    host = newton.solve_host(path, prob, x0, 0.0, [1.0])
    assert sol.result == RESULTS.successful and host.result == RESULTS.successful
    x = np.asarray(sol.state)
    np.testing.assert_allclose(np.asarray(prob.A) @ x + 2 * x**3, prob.b, rtol=0, atol=1e-9)
    np.testing.assert_allclose(host.state, sol.state, rtol=1e-12, atol=1e-12)
    assert int(sol.iterations) == host.iterations == sum(r.iterations for r in host.records)
    assert int(sol.steps) == host.steps == 4 and host.ts == [0.25, 0.5, 0.75, 1.0]


def test_vmap_of_the_jit_driver():
    prob = _cubic()
    path = newton.PathFollower(newton.Newton(rtol=1e-12), n_steps=2)
    ts = jnp.array([0.3, 1.0, 2.0])
    sols = jax.jit(jax.vmap(lambda t: newton.solve(path, prob, jnp.zeros(6), 0.0, t)))(ts)
    for k, t in enumerate(ts):
        one = _solve_jit(path, prob, jnp.zeros(6), 0.0, float(t))
        np.testing.assert_allclose(sols.state[k], one.state, rtol=1e-12, atol=1e-12)
    assert bool(jnp.all(sols.result == RESULTS.successful))


def test_stall_at_the_round_off_floor_is_accepted_without_cutbacks():
    """With a residual floor of 1e-6 (rtol · load far below it) the solve converges at the
    floor, no increment cut back; the same test without the floor criterion cuts back on a
    stall that halving cannot cure, and fails."""
    prob = _cubic(noise=1e-6)
    x0 = jnp.zeros(6)
    path = newton.PathFollower(newton.Newton(rtol=1e-14, stall_rtol=0.0), n_steps=4)
    host = newton.solve_host(path, prob, x0, 0.0, [1.0])
    assert host.result == RESULTS.successful and host.cutbacks == 0
    assert all(r.converged for r in host.records)
    assert max(r.iterations for r in host.records) <= 8
    old = newton.PathFollower(newton.Newton(rtol=1e-14, stall_rtol=0.0, floor_factor=0.0,
                                            max_iter=10), n_steps=4, max_cutbacks=3)
    fail = newton.solve_host(old, prob, x0, 0.0, [1.0], throw=False)
    assert fail.result == RESULTS.max_cutbacks and fail.cutbacks == 4
    assert fail.t == 0.0 and np.all(np.asarray(fail.state) == 0.0)  # the last converged state


def test_cutbacks_on_divergence_only_then_throw_or_return():
    prob = Arctan()
    x0 = jnp.zeros(1)
    path = newton.PathFollower(newton.Newton(rtol=1e-12, max_iter=20), n_steps=1)
    host = newton.solve_host(path, prob, x0, 0.0, [1.0])
    assert host.result == RESULTS.successful
    assert abs(float(host.state[0]) - 4.0) < 1e-9
    failed = [r for r in host.records if not r.converged]
    assert host.cutbacks == len(failed) == 2  # Δt = 1 and 0.5 diverge, 0.25 converges
    assert all(r.reason == RESULTS[RESULTS.diverged] for r in failed)
    assert all(r.iterations < 20 for r in failed)  # stopped on divergence, not max_iter
    # Too few cutbacks allowed: throw=False returns the reason and the last converged state;
    # throw=True raises ConvergenceError carrying both; the jit driver the same.
    few = newton.PathFollower(newton.Newton(max_iter=20), n_steps=1, max_cutbacks=1)
    out = newton.solve_host(few, prob, x0, 0.0, [1.0], throw=False)
    assert out.result == RESULTS.max_cutbacks and "cut back" in out.message
    assert out.t == 0.0 and float(out.state[0]) == 0.0
    with pytest.raises(newton.ConvergenceError, match="cut back") as err:
        newton.solve_host(few, prob, x0, 0.0, [1.0])
    assert err.value.result == RESULTS.max_cutbacks and err.value.last_load_factor == 0.0
    sol = _solve_jit(few, prob, x0, 0.0, 1.0, throw=False)
    assert sol.result == RESULTS.max_cutbacks and float(sol.t) == 0.0
    assert sol.last_failure == RESULTS.diverged
    with pytest.raises(Exception, match="cut back"):
        jax.block_until_ready(_solve_jit(few, prob, x0, 0.0, 1.0).state)


def test_callback_stops_cleanly_with_the_last_converged_state():
    prob = _cubic()
    path = newton.PathFollower(newton.Newton(rtol=1e-12), n_steps=5)
    seen = []

    def stop(rec, state):
        seen.append(rec.load_factor)
        return rec.load_factor >= 0.4 - 1e-12

    out = newton.solve_host(path, prob, jnp.zeros(6), 0.0, [1.0], callback=stop)
    assert out.result == RESULTS.stopped and out.message.startswith("stopped by the callback")
    assert out.t == pytest.approx(0.4) and len(seen) == 2
    ref = newton.solve_host(path, prob, jnp.zeros(6), 0.0, [0.2, 0.4])
    np.testing.assert_allclose(out.state, ref.state, rtol=1e-12, atol=1e-12)


def test_adaptive_increments_grow_after_easy_steps():
    prob = _cubic()
    fixed = newton.PathFollower(newton.Newton(rtol=1e-12), n_steps=16)
    grow = newton.PathFollower(newton.Newton(rtol=1e-12), n_steps=16, adaptive=True)
    a = newton.solve_host(fixed, prob, jnp.zeros(6), 0.0, [1.0])
    b = newton.solve_host(grow, prob, jnp.zeros(6), 0.0, [1.0])
    assert a.steps == 16 and b.steps < 16 and b.cutbacks == 0
    assert np.all(np.diff(b.ts) > 0) and b.ts[-1] == 1.0
    np.testing.assert_allclose(a.state, b.state, rtol=1e-10, atol=1e-10)


# ---------------------------------------------------------------------------- shell problems


def _load_bench(name):
    path = pathlib.Path(__file__).resolve().parents[1] / "benchmarks" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


bench_newton = _load_bench("bench_newton")
bench_shell = _load_bench("bench_shell")


@pytest.fixture(scope="module")
def slit():
    return bench_newton.slit_annular_plate()


def test_slit_annular_plate_converges_with_defaults_quadratically(slit):
    """The former test (residual ≤ rtol of the first residual) stalled here at ‖R‖ ≈ 1.7e-8
    (rtol · R_ref = 1.5e-9) and cut back until it gave up (measured: 10 cutbacks of the first
    increment down to λ = 1e-4, 660 iterations, ConvergenceError). With the defaults: every
    increment converges at the round-off floor, no cutback, and the last iterations are
    quadratic."""
    m, model, params = slit
    res = shell.solve(model, params, n_steps=10)
    assert res.converged and res.load_factor == 1.0
    assert all(h.converged for h in res.history), [h.reason for h in res.history]
    tip = np.asarray(res.state.x)[np.asarray(m.node_sets["x1"]), 2]
    assert 10.0 < tip.max() < 20.0  # large deflection (Sze et al.: 13.6–17.3 at the slit edge)
    # Quadratic convergence in the energy norm ε = |δ·R| (N·mm; the Newton error measure: the
    # force residual of a thin plate is dominated by membrane terms and zig-zags between
    # iterates). In every increment the last reduction is superlinear, and over the last two
    # iterations above the energy round-off level (floor² / stiffness ≈ 1e-22 here, so 1e-20)
    # ε_{k+1} ≤ C ε_k² with C ≤ 1e6 /(N·mm) (measured ≤ 1e5; a linear rate ρ would give
    # C = ρ / ε_k ≥ 1e8 at ε_k ≤ 1e-9).
    for h in res.history:
        e = np.asarray(h.energy_norms)
        assert e[-1] <= 1e-3 * e[-2], (h.load_factor, e.tolist())
        pairs = [(e[k], e[k + 1]) for k in range(len(e) - 1) if e[k + 1] >= 1e-20][-2:]
        assert pairs and all(b <= 1e6 * a**2 for a, b in pairs), (h.load_factor, e.tolist())
    assert res.history[-1].residual_norms[-1] <= 10 * res.history[-1].floors[-1]


def test_slit_plate_stalls_under_the_former_test(slit):
    """The same first increment under the former criterion (no floor, no stall acceptance):
    no convergence in 30 iterations although the residual has long reached its floor."""
    m, model, params = slit
    res = shell.solve(model, params, load_factors=[0.1], floor_factor=0.0, stall_rtol=0.0,
                      max_cutbacks=0, throw=False, factor_at_solution=False)
    assert not res.converged and res.result == RESULTS.max_cutbacks
    h = res.history[0]
    assert h.iterations == 30 and min(h.residual_norms) < 10 * h.floors[-1]


def test_shell_callback_stop_and_throw(slit):
    m, model, params = slit
    res = shell.solve(model, params, n_steps=10, progress=lambda rec: rec.load_factor >= 0.2 - 1e-12)
    assert res.result == RESULTS.stopped and res.reason.startswith("stopped by the callback")
    assert res.load_factor == pytest.approx(0.2) and res.load_factors == pytest.approx([0.1, 0.2])
    with pytest.raises(shell.ConvergenceError, match="cut back") as err:
        shell.solve(model, params, load_factors=[1.0], max_iter=2, max_cutbacks=1)
    assert err.value.result == RESULTS.max_cutbacks and err.value.last_load_factor == 0.0
    np.testing.assert_allclose(err.value.last_state.x, params.X)
    out = shell.solve(model, params, load_factors=[1.0], max_iter=2, max_cutbacks=1, throw=False)
    assert not out.converged and "cut back" in out.reason and out.load_factor == 0.0


def test_predictor_saves_iterations_on_the_bench_tube_and_warm_start():
    """The bench tube (`benchmarks/bench_shell.py`, coarse), 10 kPa in 10 steps: fewer Newton
    iterations with the secant predictor than from zero, the same state; a warm start from the
    solution converges in one increment."""
    _, model, params = bench_shell.build(8, 10e-3)
    none = shell.solve(model, params, n_steps=10, predictor="none", factor_at_solution=False)
    sec = shell.solve(model, params, n_steps=10, factor_at_solution=False)
    assert none.converged and sec.converged
    assert sum(sec.iterations) < sum(none.iterations), (sec.iterations, none.iterations)
    np.testing.assert_allclose(sec.state.x, none.state.x, atol=1e-8)
    warm = shell.solve(model, params, n_steps=10, guess=sec.state, factor_at_solution=False)
    assert len(warm.history) == 1 and warm.iterations[0] <= 2
    np.testing.assert_allclose(warm.state.x, sec.state.x, atol=1e-8)
    # a cap on an iteration's rotation increment (the design runner's default) leaves the
    # solution where full Newton steps put it
    capped = shell.solve(model, params, n_steps=10, max_rotation=0.02, factor_at_solution=False)
    assert capped.converged and capped.iterations != sec.iterations  # the cap binds
    np.testing.assert_allclose(capped.state.x, sec.state.x, atol=1e-8)


class CappedArctan(Arctan):
    """`Arctan` with the step limited to length 1 (`Linearisation.step_scale`)."""

    def linearise(self, base, t, u):
        lin = super().linearise(base, t, u)
        return eqx.tree_at(lambda q: q.step_scale, lin,
                           jnp.minimum(1.0, 1.0 / jnp.maximum(jnp.abs(lin.step).max(), 1e-300)))


def test_step_scale_limits_the_step_and_keeps_the_tests_on_the_full_step():
    """Full Newton on atan(x − 4) from 0 overshoots and diverges, so the path is cut back; with
    the step capped at length 1 the same single increment converges (and quadratically once
    the cap no longer binds: the accepted residual is far below the tolerance)."""
    path = newton.PathFollower(newton.Newton(), n_steps=1, max_cutbacks=10)
    x0 = jnp.zeros(1)
    plain = _solve_jit(path, Arctan(), x0, 0.0, 1.0, throw=False)
    capped = _solve_jit(path, CappedArctan(), x0, 0.0, 1.0, throw=False)
    assert plain.result == RESULTS.successful and int(plain.cutbacks) >= 1
    assert capped.result == RESULTS.successful and int(capped.cutbacks) == 0
    np.testing.assert_allclose(capped.state, [4.0], atol=1e-12)


def test_use_guess_flag_one_program_for_cold_and_warm_starts():
    """`use_guess` may be traced: False reproduces the cold path bit for bit (the guess only
    supplies the structure), True the warm start."""
    prob = _cubic()
    path = newton.PathFollower(newton.Newton(), n_steps=5)
    x0 = jnp.zeros(prob.b.shape)
    cold = _solve_jit(path, prob, x0, 0.0, 1.0)
    solve = jax.jit(lambda g, w: newton.solve(path, prob, x0, 0.0, 1.0, g, use_guess=w))
    off = solve(cold.state + 0.01, jnp.asarray(False))
    on = solve(cold.state + 0.01, jnp.asarray(True))
    assert np.array_equal(off.state, cold.state) and int(off.iterations) == int(cold.iterations)
    assert int(on.steps) == 1 and int(on.iterations) < int(cold.iterations)
    np.testing.assert_allclose(on.state, cold.state, rtol=1e-9)


def test_rotation_cap_of_the_shell_step():
    step = jnp.zeros((4, 5)).at[2, 3].set(-1.0).at[1, 0].set(7.0)  # translations do not count
    assert float(shell.rotation_step_scale(step, 0.5)) == 0.5
    assert float(shell.rotation_step_scale(step, 2.0)) == 1.0
    assert float(shell.rotation_step_scale(jnp.zeros(10), 0.5)) == 1.0
