"""Path following: increments of the path parameter, predictor, cutbacks, warm starts.

`PathFollower` is the state machine of a path from `t0` to `t_end`: `init` / `propose` (the
next target and the predicted first iterate) / `update` (accept or cut back after a Newton
attempt) / `terminate`. Two drivers run it with the same `Newton`:

- `solve` — nested `lax.while_loop`s: jittable, vmappable (each batch member follows its own
  path), differentiable by the caller's implicit-function VJP;
- `solve_host` — Python loops around jitted `Newton.step` calls: explicit targets, a record
  per attempt, a callback after each that may stop the solve cleanly, host-side sparse
  backends without a `while_loop` around them.

The last converged state is always kept: a failed or stopped solve returns it with its `t`.
"""

from __future__ import annotations

import dataclasses
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._newton import Newton, NewtonState
from ._problem import RESULTS, AbstractProblem


def _select(pred, a, b):
    return jax.tree.map(lambda x, y: jnp.where(pred, x, y), a, b)


def _scale(tree, s):
    return jax.tree.map(lambda x: s * x, tree)


class PathState(eqx.Module):
    """Explicit state of a path: `base` (last converged state) at `t`; `base0`, `t0` (the start,
    for the fallback of a failed warm start); `t_end`; `dt` (next increment, > 0), `dt_nominal`;
    `u_last`, `dt_last`, `have_last`, `last_iterations` (the last converged increment and its
    Newton iterations, for the secant predictor);
    `cuts` (successive cutbacks), `steps`, `cutbacks`, `iterations` (totals); `f_scale`,
    `e_scale` (force and energy references); `f_rate`, `e_rate` (the largest first residual per
    unit `|Δt|` and first energy norm per `Δt²` of unpredicted increments: the references of a
    predicted increment are these times its `|Δt|`, `Δt²`); `warm` (the next attempt is the warm start);
    `result`; `last_failure` (the `RESULTS` of the last failed Newton attempt)."""

    base: object
    t: jax.Array
    base0: object
    t0: jax.Array
    t_end: jax.Array
    dt: jax.Array
    dt_nominal: jax.Array
    u_last: object
    dt_last: jax.Array
    have_last: jax.Array
    last_iterations: jax.Array
    cuts: jax.Array
    steps: jax.Array
    cutbacks: jax.Array
    iterations: jax.Array
    f_scale: jax.Array
    e_scale: jax.Array
    f_rate: jax.Array
    e_rate: jax.Array
    warm: jax.Array
    result: RESULTS
    last_failure: RESULTS


