"""Sensitivities of the nonlinear shell equilibrium.

- `equilibrium(params, model, solver, options)`: the converged state, jittable, vmappable, and
  differentiable w.r.t. `ShellParams` by implicit differentiation (one transposed solve with the
  kept factorisation; Newton is never unrolled); `guess` / `use_guess` warm start it from a
  nearby equilibrium. `equilibrium_with_info` adds statistics (`check_converged` raises on its
  failure);
  `tangent_factorisation` factorises the tangent at a converged state; `converged(params,
  model, solver, state, factorisation, prepared)` attaches the same implicit gradient to a state
  solved earlier (a forward and its gradient in separate programs, no second solve);
  `equilibrium_for_adjoint` is that forward (state, info, factorisation, the element data).
- `volume_equilibrium(params, model, volume_ratio)`: the closed shell inflated to a prescribed
  cavity volume, `(state, pressure)`, differentiable the same way (a bordered adjoint: two
  transposed solves); where a pressure-controlled solve has no nearby equilibrium (near a
  pressure maximum) this one still has.
- The hand-written adjoint for orientation variables (closed-form `∂C/∂a`, no autodiff of the
  residual w.r.t. the design): `orientation_gradient`, built from `adjoint_vector` (Kᵀλ = ∂J/∂Δ)
  and `orientation_cotangent` (λᵀ ∂R/∂a element by element).
"""

from ._adjoint import adjoint_vector, orientation_cotangent, orientation_gradient
from ._equilibrium import (
    EquilibriumInfo,
    NewtonOptions,
    check_converged,
    converged,
    equilibrium,
    equilibrium_for_adjoint,
    equilibrium_with_info,
    increment_cotangent,
    tangent_factorisation,
)
from ._volume import volume_equilibrium

__all__ = ["volume_equilibrium", "EquilibriumInfo", "NewtonOptions", "check_converged", "converged", "equilibrium", "equilibrium_for_adjoint", "equilibrium_with_info",
           "increment_cotangent", "tangent_factorisation", "adjoint_vector",
           "orientation_cotangent", "orientation_gradient"]
