"""Volume-controlled inflation: the cavity volume a constraint, the pressure its multiplier.

Under pressure control Newton cannot pass a pressure maximum (the balloon's limit point, S10's
soft-spot bulging). Volume control prescribes the enclosed volume `V(x) = V_target` and solves for
the increment `Δ` and the pressure `p` together (bordered Newton; Riks-type methods do the same
with an arc length instead of the volume):

    [ K   −g ] [δ ]     [ R       ]         R = ∂(U − pV)/∂Δ  (shell.residual_and_tangent, λ = 1)
    [ gᵀ   0 ] [δp] = − [ V − V_t ]         g = ∂V/∂Δ,  K = ∂R/∂Δ (includes −p ∂g/∂Δ)

solved with one factorisation of `K` and two solves (`K u₁ = −R`, `K u₂ = g`,
`δp = (−(V − V_t) − g·u₁)/(g·u₂)`, `δ = u₁ + δp u₂`), which stays well posed at and past the
pressure maximum where `K` alone turns singular/indefinite along the inflation mode.

Volume control fails where the volume itself turns back along the path (a fold in `V`: the
bordered matrix above turns singular; measured on the quick C print at V/V₀ = 1.872, where a
mode localised over a fifth of the tube crosses zero). `inflate_arclength` follows the path
through such folds (and through pressure maxima) by its arc length instead (Riks, normal
plane, displacement norm): with `n` the unit direction of the last converged increment and `Δs`
the step length,

    [ K   −g ] [δ ]     [ R            ]
    [ nᵀ   0 ] [δp] = − [ n·Δ − Δs     ]

solved the same way (`δp = (−c − n·u₁)/(n·u₂)`, `c = n·Δ − Δs`): well posed at folds of `p`
and of `V` alike, since `n·u₂ ≠ 0` there.

The volume is `Σ x0·(x1×x2)/6` over the triangles, the same expression the shell uses for its
`−pV` potential: exact for a closed mesh, and for a symmetry-reduced model (sphere octant, tube
octant) exact as long as every symmetry plane passes through the origin (the missing faces then
have `x·n = 0`).
"""

from __future__ import annotations

import dataclasses
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .. import linalg, newton, shell
from ..shell import round_off_floor


def cavity_volume(triangles, x):
    """Enclosed volume (mm³) of the surface `x` `(N, 3)`: `Σ x0·(x1×x2)/6` (divergence theorem)."""
    e = x[triangles]
    return jnp.sum(jnp.einsum("ei,ei->e", e[:, 0], jnp.cross(e[:, 1], e[:, 2]))) / 6.0


def _with_pressure(params, p):
    return eqx.tree_at(lambda q: q.pressure, params, p)


def _two_solves(model, params, solver, h, prepared, state, p, delta):
    """The bordered systems' common part at the increment `delta` from `state`, pressure `p`:
    `(Rf, K, V, gf, u₁, u₂)` — free residual, unconstrained tangent values, cavity volume,
    its free gradient `g`, and `K u₁ = −R`, `K u₂ = g` with one factorisation."""
    problem = shell.ShellProblem(model, _with_pressure(params, p), solver, h, prepared)
    Rf, Kc, K = problem.constrained(state, jnp.asarray(1.0), delta)
    N = model.n_nodes
    x = state.x + delta.reshape(N, 5)[:, :3]
    V, gx = jax.value_and_grad(lambda xx: cavity_volume(model.mesh.triangles, xx))(x)
    g = jnp.concatenate([gx, jnp.zeros((N, 2), gx.dtype)], 1).reshape(-1)
    gf = jnp.where(model.fixed, 0.0, g)
    fact = solver.factor(Kc)
    return Rf, K, V, gf, solver.solve(fact, -Rf), solver.solve(fact, gf)