class PathFollower(eqx.Module):
    """Increments of the path parameter with a predictor, adaptive growth and cutbacks.

    **Fields** (numbers are arrays, so that new values do not recompile; `predictor`,
    `adaptive`, `max_steps` are static):
    - `newton`: the `Newton` iteration run at each increment.
    - `n_steps = 10`: the first increment is `(t_end − t0) / n_steps`.
    - `max_cutbacks = 10`: successive halvings of a failing increment before giving up.
    - `predictor = "secant"`: the first iterate of an increment extrapolates the last converged
      increment (`u₀ = (Δt / Δt_last) · u_last`) when that one took at most `predict_below`
      iterations (a secant is only trusted where the path is locally smooth: on a thin plate
      whose increments take 10–30 iterations it costs iterations, on an inflation saves a
      third); `"none"` starts from zero.
    - `adaptive = False`: grow the increment by `grow` after a step that took at most
      `easy_iterations` iterations (up to `max_increment` times the nominal one); otherwise
      an increment halved by a cutback grows back to the nominal one (×2 per success).
    - `grow = 1.5`, `easy_iterations = 4`, `max_increment = 4.0`, `predict_below = 8`.
    - `max_steps = 10_000`: attempts (converged or not) before `RESULTS.max_steps`.
    """

    newton: Newton = eqx.field(default_factory=Newton)
    n_steps: jax.Array = eqx.field(converter=lambda v: np.asarray(v, np.int32), default=10)
    max_cutbacks: jax.Array = eqx.field(converter=lambda v: np.asarray(v, np.int32), default=10)
    predictor: str = eqx.field(static=True, default="secant")
    adaptive: bool = eqx.field(static=True, default=False)
    grow: jax.Array = eqx.field(converter=lambda v: np.asarray(v, np.float64), default=1.5)
    easy_iterations: jax.Array = eqx.field(converter=lambda v: np.asarray(v, np.int32), default=4)
    max_increment: jax.Array = eqx.field(converter=lambda v: np.asarray(v, np.float64),
                                         default=4.0)
    predict_below: jax.Array = eqx.field(converter=lambda v: np.asarray(v, np.int32), default=8)
    max_steps: int = eqx.field(static=True, default=10_000)

    def __check_init__(self):
        if int(self.n_steps) < 1 or int(self.max_cutbacks) < 0 or int(self.max_steps) < 1:
            raise ValueError("PathFollower: need n_steps ≥ 1, max_cutbacks ≥ 0, max_steps ≥ 1; got "
                             f"{self.n_steps}, {self.max_cutbacks}, {self.max_steps}")
        if self.predictor not in ("secant", "none"):
            raise ValueError(f"PathFollower: predictor must be 'secant' or 'none', got {self.predictor!r}")
        if not (self.grow >= 1.0 and self.max_increment >= 1.0):
            raise ValueError(f"PathFollower: need grow ≥ 1, max_increment ≥ 1; got {self.grow}, "
                             f"{self.max_increment}")

    def init(self, problem: AbstractProblem, base, t0, t_end, guess=None, f_scale=0.0,
             use_guess=True) -> PathState:
        """The path from the converged `base` at `t0` towards `t_end`. With `guess` (a
        converged state of a nearby problem) the first attempt is Newton at `t_end` from
        `guess`; if it fails the path starts from `base` instead. `use_guess` (a bool, may be
        traced): whether to try `guess` at all, so that one compiled program serves a cold and
        a warm start (`guess` then only needs `base`'s structure). `f_scale`: a force reference
        to start with (e.g. the full load's residual norm for a warm start)."""
        t0 = jnp.asarray(t0, jnp.float64)
        t_end = jnp.asarray(t_end, jnp.float64)
        dt = jnp.abs(t_end - t0) / jnp.asarray(self.n_steps, jnp.float64)
        zero = _scale(problem.initial(base, t0, None), 0.0)
        z = jnp.asarray(0, jnp.int32)
        if guess is None:
            warm, start = jnp.asarray(False), base
        else:
            warm = jnp.asarray(use_guess, bool)
            start = _select(warm, guess, base)
        return PathState(
            base=start, t=t0, base0=base, t0=t0, t_end=t_end, dt=dt,
            dt_nominal=dt, u_last=zero, dt_last=jnp.asarray(1.0), have_last=jnp.asarray(False),
            last_iterations=jnp.asarray(0, jnp.int32),
            cuts=z, steps=z, cutbacks=z, iterations=z, f_scale=jnp.asarray(f_scale, jnp.float64),
            e_scale=jnp.asarray(0.0), f_rate=jnp.asarray(0.0), e_rate=jnp.asarray(0.0),
            warm=warm, result=RESULTS.successful,
            last_failure=RESULTS.successful)

    def retarget(self, state: PathState, t_end) -> PathState:
        """Continue a finished segment towards a new `t_end` (host driver, explicit targets):
        the nominal increment becomes the distance to it unless the increments are adaptive."""
        t_end = jnp.asarray(t_end, jnp.float64)
        span = jnp.abs(t_end - state.t)
        if self.adaptive:
            return eqx.tree_at(lambda s: s.t_end, state, t_end)
        return eqx.tree_at(lambda s: (s.t_end, s.dt, s.dt_nominal), state, (t_end, span, span))

    def predicted(self, state: PathState):
        """Whether the next attempt starts from a prediction (a bool array)."""
        if self.predictor == "none":
            return jnp.asarray(False)
        return state.have_last & ~state.warm & (state.last_iterations <= self.predict_below)

    def references(self, state: PathState, t_target):
        """`(f_scale, e_scale, count_first)` for the Newton attempt at `t_target`."""
        pred = self.predicted(state)
        dt = jnp.abs(t_target - state.t)
        f = jnp.where(pred, jnp.maximum(state.f_scale, state.f_rate * dt), state.f_scale)
        e = jnp.where(pred, jnp.maximum(state.e_scale, state.e_rate * dt**2), state.e_scale)
        return f, e, ~pred

    def propose(self, problem: AbstractProblem, state: PathState):
        """`(base, t_target, u0)`: where the next attempt starts, its target and first iterate."""
        gap = state.t_end - state.t
        direction = jnp.where(gap < 0, -1.0, 1.0)
        tiny = 1e-9 * jnp.maximum(jnp.abs(state.t_end - state.t0), 1e-300)
        reach = jnp.abs(gap) <= state.dt + tiny
        t_target = jnp.where(reach | state.warm, state.t_end, state.t + direction * state.dt)
        if self.predictor == "secant":
            r = jnp.where(self.predicted(state), (t_target - state.t) / state.dt_last, 0.0)
            guess = _scale(state.u_last, r)
        else:
            guess = None
        return state.base, t_target, problem.initial(state.base, t_target, guess)

    def update(self, problem: AbstractProblem, state: PathState, t_target, ns: NewtonState
               ) -> PathState:
        """Accept the attempt `ns` at `t_target` (advance the base, grow the increment) or cut
        the increment back (a failed warm start falls back to the path from `base0`)."""
        ok = ns.result == RESULTS.successful
        warm = state.warm
        new_base = problem.advance(state.base, ns.u)
        step_len = jnp.abs(t_target - state.t)
        if self.adaptive:
            grown = jnp.where(ns.iteration <= self.easy_iterations, state.dt * self.grow, state.dt)
            dt_ok = jnp.minimum(grown, self.max_increment * state.dt_nominal)
        else:
            dt_ok = jnp.minimum(2.0 * state.dt, state.dt_nominal)
        fail_cold = ~ok & ~warm
        cuts = jnp.where(ok | warm, 0, state.cuts + 1)
        base = _select(ok, new_base, jax.tree.map(lambda b0, b: jnp.where(warm, b0, b),
                                                  state.base0, state.base))
        t = jnp.where(ok, t_target, jnp.where(warm, state.t0, state.t))
        dt = jnp.where(ok, jnp.where(warm, state.dt, dt_ok),
                       jnp.where(warm, state.dt_nominal, 0.5 * state.dt))
        result = RESULTS.where(fail_cold & (cuts > self.max_cutbacks), RESULTS.max_cutbacks,
                               RESULTS.successful)
        attempts = state.steps + state.cutbacks + 1
        result = RESULTS.where((result == RESULTS.successful) & (attempts >= self.max_steps)
                               & ~(ok & (jnp.abs(state.t_end - t_target) == 0)),
                               RESULTS.max_steps, result)
        keep_scale = ok
        plain = ok & ~self.predicted(state) & ~warm & (step_len > 0)
        safe = jnp.where(step_len > 0, step_len, 1.0)
        f_rate = jnp.where(plain, jnp.maximum(state.f_rate, ns.residuals[0] / safe), state.f_rate)
        e_rate = jnp.where(plain, jnp.maximum(state.e_rate, ns.energies[0] / safe**2),
                           state.e_rate)
        return PathState(
            base=base, t=t, base0=state.base0, t0=state.t0, t_end=state.t_end, dt=dt,
            dt_nominal=state.dt_nominal,
            u_last=_select(ok & ~warm, ns.u, state.u_last),
            dt_last=jnp.where(ok & ~warm, jnp.maximum(step_len, 1e-300), state.dt_last),
            have_last=jnp.where(ok, ~warm, state.have_last & ~warm),
            last_iterations=jnp.where(ok, ns.iteration, state.last_iterations),
            cuts=cuts, steps=state.steps + ok.astype(jnp.int32),
            cutbacks=state.cutbacks + fail_cold.astype(jnp.int32),
            iterations=state.iterations + ns.iteration,
            f_scale=jnp.where(keep_scale, ns.f_scale, state.f_scale),
            e_scale=jnp.where(keep_scale, ns.e_scale, state.e_scale),
            f_rate=f_rate, e_rate=e_rate, warm=jnp.asarray(False), result=result,
            last_failure=RESULTS.where(ok, state.last_failure, ns.result))

    def terminate(self, state: PathState):
        """`(done, result)`: the end is reached or the path has failed."""
        reached = (state.t == state.t_end) & ~state.warm
        return reached | (state.result != RESULTS.successful), state.result


