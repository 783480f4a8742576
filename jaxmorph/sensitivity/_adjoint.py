"""The hand-written adjoint for orientation design (St. Venant–Kirchhoff laminae).

    Kᵀ λ = ∂J/∂Δ,        dJ/dx = ∂J/∂x − λᵀ ∂R/∂x

with `x` the nodal design variables of an orientation parameterisation. The design enters the
residual only through the stiffness, `R = ∫ Bᵀ D(a) ε`, so element by element

    λᵀ ∂R/∂a : δa = Σ_q w_q detJ_q · δε[λ]ᵀ (∂D/∂a : δa) ε,

with `ε` the MITC3 strains at the integration point, `δε[λ]` their derivative along the
element's part of `λ`, and `∂D/∂a` assembled in closed form from `∂C/∂a` (Eq. S5,
`materials.stiffness_tensor_jacobian`), the rotation to the lamina frame and the derivative of the
plane-stress condensation (`materials.plane_stress_jvp`). The integration-point cotangents go back
to the nodes through the linear interpolation of `a`, then to the design variables through the
parameterisation's closed-form `tensor_vjp`. No JAX autodiff touches the solver or the residual
with respect to the design; JAX differentiates only the strain kinematics along `λ` (the
discrete strain–displacement operator) and the objective with respect to the state.
"""

import jax
import jax.numpy as jnp

from .. import materials as mat
from ..shell import ShellModel, ShellParams, ShellState, StVenantKirchhoff, mitc3_strains
from ..shell import rotate_director, shell_strain_vector
from ..shell import GAUSS_W, QP_H, QP_RS, QP_Z
from ._equilibrium import increment_cotangent


def _element_a_bar(lam_e, x0, triads, X, V, t, a_nodes, B, shear_k):
    """`(3, 3, 3)` nodal cotangent `∂(λₑᵀ Rₑ)/∂a` of one element."""

    def strains(De):
        x = x0 + De[:, :3]
        d = rotate_director(triads, De[:, 3], De[:, 4])
        E, frame, detJ = mitc3_strains(x, d, X, V, t, QP_RS, QP_Z)
        eps = shell_strain_vector(E)
        return eps.at[:, 3:].multiply(jnp.sqrt(shear_k)), (frame, detJ)

    eps, d_eps, (frame, detJ) = jax.jvp(strains, (jnp.zeros_like(lam_e),), (lam_e,), has_aux=True)
    H = jnp.asarray(QP_H, X.dtype)
    a_q = jnp.einsum("qi,ijk->qjk", H, a_nodes)

    def at_point(aq, fr, e, de, w):
        C_local = mat.to_local_frame(mat.stiffness_tensor(B, aq), fr)
        jac = mat.stiffness_tensor_jacobian(B, aq)  # (3,3,3,3, 3,3)
        dC = jnp.moveaxis(jac.reshape(3, 3, 3, 3, 9), -1, 0)  # (9, 3,3,3,3)
        dC_local = mat.to_local_frame(dC, jnp.broadcast_to(fr, (9, 3, 3)))
        dD = mat.plane_stress_jvp(jnp.broadcast_to(C_local, dC_local.shape), dC_local)  # (9,5,5)
        return (w * jnp.einsum("i,kij,j->k", de, dD, e)).reshape(3, 3)

    w = GAUSS_W * detJ
    a_bar_q = jax.vmap(at_point)(a_q, frame, eps, d_eps, w)
    return jnp.einsum("qi,qjk->ijk", H, a_bar_q)


def adjoint_vector(model: ShellModel, state: ShellState, solver, factorisation, state_bar):
    """`λ` `(5N,)` solving `Kᵀ λ = g` on the free DOFs, `g` the cotangent `state_bar`
    (a `ShellState` of `∂J/∂x`, `∂J/∂triads`) pulled back to the increment; zero on fixed DOFs."""
    g = jnp.where(model.fixed, 0.0, increment_cotangent(state, state_bar))
    return jnp.where(model.fixed, 0.0, solver.solve_transpose(factorisation, g))


def orientation_cotangent(model: ShellModel, params: ShellParams, state: ShellState, lam):
    """`(N, 3, 3)` nodal `λᵀ ∂R/∂a`, assembled element by element in closed form.

    Only `StVenantKirchhoff` laminae with one set of constants for all elements are supported.
    """
    if not isinstance(params.material, StVenantKirchhoff):
        raise ValueError("the hand-written adjoint supports StVenantKirchhoff materials only, "
                         f"got {type(params.material).__name__}")
    tri = model.mesh.triangles
    B = mat.rotation_coefficients(params.material.constants)
    k = jnp.asarray(params.material.shear_correction, jnp.float64)
    lam_e = lam.reshape(-1, 5)[tri]
    a_bar_e = jax.vmap(_element_a_bar, in_axes=(0, 0, 0, 0, 0, 0, 0, None, None))(
        lam_e, state.x[tri], state.triads[tri], params.X[tri], params.V[tri], params.thickness,
        params.a[tri], B, k)
    return jnp.zeros_like(params.a).at[tri.reshape(-1)].add(a_bar_e.reshape(-1, 3, 3))


def orientation_gradient(model: ShellModel, params: ShellParams, state: ShellState, solver,
                         factorisation, objective, parameterisation, x, frames):
    """`dJ/dx` `(N, k)` of `objective(state, params)` at the converged `state`, by the
    hand-written adjoint: `adjoint_vector`, then `orientation_cotangent`, then the
    parameterisation's closed-form `tensor_vjp`.

    **Arguments:**
    - `model`, `params`, `state`: the problem and its converged state at load factor 1
      (`params.a` must equal `parameterisation.tensor(x, frames)`).
    - `solver`, `factorisation`: the linear solver and the factorised constrained tangent at the
      solution (`tangent_factorisation`, or `NewtonResult.solver` / `.factorisation` of
      `shell.solve(..., factor_at_solution=True)`).
    - `objective`: `J(state, params) -> scalar` (its state derivative by `jax.grad`).
    - `parameterisation`: an `AbstractOrientation`; `x` `(N, k)` its variables; `frames` the node
      frames it uses.
    """
    lam = adjoint_vector(model, state, solver, factorisation, jax.grad(objective)(state, params))
    a_bar = orientation_cotangent(model, params, state, lam)
    return -parameterisation.tensor_vjp(x, frames, a_bar)
