"""Volume- and arc-length-controlled inflation on the host: `inflate_volume` (the cavity volume
a constraint, the pressure its multiplier: through pressure maxima) and `inflate_arclength`
(Riks: through folds of the volume too). The bordered problems themselves, and why each control
works where it does, are `jaxmorph.shell.VolumeProblem` / `ArcLengthProblem` (`shell._control`).
"""

from __future__ import annotations

import dataclasses
import time

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .. import newton, shell
from ..shell import ArcLengthProblem, VolumeProblem, cavity_volume


@eqx.filter_jit
def _tangent(problem: ArcLengthProblem, state, pressure, hint):
    return problem.tangent(state, pressure, hint)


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
    problem = VolumeProblem.of(model, params, solver, vtol)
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
