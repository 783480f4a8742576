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
        problem = shell.ShellProblem(self.model, _with_pressure(self.params, p), self.solver,
                                     self.h, self.prepared)
        Rf, Kc, K = problem.constrained(state, jnp.asarray(1.0), delta)
        model = self.model
        N = model.n_nodes
        x = state.x + delta.reshape(N, 5)[:, :3]
        V, gx = jax.value_and_grad(lambda xx: cavity_volume(model.mesh.triangles, xx))(x)
        g = jnp.concatenate([gx, jnp.zeros((N, 2), gx.dtype)], 1).reshape(-1)
        gf = jnp.where(model.fixed, 0.0, g)
        fact = self.solver.factor(Kc)
        u1 = self.solver.solve(fact, -Rf)
        u2 = self.solver.solve(fact, gf)
        c = V - t * self.volume0
        dp = (-c - gf @ u1) / (gf @ u2)
        step = u1 + dp * u2
        return newton.Linearisation(
            step=(step, dp), residual=jnp.linalg.norm(Rf), energy=jnp.dot(step, Rf),
            floor=round_off_floor(model, K, self.h), scale=jnp.abs(p) * jnp.linalg.norm(gf),
            satisfied=jnp.abs(c) <= self.vtol * self.volume0)

    def advance(self, base, u):
        return shell.update_state(base[0], u[0]), base[1] + u[1]


@eqx.filter_jit
def _volume_of(model, state):
    return cavity_volume(model.mesh.triangles, state.x)


@dataclasses.dataclass
class VolumePath:
    """Result of `inflate_volume`: per converged step the `volumes` (mm³), `pressures` (MPa) and
    `states` (`shell.ShellState`), `iterations`, total `time` (s), and the reference volume
    `volume0` of the undeformed cavity."""

    volumes: list
    pressures: list
    states: list
    iterations: list
    volume0: float
    time: float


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