class VolumeProblem(newton.AbstractProblem):
    """Volume control as a `newton.AbstractProblem`: path parameter `V/V₀`, base
    `(ShellState, p)`, iterate `(Δ (5N,), δp)` (the pressure increment from the base's).

    **Fields:** `model`, `params`, `solver`, `h` (`shell` floor weights), `volume0` (mm³),
    `vtol` (the constraint `|V − V_t| ≤ vtol · V₀` must hold at convergence), `prepared`
    (reference-only element data of `params`, pressure-independent, once per solve).
    """

    model: shell.ShellModel
    params: shell.ShellParams
    solver: linalg.AbstractLinearSolver
    h: jax.Array
    volume0: jax.Array
    vtol: jax.Array
    prepared: object = None

    def initial(self, base, t, guess):
        if guess is None:
            return jnp.zeros(self.model.n_dofs), jnp.asarray(0.0)
        return jnp.where(self.model.fixed, 0.0, guess[0]), guess[1]

    def linearise(self, base, t, u):
        state, p0 = base
        delta, dp_k = u
        p = p0 + dp_k
        model = self.model
        Rf, K, V, gf, u1, u2 = _two_solves(model, self.params, self.solver, self.h,
                                           self.prepared, state, p, delta)
        c = V - t * self.volume0
        dp = (-c - gf @ u1) / (gf @ u2)
        step = u1 + dp * u2
        return newton.Linearisation(
            step=(step, dp), residual=jnp.linalg.norm(Rf), energy=jnp.dot(step, Rf),
            floor=round_off_floor(model, K, self.h), scale=jnp.abs(p) * jnp.linalg.norm(gf),
            satisfied=jnp.abs(c) <= self.vtol * self.volume0)

    def advance(self, base, u):
        return shell.update_state(base[0], u[0]), base[1] + u[1]


class ArcLengthProblem(newton.AbstractProblem):
    """Arc-length control (Riks, normal plane, displacement norm) as a `newton.AbstractProblem`:
    path parameter the arc length `s` (mm, the norm of the free displacement/rotation
    increments), base `(ShellState, p, s, n)` with `n` `(5N,)` the unit direction of the last
    converged increment, iterate `(Δ (5N,), δp)`. The first iterate is zero: the first Newton
    step is then the tangent predictor of length `Δs` along `n`'s side of the path.

    **Fields:** `model`, `params`, `solver`, `h` (`shell` floor weights), `stol` (the
    constraint `|n·Δ − Δs| ≤ stol · Δs` must hold at convergence), `prepared`.
    """

    model: shell.ShellModel
    params: shell.ShellParams
    solver: linalg.AbstractLinearSolver
    h: jax.Array
    stol: jax.Array
    prepared: object = None

    def initial(self, base, t, guess):
        return jnp.zeros(self.model.n_dofs), jnp.asarray(0.0)

    def linearise(self, base, t, u):
        state, p0, s0, n = base
        delta, dp_k = u
        p = p0 + dp_k
        model = self.model
        Rf, K, _, gf, u1, u2 = _two_solves(model, self.params, self.solver, self.h,
                                           self.prepared, state, p, delta)
        ds = t - s0
        c = n @ delta - ds
        dp = (-c - n @ u1) / (n @ u2)
        step = u1 + dp * u2
        return newton.Linearisation(
            step=(step, dp), residual=jnp.linalg.norm(Rf), energy=jnp.dot(step, Rf),
            floor=round_off_floor(model, K, self.h), scale=jnp.abs(p) * jnp.linalg.norm(gf),
            satisfied=jnp.abs(c) <= self.stol * jnp.abs(ds))

    def advance(self, base, u):
        state, p0, s0, n = base
        delta, dp = u
        # s advances by the constrained length n·Δ (= Δs to `stol`), so that the path
        # follower's parameter and the base's agree; the new direction is the secant Δ/|Δ|.
        return (shell.update_state(state, delta), p0 + dp, s0 + n @ delta,
                delta / jnp.maximum(jnp.linalg.norm(delta), 1e-300))


@eqx.filter_jit
def _tangent(problem: ArcLengthProblem, state, pressure, hint):
    """The path's tangent at a converged `state`: `K⁻¹ g` (the nodal rates per unit pressure,
    free DOFs), normalised and turned to the side of `hint`."""
    *_, u2 = _two_solves(problem.model, problem.params, problem.solver, problem.h,
                         problem.prepared, state, pressure, jnp.zeros(problem.model.n_dofs))
    t = u2 / jnp.linalg.norm(u2)
    return jnp.where(hint @ t < 0, -t, t)


@eqx.filter_jit
def _volume_of(model, state):
    return cavity_volume(model.mesh.triangles, state.x)


@dataclasses.dataclass
class VolumePath:
    """Result of `inflate_volume` / `inflate_arclength`: per converged step the `volumes` (mm³),
    `pressures` (MPa) and `states` (`shell.ShellState`), `iterations`, total `time` (s), the
    reference volume `volume0` of the undeformed cavity, `message` (why a path run with
    `throw=False` ended early; empty when it did not) and, for `inflate_arclength`, the
    `arc_lengths` (mm) of the converged states from the start."""

    volumes: list
    pressures: list
    states: list
    iterations: list
    volume0: float
    time: float
    message: str = ""
    arc_lengths: list = dataclasses.field(default_factory=list)