class Solution(eqx.Module):
    """Result of `solve`: `state` (the last converged state, at `t`), `t`, `result`
    (`RESULTS.successful` when `t = t_end`), `steps`, `cutbacks`, `iterations` (totals),
    `last_failure` (why the last failed Newton attempt failed), `residual` (final `‖R‖`),
    `path` (the final `PathState`)."""

    state: object
    t: jax.Array
    result: RESULTS
    steps: jax.Array
    cutbacks: jax.Array
    iterations: jax.Array
    last_failure: RESULTS
    residual: jax.Array
    path: PathState


def failure_message(result, last_failure, t, t_end) -> str:
    """A one-line description of a failed or stopped path (host values)."""
    msg = RESULTS[result]
    if result == RESULTS.max_cutbacks and last_failure != RESULTS.successful:
        msg += f" (last attempt: {RESULTS[last_failure]})"
    return f"{msg}; last converged t = {float(t):.6g} of {float(t_end):.6g}"


def _newton_loop(newton, problem, base, t, ns):
    def cond(n):
        return ~newton.terminate(n)[0]

    return jax.lax.while_loop(cond, lambda n: newton.step(problem, base, t, n), ns)


def solve(path: PathFollower, problem: AbstractProblem, base, t0, t_end, guess=None, *,
          f_scale=0.0, throw=True, use_guess=True) -> Solution:
    """Follow the path from the converged `base` at `t0` to `t_end` in `lax.while_loop`s
    (jittable, vmappable).

    **Arguments:** `path` (`PathFollower`), `problem` (`AbstractProblem`), `base`, `t0`,
    `t_end`, `guess` and `use_guess` (warm start, see `PathFollower.init`), `f_scale` (initial
    force reference), `throw` (raise at run time via `equinox.error_if` unless successful).

    **Returns:** `Solution`.
    """
    newton = path.newton
    state0 = path.init(problem, base, t0, t_end, guess, f_scale, use_guess)

    def body(carry):
        s, _ = carry
        b, t, u0 = path.propose(problem, s)
        ns = newton.init(problem, b, t, u0, *path.references(s, t))
        ns = _newton_loop(newton, problem, b, t, ns)
        return path.update(problem, s, t, ns), ns.residual

    def cond(carry):
        return ~path.terminate(carry[0])[0]

    s, rn = jax.lax.while_loop(cond, body, (state0, jnp.asarray(jnp.inf)))
    sol = Solution(state=s.base, t=s.t, result=s.result, steps=s.steps, cutbacks=s.cutbacks,
                   iterations=s.iterations, last_failure=s.last_failure, residual=rn, path=s)
    if throw:
        sol = eqx.tree_at(lambda q: q.state, sol, raise_if_failed(sol.state, sol.result))
    return sol


