"""The differentiable equilibrium: the package's Newton solver in `lax.while_loop`s with
implicit differentiation.

`equilibrium(params, model, solver, options)` returns the converged `ShellState` at load factor
1. It runs `jaxmorph.newton.solve` (the jittable driver of the one path follower, on the shell
adapter `shell.ShellProblem`), so it works under `jit` and `vmap` (each batch member converges
on its own).

Reverse mode never unrolls Newton. At the converged state `s*` the residual vanishes,
`R(Δ = 0; s*, p) = 0`, so for any output cotangent the implicit function theorem gives

    Kᵀ λ = g,      p̄ = −(∂R/∂p)ᵀ λ,

with `g` the cotangent pulled back to the increment `Δ` (through `update_state` at `Δ = 0`) and
`K` the constrained tangent at the solution, whose factorisation the forward pass keeps: the
backward pass costs one transposed solve and one residual VJP. Node coordinates `X` enter the
boundary conditions as well (fixed nodes sit at `X + prescribed`): their cotangent includes the
reaction term `g_c − (Kᵀλ)_c` on the fixed translations. The reference directors `V` are treated
as fixed geometry data: their cotangent is returned as zero (differentiate through `X` with the
directors held).
"""

import equinox as eqx
import jax
import jax.numpy as jnp

from .. import newton
from ..shell import ShellModel, ShellParams, ShellProblem, ShellState, as_solver
from ..shell import prescribed_increment, update_state
from ..shell import free_residual, material_virtual_work


class NewtonOptions(eqx.Module):
    """Settings of the jittable Newton (all static).

    - `n_steps = 10`: initial equal load increments to λ = 1.
    - `rtol = 1e-10`, `atol = 1e-12`: converged when the free-DOF residual norm is below
      `max(atol, rtol · R_ref)`, `R_ref` the largest first-iteration residual of any step (the
      full load's residual for a warm start).
    - `stall_rtol = 1e-6`: also converged once the residual is below `stall_rtol · R_ref` and
      an iteration no longer halves it — the round-off floor of the internal forces, which no
      tolerance can go below (it scales with the stiffness, not the load).
    - `floor_factor = 10`: also converged within this factor of the estimated round-off floor
      `eps · ‖|K| h‖` (`shell.ShellProblem`).
    - `max_iter = 25`: Newton iterations per attempt.
    - `max_halvings = 8`: successive halvings of a failing increment before giving up (an
      `equinox.error_if` error at run time, also under `jit`).
    - `predictor = "secant"` (or `"none"`), `adaptive = False`: see `newton.PathFollower`.
    - `max_rotation = inf`: cap on an iteration's nodal rotation increment (rad), see
      `shell.ShellProblem`.
    """

    n_steps: int = eqx.field(static=True, default=10)
    rtol: float = eqx.field(static=True, default=1e-10)
    atol: float = eqx.field(static=True, default=1e-12)
    max_iter: int = eqx.field(static=True, default=25)
    max_halvings: int = eqx.field(static=True, default=8)
    stall_rtol: float = eqx.field(static=True, default=1e-6)
    floor_factor: float = eqx.field(static=True, default=10.0)
    predictor: str = eqx.field(static=True, default="secant")
    adaptive: bool = eqx.field(static=True, default=False)
    max_rotation: float = eqx.field(static=True, default=float("inf"))

    def __check_init__(self):
        if int(self.n_steps) < 1 or int(self.max_iter) < 1 or int(self.max_halvings) < 0:
            raise ValueError("NewtonOptions: need n_steps ≥ 1, max_iter ≥ 1, max_halvings ≥ 0; "
                             f"got {self.n_steps}, {self.max_iter}, {self.max_halvings}")
        if not (self.rtol > 0 and self.atol >= 0):
            raise ValueError(f"NewtonOptions: need rtol > 0, atol ≥ 0; got {self.rtol}, {self.atol}")
        if self.predictor not in ("secant", "none"):
            raise ValueError(f"NewtonOptions: predictor must be 'secant' or 'none', got {self.predictor!r}")
        if not self.max_rotation > 0:
            raise ValueError(f"NewtonOptions: max_rotation must be > 0 (inf: no cap), got {self.max_rotation}")

    def path(self) -> newton.PathFollower:
        """The `newton.PathFollower` these options describe (no energy criterion: the residual
        test alone, as `rtol` / `stall_rtol` say)."""
        inf = float("inf")
        return newton.PathFollower(
            newton.Newton(rtol=self.rtol, atol=self.atol, etol=inf, stall_rtol=self.stall_rtol,
                          stall_etol=inf, floor_factor=self.floor_factor, max_iter=self.max_iter),
            n_steps=self.n_steps, max_cutbacks=self.max_halvings, predictor=self.predictor,
            adaptive=self.adaptive)