def inflate_volume(model: shell.ShellModel, params: shell.ShellParams, volume_ratios, *,
                   state=None, pressure=0.0, solver=None, rtol=1e-9, vtol=1e-11, max_iter=25,
                   max_cutbacks=8, predictor="secant", progress=None) -> VolumePath:
    """Follow the inflation path under volume control (`newton.solve_host` on `VolumeProblem`).

    **Arguments:**
    - `model`, `params`: a shell problem with `model.closed = True` (pressure as `−pV`);
      `params.pressure` is ignored (the pressure is the unknown).
    - `volume_ratios`: increasing targets `V/V₀` (V₀ the undeformed cavity volume).
    - `state`, `pressure`: starting state (default undeformed) and its pressure (MPa).
    - `rtol`: converged when `‖R‖ ≤ rtol · max(p ‖g‖)` (the size of the pressure load seen so
      far; or within the round-off floor) and `|V − V_t| ≤ vtol · V₀`.
    - `max_cutbacks`: successive halvings of a volume increment before `shell.ConvergenceError`.
    - `predictor`: `"secant"` or `"none"` (`newton.PathFollower`).
    - `progress`: optional callable `(step, V/V₀, p, iterations)` after each converged step;
      returning `True` stops the path there (the steps so far are returned).

    **Returns:** `VolumePath`.
    """
    if not model.closed:
        raise ValueError("inflate_volume needs a model built with closed=True (pressure as −pV; "
                         "a symmetry-reduced cavity must have its symmetry planes through the origin)")
    targets = [float(v) for v in np.atleast_1d(volume_ratios)]
    if not targets or np.any(np.diff(targets) <= 0):
        raise ValueError("volume_ratios must be a non-empty increasing sequence")
    solver = shell.as_solver(solver, model)
    state = model.initial_state(params) if state is None else state
    t0 = time.perf_counter()
    V0 = float(_volume_of(model, model.initial_state(params)))
    if V0 <= 0:
        raise ValueError(f"the undeformed cavity volume is {V0:.4g} mm³ (must be > 0: outward "
                         "normals, symmetry planes through the origin)")
    shell_problem = shell.ShellProblem.of(model, params, solver)
    problem = VolumeProblem(model, params, solver, shell_problem.h, jnp.asarray(V0),
                            jnp.asarray(vtol, jnp.float64), shell_problem.prepared)
    path = newton.PathFollower(
        newton.Newton(rtol=rtol, atol=0.0, etol=float("inf"), stall_rtol=0.0,
                      stall_etol=float("inf"), max_iter=max_iter),
        n_steps=1, max_cutbacks=max_cutbacks, predictor=predictor)
    out = VolumePath([], [], [], [], V0, 0.0)

    def callback(rec, base):
        if not rec.converged:
            return None
        st, p = base
        out.volumes.append(rec.load_factor * V0)
        out.pressures.append(float(p))
        out.states.append(st)
        out.iterations.append(rec.iterations)
        if progress is not None:
            return progress(len(out.volumes), rec.load_factor, float(p), rec.iterations)
        return None

    base = (state, jnp.asarray(float(pressure), jnp.float64))
    newton.solve_host(path, problem, base, float(_volume_of(model, state)) / V0, targets,
                      callback=callback, error=shell.ConvergenceError)
    out.time = time.perf_counter() - t0
    return out


