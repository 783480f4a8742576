"""The shell as a `jaxmorph.newton` problem, and `solve`: load stepping on the host.

`ShellProblem` is the only place where the Newton solvers of jaxmorph (`shell.solve`,
`sensitivity.equilibrium`, `verify.inflate_volume`) evaluate the shell: `assemble` (residual +
tangent) and `free_residual` (residual only). The unknown of an increment is `Δ` from the last
converged state; `advance` applies it (`update_state`: Rodrigues update of the triads), so the
next increment starts again from zero (or from the secant predictor).

Round-off floor of the residual: the strains come from `q qᵀ − q_ref q_refᵀ` in element-centred
coordinates, so they carry an absolute error of order `eps` whatever the load; the nodal forces
then carry `eps · |K| h` (`h` the element size on the translations, 1 on the director
rotations). `ShellProblem.linearise` returns `eps · ‖(|K| h)_free‖` as the floor: with a thin
plate it lies far above `rtol` times the load (1e7 × the energy target, issue 13), and the
`Newton` test accepts a residual there instead of cutting back.

Displacement control: `prescribed` boundary conditions are scaled by λ like the loads.
Volume-controlled inflation (the pressure one more unknown, bordered onto this module's
tangent) is `shell.VolumeProblem` (`shell._control`).
"""

from __future__ import annotations

import dataclasses
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .. import linalg, newton
from ..newton import RESULTS, ConvergenceError, StepRecord
from ._model import (
    ShellModel,
    ShellParams,
    ShellState,
    prepare_jit,
    prescribed_increment,
    residual,
    residual_and_tangent,
    update_state,
)

EPS = float(jnp.finfo(jnp.float64).eps)


# Reference-only element data (`prepare`), jitted for the host driver; inlined under a trace.
_prepare = prepare_jit


def _prepared(prepared):
    return {} if prepared is None else {"prepared": prepared}


def assemble(model: ShellModel, state: ShellState, params: ShellParams, lam, delta,
             prepared=None):
    """`(R (5N,), K (nnz,))` at increment `delta` from `state`, load factor `lam`: the one call
    of `residual_and_tangent` of every Newton solve. `prepared`: the reference-only element
    data of `params` (computed by the kernel when None)."""
    return residual_and_tangent(model, state, params, lam, delta, **_prepared(prepared))


def free_residual(model: ShellModel, state: ShellState, params: ShellParams, lam, delta,
                  prepared=None):
    """`(5N,)` residual with the constrained DOFs zeroed: the one call of `residual` of every
    Newton solve and of the implicit-differentiation VJP (which passes no `prepared`, so that
    the reference data are differentiated too)."""
    return jnp.where(model.fixed, 0.0,
                     residual(model, state, params, lam, delta, **_prepared(prepared)))


@eqx.filter_jit  # once per solve and mesh: one program, not one per operation
def floor_weights(model: ShellModel, params: ShellParams):
    """`(5N,)` magnitudes `h` of the round-off floor `eps · |K| h`: the largest edge length
    (mm) of a node's triangles on its translations, 1 (a unit director) on its rotations."""
    tri = model.mesh.triangles
    e = params.X[tri]
    edges = jnp.linalg.norm(e - jnp.roll(e, 1, axis=1), axis=-1).max(1)  # (M,)
    h = jnp.zeros(model.n_nodes, edges.dtype).at[tri.reshape(-1)].max(jnp.repeat(edges, 3))
    return jnp.concatenate([jnp.repeat(h[:, None], 3, 1), jnp.ones((model.n_nodes, 2))],
                           1).reshape(-1)


def round_off_floor(model: ShellModel, K, h):
    """`eps · ‖(|K| h)_free‖`: the residual norm float64 cannot resolve below (force units)."""
    return EPS * jnp.linalg.norm(jnp.where(model.fixed, 0.0,
                                           linalg.matvec(model.pattern, jnp.abs(K), h)))


def rotation_step_scale(step, max_rotation):
    """The fraction `s ∈ (0, 1]` of a Newton step `(5N,)` (or `(N, 5)`) whose largest nodal
    rotation increment (components 3, 4, rad) is at most `max_rotation`."""
    r = jnp.max(jnp.abs(jnp.reshape(step, (-1, 5))[:, 3:]))
    return jnp.minimum(1.0, max_rotation / jnp.maximum(r, 1e-300))