class EquilibriumInfo(eqx.Module):
    """Statistics of one `equilibrium_with_info` call: `steps` (converged increments),
    `halvings` (cut-backs), `iterations` (Newton iterations in total), `residual` (final free
    residual norm), `converged` (bool), `result` (`newton.RESULTS`)."""

    steps: jax.Array
    halvings: jax.Array
    iterations: jax.Array
    residual: jax.Array
    converged: jax.Array
    result: newton.RESULTS


def _forward(params, model, solver, opts, guess=None, use_guess=True):
    state, info, _ = _forward_prepared(params, model, solver, opts, guess, use_guess)
    return state, info


def _forward_prepared(params, model, solver, opts, guess=None, use_guess=True):
    """`_forward`, also returning the prepared element data of the solve."""
    return _forward_prepared_jit(params, model, solver, opts, guess, use_guess)


def _forward_prepared_body(params, model, solver, opts, guess, use_guess):
    problem = ShellProblem.of(model, params, solver, opts.max_rotation)
    s0 = model.initial_state(params)
    one = jnp.asarray(1.0)
    f_scale = 0.0
    if guess is not None:
        # Warm start: Newton at λ = 1 directly from a nearby equilibrium (e.g. the previous
        # design); if that fails, the load path from the undeformed state. The force scale of
        # the tolerance is the full load's residual at the undeformed state, not the small
        # residual at the guess. `use_guess` False: the cold path, exactly as without a guess.
        f_full = jnp.linalg.norm(free_residual(model, s0, params, one,
                                               prescribed_increment(model, s0, params, one)))
        f_scale = jnp.where(use_guess, f_full, 0.0)
    sol = newton.solve(opts.path(), problem, s0, 0.0, 1.0, guess, f_scale=f_scale, throw=False,
                       use_guess=use_guess)
    ok = sol.result == newton.RESULTS.successful
    return sol.state, EquilibriumInfo(sol.steps, sol.cutbacks, sol.iterations, sol.residual, ok,
                                      sol.result), problem.prepared


# One traced program for the solve, shared by `_equilibrium`'s primal and its forward rule: under
# `jit` a custom VJP traces both (the primal when the outer function is traced, the forward rule
# when it is differentiated), and each was a whole trace of the Newton loops (≈ 1 s of the README
# example's 2 s of tracing). Nested in the caller's program; the same values.
_forward_prepared_jit = eqx.filter_jit(_forward_prepared_body)


def equilibrium_with_info(params: ShellParams, model: ShellModel, solver=None,
                          options: NewtonOptions = NewtonOptions(), guess=None, use_guess=True):
    """As `equilibrium`, also returning `EquilibriumInfo` (not differentiable; no error on
    failure: check `info.converged`; the state is then the last converged one). `use_guess`
    (a bool, may be traced): whether to warm start from `guess`; with a traced flag one compiled
    program serves the first (cold, `guess` e.g. `model.initial_state(params)`) and later (warm)
    calls of a loop."""
    return _forward(params, model, as_solver(solver, model), options, guess, use_guess)


@eqx.filter_custom_vjp
def _equilibrium(params, model, solver, options, guess, use_guess):
    state, info = _forward(params, model, solver, options, guess, use_guess)
    return check_converged(state, info)


def check_converged(state: ShellState, info: EquilibriumInfo) -> ShellState:
    """`state`, with a run-time error (also under `jit`) unless `info` says the solve reached
    load factor 1: the one failure message of `equilibrium`, for `equilibrium_with_info` callers."""
    return newton.raise_if_failed(
        state, info.result,
        "equilibrium: Newton could not reach load factor 1 (reduce the load, raise n_steps, or "
        "check the boundary conditions): ")