def inflate_arclength(model: shell.ShellModel, params: shell.ShellParams, state, pressure,
                      direction, step, *, max_steps=200, max_increment=4.0, until=None,
                      solver=None, rtol=1e-9,
                      stol=1e-9, max_iter=25, max_cutbacks=6, progress=None, throw=True
                      ) -> VolumePath:
    """Follow the inflation path by its arc length from a converged `state` at `pressure` (MPa)
    (`newton.solve_host` on `ArcLengthProblem`): through pressure maxima and through folds of
    the cavity volume, where `inflate_volume` cannot go on.

    **Arguments:**
    - `model` (`closed=True`), `params` (`params.pressure` ignored), `state`, `pressure`.
    - `direction`: `(5N,)` the side of the path to follow, e.g. the last increment of the
      path that led to `state`: the first step goes along the path's tangent at `state`
      (`K⁻¹ g`, the nodal rates per unit pressure) turned to this side; later ones along the
      last converged increment.
    - `step`: the first arc-length increment (mm, the norm of the nodal increments); later
      ones grow ×1.5 after easy steps (≤ 4 iterations, up to `max_increment` × `step`; 1:
      equal steps) and are halved on failure (`max_cutbacks` times in a row before
      `shell.ConvergenceError`).
    - `max_steps`: converged increments at most; `until`: optional `ShellState -> bool`, stop
      after the first state where it is true (e.g. the bend angle reached).
    - `rtol`: converged when `‖R‖ ≤ rtol · p ‖g‖` (or within the round-off floor) and the
      arc-length constraint holds to `stol`.
    - `progress`: optional `(step, V/V₀, p, iterations)` after each converged increment;
      returning `True` stops the path there.
    - `throw`: raise `shell.ConvergenceError` when an increment fails `max_cutbacks` times;
      `False`: return the converged part, the reason in `VolumePath.message`.

    **Returns:** `VolumePath` (volumes, pressures, states, iterations of the converged
    increments, not including the start).
    """
    if not model.closed:
        raise ValueError("inflate_arclength needs a model built with closed=True (pressure as −pV)")
    if not (np.isfinite(step) and step > 0):
        raise ValueError(f"step must be a positive arc length (mm), got {step}")
    n = jnp.where(model.fixed, 0.0, jnp.asarray(direction, jnp.float64).reshape(-1))
    norm = float(jnp.linalg.norm(n))
    if not (np.isfinite(norm) and norm > 0):
        raise ValueError("direction must be a finite, non-zero (5N,) increment on the free DOFs")
    solver = shell.as_solver(solver, model)
    t0 = time.perf_counter()
    V0 = float(_volume_of(model, model.initial_state(params)))
    shell_problem = shell.ShellProblem.of(model, params, solver)
    problem = ArcLengthProblem(model, params, solver, shell_problem.h,
                               jnp.asarray(stol, jnp.float64), shell_problem.prepared)
    n_steps = int(max_steps)
    if not max_increment >= 1.0:
        raise ValueError(f"max_increment must be ≥ 1, got {max_increment}")
    # the path follower's nominal increment is (t_end − t0) / its n_steps: make it `step`, with
    # t_end beyond what `max_steps` increments of the largest size can reach (the callback
    # stops the path after `max_steps` converged increments)
    reach = int(np.ceil(max_increment)) * n_steps
    path = newton.PathFollower(
        newton.Newton(rtol=rtol, atol=0.0, etol=float("inf"), stall_rtol=0.0,
                      stall_etol=float("inf"), max_iter=max_iter),
        n_steps=reach, max_cutbacks=max_cutbacks, predictor="none", adaptive=True,
        max_increment=max_increment, max_steps=4 * n_steps + 4 * int(max_cutbacks))
    out = VolumePath([], [], [], [], V0, 0.0)

    def callback(rec, base):
        if not rec.converged:
            return None
        st, p, arc, _ = base
        out.arc_lengths.append(float(arc))
        out.volumes.append(float(_volume_of(model, st)))
        out.pressures.append(float(p))
        out.states.append(st)
        out.iterations.append(rec.iterations)
        stop = None
        if progress is not None:
            stop = progress(len(out.volumes), out.volumes[-1] / V0, float(p), rec.iterations)
        if len(out.states) >= n_steps or (until is not None and until(st)):
            stop = True
        return stop

    p = jnp.asarray(float(pressure), jnp.float64)
    # The first normal plane is the path's own tangent there, not the hint: near a fold of the
    # volume the path turns into a local mode nearly orthogonal to the increments before it
    # (the quick C print: a secant direction there cut no nearby path state).
    n = _tangent(problem, state, p, n / norm)
    if not bool(jnp.all(jnp.isfinite(n))):
        raise ValueError("inflate_arclength: the tangent at the start is not finite (a singular "
                         "tangent stiffness at the start state?)")
    base = (state, p, jnp.asarray(0.0), n)
    sol = newton.solve_host(path, problem, base, 0.0, [float(step) * reach],
                            callback=callback, error=shell.ConvergenceError, throw=throw)
    out.message = "" if sol.result == newton.RESULTS.stopped else sol.message  # stops asked for
    out.time = time.perf_counter() - t0
    return out