def raise_if_failed(x, result, prefix=""):
    """`x`, with a run-time error (also under `jit`, via `equinox.branched_error_if`) whose
    message is `prefix` plus the reason of `result` unless it is `RESULTS.successful`."""
    msgs = [f"{prefix}{m}" for m in RESULTS._index_to_message]
    return eqx.branched_error_if(x, result != RESULTS.successful, result._value, msgs)


# ------------------------------------------------------------------------------ host driver


class ConvergenceError(RuntimeError):
    """A path could not be completed (the one failure style of every jaxmorph Newton solve).

    **Attributes:** `last_state` (the last converged state), `last_load_factor` (its path
    parameter), `history` (`StepRecord`s of the attempts), `result` (`RESULTS`)."""

    def __init__(self, message, last_state, last_load_factor, history, result=None):
        super().__init__(message)
        self.last_state = last_state
        self.last_load_factor = last_load_factor
        self.history = history
        self.result = result


@dataclasses.dataclass
class StepRecord:
    """One attempted increment (host driver): `load_factor` (its target `t`), `converged`,
    `iterations` (Newton updates), `residual_norms` (`‖R‖` per linearisation, first entry
    before any update), `energy_norms` (`|δ·R|`), `floors` (round-off estimates), `time` (s),
    `reason` (empty when converged), `checks` (cheap convergence checks tried: each passed one
    replaced a linearisation, see `Newton`)."""

    load_factor: float
    converged: bool
    iterations: int
    residual_norms: list
    energy_norms: list
    floors: list
    time: float
    reason: str = ""
    checks: int = 0


