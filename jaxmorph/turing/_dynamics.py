"""The semi-discrete reaction–diffusion system as pure functions (one definition for every
integrator: the hand-written steppers of `_integrate`, diffrax in `_diffrax`, and `refine`).

`M ẋ = −K x + M R(x)` on a `SurfaceOperator` (or `GridOperator`): the state `x` is `(2, N)`
(U and V at the nodes, model units), `M` the lumped nodal areas, `K` the anisotropic P1
stiffness of each species, `R` the clamped linear kinetics (`_model.reaction`).

- `reaction_rate(kinetics, x)`: `R(x)`, `(2, N)`.
- `diffusion_rate(op, x)`: `−M⁻¹ K x`, `(2, N)`.
- `vector_field(t, x, args)`: `ẋ = −M⁻¹K x + R(x)` with `args = (op, kinetics)` — the
  signature of `diffrax.ODETerm`.
- `steady_residual(op, kinetics, x)`: `max |ẋ|` over nodes and species (the steady-state
  measure of every integrator).
- `euler_step(x, op, kinetics, dt)`: one forward-Euler step `x + dt ẋ`.
- `imex_step(x, op, kinetics, dt, solve)`: one IMEX-Euler step
  `(M + dt K_s) x_s⁺ = M (x_s + dt R_s(x))`, `solve(op, b, guess) = (M + dt K)⁻¹ b` for both species.
"""

import jax
import jax.numpy as jnp

from ._model import Kinetics, reaction


def reaction_rate(kinetics: Kinetics, x):
    """`(2, N)` kinetics `R(x)` of the state `x (2, N)`."""
    ru, rv = reaction(kinetics, x[0], x[1])
    return jnp.stack([ru, rv])


def diffusion_rate(op, x):
    """`(2, N)` diffusion term `−M⁻¹ K x` (`op`: `SurfaceOperator` or `GridOperator`)."""
    return op.diffusion_rate(x)


def vector_field(t, x, args):
    """`ẋ = −M⁻¹ K x + R(x)`, `(2, N)`; `args = (op, kinetics)`, `t` unused (autonomous)."""
    del t
    op, kinetics = args
    return diffusion_rate(op, x) + reaction_rate(kinetics, x)


def steady_residual(op, kinetics: Kinetics, x) -> jax.Array:
    """`max |ẋ|` (per model time) over nodes and species: 0 exactly at a steady state."""
    return jnp.max(jnp.abs(vector_field(None, x, (op, kinetics))))


def euler_step(x, op, kinetics: Kinetics, dt):
    """One forward-Euler step `x + dt (−M⁻¹K x + R(x))` (stable for `dt` below
    `_integrate.critical_time_step`)."""
    return x + dt * vector_field(None, x, (op, kinetics))


def imex_step(x, op, kinetics: Kinetics, dt, solve):
    """One IMEX-Euler step: implicit diffusion, explicit kinetics,
    `x⁺ = (M + dt K)⁻¹ M (x + dt R(x))`. `solve(op, b, guess)` returns `(M + dt K)⁻¹ b` for both
    species (`(2, N)`; `guess` a starting point for iterative solvers). Its fixed points are
    exactly the steady states `K x = M R(x)`, whatever `dt`."""
    pred = x + dt * reaction_rate(kinetics, x)
    return solve(op, op.mass * pred, pred)