class ShellProblem(newton.AbstractProblem):
    """Load control of a shell (`newton.AbstractProblem`): path parameter the load factor λ,
    base a converged `ShellState`, iterate the increment `Δ` `(5N,)`.

    **Fields:** `model`, `params`, `solver` (an `AbstractLinearSolver` for `model.pattern`),
    `h` (`floor_weights`), `prepared` (reference-only element data, once per solve, or None),
    `max_rotation` (rad, default `inf`: full Newton steps): an iteration's step is shortened so
    that no nodal rotation increment exceeds it (`rotation_step_scale`). A cap pays off where
    large load or design steps make full steps overshoot (the design runner's `[newton]
    max_rotation`, measured there) and costs iterations where large rotations are the
    solution (the 48 × 1 roll-up strip: 11 → 14 per step at 0.5 rad).
    Build with `ShellProblem.of(model, params, solver)`.
    """

    model: ShellModel
    params: ShellParams
    solver: linalg.AbstractLinearSolver
    h: jax.Array
    prepared: object = None
    max_rotation: jax.Array = eqx.field(converter=lambda v: np.asarray(v, np.float64),
                                        default=np.inf)

    @classmethod
    def of(cls, model, params, solver, max_rotation=np.inf, prepared=None):
        """The problem with its per-solve data (floor weights, prepared element data:
        `prepared`, else `shell.prepare(model, params)`)."""
        if prepared is None:
            prepared = _prepare(model, params)
        return cls(model, params, solver, floor_weights(model, params), prepared, max_rotation)

    def initial(self, base, t, guess):
        d = prescribed_increment(self.model, base, self.params, t)
        return d if guess is None else jnp.where(self.model.fixed, d, guess)

    def constrained(self, base, t, u):
        """Free residual `(5N,)`, constrained tangent values `(nnz,)` and the unconstrained
        tangent values (for the floor)."""
        R, K = assemble(self.model, base, self.params, t, u, self.prepared)
        Rf = jnp.where(self.model.fixed, 0.0, R)
        return Rf, linalg.apply_dirichlet(self.model.pattern, K, self.model.fixed), K

    def linearise(self, base, t, u):
        Rf, Kc, K = self.constrained(base, t, u)
        fact = self.solver.factor(Kc)
        step = self.solver.solve(fact, -Rf)
        return newton.Linearisation(step=step, residual=jnp.linalg.norm(Rf),
                                    energy=jnp.dot(step, Rf),
                                    floor=round_off_floor(self.model, K, self.h),
                                    factorisation=fact,
                                    step_scale=rotation_step_scale(step, self.max_rotation))

    def check(self, base, t, u, factorisation):
        """The free residual at `u` (no tangent) and the step with an earlier factorisation."""
        Rf = free_residual(self.model, base, self.params, t, u, self.prepared)
        step = self.solver.solve(factorisation, -Rf)
        return newton.Linearisation(step=step, residual=jnp.linalg.norm(Rf),
                                    energy=jnp.dot(step, Rf), floor=jnp.asarray(jnp.inf))

    def empty_factorisation(self):
        nnz = self.model.pattern.nnz
        shapes = jax.eval_shape(self.solver.factor, jax.ShapeDtypeStruct((nnz,), jnp.float64))
        return jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), shapes)

    def advance(self, base, u):
        return update_state(base, u)


_DEFAULT_SOLVERS: dict = {}


def make_default_solver(model: ShellModel):
    """The default linear solver for `model.pattern`: `linalg.make_solver(pattern, "auto")`.

    Memoised per pattern (a few most recent): host-callback solvers are static arguments of
    the jitted Newton kernels, so reusing one instance avoids recompiling on every `solve`.
    """
    key = id(model.pattern)
    hit = _DEFAULT_SOLVERS.get(key)
    if hit is not None and hit[0] is model.pattern:
        return hit[1]
    solver = linalg.make_solver(model.pattern, "auto")
    _DEFAULT_SOLVERS[key] = (model.pattern, solver)
    while len(_DEFAULT_SOLVERS) > 8:
        _DEFAULT_SOLVERS.pop(next(iter(_DEFAULT_SOLVERS)))
    return solver


