"""Inflation controlled by the cavity volume or by the path's arc length: the pressure becomes
one more unknown, bordered onto the shell's tangent.

Under pressure control Newton cannot pass a pressure maximum (the balloon's limit point, S10's
soft-spot bulging), and near one a small change of the structure has no equilibrium at the same
pressure. Volume control prescribes the enclosed volume `V(x) = V_target` and solves for the
increment `Δ` and the pressure `p` together (bordered Newton; Riks-type methods do the same
with an arc length instead of the volume):

    [ K   −g ] [δ ]     [ R       ]         R = ∂(U − pV)/∂Δ  (residual_and_tangent, λ = 1)
    [ gᵀ   0 ] [δp] = − [ V − V_t ]         g = ∂V/∂Δ,  K = ∂R/∂Δ (includes −p ∂g/∂Δ)

solved with one factorisation of `K` and two solves (`K u₁ = −R`, `K u₂ = g`,
`δp = (−(V − V_t) − g·u₁)/(g·u₂)`, `δ = u₁ + δp u₂`), which stays well posed at and past the
pressure maximum where `K` alone turns singular/indefinite along the inflation mode.

Volume control fails where the volume itself turns back along the path (a fold in `V`: the
bordered matrix above turns singular; measured on the quick C print at V/V₀ = 1.872, where a
mode localised over a fifth of the tube crosses zero). `ArcLengthProblem` follows the path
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

The path drivers are `jaxmorph.verify.inflate_volume` / `inflate_arclength` (host) and
`jaxmorph.sensitivity.volume_equilibrium` (jittable, differentiable).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from .. import linalg, newton
from ._model import ShellModel, ShellParams, update_state
from ._newton import ShellProblem, round_off_floor


def cavity_volume(triangles, x):
    """Enclosed volume (mm³) of the surface `x` `(N, 3)`: `Σ x0·(x1×x2)/6` (divergence theorem)."""
    e = x[triangles]
    return jnp.sum(jnp.einsum("ei,ei->e", e[:, 0], jnp.cross(e[:, 1], e[:, 2]))) / 6.0


def with_pressure(params: ShellParams, p) -> ShellParams:
    """`params` with its pressure (MPa) replaced by `p`."""
    return eqx.tree_at(lambda q: q.pressure, params, p)


def volume_gradient(model: ShellModel, x):
    """`(V, g)`: the cavity volume (mm³) of the nodes `x` `(N, 3)` and its gradient `g` `(5N,)`
    on the shell's DOFs (zero on the rotations and on the fixed DOFs)."""
    N = model.n_nodes
    V, gx = jax.value_and_grad(lambda xx: cavity_volume(model.mesh.triangles, xx))(x)
    g = jnp.concatenate([gx, jnp.zeros((N, 2), gx.dtype)], 1).reshape(-1)
    return V, jnp.where(model.fixed, 0.0, g)


def _two_solves(model, params, solver, h, prepared, state, p, delta):
    """The bordered systems' common part at the increment `delta` from `state`, pressure `p`:
    `(Rf, K, V, gf, u₁, u₂)` — free residual, unconstrained tangent values, cavity volume,
    its free gradient `g`, and `K u₁ = −R`, `K u₂ = g` with one factorisation."""
    problem = ShellProblem(model, with_pressure(params, p), solver, h, prepared)
    Rf, Kc, K = problem.constrained(state, jnp.asarray(1.0), delta)
    x = state.x + delta.reshape(model.n_nodes, 5)[:, :3]
    V, gf = volume_gradient(model, x)
    fact = solver.factor(Kc)
    return Rf, K, V, gf, solver.solve(fact, -Rf), solver.solve(fact, gf)


class VolumeProblem(newton.AbstractProblem):
    """Volume control as a `newton.AbstractProblem`: path parameter `V/V₀`, base
    `(ShellState, p)`, iterate `(Δ (5N,), δp)` (the pressure increment from the base's).

    **Fields:** `model`, `params`, `solver`, `h` (`ShellProblem` floor weights), `volume0`
    (mm³), `vtol` (the constraint `|V − V_t| ≤ vtol · V₀` must hold at convergence),
    `prepared` (reference-only element data of `params`, pressure-independent, once per solve).
    """

    model: ShellModel
    params: ShellParams
    solver: linalg.AbstractLinearSolver
    h: jax.Array
    volume0: jax.Array
    vtol: jax.Array
    prepared: object = None

    @classmethod
    def of(cls, model: ShellModel, params: ShellParams, solver, vtol=1e-11):
        """The problem with its per-solve data (floor weights, prepared element data, the
        undeformed cavity volume `V₀` of `params.X`)."""
        sp = ShellProblem.of(model, params, solver)
        V0 = cavity_volume(model.mesh.triangles, params.X)
        return cls(model, params, solver, sp.h, V0, jnp.asarray(vtol, jnp.float64), sp.prepared)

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
        return update_state(base[0], u[0]), base[1] + u[1]


class ArcLengthProblem(newton.AbstractProblem):
    """Arc-length control (Riks, normal plane, displacement norm) as a `newton.AbstractProblem`:
    path parameter the arc length `s` (mm, the norm of the free displacement/rotation
    increments), base `(ShellState, p, s, n)` with `n` `(5N,)` the unit direction of the last
    converged increment, iterate `(Δ (5N,), δp)`. The first iterate is zero: the first Newton
    step is then the tangent predictor of length `Δs` along `n`'s side of the path.

    **Fields:** `model`, `params`, `solver`, `h` (`ShellProblem` floor weights), `stol` (the
    constraint `|n·Δ − Δs| ≤ stol · Δs` must hold at convergence), `prepared`.
    """

    model: ShellModel
    params: ShellParams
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
        return (update_state(state, delta), p0 + dp, s0 + n @ delta,
                delta / jnp.maximum(jnp.linalg.norm(delta), 1e-300))

    def tangent(self, state, pressure, hint):
        """The path's tangent at a converged `state`: `K⁻¹ g` (the nodal rates per unit
        pressure, free DOFs), normalised and turned to the side of `hint` `(5N,)`."""
        *_, u2 = _two_solves(self.model, self.params, self.solver, self.h, self.prepared,
                             state, pressure, jnp.zeros(self.model.n_dofs))
        t = u2 / jnp.linalg.norm(u2)
        return jnp.where(hint @ t < 0, -t, t)
