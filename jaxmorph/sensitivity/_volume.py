"""The differentiable volume-controlled equilibrium: the shell inflated to a prescribed cavity
volume, the pressure solved for, both differentiable by the implicit function theorem.

`volume_equilibrium(params, model, volume_ratio)` follows `shell.VolumeProblem` (bordered
Newton, the pressure one more unknown) in `lax.while_loop`s from the undeformed state at
`V/V₀ = 1` to `volume_ratio`, or from a `guess` (a nearby equilibrium at the same volume), and
returns `(state, p)`. Near and past a pressure maximum, where a pressure-controlled solve has no
nearby equilibrium for a slightly changed structure, the volume-controlled one still has one.

Reverse mode. The solution `y = (Δ, p)` solves `F(y; θ) = [R(Δ, p; θ); V(Δ) − V_t] = 0` with
`∂R/∂p = −g` (`R = ∂(U − pV)/∂Δ`, `g = ∂V/∂Δ`), so for cotangents `(ḡ, p̄)` of the state
(pulled back to `Δ`) and the pressure

    [ Kᵀ   g ] [λ]   [ḡ]       λ = a − μ b,   Kᵀa = ḡ,   Kᵀb = g,
    [−gᵀ   0 ] [μ] = [p̄]       μ = (p̄ + g·a) / (g·b),     θ̄ = −(∂R/∂θ)ᵀ λ

(the volume constraint does not depend on `θ`): two transposed solves with the tangent's
factorisation at the solution and one residual VJP. The pressure in `params` is replaced by the
solved one, so its cotangent is zero; the coordinates `X` (which set `V₀`, the constraint and
the fixed nodes) are not differentiable here: asking for their gradient raises.
"""

import equinox as eqx
import jax
import jax.numpy as jnp

from .. import newton
from ..shell import ShellModel, ShellParams, ShellState, VolumeProblem, as_solver
from ..shell import free_residual, volume_gradient, with_pressure
from ._equilibrium import NewtonOptions, increment_cotangent, tangent_factorisation

VTOL = 1e-11
"""The volume constraint holds to `|V − V_t| ≤ VTOL · V₀` at convergence."""


def _forward(params, model, solver, opts, volume_ratio, guess, use_guess):
    problem = VolumeProblem.of(model, params, solver, VTOL)
    base = (model.initial_state(params), jnp.asarray(0.0, jnp.float64))
    sol = newton.solve(opts.path(), problem, base, 1.0, volume_ratio, guess, throw=False,
                       use_guess=use_guess)
    state, p = newton.raise_if_failed(
        sol.state, sol.result,
        "volume_equilibrium: Newton could not reach the prescribed volume (a fold of the volume "
        "on the path? raise n_steps, or prescribe a smaller volume): ")
    return state, p


@eqx.filter_custom_vjp
def _volume_equilibrium(params, model, solver, options, volume_ratio, guess, use_guess):
    return _forward(params, model, solver, options, volume_ratio, guess, use_guess)


@_volume_equilibrium.def_fwd
def _volume_equilibrium_fwd(perturbed, params, model, solver, options, volume_ratio, guess,
                            use_guess):
    state, p = _forward(params, model, solver, options, volume_ratio, guess, use_guess)
    fact = tangent_factorisation(with_pressure(params, p), model, solver, state)
    return (state, p), (state, p, fact)


@_volume_equilibrium.def_bwd
def _volume_equilibrium_bwd(res, out_bar, perturbed, params, model, solver, options,
                            volume_ratio, guess, use_guess):
    state, p, fact = res
    state_bar, p_bar = out_bar
    if perturbed.X:
        raise ValueError("volume_equilibrium: gradients w.r.t. the node coordinates X are not "
                         "available (they move the volume constraint); differentiate w.r.t. the "
                         "material, orientation or thickness")
    g_state = jnp.where(model.fixed, 0.0, increment_cotangent(state, state_bar))
    p_bar = jnp.asarray(0.0) if p_bar is None else p_bar
    _, gv = volume_gradient(model, state.x)
    a = jnp.where(model.fixed, 0.0, solver.solve_transpose(fact, g_state))
    b = jnp.where(model.fixed, 0.0, solver.solve_transpose(fact, gv))
    mu = (p_bar + gv @ a) / (gv @ b)
    lam = a - mu * b
    p_diff, p_rest = eqx.partition(params, perturbed, is_leaf=lambda x: x is None)
    zero = jnp.zeros(model.n_dofs)
    one = jnp.asarray(1.0)
    _, vjp = jax.vjp(lambda q: free_residual(model, state, with_pressure(eqx.combine(q, p_rest), p),
                                             one, zero), p_diff)
    (p_bar_params,) = vjp(lam)
    p_bar_params = jax.tree.map(jnp.negative, p_bar_params)
    if p_bar_params.V is not None:  # fixed geometry data, as in `equilibrium`
        p_bar_params = eqx.tree_at(lambda q: q.V, p_bar_params, jnp.zeros_like(p_bar_params.V))
    return p_bar_params


_volume_equilibrium_jit = eqx.filter_jit(_volume_equilibrium)


def volume_equilibrium(params: ShellParams, model: ShellModel, volume_ratio, solver=None,
                       options: NewtonOptions = NewtonOptions(),
                       guess: tuple[ShellState, jax.Array] | None = None, use_guess=True
                       ) -> tuple[ShellState, jax.Array]:
    """The equilibrium of the closed shell inflated to `V = volume_ratio · V₀`, and its pressure.

    **Arguments:**
    - `params`: `ShellParams` (`params.pressure` is ignored: the pressure is the unknown).
      Differentiable w.r.t. the material, orientation tensors, thickness and loads; not `X`.
    - `model`: a `ShellModel` built with `closed=True` (pressure as `−pV`).
    - `volume_ratio`: `V/V₀` (> 1 inflates; may be traced, not differentiated), `V₀` the
      cavity volume of `params.X`.
    - `solver`: as `equilibrium` (default: the package's policy); its factorisation at the
      solution serves the adjoint.
    - `options`: `NewtonOptions` (`n_steps` equal volume increments from `V/V₀ = 1`; `rtol`
      relative to `|p| ‖∂V/∂Δ‖`; `max_halvings`).
    - `guess`, `use_guess`: a converged `(state, p)` of a nearby problem at (about) the same
      volume, tried first (Newton at the target directly), as `equilibrium`'s.

    **Returns** `(state, p)`: the `ShellState` and the pressure (MPa). Works under `jit`;
    raises (via `equinox.error_if`) if Newton fails.
    """
    if not model.closed:
        raise ValueError("volume_equilibrium needs a model built with closed=True (pressure as "
                         "−pV on a closed surface)")
    return _volume_equilibrium_jit(params, model, as_solver(solver, model), options,
                                   jnp.asarray(volume_ratio, jnp.float64), guess, use_guess)