def tangent_factorisation(params: ShellParams, model: ShellModel, solver, state: ShellState,
                          prepared=None):
    """The factorised constrained tangent at a converged `state` (Δ = 0, load factor 1), for
    adjoint solves (`solver.solve_transpose`). `prepared`: `shell.prepare(model, params)` if
    already at hand."""
    zero = jnp.zeros(model.n_dofs)
    problem = ShellProblem.of(model, params, solver, prepared=prepared)
    _, Kc, _ = problem.constrained(state, jnp.asarray(1.0), zero)
    return solver.factor(Kc)


def equilibrium_for_adjoint(params: ShellParams, model: ShellModel, solver=None,
                            options: NewtonOptions = NewtonOptions(), guess=None, use_guess=True):
    """`(state, info, factorisation, prepared)`: the forward half of a gradient computed in two
    programs. The converged `state` (a run-time error, as `equilibrium`'s, if the solve fails),
    its `EquilibriumInfo`, the factorised tangent there (`tangent_factorisation`) and the
    solve's element data `prepared` (`shell.prepare(model, params)`); `converged(params, model,
    solver, state, factorisation, prepared)` then differentiates without a second solve or a
    second `prepare`. Arguments as `equilibrium`'s."""
    solver = as_solver(solver, model)
    state, info, prepared = _forward_prepared(params, model, solver, options, guess, use_guess)
    state = check_converged(state, info)
    return state, info, tangent_factorisation(params, model, solver, state, prepared), prepared


@_equilibrium.def_fwd
def _equilibrium_fwd(perturbed, params, model, solver, options, guess, use_guess):
    state, _, fact, prepared = equilibrium_for_adjoint(params, model, solver, options, guess,
                                                       use_guess)
    return state, (state, fact, prepared)


def increment_cotangent(state: ShellState, state_bar: ShellState):
    """`g = (∂ update_state(state, Δ) / ∂Δ)ᵀ statē` at `Δ = 0`, shape `(5N,)`."""
    zero = jnp.zeros(state.x.shape[0] * 5, state.x.dtype)
    _, vjp = jax.vjp(lambda d: update_state(state, d), zero)
    bar = ShellState(
        x=jnp.zeros_like(state.x) if state_bar.x is None else state_bar.x,
        triads=jnp.zeros_like(state.triads) if state_bar.triads is None else state_bar.triads)
    return vjp(bar)[0]


@_equilibrium.def_bwd
def _equilibrium_bwd(res, state_bar, perturbed, params, model, solver, options, guess,
                     use_guess):
    state, fact, prepared = res
    return _implicit_vjp(state, fact, state_bar, perturbed, params, model, solver, prepared)


def _orientation_or_law_only(model, perturbed) -> bool:
    """Whether only the orientation `a` and the law's parameters are perturbed (MITC3)."""
    others = [perturbed.X, perturbed.V, perturbed.thickness, perturbed.pressure,
              perturbed.forces, perturbed.moments]
    return model.element == "mitc3" and not any(jax.tree.leaves(others))


def _implicit_vjp(state, fact, state_bar, perturbed, params, model, solver, prepared=None):
    """`p̄ = −(∂R/∂p)ᵀ λ`, `Kᵀ λ = g` (module notes) for the `perturbed` parameters only.
    `prepared`: the solve's `shell.prepare` data (held geometry of the orientation/law path)."""
    g = increment_cotangent(state, state_bar)
    g_free = jnp.where(model.fixed, 0.0, g)
    lam = solver.solve_transpose(fact, g_free)
    lam = jnp.where(model.fixed, 0.0, lam)
    # Only the perturbed parameters are differentiated (e.g. the orientation alone in a design
    # objective): the residual's VJP through the strain maps w.r.t. coordinates and thickness
    # is most of the backward pass's trace and compile time and is not built unless needed.
    p_diff, p_rest = eqx.partition(params, perturbed, is_leaf=lambda x: x is None)
    one = jnp.asarray(1.0)
    zero = jnp.zeros_like(g)
    x_perturbed = bool(perturbed.X)
    if _orientation_or_law_only(model, perturbed):
        # δp·(∂R/∂p)ᵀλ through the stresses alone (the designs' case): the kinematics held,
        # no linearisation of the element (a third of the gradient's trace and compile time).
        p_bar = jax.grad(lambda p: material_virtual_work(model, state, eqx.combine(p, p_rest),
                                                         lam, prepared))(p_diff)
        return jax.tree.map(jnp.negative, p_bar)
    if x_perturbed:  # K^T λ for the reaction term of the fixed translations
        _, vjp = jax.vjp(lambda d, p: free_residual(model, state, eqx.combine(p, p_rest), one, d),
                         zero, p_diff)
        kt_lam, p_bar = vjp(lam)
    else:
        _, vjp = jax.vjp(lambda p: free_residual(model, state, eqx.combine(p, p_rest), one, zero),
                         p_diff)
        (p_bar,) = vjp(lam)
    p_bar = jax.tree.map(jnp.negative, p_bar)
    if x_perturbed:
        # Fixed translations follow X (x = X + prescribed): the reaction term of the adjoint.
        N = model.n_nodes
        fixed_t = model.fixed.reshape(N, 5)[:, :3]
        x_term = jnp.where(fixed_t, (g - kt_lam).reshape(N, 5)[:, :3], 0.0)
        p_bar = eqx.tree_at(lambda p: p.X, p_bar, p_bar.X + x_term)
    if p_bar.V is not None:  # the directors are fixed geometry data (module notes)
        p_bar = eqx.tree_at(lambda p: p.V, p_bar, jnp.zeros_like(p_bar.V))
    return p_bar


