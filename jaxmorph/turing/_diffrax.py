"""Reaction–diffusion through `diffrax.diffeqsolve` (`simulate(..., integrator="diffrax")`).

The vector field is `_dynamics.vector_field`, the same function the hand-written steppers use.

- `scheme="explicit"`: `diffrax.Euler` at a constant step (default the stability bound,
  `stable_time_step`); step for step the hand-written forward Euler (tested to 1e-10).
- `scheme="imex"`: `diffrax.KenCarp4` (4th-order additive Runge–Kutta: the diffusion
  `−M⁻¹K x` implicit, the kinetics `R(x)` explicit) with adaptive steps
  (`diffrax.PIDController`) and a steady-state event (`max |ẋ| < tol` once `t ≥ t_min`, the
  hand-written integrators' measure).

**Implicit stages.** diffrax's default root finder (`VeryChord`) solves each stage with a dense
Jacobian, `(2N)²` entries: 230 MB and an O(N³) factorisation at 2 700 nodes, and its
matrix-free variant fails on this JAX version (a linearised operator in a loop carry).
The implicit term here is linear and known, so `LinearStageSolver` solves the stage equations
`g(k) = 0` exactly in one Newton step: their Jacobian is `I + c M⁻¹K` for a scalar `c` (the
stage's γ·h), read off with one Jacobian-vector product `J r` on a fixed probe `r`
(`c = ⟨J r − r, M⁻¹K r⟩ / ‖M⁻¹K r‖²`, and checked: a relative misfit above 1e-8 fails the stage,
so diffrax rejects the step), then `(M + c K_s) δ = M g` by the IMEX solvers of `_integrate`
(default Jacobi-preconditioned CG: the matrix changes every step, and a CG solve costs less
than a klujax refactorisation; `solver="klu"` or `"dense"` on request).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import optimistix as optx

from ._dynamics import diffusion_rate, reaction_rate, steady_residual, vector_field
from ._model import Kinetics

# KenCarp4's error tolerances. Looser ones stall: with rtol 1e-4 / atol 1e-6 the steps grow to
# the explicit kinetics' stability limit and max|ẋ| stayed at 3e-5 (tube, 1 562 nodes) instead of
# falling below the steady-state tol 1e-5 (benchmarks/README.md, "diffrax").
RTOL, ATOL = 1e-6, 1e-8
PROBE_TOL = 1e-8  # relative misfit of J r against r + c M⁻¹K r


class _StageState(eqx.Module):
    step: jax.Array
    result: optx.RESULTS


class _NoAux(eqx.Module):
    fn: object

    def __call__(self, y, args):
        return self.fn(y, args)[0]


class LinearStageSolver(optx.AbstractRootFinder):
    """Root finder for the implicit stages of an IMEX Runge–Kutta method whose implicit term is
    the linear diffusion `−M⁻¹K x` of `op` (see the module notes): one exact Newton step.
    Only for affine stage equations (the terms `_terms` builds): the probe checks the Jacobian's
    form at the current point, not that the equations are affine. (A residual check after the
    step was tried and dropped: near a steady state the stage residuals fall to the round-off of
    the state, 1e-15, and a relative test then rejected steps without end.)

    **Fields:** `op` (`SurfaceOperator`), `factory` (`_integrate.imex_factory(op)[0]`)."""

    op: object
    factory: object
    rtol: float = 0.0  # unused: the stage equations are affine and solved exactly
    atol: float = 0.0
    norm: object = optx.max_norm

    def init(self, fn, y, args, options, f_struct, aux_struct, tags):
        if "init_state" in options:
            return options["init_state"]
        return _StageState(jnp.array(0), optx.RESULTS.successful)

    def step(self, fn, y, args, options, state, tags):
        g, aux = fn(y, args)
        probe = jnp.cos(jnp.arange(y.size, dtype=y.dtype).reshape(y.shape) * 0.7548776662)
        _, Jr = jax.jvp(lambda k: _NoAux(fn)(k, args), (y,), (probe,))
        d = -diffusion_rate(self.op, probe)  # M⁻¹K r
        c = jnp.vdot(Jr - probe, d) / jnp.vdot(d, d)
        misfit = jnp.linalg.norm(Jr - probe - c * d) / jnp.linalg.norm(Jr)
        solve = self.factory.factor(c)
        y_new = y - solve(self.op, self.op.mass * g, g)
        ok = (misfit < PROBE_TOL) & jnp.all(jnp.isfinite(y_new))
        result = optx.RESULTS.where(ok, optx.RESULTS.successful,
                                    optx.RESULTS.nonlinear_divergence)
        return y_new, _StageState(state.step + 1, result), aux

    def terminate(self, fn, y, args, options, state, tags):
        return state.step >= 1, state.result

    def postprocess(self, fn, y, aux, args, options, state, tags, result):
        return y, aux, {}


def _terms(op, kinetics):
    import diffrax

    explicit = diffrax.ODETerm(lambda t, x, args: reaction_rate(kinetics, x))
    implicit = diffrax.ODETerm(lambda t, x, args: diffusion_rate(op, x))
    return diffrax.MultiTerm(explicit, implicit)


@eqx.filter_jit
def _imex_chunk(x, t0, t1, dt0, t_min, tol, op, kinetics, factory):
    import diffrax

    solver = diffrax.KenCarp4(root_finder=LinearStageSolver(op, factory))

    def steady(t, y, args, **kwargs):
        return (t >= t_min) & (steady_residual(op, kinetics, y) < tol)

    sol = diffrax.diffeqsolve(
        _terms(op, kinetics), solver, t0, t1, dt0, x,
        stepsize_controller=diffrax.PIDController(rtol=RTOL, atol=ATOL),
        event=diffrax.Event(steady), max_steps=None, saveat=diffrax.SaveAt(t1=True),
        adjoint=diffrax.RecursiveCheckpointAdjoint(checkpoints=1), throw=False)
    return (sol.ys[-1], sol.ts[-1], sol.stats["num_accepted_steps"],
            sol.stats["num_rejected_steps"], sol.result == diffrax.RESULTS.successful,
            sol.result == diffrax.RESULTS.event_occurred)


@eqx.filter_jit
def _explicit_chunk(x, t0, dt, n_steps, op, kinetics):
    import diffrax

    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(vector_field), diffrax.Euler(), t0, t0 + n_steps * dt, dt, x,
        args=(op, kinetics), stepsize_controller=diffrax.ConstantStepSize(),
        max_steps=None, saveat=diffrax.SaveAt(t1=True), throw=False)
    return sol.ys[-1], sol.stats["num_steps"]


def advancer(op, kinetics: Kinetics, *, scheme, dt, chunk, t_max, tol, t_min, solver):
    """`(advance, solver used)`: the diffrax chunks of `_integrate.simulate`'s host loop
    (arguments already checked there). `advance(x, t)` integrates `chunk × dt` model time (up
    to `t_max`) and returns `(x, t, accepted steps, rejected steps, max |ẋ|, ok, steady event)`;
    the adaptive run starts each chunk from the previous chunk's mean step."""
    from ._integrate import imex_factory  # the IMEX solvers live with the hand stepper

    tol_j, t_min_j = jnp.asarray(tol, jnp.float64), jnp.asarray(t_min, jnp.float64)
    used, factory = None, None
    if scheme == "imex":
        # "auto": CG, because the stage matrix changes with every step: at 1 562 nodes a klujax
        # refactorisation + solve costs 5.6 ms, a Jacobi-CG solve 0.6–2 ms (c = 0.5–50)
        factory, used = imex_factory(op, "cg" if solver == "auto" else solver)
    span = chunk * dt  # model time per compiled call (the unit of progress reports)
    step_guess = [dt]

    def advance(x, t):
        t1 = min(t + span, t_max)
        if scheme == "explicit":
            k = int(round((t1 - t) / dt)) or 1
            x_new, n_done = _explicit_chunk(x, jnp.asarray(t, jnp.float64),
                                            jnp.asarray(dt, jnp.float64), k, op, kinetics)
            t_new, acc, rej, ok, event = t + k * dt, int(n_done), 0, True, False
        else:
            x_new, t_new, acc, rej, ok, event = _imex_chunk(
                x, jnp.asarray(t, jnp.float64), jnp.asarray(t1, jnp.float64),
                jnp.asarray(step_guess[0], jnp.float64), t_min_j, tol_j, op, kinetics, factory)
            t_new, acc, rej, event = float(t_new), int(acc), int(rej), bool(event)
            ok = bool(ok) or event
            if acc:
                step_guess[0] = (t_new - t) / acc  # the next call starts near the current step
        res = float(steady_residual(op, kinetics, x_new))
        return x_new, t_new, acc, rej, res, ok, event

    return advance, used
