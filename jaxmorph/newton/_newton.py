"""Newton iterations at one value of the path parameter: `init` / `step` / `terminate`.

The convergence test has to be reachable in float64. The residual of a thin shell is a small
difference of large internal forces, so it cannot fall below `eps` times their size whatever the
tolerance (measured: thin plates stall at 4e-8 – 3e-7 of the load while the energy norm is 1e7
below its target). An iterate is converged when any of

    (a) ‖R‖ ≤ atol;
    (b) ‖R‖ ≤ rtol · F  and  |δ·R| ≤ etol · E            (the ordinary test);
    (c) ‖R‖ ≤ floor_factor · floor                         (at the round-off floor);
    (d) stalled: ‖R‖ > ½ ‖R_prev‖,  ‖R‖ ≤ stall_rtol · F  and  |δ·R| ≤ stall_etol · E

holds (and the problem's extra condition `Linearisation.satisfied`), with `F` the force scale
(the largest load-increment residual — the first residual of an increment started without a
prediction — of any increment so far, or the problem's own `scale`), `E` likewise the largest
first energy norm, and `floor` the problem's round-off estimate. (A predicted first iterate
can have a residual far above the load: it must not loosen the test, so the path follower
scales `F` and `E` of predicted increments from the unpredicted ones instead.) An attempt fails only
on real divergence: a non-finite residual or step, a residual above `divergence · F`, or
`max_iter` iterations without meeting the test.

The update is `u + s δ` with the problem's `Linearisation.step_scale` `s ≤ 1` (a step-length
limit: `shell.ShellProblem` can cap the rotation increment of an iteration, which keeps a
large load or design step from overshooting into divergence).

A nearly converged iterate (the last residual within `check_below · F` or a hundred times the
floor test) is first tested without a new tangent when the problem offers
`AbstractProblem.check`: the residual at the iterate, and the energy norm of the step solved
with the previous iteration's factorisation (a modified-Newton step, equal to the Newton one to
first order), against (a)–(c) with the previous floor. Only if that fails is the iterate
linearised. In Newton's quadratic regime the test passes, so the last iteration of an increment
costs a residual and a solve instead of an assembly and a factorisation (on the 20k-DOF tube:
0.06 s instead of 0.45 s CPU).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._problem import RESULTS, AbstractProblem


def _add(u, s):
    return jax.tree.map(lambda a, b: a + b, u, s)


def _finite(tree):
    leaves = jax.tree.leaves(tree)
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in leaves])) if leaves else True


class NewtonState(eqx.Module):
    """The explicit state of one Newton attempt.

    **Fields:** `u` (the iterate), `iteration` (Newton updates applied so far), `residual`,
    `energy`, `floor` (of the last linearisation; `inf` before the first), `f_scale`, `e_scale`
    (the force and energy references `F`, `E`), `residuals`, `energies`, `floors`
    (`(record,)` histories, `nan` where not reached), `done`, `result` (`RESULTS`),
    `count_first` (whether the first residual and energy norm raise `F` and `E`: true when the
    first iterate carries no prediction, so that they measure the load increment),
    `factorisation` (the last linearisation's, for the cheap check; `None` if the problem
    offers none), `checks` (cheap checks tried).
    """

    u: object
    iteration: jax.Array
    residual: jax.Array
    energy: jax.Array
    floor: jax.Array
    f_scale: jax.Array
    e_scale: jax.Array
    residuals: jax.Array
    energies: jax.Array
    floors: jax.Array
    done: jax.Array
    result: RESULTS
    count_first: jax.Array
    factorisation: object = None
    checks: jax.Array = eqx.field(default_factory=lambda: jnp.asarray(0, jnp.int32))


def _f64(x):
    # NumPy, not jnp: checkable in __check_init__ even when built inside a traced function, and
    # still an array leaf (traced, not static) when the module passes through `filter_jit`.
    return np.asarray(x, np.float64)


class Newton(eqx.Module):
    """Full Newton steps with the float64-reachable convergence test of the module notes.

    **Fields:** `rtol = 1e-8`, `atol = 1e-14`, `etol = 1e-14` (`inf` turns the energy part of
    (b) off), `stall_rtol = 1e-6`, `stall_etol = 1e-14` (`inf`: a stall is accepted on the
    residual alone), `floor_factor = 10`, `divergence = 1e8`, `max_iter = 30`: arrays, so that
    tolerances set per call do not recompile the jitted drivers; `record = 64` (static): the
    length of the per-iteration histories (iterations past it are not recorded);
    `check_below = 1e-4` and `cheap_check = True` (static): the cheap check of the module notes
    (`cheap_check=False` linearises every iterate).
    """

    rtol: jax.Array = eqx.field(converter=_f64, default=1e-8)
    atol: jax.Array = eqx.field(converter=_f64, default=1e-14)
    etol: jax.Array = eqx.field(converter=_f64, default=1e-14)
    stall_rtol: jax.Array = eqx.field(converter=_f64, default=1e-6)
    stall_etol: jax.Array = eqx.field(converter=_f64, default=1e-14)
    floor_factor: jax.Array = eqx.field(converter=_f64, default=10.0)
    divergence: jax.Array = eqx.field(converter=_f64, default=1e8)
    max_iter: jax.Array = eqx.field(converter=lambda v: np.asarray(v, np.int32), default=30)
    record: int = eqx.field(static=True, default=64)
    check_below: jax.Array = eqx.field(converter=_f64, default=1e-4)
    cheap_check: bool = eqx.field(static=True, default=True)

    def __check_init__(self):
        if int(self.max_iter) < 1 or int(self.record) < 2:
            raise ValueError(f"Newton: max_iter must be ≥ 1 (and record ≥ 2), got {self.max_iter}")
        if not (self.rtol > 0 and self.atol >= 0 and self.etol > 0 and self.stall_rtol >= 0
                and self.stall_etol > 0 and self.floor_factor >= 0 and self.divergence > 1
                and self.check_below >= 0):
            raise ValueError(
                "Newton: need rtol > 0, atol ≥ 0, etol > 0, stall_rtol ≥ 0, stall_etol > 0, "
                f"floor_factor ≥ 0, divergence > 1; got rtol={self.rtol}, atol={self.atol}, "
                f"etol={self.etol}, stall_rtol={self.stall_rtol}, stall_etol={self.stall_etol}, "
                f"floor_factor={self.floor_factor}, divergence={self.divergence}")

    def init(self, problem: AbstractProblem, base, t, u0, f_scale, e_scale, count_first=True
             ) -> NewtonState:
        """The state before the first linearisation: iterate `u0`, references `f_scale`,
        `e_scale` (carried over from earlier increments; 0 at the start of a path);
        `count_first`: see `NewtonState`."""
        n = self.record
        f = jnp.asarray(f_scale, jnp.float64)
        nan = jnp.full(n, jnp.nan)
        fact = problem.empty_factorisation() if self.cheap_check else None
        return NewtonState(u=u0, iteration=jnp.asarray(0, jnp.int32), residual=jnp.asarray(jnp.inf),
                           energy=jnp.asarray(jnp.inf), floor=jnp.asarray(jnp.inf), f_scale=f,
                           e_scale=jnp.asarray(e_scale, jnp.float64), residuals=nan,
                           energies=nan, floors=nan, done=jnp.asarray(False),
                           result=RESULTS.successful, count_first=jnp.asarray(count_first),
                           factorisation=fact, checks=jnp.asarray(0, jnp.int32))

    def step(self, problem: AbstractProblem, base, t, state: NewtonState) -> NewtonState:
        """Test `state.u` (cheaply first, when nearly converged: see the module notes); if it
        is neither converged nor diverged, linearise there and apply the Newton step."""
        if state.factorisation is None:
            return self._linearised(problem, base, t, state)
        k = state.iteration
        attempt = (k > 0) & ((state.residual <= self.check_below * state.f_scale)
                             | (state.residual <= 100.0 * self.floor_factor * state.floor))

        def cheap(_):
            c = problem.check(base, t, state.u, state.factorisation)
            rn, e = c.residual, jnp.abs(c.energy)
            f = jnp.maximum(state.f_scale, c.scale)
            ok = self._converged(rn, e, f, state.e_scale, state.floor)
            return ok & c.satisfied & jnp.isfinite(rn) & jnp.isfinite(e), rn, e, f

        def skip(_):
            inf = jnp.asarray(jnp.inf)
            return jnp.asarray(False), inf, inf, state.f_scale

        ok, rn, e, f = jax.lax.cond(attempt, cheap, skip, None)
        state = eqx.tree_at(lambda s: s.checks, state, state.checks + attempt.astype(jnp.int32))

        def accept(_):
            slot = jnp.minimum(k, self.record - 1)
            return eqx.tree_at(
                lambda s: (s.residual, s.energy, s.f_scale, s.residuals, s.energies, s.floors,
                           s.done, s.result),
                state, (rn, e, f, state.residuals.at[slot].set(rn),
                        state.energies.at[slot].set(e), state.floors.at[slot].set(state.floor),
                        jnp.asarray(True), RESULTS.successful))

        return jax.lax.cond(ok, accept, lambda _: self._linearised(problem, base, t, state), None)

    def _converged(self, rn, e, f, E, floor):
        """Tests (a)–(c) of the module notes: residual norm `rn`, energy norm `e`, references
        `F = f`, `E`, round-off `floor`. (The stall test (d) needs the previous residual of a
        full linearisation, so only `_linearised` adds it.)"""
        return ((rn <= self.atol) | ((rn <= self.rtol * f) & (e <= self.etol * E))
                | (rn <= self.floor_factor * floor))

    def _linearised(self, problem, base, t, state):
        lin = problem.linearise(base, t, state.u)
        k = state.iteration
        rn, e, floor = lin.residual, jnp.abs(lin.energy), lin.floor
        first = k == 0
        count = first & state.count_first
        f = jnp.maximum(state.f_scale, lin.scale)
        f = jnp.where(count, jnp.maximum(f, rn), f)
        E = jnp.where(count, jnp.maximum(state.e_scale, e), state.e_scale)
        stalled = ~first & (rn > 0.5 * state.residual)
        ok = (self._converged(rn, e, f, E, floor)
              | (stalled & (rn <= self.stall_rtol * f) & (e <= self.stall_etol * E)))
        ok = ok & lin.satisfied & jnp.isfinite(rn)
        finite = jnp.isfinite(rn) & jnp.isfinite(e) & _finite(lin.step)
        bad = ~ok & (~finite | (rn > self.divergence * jnp.maximum(f, self.atol)))
        out_of_iterations = ~ok & ~bad & (k >= self.max_iter)
        done = ok | bad | out_of_iterations
        result = RESULTS.where(bad, RESULTS.diverged, RESULTS.successful)
        result = RESULTS.where(out_of_iterations, RESULTS.max_iterations, result)
        step = jax.tree.map(lambda d: lin.step_scale * d, lin.step)
        u = jax.tree.map(lambda a, b: jnp.where(done, a, b), state.u, _add(state.u, step))
        slot = jnp.minimum(k, self.record - 1)
        return NewtonState(
            u=u, iteration=jnp.where(done, k, k + 1), residual=rn, energy=e, floor=floor,
            f_scale=f, e_scale=E, residuals=state.residuals.at[slot].set(rn),
            energies=state.energies.at[slot].set(e), floors=state.floors.at[slot].set(floor),
            done=done, result=result, count_first=state.count_first,
            factorisation=None if state.factorisation is None else lin.factorisation,
            checks=state.checks)

    def terminate(self, state: NewtonState):
        """`(done, result)`: whether to stop, and why (`RESULTS.successful` when converged)."""
        return state.done, state.result