def as_solver(solver, model):
    """`solver` as an `AbstractLinearSolver` for `model.pattern`: `None` → `make_default_solver`
    (the one default policy), an instance as is, a callable `pattern -> solver` called."""
    if solver is None:
        return make_default_solver(model)
    if isinstance(solver, linalg.AbstractLinearSolver):
        return solver
    if callable(solver):  # a class or factory taking the pattern
        return solver(model.pattern)
    raise ValueError("solver must be None, an AbstractLinearSolver, or a callable(pattern)")


@dataclasses.dataclass
class NewtonResult:
    """Result of `solve`.

    **Fields:** `state` (the last converged `ShellState`, at `load_factor`), `load_factor`,
    `history` (list of `StepRecord`, including cut-back attempts), `load_factors` (converged λ
    per increment), `states` (converged states per increment if `keep_states`),
    `factorisation` (of the constrained tangent at the solution if `factor_at_solution`, else
    None), `tangent` (its values in `model.pattern`), `solver`, `time` (s), `result`
    (`newton.RESULTS`), `reason` (its message; empty when converged).
    """

    state: ShellState
    load_factor: float
    history: list
    load_factors: list
    states: list
    factorisation: object
    tangent: object
    solver: object
    time: float
    result: object = dataclasses.field(default_factory=lambda: RESULTS.successful)
    reason: str = ""

    @property
    def iterations(self):
        """Newton iterations of each converged increment."""
        return [h.iterations for h in self.history if h.converged]

    @property
    def converged(self) -> bool:
        return bool(self.result == RESULTS.successful)


@eqx.filter_jit
def _factor_at(problem, state, lam):
    _, Kc, _ = problem.constrained(state, lam, jnp.zeros(problem.model.n_dofs))
    return problem.solver.factor(Kc), Kc


@eqx.filter_jit
def _free_residual(model, state, params, lam, delta):
    Rf = free_residual(model, state, params, lam, delta)
    return Rf, jnp.linalg.norm(Rf)


def _load_schedule(load_factors, n_steps, adaptive):
    if load_factors is None:
        if int(n_steps) < 1:
            raise ValueError(f"n_steps must be ≥ 1, got {n_steps}")
        return [1.0] if adaptive else list(np.linspace(1.0 / n_steps, 1.0, int(n_steps)))
    lf = [float(v) for v in np.atleast_1d(load_factors)]
    if not lf or not np.all(np.isfinite(lf)):
        raise ValueError("load_factors must be a non-empty sequence of finite numbers")
    return lf