@dataclasses.dataclass
class HostSolution:
    """Result of `solve_host`: `state` (last converged) at `t`, `result` (`RESULTS`), `message`
    (empty when successful), `records` (`StepRecord` per attempt), `ts` / `states` (per
    converged increment; `states` only with `keep_states`), `steps`, `cutbacks`, `iterations`,
    `time` (s)."""

    state: object
    t: float
    result: RESULTS
    message: str
    records: list
    ts: list
    states: list
    steps: int
    cutbacks: int
    iterations: int
    time: float


@eqx.filter_jit
def _init(path, problem, base, t0, t_end, guess, f_scale):
    return path.init(problem, base, t0, t_end, guess, f_scale)


@eqx.filter_jit
def _propose(path, problem, state):
    b, t, u0 = path.propose(problem, state)
    return t, u0, path.newton.init(problem, b, t, u0, *path.references(state, t))


@eqx.filter_jit
def _newton_step(newton, problem, base, t, ns):
    return newton.step(problem, base, t, ns)


@eqx.filter_jit
def _update(path, problem, state, t, ns):
    return path.update(problem, state, t, ns)


# The host driver's test between attempts: one program, not one per operation and attempt.
_terminate = eqx.filter_jit(lambda path, state: path.terminate(state))


def solve_host(path: PathFollower, problem: AbstractProblem, base, t0, targets, guess=None, *,
               f_scale=0.0, throw=True, callback=None, keep_states=False, error=ConvergenceError) -> HostSolution:
    """Follow the path through each of `targets` in turn, on the host.

    **Arguments:**
    - `path`, `problem`, `base` (converged at `t0`), `guess`, `f_scale`: as `solve`.
    - `targets`: the path parameters to reach, in order (each one is hit exactly; increments
      between them follow `path`).
    - `callback`: optional `(StepRecord, state) -> bool | None`, called after every attempt
      with the record and the last converged state; returning `True` stops the solve cleanly
      (`RESULTS.stopped`, the last converged state kept).
    - `keep_states`: also return the converged state of every increment.
    - `throw`: raise `error(message, state, t, records, result)` unless successful or stopped.

    **Returns:** `HostSolution`.
    """
    t_start = time.perf_counter()
    targets = [float(v) for v in np.atleast_1d(targets)]
    if not targets or not np.all(np.isfinite(targets)):
        raise ValueError("targets must be a non-empty sequence of finite numbers")
    newton = path.newton
    state = _init(path, problem, base, jnp.asarray(t0, jnp.float64),
                  jnp.asarray(targets[0], jnp.float64), guess, jnp.asarray(f_scale, jnp.float64))
    records, ts, states = [], [], []
    result = RESULTS.successful
    for k, target in enumerate(targets):
        if k > 0:
            state = path.retarget(state, target)
        while not bool(_terminate(path, state)[0]):
            t0_att = time.perf_counter()
            t, u0, ns = _propose(path, problem, state)
            b = state.base
            while True:
                ns = _newton_step(newton, problem, b, t, ns)
                if bool(ns.done):
                    break
            state = _update(path, problem, state, t, ns)
            n = int(ns.iteration)
            ok = ns.result == RESULTS.successful
            m = min(n + 1, newton.record)
            rec = StepRecord(float(t), bool(ok), n, np.asarray(ns.residuals[:m]).tolist(),
                             np.asarray(ns.energies[:m]).tolist(),
                             np.asarray(ns.floors[:m]).tolist(),
                             time.perf_counter() - t0_att, "" if ok else RESULTS[ns.result],
                             int(ns.checks))
            records.append(rec)
            if ok:
                ts.append(float(state.t))
                if keep_states:
                    states.append(state.base)
            if callback is not None and callback(rec, state.base) is True:
                result = RESULTS.stopped
                break
        if result == RESULTS.stopped or state.result != RESULTS.successful:
            break
    if result != RESULTS.stopped:
        result = state.result
    message = "" if result == RESULTS.successful else failure_message(
        result, state.last_failure, state.t, targets[-1])
    out = HostSolution(state=state.base, t=float(state.t), result=result, message=message,
                       records=records, ts=ts, states=states, steps=int(state.steps),
                       cutbacks=int(state.cutbacks), iterations=int(state.iterations),
                       time=time.perf_counter() - t_start)
    if throw and result not in (RESULTS.successful, RESULTS.stopped):
        raise error(message, out.state, out.t, records, result)
    return out