@eqx.filter_custom_vjp
def _converged(params, model, solver, state, factorisation, prepared):
    return state


@_converged.def_fwd
def _converged_fwd(perturbed, params, model, solver, state, factorisation, prepared):
    return state, None


@_converged.def_bwd
def _converged_bwd(res, state_bar, perturbed, params, model, solver, state, factorisation,
                   prepared):
    return _implicit_vjp(state, factorisation, state_bar, perturbed, params, model, solver,
                         jax.lax.stop_gradient(prepared))


def converged(params: ShellParams, model: ShellModel, solver, state: ShellState,
              factorisation, prepared=None) -> ShellState:
    """`state`, an equilibrium already solved at `params` (load factor 1), made differentiable
    w.r.t. `params` by the implicit function theorem, exactly as `equilibrium`'s output: the
    backward pass is one transposed solve with `factorisation` (`tangent_factorisation` at
    `state`) and one residual VJP. For a forward solve and its gradient in separate programs
    (e.g. an optimiser that evaluates trial points without gradients): `jax.grad` of
    `J(converged(params, model, solver, state, fact))` with no second Newton solve.
    `prepared`: the solve's `shell.prepare(model, params)` (`equilibrium_for_adjoint` returns
    it; held in the backward pass, as the geometry is), else computed there."""
    return _converged(params, model, as_solver(solver, model), state, factorisation, prepared)


def equilibrium(params: ShellParams, model: ShellModel, solver=None,
                options: NewtonOptions = NewtonOptions(), guess: ShellState | None = None,
                use_guess=True) -> ShellState:
    """The converged `ShellState` at load factor 1, differentiable w.r.t. `params`.

    **Arguments:**
    - `params`: `ShellParams` (orientation tensors `a`, material, thickness, pressure, loads,
      coordinates `X`: all differentiable, except the directors `V`, see the module notes).
    - `model`: `ShellModel` (topology, boundary conditions; not differentiated).
    - `solver`: an `AbstractLinearSolver` for `model.pattern` (default
      `shell.make_default_solver(model)`, the package's one policy). Its factorisation at the
      solution is reused by the adjoint solve.
    - `options`: `NewtonOptions`.
    - `guess`: optional converged `ShellState` of a nearby problem (e.g. the previous design
      iterate): Newton starts there at λ = 1 and falls back to the load path if it fails. The
      result, and its gradient, do not depend on it (no gradient flows into `guess`).
    - `use_guess`: whether to try `guess` (a bool, may be traced: one compiled program for the
      cold first call of a loop, `guess = model.initial_state(params)`, and the warm later ones).

    Works under `jit` and `vmap`; raises (via `equinox.error_if`) if Newton fails.
    """
    return _equilibrium_jit(params, model, as_solver(solver, model), options, guess, use_guess)


# One compiled program for the forward solve (and one for its VJP), also when the caller does not
# jit: `jax.grad` of a plain Python objective otherwise runs the Newton loops op by op, re-traced
# and re-lowered at every call (the README example took 36 s per gradient even with the
# persistent cache; see the README's compile-time table). Under an outer `jit` this nests.
_equilibrium_jit = eqx.filter_jit(_equilibrium)