def solve(model: ShellModel, params: ShellParams, state: ShellState | None = None, *,
          load_factors=None, n_steps=10, solver=None, rtol=1e-8, atol=1e-14, etol=1e-14,
          stall_rtol=1e-6, floor_factor=10.0, max_iter=30, max_cutbacks=10, predictor="secant",
          adaptive=False, guess: ShellState | None = None, throw=True, factor_at_solution=True,
          keep_states=False, start_load_factor=0.0, progress=None, cheap_check=True,
          max_rotation=np.inf) -> NewtonResult:
    """Follow the equilibrium path from `state` (default: undeformed) to each load factor.

    **Arguments:**
    - `model`, `params`: the problem (`ShellModel.build`, `model.init_params`).
    - `load_factors`: sequence of λ targets, each reached exactly; default `n_steps` equal
      steps to 1 (with `adaptive`, only λ = 1 is a target and `1 / n_steps` the first
      increment). λ scales pressure, forces, moments and prescribed displacements.
    - `solver`: an `AbstractLinearSolver` for `model.pattern` or a callable `pattern -> solver`
      (default `make_default_solver`: `linalg.make_solver(pattern, "auto")`).
    - `rtol`, `atol`, `etol`, `stall_rtol`, `floor_factor`, `max_iter`: the `newton.Newton`
      convergence test (residual relative to the largest first residual of any increment,
      absolute, energy norm; a stalled residual below `stall_rtol` with the energy norm below
      `etol`, or a residual within `floor_factor` of the round-off floor, is converged).
    - `cheap_check`: test a nearly converged iterate with its residual and the previous
      factorisation before linearising it (see `newton.Newton`; `False`: linearise every
      iterate).
    - `max_cutbacks`: successive halvings of one increment before giving up.
    - `max_rotation`: the largest nodal rotation increment of one iteration (rad; longer steps
      are shortened, see `ShellProblem`); `inf` (default): full Newton steps.
    - `predictor`: `"secant"` (extrapolate the last converged increment) or `"none"`.
    - `adaptive`: grow increments after easy steps (see `newton.PathFollower`).
    - `guess`: a converged state of a nearby problem (e.g. the previous design): Newton at the
      last target directly from it; if that fails, the path from `state` to the last target in
      as many equal increments as there were targets (intermediate targets are not visited).
    - `throw`: raise `ConvergenceError` on failure (else return the last converged state with
      `result` / `reason` set).
    - `factor_at_solution`: refactor the tangent at the converged state (Δ = 0), exact for an
      adjoint solve.
    - `start_load_factor`: λ of the given `state` (for continuing a path).
    - `progress`: optional callable `(StepRecord) -> bool | None` called after every attempt;
      returning `True` stops the solve cleanly (`result = RESULTS.stopped`, last converged
      state kept, no exception).

    **Returns:** `NewtonResult`. **Raises:** `ConvergenceError` (carrying the last converged
    state) when an increment cannot be completed and `throw`.
    """
    t_start = time.perf_counter()
    solver = as_solver(solver, model)
    if state is None:
        state = model.initial_state(params)
    targets = _load_schedule(load_factors, n_steps, adaptive)
    first_steps = n_steps if adaptive and load_factors is None else 1
    if guess is not None:  # only the last target; the fallback path in as many equal steps
        first_steps, targets = len(targets) if first_steps == 1 else first_steps, targets[-1:]
    path = newton.PathFollower(
        newton.Newton(rtol=rtol, atol=atol, etol=etol, stall_rtol=stall_rtol, stall_etol=etol,
                      floor_factor=floor_factor, max_iter=max_iter, cheap_check=cheap_check),
        n_steps=first_steps,
        max_cutbacks=max_cutbacks, predictor=predictor, adaptive=adaptive)
    problem = ShellProblem.of(model, params, solver, max_rotation)
    f_scale = 0.0
    if guess is not None:  # the warm start's force scale: the full load from the start state
        s0 = model.initial_state(params)
        lam = jnp.asarray(targets[-1], jnp.float64)
        f_scale = float(_free_residual(model, s0, params, lam,
                                       prescribed_increment(model, s0, params, lam))[1])
    callback = None if progress is None else (lambda rec, _: progress(rec))
    out = newton.solve_host(path, problem, state, start_load_factor, targets, guess,
                            f_scale=f_scale, throw=throw, callback=callback,
                            keep_states=keep_states, error=ConvergenceError)
    fact = K = None
    if factor_at_solution:
        fact, K = _factor_at(problem, out.state, jnp.asarray(out.t, jnp.float64))
    return NewtonResult(state=out.state, load_factor=out.t, history=out.records,
                        load_factors=out.ts, states=out.states, factorisation=fact, tangent=K,
                        solver=solver, time=time.perf_counter() - t_start, result=out.result,
                        reason=out.message)


@eqx.filter_jit
def _linear_step(problem, state, lam):
    delta = problem.initial(state, lam, None)
    return delta + problem.linearise(state, lam, delta).step


def linear_solve(model: ShellModel, params: ShellParams, state: ShellState | None = None,
                 lam=1.0, solver=None):
    """One Newton step from `state` at load factor `lam`: the linear (small-displacement)
    solution `K₀ Δ = f`.

    **Returns:** `(delta (5N,), displacement (N, 3))`: the DOF vector (translations and
    rotations about the node triads) and the translations.
    """
    solver = as_solver(solver, model)
    if state is None:
        state = model.initial_state(params)
    delta = _linear_step(ShellProblem.of(model, params, solver), state,
                         jnp.asarray(lam, jnp.float64))
    return delta, delta.reshape(-1, 5)[:, :3]


__all__ = ["ConvergenceError", "NewtonResult", "ShellProblem", "StepRecord", "assemble",
           "as_solver", "rotation_step_scale", "free_residual", "linear_solve", "make_default_solver", "solve"]
