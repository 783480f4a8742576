"""The end-to-end differentiable map: fibre rotation field → Turing pattern → two-material
inflation → target error.

`PatternForward` (an equinox Module; every step pure and jittable) evaluates, for design
variables `z (N,)` (rad):

1. `δ = F z` (optional Helmholtz filter `F`) and the rotated fibres
   `f = cos δ f₀ + sin δ (n × f₀)` (rotation about the node normal `n`: f stays tangent, unit);
2. the reaction–diffusion operator of `f` (P1, lumped mass, the pattern stage's assembly:
   `turing.assemble_stiffness` scattered into the same padded-row layout);
3. the pattern: `n_steps` explicit Euler steps of the reaction–diffusion system from the
   pattern's steady state `x₀` (a `lax.scan` of checkpointed steps, so reverse mode stores one
   state per step); at `δ = 0` the state stays at `x₀`, for `δ ≠ 0` the stripes move towards
   the new field. The step `0.9 × 2 / (G + d_max)` is stable for *every* rotation: `G` is the
   Gershgorin bound of the isotropic operator with the longitudinal diffusivity `L`, and
   `D = (L − W) a + W P ≤ L P` in the Loewner order, so `λ_max(M⁻¹K_D) ≤ λ_max(M⁻¹K_{LP}) ≤ G`;
4. `smooth_phase` (stiff share per element at the 50 % area level) and `mixed_law`;
5. the Neo-Hookean shell equilibrium at the verification pressure (`sensitivity.equilibrium`:
   Newton, implicit-differentiation VJP, optional warm start), or, with `volume_ratio` set, at
   that cavity volume (`sensitivity.volume_equilibrium`: the pressure solved for; near a
   pressure maximum, where a pressure-controlled solve of a changed pattern may have no
   equilibrium);
6. the objective `J(state, params)` (e.g. the design's `CentrelineTarget`, mm²).

`jax.grad` of `loss` is the gradient of the two-material verification objective w.r.t. the
pattern's input field, through the smooth threshold and the reaction–diffusion solve.
"""

from __future__ import annotations

from typing import Callable

import equinox as eqx
import jax
import jax.numpy as jnp

from .. import sensitivity
from ..materials import NeoHookean
from ..shell import ShellModel, ShellParams
from ..turing import Kinetics, SurfaceOperator, euler_step
from ..turing import assemble_stiffness
from ._smooth import mixed_law, smooth_phase


class PatternForward(eqx.Module):
    """Everything the forward map needs, as arrays (build with `refine.build_forward`).

    **Fields:** `op` the unrotated `SurfaceOperator`; `pos (M, 3, 3)` scatter map of element
    entries into its padded rows; `corners (M, 3, 3)` (model units); `coefficients (4,)`
    `(L_u, W_u, L_v, W_v)`; `kinetics`; `normals`, `fibre0` `(N, 3)`; `x0 (2, N)` the steady
    (U, V); `dt` (model time), `n_steps` (static); `filter_matrix (N, N)` or None; `params`
    (`ShellParams` at the verification pressure; its material is replaced); `shell_model`,
    `solver`, `options`; `objective` `J(state, params)`; `stiff`, `soft` (`NeoHookean`);
    `fraction` (static, stiff area).
    """

    op: SurfaceOperator
    pos: jax.Array
    corners: jax.Array
    coefficients: jax.Array
    kinetics: Kinetics
    normals: jax.Array
    fibre0: jax.Array
    x0: jax.Array
    dt: jax.Array
    filter_matrix: jax.Array | None
    params: ShellParams
    shell_model: ShellModel
    solver: object
    options: sensitivity.NewtonOptions
    objective: Callable
    stiff: NeoHookean
    soft: NeoHookean
    n_steps: int = eqx.field(static=True)
    fraction: float = eqx.field(static=True, default=0.5)
    volume_ratio: jax.Array | None = None

    @property
    def n_nodes(self) -> int:
        return self.x0.shape[1]

    def rotation(self, z):
        """`(N,)` fibre rotation δ (rad) of the design variables `z (N,)`."""
        return z if self.filter_matrix is None else self.filter_matrix @ z

    def fibres(self, z):
        """`(N, 3)` unit fibres rotated by δ(z) about the node normals."""
        d = self.rotation(z)[:, None]
        return jnp.cos(d) * self.fibre0 + jnp.sin(d) * jnp.cross(self.normals, self.fibre0)

    def operator(self, z) -> SurfaceOperator:
        """The reaction–diffusion operator of the rotated fibres (same layout as `op`)."""
        f = self.fibres(z)
        a = f[:, :, None] * f[:, None, :]
        stiff = padded_stiffness(self.corners, a, self.op.triangles, self.coefficients, self.pos,
                                 self.op.nbr.shape)
        return eqx.tree_at(lambda o: o.stiff, self.op, stiff)

    def relax(self, z):
        """`(2, N)` the pattern after `n_steps` explicit steps from `x0` with the rotated field."""
        op = self.operator(z)

        @jax.checkpoint
        def step(x, _):
            return euler_step(x, op, self.kinetics, self.dt), None

        x, _ = jax.lax.scan(step, self.x0, None, length=self.n_steps)
        return eqx.error_if(x, ~jnp.all(jnp.isfinite(x)), "refine: the reaction–diffusion "
                            "steps produced non-finite values")

    def phase(self, z):
        """`(φ (M,), level, x (2, N))`: smooth stiff share per element, its level, the state."""
        x = self.relax(z)
        phi, level = smooth_phase(x[0], self.op.triangles, self.op.areas, self.fraction)
        return phi, level, x

    def params_for(self, phi) -> ShellParams:
        return eqx.tree_at(lambda p: p.material, self.params, mixed_law(phi, self.stiff, self.soft))

    def equilibrium(self, params: ShellParams, guess=None):
        """`(state, warm)`: the equilibrium of `params` under this forward's control, and the
        warm start for the next call (`state`; under volume control `(state, pressure)`)."""
        if self.volume_ratio is None:
            state = sensitivity.equilibrium(params, self.shell_model, self.solver, self.options,
                                            guess)
            return state, state
        state, p = sensitivity.volume_equilibrium(params, self.shell_model, self.volume_ratio,
                                                  self.solver, self.options, guess)
        return state, (state, p)

    def loss(self, z, guess=None):
        """`(J, warm)`: the objective of the smooth two-material structure, and the warm start
        of the next evaluation (`equilibrium`)."""
        phi, _, _ = self.phase(z)
        p = self.params_for(phi)
        state, warm = self.equilibrium(p, guess)
        return self.objective(state, p), warm


def padded_stiffness(corners, a, triangles, coefficients, pos, shape):
    """`(2, K, N)` stiffness of U and V in the padded-row layout of `turing.SurfaceOperator`
    (`shape = (K, N)`), assembled from nodal orientation tensors `a (N, 3, 3)`."""
    Ke = assemble_stiffness(corners, a, triangles, coefficients)[0]
    width, n = shape
    stiff = jnp.zeros((2, n * width)).at[:, pos.reshape(-1)].add(Ke.reshape(2, -1))
    return jnp.swapaxes(stiff.reshape(2, n, width), 1, 2)


def _value_and_grad(fwd: PatternForward, z, guess):
    (f, warm), g = jax.value_and_grad(lambda v: fwd.loss(v, guess), has_aux=True)(z)
    return f, g, warm


value_and_grad = eqx.filter_jit(_value_and_grad)
loss = eqx.filter_jit(lambda fwd, z, guess=None: fwd.loss(z, guess))
relaxed = eqx.filter_jit(lambda fwd, z: fwd.relax(z))
