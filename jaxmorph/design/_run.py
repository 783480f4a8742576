"""Running a design problem: nonlinear shell + implicit-differentiation gradient + MMA (or
optax), outputs.

`DesignEvaluator(problem)` compiles the two kernels once per mesh: the forward equilibrium with
the factorised tangent at the solution, and the gradient — by default `jax.value_and_grad`
through the parameterisation and `sensitivity.converged` (the implicit function theorem: one
transposed solve with the kept factors and one residual VJP), or (`[design] gradient =
"adjoint"`) the hand-written adjoint (`sensitivity.orientation_gradient`: closed-form `∂C/∂a`,
the parameterisation's closed-form VJP) — and the transpose of the Helmholtz filter. The optimiser's
`fun(x)` reaches them through a `jax.pure_callback`, so the MMA step and initialisation compile
without re-tracing the shell (the shell is compiled once, not once per jitted driver function).

`run_design(problem, out_dir, resume=False)` runs `optim.run_host` with a progress line per
iteration and checkpoints every `optimiser.checkpoint_every` iterations, then writes:
`design.npz` (the Turing stage's input: mesh, `fibre (N, 3)`, `a (N, 3, 3)`),
`orientation.vtu`, `deformed.vtu`, `history.csv`, `history.png`, `fibres_unrolled.png`,
`summary.json` and `checkpoint.npz`.
"""

from __future__ import annotations

import csv
import hashlib
import io as _stdio
import json
import platform
import sys
import time
import warnings
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .. import io, linalg, materials, optim, shell, tube
from .. import sensitivity as S
from .._host_arrays import to_device
from .._interrupt import SOLVE_ERRORS, first_line, is_interrupt, is_solve_failure
from ._filter import helmholtz_filter
from ._objectives import (CurveDistance, LengthChange, Scaled, SectionTangents, TipPosition,
                          TipTangent, WeightedSum)
from ._orientation import TensorComponents, orientation, rank_one_defect
from ._problem import BuiltProblem, DesignProblem, check_problem_size


class DesignSetup(eqx.Module):
    """The concrete pieces of a design run (`design_setup(problem)`): `built` (`BuiltProblem`),
    `model` (`ShellModel`), `params` (`ShellParams` at the design pressure, orientation to be
    set), `solver`, `parameterisation`, `filter` (or None), `options` (`NewtonOptions`),
    `n_nodes`, `n_vars` (k per node), `lower`, `upper`, `x0` `(N·k,)` bounds and start."""

    built: BuiltProblem
    model: shell.ShellModel
    params: shell.ShellParams
    solver: object
    parameterisation: object
    filter: object
    options: S.NewtonOptions
    n_nodes: int = eqx.field(static=True)
    n_vars: int = eqx.field(static=True)
    lower: jax.Array
    upper: jax.Array
    x0: jax.Array


def shell_law(material: dict) -> shell.AbstractShellMaterial:
    """The shell law of a `[material]` table: `law = "composite"` the SVK fibre composite
    (`materials.rule_of_mixtures(Ef, Em, Vf, nu)`); `"print-laminate"` the printed stripes as
    one law (`shell.StripeLaminate`: the S7 stiff phase and the S7 soft phase, or one `ratio`
    times softer, at stiff area `fraction`), so that the design sees the print's large-strain
    response."""
    mp = material
    if mp.get("law", "composite") == "composite":
        return shell.StVenantKirchhoff(materials.rule_of_mixtures(mp["Ef"], mp["Em"], mp["Vf"],
                                                                  mp["nu"]))
    stiff, soft = (materials.STIFF, materials.SOFT) if mp.get("ratio") is None else \
        shell.modulus_ratio_materials(mp["ratio"])
    return shell.StripeLaminate.of(stiff, soft, float(mp.get("fraction", 0.5)))


def design_setup(problem: DesignProblem, solver=None) -> DesignSetup:
    """Build the mesh, model, parameters, solver and start design of `problem` (host side, once).
    `solver`: an `AbstractLinearSolver` for the model's pattern, or a backend name of
    `linalg.make_solver` (default: the package's one policy, `shell.make_default_solver`; a
    jittable one, `"dense"` or `"klu"`, for `objective_function` under `vmap`)."""
    b = problem.build()
    m = b.mesh
    model = shell.ShellModel.build(m, list(b.bcs))
    law = shell_law(problem.material)
    ld = problem.load
    params = model.init_params(law, thickness=ld["thickness"], pressure=ld["pressure_kpa"] * 1e-3)
    par = orientation(problem.design["parameterisation"])
    r = problem.design["filter_radius"]
    filt = helmholtz_filter(m, float(r)) if r > 0 else None
    # the package's one default-solver policy (by measurement: dense LU only for tiny systems)
    if solver is None:
        solver = shell.make_default_solver(model)
    elif isinstance(solver, str):
        solver = linalg.make_solver(model.pattern, solver)
    nw = problem.newton
    options = S.NewtonOptions(n_steps=nw["n_steps"], rtol=nw["rtol"], max_iter=nw["max_iter"],
                              max_rotation=float(nw["max_rotation"]))
    N, k = m.n_nodes, par.n_vars
    if problem.design["initial"].startswith("bending"):  # the two-sided layout along the target
        from ._problem import bending_start

        theta = to_device(bending_start(problem.objective, problem.geometry["length"], m.points,
                                        mirror=problem.design["initial"] == "bending-mirror"))
    else:
        theta = to_device(np.full((N,), np.radians(problem.design["initial_angle_deg"])))
    lower, upper, x0 = _bounds_and_start(par, N, theta, b.frames)
    return DesignSetup(b, model, params, solver, par, filt, options, N, k, lower, upper, x0)


@eqx.filter_jit  # one program at set-up, not one per operation
def _bounds_and_start(par, N, theta, frames):
    """`(lower, upper, x0)`, flat: the parameterisation's bounds and the start design of fibre
    angles `theta` `(N,)` (rad) in `frames`, clipped to them."""
    lo, up = par.bounds(N)
    lower, upper = jnp.ravel(lo), jnp.ravel(up)
    return lower, upper, jnp.clip(jnp.ravel(par.from_angle(theta, frames)), lower, upper)


def objective_function(problem: DesignProblem, solver=None):
    """The design objective as one pure function: `(J, setup)`, `J(x) -> J` (scalar) at the
    flat design variables `x` `(N·k,)`, closing over the model, the parameters at the design
    pressure, the solver and the objective of `design_setup(problem, solver)` (`setup.x0`,
    `setup.lower`, `setup.upper`). No registry, no cache, no warm start: each call solves the
    equilibrium from the undeformed state (`sensitivity.equilibrium`), so `jax.grad(J)` is
    implicit differentiation, `jax.jit(J)` one program, and with a jittable solver
    (`linalg.DenseLU`, KLU) `jax.vmap(jax.value_and_grad(J))` evaluates many designs at once.
    The run loop (`run_design`) uses the same pieces with warm starts between its iterates."""
    su = design_setup(problem, solver)

    def J(x):
        return _objective_and_state(su, x)[0]

    return J, su


def _objective_and_state(su: DesignSetup, x, guess=None, use_guess=True):
    """`(J, equilibrium)` at the flat design variables `x` (differentiable in `x`; the state
    under `stop_gradient`), warm started from `guess` when `use_guess`."""
    _, a = _design_tensor(x, su.n_nodes, su.n_vars, su.filter, su.parameterisation,
                          su.built.frames)
    p = eqx.tree_at(lambda q: q.a, su.params, a)
    st = S.equilibrium(p, su.model, su.solver, su.options, guess, use_guess)
    return su.built.objective(st, p), jax.lax.stop_gradient(st)


class CompiledDesign:
    """A design whose every step is compiled (`solve_compiled`): call it, `solve(x0) ->
    optim.Solution`, for the whole loop in one `lax.while_loop` (pure: `jax.jit(solve)`,
    `jax.vmap` over start designs), or `solve.chunks(x0, ...)` for the same iterates in
    compiled chunks with checkpoints and progress between them. (A plain class, hashed by
    identity, so that `jax.jit(solve)` takes it as a function.)

    **Attributes:** `optimiser`, `fun` (an `optim.Carried` objective: `J` and `jax.grad(J)`
    at `x`, its carry the last equilibrium `(ShellState, warm)`), `stopping` (the problem's
    rules), `lower`, `upper` `(N·k,)`.
    """

    def __init__(self, optimiser, fun: optim.Carried, stopping: optim.Stopping, lower, upper):
        self.optimiser, self.fun, self.stopping = optimiser, fun, stopping
        self.lower, self.upper = lower, upper

    def __call__(self, x0) -> optim.Solution:
        return optim.solve(self.optimiser, self.fun, x0, self.lower, self.upper, self.stopping)

    def chunks(self, x0, *, chunk: int = 10, checkpoint=None, resume: bool = False,
               callback=None, metadata: dict | None = None) -> optim.Solution:
        """The same design as `self(x0)`, run as host visits between compiled chunks of
        `chunk` iterations (`optim.run_host(..., chunk=chunk)`): `callback(state)` after each
        (return True to stop), a checkpoint of the whole state (the warm-start carry included)
        after each when `checkpoint` is a path, and `resume=True` continuing from it."""
        return optim.run_host(self.optimiser, self.fun, x0, self.lower, self.upper,
                              self.stopping, callback=callback, checkpoint=checkpoint,
                              checkpoint_every=chunk if checkpoint is not None else 0,
                              resume=resume, metadata=metadata, chunk=chunk)


def solve_compiled(problem: DesignProblem, solver="dense", warm_start=None):
    """The whole design as compiled code: MMA / GCMMA / optax steps, Newton solves and
    gradients in `lax.while_loop`s (`optim.solve` on `objective_function`'s `J`), for a
    jittable linear solver (`"dense"`, `"klu"`). Each equilibrium warm starts from the previous
    evaluation's (the carry of an `optim.Carried` objective, in the optimiser's state: under
    `vmap` every design has its own), as the host loop's `DesignEvaluator` does.

    **Arguments:** `problem` (a `DesignProblem` without constraints: not the `tensor`
    parameterisation); `solver` as in `design_setup`; `warm_start` (default the problem's
    `[newton] warm_start`; False: every equilibrium from the undeformed state).

    **Returns:** `(solve, setup)`: `solve` a `CompiledDesign` (`solve(x0) -> optim.Solution`,
    pure, or `solve.chunks(x0, chunk=…, checkpoint=…)`), and the `DesignSetup`.
    """
    su = design_setup(problem, solver)
    if isinstance(su.parameterisation, TensorComponents):
        raise ValueError("solve_compiled: the tensor parameterisation has constraints; use "
                         "run_design (or parameterisation 'vector', 'double-angle', 'angle')")
    opt = make_optimiser(problem, False)
    warm = bool(problem.newton["warm_start"]) if warm_start is None else bool(warm_start)
    # the set-up is data of the objective (a `Partial`'s leaves), not constants of a closure:
    # `solve.chunks` compiles once for every problem of the same shape, and `solve_batch`
    # stacks the set-ups of several problems
    fun = optim.Carried(jax.tree_util.Partial(_carried_evaluation, su, warm),
                        (su.model.initial_state(su.params), jnp.asarray(False)))
    return CompiledDesign(opt, fun, make_stopping(problem), su.lower, su.upper), su


def _carried_evaluation(su: DesignSetup, warm, x, carry):
    """`solve_compiled`'s objective: `J` and `jax.grad(J)` at `x`, warm started from the
    carry's equilibrium `(ShellState, use_guess)`; the new carry is this equilibrium."""
    guess, use_guess = carry
    (f, st), df = jax.value_and_grad(
        lambda y: _objective_and_state(su, y, guess, use_guess), has_aux=True)(x)
    n = su.n_nodes * su.n_vars
    return optim.Evaluation(f, jnp.zeros((0,), f.dtype), df, jnp.zeros((0, n), f.dtype),
                            aux=(st, jnp.asarray(warm)))


class DesignEvaluator:
    """Objective and adjoint gradient of a `DesignProblem` at design variables `x (N·k,)`.

    **Attributes:** `problem`, `built` (`BuiltProblem`), `model` (`ShellModel`), `params`
    (`ShellParams` at the design pressure), `parameterisation`, `filter` (or None), `solver`,
    `n_nodes`, `n_vars` (k per node), `lower`, `upper` `(N·k,)` bounds, `x0` the initial design,
    `n_constraints`. Methods: `tensor(x)` `(N, 3, 3)`, `state(x)`, `value_and_grad(x)`,
    `value(x)` (the solve alone; a `value_and_grad` at the same `x` reuses it),
    `constraints(x)`, `fun(x)` (an `optim.Evaluation`, jittable through a callback; its
    `values` gives GCMMA's trial points without the adjoint), `reset_warm_start()`.
    Counters: `n_evals` (equilibria solved), `n_gradients`, `n_failed`, `n_host_solves`
    (compiled solves retried on the host, `_solve`), `newton_iterations`.
    """

    def __init__(self, problem: DesignProblem, solver=None):
        self.problem = problem
        su = design_setup(problem, solver)
        self.built = su.built
        self.model, self.params, self.solver = su.model, su.params, su.solver
        self.parameterisation, self.filter, self.options = su.parameterisation, su.filter, su.options
        self.device = jax.devices()[0]
        nw = problem.newton
        # Warm start (`[newton] warm_start`): each equilibrium starts at the full load from the
        # previous evaluation's state and falls back to the load path if that fails (late MMA
        # iterates: 6-12 Newton iterations instead of 50-90). The first one is cold; one
        # compiled forward serves both (the flag is traced).
        self.warm_start = bool(nw["warm_start"])
        self.newton_iterations = 0
        self.n_nodes, self.n_vars = su.n_nodes, su.n_vars
        self.lower, self.upper, self.x0 = su.lower, su.upper, su.x0
        self.constrained = isinstance(self.parameterisation, TensorComponents)
        self.n_constraints = 7 * su.n_nodes if self.constrained else 0
        # `[design] gradient`: autodiff through the implicit equilibrium (default: 22 ms CPU
        # against the hand-written adjoint's 88 ms on the quick C, equal to 2e-14;
        # benchmarks/bench_design_gradient.py) or the hand-written adjoint
        self.gradient = problem.design["gradient"]
        gradient = _gradient_autodiff_jit if self.gradient == "autodiff" else _gradient_jit
        self._forward, self._gradient, self._cons = _forward_jit, gradient, _constraints_jit
        self._objective = _objective_jit
        self.n_evals = 0  # equilibria solved
        self.n_gradients = 0  # gradients (one transposed solve each)
        # GCMMA only (`run_design` sets it): a trial design whose equilibrium fails evaluates to
        # J = +inf, so the inner loop raises its conservatism and retries a shorter step
        self.tolerate_failures = False
        self.n_failed = 0
        self.n_host_solves = 0
        self.last = None
        self.pending_x = None
        self.reset_warm_start()
        self.key = len(_REGISTRY)
        _REGISTRY[self.key] = self

    # -- pieces ----------------------------------------------------------------------------

    def _design_tensor(self, x):
        return _design_tensor_jit(x, self.n_nodes, self.n_vars, self.filter,
                                  self.parameterisation, self.built.frames)

    def filtered(self, x):
        """`(N, k)` the (filtered) nodal variables of the flat design `x`."""
        return self._design_tensor(x)[0]

    def tensor(self, x):
        """`(N, 3, 3)` orientation tensors of the design `x` (those the solves use)."""
        return self._design_tensor(x)[1]

    def fibre(self, x):
        """`(N, 3)` unit fibre vectors (principal eigenvectors of `a`)."""
        return self.parameterisation.fibre(self.filtered(x), self.built.frames)

    def _commit(self, x):
        """`x` as a float64 array committed to the evaluator's device. The optimiser's start
        point is built on the host and later iterates arrive from a callback: without this, the
        jitted kernels would see an uncommitted and then a committed argument and compile twice
        (tests/test_compile.py counts the compilations)."""
        return jax.device_put(jnp.asarray(x, jnp.float64), self.device)

    def _on_device(self):
        """The trace context of every kernel call. `jax.pure_callback` runs its callback (the
        optimiser's evaluations) under `jax.default_device(cpu)`, which is part of the jit cache
        key; calling the kernels under one explicit device context everywhere keeps a single
        compilation for the start point (called directly) and the iterates (from the callback)."""
        return jax.default_device(self.device)

    def state(self, x):
        """The converged `ShellState` at the design pressure."""
        with self._on_device():
            return self._state(self._commit(x))

    def _state(self, x):
        return self._solve(self.tensor(x))[0]

    def _solve(self, a):
        """`(state, (factorisation, prepared))` at the orientation tensors `a`, warm started (see
        `warm_start`); records the guess for the next call and counts Newton iterations.

        When the compiled solve fails (the warm start, then the load path with `max_halvings`
        cut-backs), the load path is followed once more by the host's path follower
        (`host_path`: more cut-backs and iterations, no rotation cap) and, if that reaches the
        full load, its equilibrium is used (`n_host_solves` counts them); else the compiled
        solve's error is raised."""
        guess, warm = self.guess
        try:
            st, fact, its = self._forward(a, self.params, self.model, self.solver, self.options,
                                          guess, to_device(warm and self.warm_start))
        except Exception as e:  # noqa: BLE001 - only failed equilibria are retried
            if is_interrupt(e) or not is_solve_failure(e):
                raise
            res = self.host_path(a)
            if res.reason or float(res.load_factor) < 1.0:
                raise
            p = eqx.tree_at(lambda q: q.a, self.params, a)
            prepared = _prepare_jit(self.model, p)
            st = res.state
            fact = (S.tangent_factorisation(p, self.model, self.solver, st, prepared), prepared)
            its = sum(res.iterations)
            self.n_host_solves += 1
        self.newton_iterations += int(its)
        self.guess = (st, True)
        return st, fact

    def host_path(self, a):
        """The load path at the orientation tensors `a` followed on the host (`shell.solve`
        with the problem's `newton` steps, tolerance and iterations; `throw=False`): the
        `shell.NewtonResult`, converged or with its last converged state."""
        nw = self.problem.newton
        params = eqx.tree_at(lambda q: q.a, self.params, a)
        return shell.solve(self.model, params, n_steps=int(nw["n_steps"]), rtol=float(nw["rtol"]),
                           max_iter=int(nw["max_iter"]), solver=self.solver, throw=False,
                           factor_at_solution=False)

    def reset_warm_start(self):
        """Forget the previous evaluations: the next equilibrium is solved cold (a run's
        sequence of solves then depends on its own iterates only)."""
        # committed like the solves' outputs: one compiled forward for the cold and warm calls
        self.guess = (jax.device_put(self.model.initial_state(self.params), self.device), False)
        self._solved = None  # the last solve: {key, xf, a, state, fact, result (J, dJ/dx) or None}

    def warm_state(self):
        """`(x (N, 3), triads (N, 3, 3), warm)` of the next warm start, for a checkpoint."""
        st, warm = self.guess
        return np.asarray(st.x), np.asarray(st.triads), bool(warm)

    def set_warm_state(self, x, triads, warm):
        """Restore a `warm_state()` (resuming reproduces the uninterrupted run bit for bit)."""
        st = self.guess[0]
        new = (jnp.asarray(x, st.x.dtype), jnp.asarray(triads, st.triads.dtype))
        self.guess = (jax.device_put(eqx.tree_at(lambda s: (s.x, s.triads), st, new), self.device),
                      bool(warm))

    def value_and_grad(self, x):
        """`(J, dJ/dx (N·k,))` by the nonlinear solve and its gradient (`gradient`: autodiff
        through the implicit equilibrium, or the hand-written adjoint)."""
        with self._on_device():
            return self._value_and_grad(self._commit(x))

    def _value_and_grad(self, x):
        self.pending_x = x  # the design being evaluated (for the diagnosis of a failed solve)
        sv = self._solved_at(x)
        self.last = sv["state"]
        self.guess = (sv["state"], True)  # the next solves start here (also when reused)
        if sv["result"] is None:  # else: e.g. the optimiser's start point, evaluated again
            f, g = self._gradient(sv["a"], sv["xf"], sv["state"], sv["fact"], self.params,
                                  self.model, self.solver, self.built.objective,
                                  self.parameterisation, self.built.frames)
            if self.filter is not None:
                g = self.filter.transpose(g)
            self.n_gradients += 1
            sv["result"] = (f, jnp.ravel(g))
        return sv["result"]

    def value(self, x):
        """`J` alone (the nonlinear solve, no adjoint): for trial points an optimiser may reject
        (GCMMA's inner iterations); a `value_and_grad` at the same `x` reuses the solve.

        A trial does not move the warm start: every trial starts from the equilibrium of the
        last `value_and_grad` (the optimiser's current iterate), as the compiled loop's carry
        does. Chained from trial to trial, a far trial's equilibrium was handed on to the
        shorter steps after it, whose Newton solves then converged to another equilibrium
        than the current iterate's: they never passed GCMMA's conservativity test (20 of the
        C's first 160 iterations exhausted the inner loop, 21 raised J; now none;
        benchmarks/README.md, "Every case to convergence")."""
        with self._on_device():
            x = self._commit(x)
            self.pending_x = x
            guess = self.guess
            try:
                sv = self._solved_at(x)
            finally:
                self.guess = guess
            self.last = sv["state"]
            return self._objective(sv["state"], self.params, sv["a"], self.built.objective)

    def _solved_at(self, x):
        """The solve at the committed `x` (a dict: `key`, `xf` filtered variables, `a`, `state`,
        `fact`, `result`): the last one if it was at the same `x`, else a new, warm-started one
        (`result`, the objective and gradient, is filled in by `value_and_grad`)."""
        key = np.asarray(x).tobytes()
        if self._solved is not None and self._solved["key"] == key:
            return self._solved
        xf, a = self._design_tensor(x)
        st, fact = self._solve(a)
        self.n_evals += 1
        self._solved = {"key": key, "xf": xf, "a": a, "state": st, "fact": fact, "result": None}
        return self._solved

    def constraints(self, x):
        """`(g (m,), dg (m, N·k))`: for the tensor variables g1 = tr a − 1 ≤ 0 and the equality
        g2 = a_ij² − a_ii a_jj = 0 as the pair g2 ≤ 0, −g2 ≤ 0 (paper, model.md §3); empty
        otherwise."""
        if not self.constrained:
            n = self.n_nodes * self.n_vars
            return to_device(np.zeros((0,))), to_device(np.zeros((0, n)))  # no compile
        with self._on_device():
            return self._cons(self.parameterisation, self.filtered(self._commit(x)),
                              self.built.frames, self.filter)

    def _host_values(self, x):
        try:
            f = self.value(jnp.asarray(x))
        except Exception as e:  # noqa: BLE001 - only failed equilibria are tolerated
            self._tolerate(e)
            f = np.inf
        g, _ = self.constraints(jnp.asarray(x))
        return np.asarray(f, np.float64), np.asarray(g, np.float64)

    def _tolerate(self, e):
        """Re-raise `e` unless it is a failed equilibrium that this run tolerates (GCMMA)."""
        if not (self.tolerate_failures and type(e).__name__ in SOLVE_ERRORS
                and not is_interrupt(e)):
            raise e
        self.n_failed += 1

    def _host(self, x):
        try:
            f, df = self.value_and_grad(jnp.asarray(x))
        except Exception as e:  # noqa: BLE001 - only failed equilibria are tolerated
            self._tolerate(e)
            f, df = np.inf, np.zeros(self.n_nodes * self.n_vars)
        g, dg = self.constraints(jnp.asarray(x))
        return (np.asarray(f, np.float64), np.asarray(g, np.float64),
                np.asarray(df, np.float64), np.asarray(dg, np.float64))

    def fun(self, x):
        """`optim.Evaluation` at `x`, via `jax.pure_callback` (usable inside the jitted MMA)."""
        n, m = self.n_nodes * self.n_vars, self.n_constraints
        # The evaluator travels as a traced integer key, not as a static Python object: the
        # jitted MMA step is then shared by all evaluators of the same problem size.
        return _EvaluatorFun(jnp.asarray(self.key, jnp.int32), n, m)(x)


_REGISTRY: dict[int, DesignEvaluator] = {}


def _dispatch(key, x):
    return _REGISTRY[int(key)]._host(x)


def _dispatch_values(key, x):
    return _REGISTRY[int(key)]._host_values(x)


class _EvaluatorFun(eqx.Module):
    key: jax.Array
    n: int = eqx.field(static=True)
    m: int = eqx.field(static=True)

    def __call__(self, x):
        n, m = self.n, self.m
        shapes = (jax.ShapeDtypeStruct((), jnp.float64), jax.ShapeDtypeStruct((m,), jnp.float64),
                  jax.ShapeDtypeStruct((n,), jnp.float64), jax.ShapeDtypeStruct((m, n), jnp.float64))
        f, g, df, dg = jax.pure_callback(_dispatch, shapes, self.key, x)
        return optim.Evaluation(f, g, df, dg)

    def values(self, x):
        """`(f, g)` without gradients (`optim.evaluate_values`: GCMMA's trial points)."""
        shapes = (jax.ShapeDtypeStruct((), jnp.float64), jax.ShapeDtypeStruct((self.m,), jnp.float64))
        return jax.pure_callback(_dispatch_values, shapes, self.key, x)


def _forward(a, params, model, solver, options, guess, use_guess):
    """`(state, (factorisation, prepared), Newton iterations)`: the kept factorisation and the
    solve's element data travel together to the gradient program."""
    p = eqx.tree_at(lambda q: q.a, params, a)
    st, info, fact, prepared = S.equilibrium_for_adjoint(p, model, solver, options, guess,
                                                         use_guess)
    return st, (fact, prepared), info.iterations


def _gradient(a, xf, state, fact, params, model, solver, objective, par, frames):
    p = eqx.tree_at(lambda q: q.a, params, a)
    f = objective(state, p)
    g = S.orientation_gradient(model, p, state, solver, fact[0], objective, par, xf, frames)
    return f, g


def _gradient_autodiff(a, xf, state, fact, params, model, solver, objective, par, frames):
    """As `_gradient`, by autodiff: `jax.value_and_grad` through the parameterisation and the
    implicit-differentiation equilibrium (`sensitivity.converged`: the forward's state, kept
    factorisation and element data `fact = (factorisation, prepared)`, no second solve and no
    second `shell.prepare`). `a` is `par.tensor(xf, frames)`, rebuilt inside."""
    def J(x):
        p = eqx.tree_at(lambda q: q.a, params, par.tensor(x, frames))
        return objective(S.converged(p, model, solver, state, *fact), p)

    return jax.value_and_grad(J)(xf)


def _constraints(par, xf, frames, filt):
    N, k = xf.shape

    def gfun(xv):
        c = par.constraints(xv.reshape(N, k), frames)  # (N, 4): g1, g2 (three)
        return jnp.concatenate([c[:, 0], jnp.ravel(c[:, 1:]), -jnp.ravel(c[:, 1:])])

    g = gfun(jnp.ravel(xf))
    # per-node blocks: the Jacobian by forward mode over the k variables of all nodes at once
    dg = jax.jacfwd(gfun)(jnp.ravel(xf))
    if filt is not None:
        dg = jnp.einsum("mnk,nj->mjk", dg.reshape(-1, N, k), filt.matrix).reshape(dg.shape)
    return g, dg


def _objective(state, params, a, objective):
    return objective(state, eqx.tree_at(lambda q: q.a, params, a))


def _design_tensor(x, n, k, filt, par, frames):
    """`(filtered nodal variables (N, k), orientation tensors (N, 3, 3))` of the flat design."""
    xn = jnp.reshape(x, (n, k))
    xf = xn if filt is None else filt(xn)
    return xf, par.tensor(xf, frames)


_forward_jit = eqx.filter_jit(_forward)
_prepare_jit = eqx.filter_jit(shell.prepare)  # the host fallback's element data
_objective_jit = eqx.filter_jit(_objective)
_gradient_jit = eqx.filter_jit(_gradient)
_gradient_autodiff_jit = eqx.filter_jit(_gradient_autodiff)
_constraints_jit = eqx.filter_jit(_constraints)
_design_tensor_jit = eqx.filter_jit(_design_tensor)  # one program, not ~20 eager operations


# ---------------------------------------------------------------------------------------------


# The asymptote clamp `optim.MMA.asymin` per method when `[optimiser] asymin = 0`. MMA: 1e-3,
# not Svanberg's 0.01: with 0.01 the quick C design ended in a 2-cycle (J 12.22 / 16.28 from
# iteration 47 to 60, every variable stepping (1 - albefa) * 0.01 * range back and forth); with
# 1e-3 the cycle contracts and J keeps falling (3.57 at iteration 60: bend 58.3 deg, RMS
# 1.01 mm; 1e-4: 4.16), benchmarks/README.md "MMA's 2-cycle". GCMMA (monotone, no such
# cycle) keeps Svanberg's value, with which its published cases were run.
ASYMIN = {"mma": 1e-3, "gcmma": 0.01}


def make_stopping(problem: DesignProblem) -> optim.Stopping:
    """The design runs' stopping rules: `[optimiser] max_iter`, `ftol` and `fatol`, KKT
    residual 1e-9."""
    o = problem.optimiser
    return optim.Stopping(max_iter=int(o["max_iter"]), kkt_tol=1e-9, ftol=float(o["ftol"]),
                          fatol=float(o["fatol"]))


def make_optimiser(problem: DesignProblem, constrained: bool):
    o = problem.optimiser
    asymin = float(o["asymin"]) or ASYMIN.get(o["method"], 0.01)
    if o["method"] == "mma":
        return optim.MMA(move=float(o["move"]), asymin=asymin,
                         subproblem="interior_point" if constrained else "dual")
    if o["method"] == "gcmma":
        return optim.GCMMA(move=float(o["move"]), asymin=asymin)
    return optim.make_optimiser(o["method"], {} if o["method"] == "lbfgs" else
                                {"learning_rate": float(o["learning_rate"])})


class _Progress:
    """One line per iteration: iteration, objective, constraint violation, seconds/iteration."""

    def __init__(self, stream, max_iter, f0, x0, feas_tol):
        self.stream, self.max_iter, self.f0 = stream, max_iter, f0
        self.feas_tol = feas_tol
        self.best = (f0, x0, 0)
        self.out = None
        self.problem_hash = None
        self.t = time.perf_counter()
        self.rows = []

    def __call__(self, state):
        now = time.perf_counter()
        dt, self.t = now - self.t, now
        k, f, v = int(state.iteration), float(state.ev.f), float(state.violation)
        self.rows.append((k, f, v, float(state.kkt), dt))
        if v <= self.feas_tol and f < self.best[0]:  # the best feasible iterate is the design
            self.best = (f, state.x, k)
        if self.out is not None:  # kept beside the checkpoint, for --resume (atomic writes)
            io.save_npy(self.out / "best_x.npy", np.asarray(self.best[1]))
            io.write_json(self.out / "best.json", {"objective": self.best[0],
                                                   "iteration": self.best[2],
                                                   "problem_hash": self.problem_hash})
        if self.stream is not None:
            w = 20
            done = int(w * min(k, self.max_iter) / max(self.max_iter, 1))
            print(f"[{'#' * done}{'.' * (w - done)}] it {k:3d}/{self.max_iter}  J {f:.6g} "
                  f"(J/J0 {f / self.f0 if self.f0 else float('nan'):.3g})  viol {v:.2e}  "
                  f"{dt:.1f} s/it", file=self.stream, flush=True)
        return False


def problem_signature(problem: DesignProblem) -> dict:
    """What a checkpoint records of the problem it belongs to: the canonical problem dict
    (`problem.to_dict()`, plus `objective.curve_file_sha256`, the content hash of a target curve
    file), the jaxmorph version, and `hash`, the SHA-256 of both (canonical
    JSON, sorted keys). The iteration budget `optimiser.max_iter` is left out: a run may be
    resumed with a larger `--max-iter` to continue it (the optimiser's history grows)."""
    from .. import __version__

    d = problem.to_dict()
    d.get("optimiser", {}).pop("max_iter", None)
    f = d["objective"].get("curve_file")
    if f:  # the target is the file's content, not its name: a changed file is another problem
        try:
            d["objective"]["curve_file_sha256"] = hashlib.sha256(Path(f).read_bytes()).hexdigest()
        except OSError:
            d["objective"]["curve_file_sha256"] = "unreadable"
    canon = json.dumps({"problem": d, "jaxmorph": __version__}, sort_keys=True, default=str)
    return {"problem": d, "jaxmorph": __version__,
            "hash": hashlib.sha256(canon.encode()).hexdigest()}


def _flat(d, prefix=""):
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def signature_differences(saved: dict, current: dict) -> list[str]:
    """`["load.pressure_kpa: checkpoint 40.0, now 100.0", ...]`: the fields in which two
    `problem_signature`s differ (the version as `jaxmorph version`)."""
    diffs = []
    if saved.get("jaxmorph") != current.get("jaxmorph"):
        diffs.append(f"jaxmorph version: checkpoint {saved.get('jaxmorph')!r}, "
                     f"now {current.get('jaxmorph')!r}")
    a = _flat(saved.get("problem") or {})
    b = _flat(current.get("problem") or {})
    for k in sorted(set(a) | set(b)):
        if a.get(k, "<unset>") != b.get(k, "<unset>"):
            diffs.append(f"{k}: checkpoint {a.get(k, '<unset>')!r}, now {b.get(k, '<unset>')!r}")
    return diffs


def check_checkpoint_problem(ckpt, problem: DesignProblem, force: bool = False) -> list[str]:
    """Refuse to resume `ckpt` for another problem: compares the problem signature stored in the
    checkpoint with `problem`'s. Raises `optim.CheckpointError` naming the differing fields (or
    saying the checkpoint has no signature) unless `force`, in which case the differences are
    returned (and warned about). Returns `[]` when they agree."""
    meta = optim.load_metadata(ckpt)
    saved = meta.get("problem_signature")
    current = problem_signature(problem)
    if isinstance(saved, dict) and saved.get("hash") == current["hash"]:
        return []
    if isinstance(saved, dict):
        diffs = signature_differences(saved, current) or ["(same fields, different hash)"]
        what = ("belongs to a different problem; differing fields: " + "; ".join(diffs[:8])
                + (f"; and {len(diffs) - 8} more" if len(diffs) > 8 else ""))
    else:
        diffs = ["no problem signature"]
        what = "records no problem signature (written by an older jaxmorph or by hand)"
    if not force:
        raise optim.CheckpointError(
            f"checkpoint {ckpt} {what}. Refusing to resume: use another output directory, "
            "drop --resume to start again, or pass --force (force=True) to continue it anyway")
    warnings.warn(f"--force: resuming checkpoint {ckpt}, which {what}", RuntimeWarning,
                  stacklevel=2)
    return diffs


def run_design(problem: DesignProblem, out_dir, resume: bool = False, progress=sys.stderr,
               evaluator: DesignEvaluator | None = None, stop_after: int | None = None,
               force: bool = False) -> dict:
    """Optimise `problem` and write its outputs to `out_dir` (see the module notes).

    **Arguments:** `problem`; `out_dir`; `resume` (continue from `out_dir/checkpoint.npz`, bit for
    bit; refused with `optim.CheckpointError` naming the differing fields when the checkpoint
    was written for another problem or jaxmorph version); `progress` (a text stream or None);
    `evaluator` (reuse compiled kernels for the same mesh); `stop_after` (stop after this many
    iterations, as an interruption would; the checkpoint is written); `force` (resume a
    checkpoint of a different problem deliberately; its structure must still match).

    Before any computation: the output directory must be writable (`io.check_output_dir`), the
    problem must fit in memory (`check_problem_size`), and a checkpoint to resume must belong to
    this problem.

    **Returns:** the summary dict (also `summary.json`).
    """
    t_start = time.perf_counter()
    out = Path(out_dir)
    io.check_output_dir(out)
    check_problem_size(problem)
    out.mkdir(parents=True, exist_ok=True)
    ckpt = out / "checkpoint.npz"
    signature = problem_signature(problem)
    if resume and ckpt.is_file():
        check_checkpoint_problem(ckpt, problem, force=force)
    ev = DesignEvaluator(problem) if evaluator is None else evaluator
    ev.reset_warm_start()
    opt = make_optimiser(problem, ev.constrained)
    ev.tolerate_failures = isinstance(opt, optim.GCMMA)
    o = problem.optimiser
    stop = make_stopping(problem)
    fun = _EvaluatorFun(jnp.asarray(ev.key, jnp.int32), ev.n_nodes * ev.n_vars, ev.n_constraints)
    try:
        f0 = float(ev.value_and_grad(ev.x0)[0])
    except Exception as e:  # noqa: BLE001 - a failed equilibrium: diagnose, save, one message
        _raise_solve_failure(problem, ev, ev.x0, out, e)
    st0 = ev.last
    # the best feasible iterate (MMA is not monotone); on resume, the best of the history so far
    bar = _Progress(progress, stop.max_iter, f0, ev.x0, 1e-2 if ev.constrained else np.inf)
    bar.problem_hash = signature["hash"]
    if resume and ckpt.is_file():
        bar.best = _best_from_checkpoint(ev, ckpt, bar)
    warm = out / "warm_start.npz"
    if resume and ckpt.is_file():
        _restore_warm_start(ev, warm, ckpt)
    bar.out = out

    def cb(s):
        _save_warm_start(ev, warm, int(s.iteration))
        return bar(s) or (stop_after is not None and int(s.iteration) >= stop_after)

    try:
        sol = optim.run_host(opt, fun, ev.x0, ev.lower, ev.upper, stop, callback=cb,
                             checkpoint=ckpt, checkpoint_every=max(int(o["checkpoint_every"]), 1),
                             resume=resume, step=_step_for(opt),
                             metadata={"problem_signature": signature})
    except Exception as e:  # noqa: BLE001
        _raise_solve_failure(problem, ev, ev.pending_x, out, e)
    best_f, x, best_k = bar.best
    if float(sol.f) < best_f and float(sol.state.violation) <= bar.feas_tol:
        best_f, x, best_k = float(sol.f), sol.x, int(sol.iterations)
    f, _ = ev.value_and_grad(x)
    st = ev.last
    summary = write_outputs(problem, ev, x, st, st0, sol, f0, float(f), out,
                            time.perf_counter() - t_start)
    summary["best_iteration"] = best_k
    io.write_json(out / "summary.json", summary, default=float)
    return summary


class DesignSolveError(ValueError):
    """The shell equilibrium of a design did not converge; the last converged state of the
    load path was saved (`failed_state.vtu`, `failed_state.npz`) and the message says where."""


def _raise_solve_failure(problem, ev, x, out, error):
    """Re-raise `error` from an evaluation of design `x` as a one-line `DesignSolveError` when it
    is a failed equilibrium (an interrupt or any other error is re-raised unchanged): the load
    path is followed again on the host (`shell.solve(throw=False)`, same steps and tolerances)
    to find the last converged load, whose state is written to `out/failed_state.vtu` (with
    displacements) and `out/failed_state.npz` (bundle: `x`, `displacement`, `a`; metadata:
    load factor, pressure, Newton's reason)."""
    if is_interrupt(error) or not is_solve_failure(error) or x is None:
        raise error
    P = float(problem.load["pressure_kpa"])
    with ev._on_device():
        a = ev.tensor(ev._commit(x))
        try:
            res = ev.host_path(a)
        except Exception as e2:  # noqa: BLE001
            raise DesignSolveError(
                f"the shell equilibrium at load.pressure_kpa = {P:g} kPa did not converge "
                f"({first_line(error)}); following the load path again failed too "
                f"({first_line(e2)}), no state saved") from None
    lam = float(res.load_factor)
    m = ev.built.mesh
    xs = np.asarray(res.state.x)
    u = xs - np.asarray(m.points)
    converged = not res.reason and lam >= 1.0
    reason = first_line(error)
    io.write_mesh(out / "failed_state.vtu", m, point_data={"displacement": u}, points=xs)
    io.save_bundle(out / "failed_state.npz", m, {"x": xs, "displacement": u, "a": np.asarray(a)},
                   {"kind": "failed_state", "load_factor": lam, "pressure_kpa": lam * P,
                    "target_pressure_kpa": P, "reason": str(reason),
                    "host_reason": str(res.reason)})
    if converged:  # the host path follower (more cutbacks) got there: say so, state saved
        raise DesignSolveError(
            f"the shell equilibrium at load.pressure_kpa = {P:g} kPa did not converge in the "
            f"design solver ({reason}); following the load path again on the host converged, "
            f"its state is saved in {out / 'failed_state.vtu'} and failed_state.npz; raise "
            "newton.n_steps or lower the pressure") from None
    reason = f"{reason}; host re-run: {res.reason}" if res.reason else reason
    raise DesignSolveError(
        f"the shell equilibrium at load.pressure_kpa = {P:g} kPa did not converge ({reason}); "
        f"the last converged state, at load factor {lam:.4g} ({lam * P:.4g} kPa), is saved in "
        f"{out / 'failed_state.vtu'} and failed_state.npz; lower the pressure or raise "
        "newton.n_steps") from None


def _save_warm_start(ev, path, iteration):
    """The equilibrium the next evaluation starts from, beside the checkpoint (atomic write)."""
    x, triads, warm = ev.warm_state()
    with io.atomic_path(path) as tmp:
        np.savez(tmp, x=x, triads=triads, warm=np.asarray(warm), iteration=np.asarray(iteration))


def _restore_warm_start(ev, path, ckpt):
    """Resume the warm-start chain where the checkpoint was written (bit for bit); a missing or
    mismatched file only costs one cold solve."""
    try:
        with np.load(path, allow_pickle=False) as z:
            k, x, tr, w = int(z["iteration"]), z["x"], z["triads"], bool(z["warm"])
        saved = int(optim.load_metadata(ckpt)["iteration"])
        if k != saved or x.shape != (ev.n_nodes, 3) or tr.shape != (ev.n_nodes, 3, 3):
            raise ValueError(f"written at iteration {k} for {x.shape[0]} nodes, the checkpoint "
                             f"at iteration {saved} for {ev.n_nodes}")
    except (OSError, ValueError, KeyError, EOFError) as e:
        warnings.warn(f"not resuming the warm start from {path} ({e}): the next equilibrium is "
                      "solved cold")
        return
    ev.set_warm_state(x, tr, w)


def _best_from_checkpoint(ev, ckpt, bar):
    """The best feasible iterate recorded before the interruption (`best_x.npy` + `best.json`,
    written atomically at every iteration), so that a resumed run reports the same design as an
    uninterrupted one. A missing, unreadable, truncated or foreign pair (wrong size, another
    problem's hash) is ignored with a warning: the checkpoint itself is intact, and the best
    iterate is then tracked from the resumed iteration on."""
    bx, bj = ckpt.parent / "best_x.npy", ckpt.parent / "best.json"
    if not (bx.is_file() or bj.is_file()):
        return bar.best
    try:
        b = json.loads(bj.read_text())
        f, k = float(b["objective"]), int(b["iteration"])
        if b.get("problem_hash") not in (None, bar.problem_hash):
            raise ValueError("it was written for another problem")
        x = np.load(bx, allow_pickle=False)
        n = ev.n_nodes * ev.n_vars
        if x.shape != (n,) or not np.issubdtype(x.dtype, np.floating):
            raise ValueError(f"shape {x.shape} dtype {x.dtype}, expected ({n},) float")
    except (OSError, ValueError, EOFError, KeyError, TypeError) as e:
        warnings.warn(f"ignoring {bx.name}/{bj.name} in {ckpt.parent} ({e}); resuming from the "
                      "intact checkpoint, the best design is tracked from there on",
                      RuntimeWarning, stacklevel=2)
        return bar.best
    return (f, jnp.asarray(x), k)


def _update(opt, fun, state):
    return opt.update(fun, state)


_update_jit = eqx.filter_jit(_update)


def _step_for(opt):
    # `fun` is an `_EvaluatorFun` pytree (its key traced): one compile per optimiser and size
    return lambda f, s: _update_jit(opt, f, s)


def _history(sol):
    h = sol.state.history
    f, v, kkt = (np.asarray(a) for a in (h.f, h.violation, h.kkt))  # one transfer each
    k = int(sol.iterations)
    return [(i, float(f[i]), float(v[i]), float(kkt[i])) for i in range(k + 1)
            if np.isfinite(f[i])]


def write_outputs(problem, ev, x, st, st0, sol, f0, f, out, seconds) -> dict:
    """Write the design directory's files (see the module notes); returns the summary."""
    m = ev.built.mesh
    a = np.asarray(ev.tensor(x))
    fibre = np.asarray(ev.fibre(x))
    defect = np.asarray(rank_one_defect(to_device(a)))
    frames = np.asarray(ev.built.frames)
    theta = np.degrees(np.arctan2(np.einsum("ni,ni->n", fibre, frames[:, 1]),
                                  np.einsum("ni,ni->n", fibre, frames[:, 0])))
    theta = (theta + 90.0) % 180.0 - 90.0  # fibres have no sign: (−90°, 90°]
    pd = {"fibre": fibre, "a": a, "fibre_angle_deg": theta, "rank_one_defect": defect}
    io.write_mesh(out / "orientation.vtu", m, point_data=pd)  # atomic, as every output
    u = np.asarray(st.x) - np.asarray(m.points)
    io.write_mesh(out / "deformed.vtu", m, point_data={**pd, "displacement": u},
                  points=np.asarray(st.x))
    hist = _history(sol)
    buf = _stdio.StringIO(newline="")
    w = csv.writer(buf)
    w.writerow(["iteration", "objective", "violation", "kkt"])
    w.writerows(hist)
    io.write_text(out / "history.csv", buf.getvalue())
    measures = {}
    if problem.geometry["kind"] == "tube":
        tb = tube.Tube.from_mesh(m)
        X = jnp.asarray(m.points)
        measures["bend_angle_deg"] = float(tb.bend_angle(st.x, X))
        measures["initial_bend_angle_deg"] = float(tb.bend_angle(st0.x, X))
        measures["twist_angle_deg"] = float(tb.twist_angle(st.x, X))
        sec = ev.built.sections
        # the two halves apart (an S's opposite arcs, a 3-D C's two planes): base -> mid-length
        # section, mid-length section -> tip (S8's angle, from the mid section instead of the base)
        wall = tube.sections(m)
        mid = tube.section_ring(m.points, wall, float(wall.s[-1]) / 2)
        measures["bend_first_half_deg"] = float(tube.bend_angle(st.x, X, mid))
        measures["bend_second_half_deg"] = float(tube.bend_angle(st.x, X, tb.tip_ring,
                                                                 base_ring=mid))
        c = np.asarray(sec.centroids(st.x))
        measures["tip_centroid_mm"] = c[-1].tolist()
        t = c[-1] - c[-2]  # the centreline's last segment: the bend of the axis itself
        measures["centreline_tip_angle_deg"] = float(np.degrees(np.arccos(t[2] / np.linalg.norm(t))))
        obj = ev.built.objective
        obj = obj.objective if isinstance(obj, Scaled) else obj
        if isinstance(obj, WeightedSum):  # the curve score: its terms' own measures
            for k, t in zip(obj.names, obj.terms):
                if isinstance(t, CurveDistance):
                    d = np.asarray(t.distances(st.x))
                    measures["centreline_rms_error_mm"] = float(np.sqrt(np.mean(d ** 2)))
                    measures["centreline_max_error_mm"] = float(d.max())
                elif isinstance(t, TipPosition):
                    measures["tip_position_error_mm"] = float(
                        np.linalg.norm(np.asarray(t.weights @ st.x - t.target)))
                elif isinstance(t, TipTangent):
                    measures["tip_tangent_error_deg"] = float(t.angle(st.x))
                elif isinstance(t, SectionTangents):
                    a = np.asarray(t.angles(st.x))
                    measures["section_tangent_rms_deg"] = float(np.sqrt(np.mean(a ** 2)))
                elif isinstance(t, LengthChange):
                    measures["centreline_length_mm"] = float(t.length(st.x))
                    measures["target_length_mm"] = float(t.target)
        elif hasattr(obj, "target"):
            t = np.asarray(obj.target)
            if t.shape == c.shape:
                measures["centreline_rms_error_mm"] = float(np.sqrt(np.mean(np.sum((c - t) ** 2, 1))))
    else:
        z = u[:, 2]
        th = np.arctan2(np.asarray(m.points)[:, 1], np.asarray(m.points)[:, 0])
        measures["saddle_amplitude_mm"] = float(2 * np.mean(z * np.cos(2 * th)))
    _plots(out, hist, m, fibre, frames, problem.name)
    import matplotlib

    summary = {
        "case": problem.name, "description": problem.description,
        "objective_initial": f0, "objective": f, "reduction": f0 / f if f else float("inf"),
        "iterations": int(sol.iterations), "evaluations": ev.n_evals,
        "gradients": ev.n_gradients, "gradient": ev.gradient,
        "failed_evaluations": ev.n_failed,
        "host_solves": ev.n_host_solves,  # compiled solves that failed, retried on the host
        "newton_iterations": ev.newton_iterations,  # of this process's solves (warm started)
        "converged": bool(sol.converged),
        "max_violation": float(max(0.0, float(jnp.max(ev.constraints(x)[0], initial=0.0)))),
        "seconds": seconds, "seconds_per_iteration": seconds / max(int(sol.iterations), 1),
        "nodes": m.n_nodes, "elements": m.n_elements, "dofs": ev.model.n_dofs,
        "rank_one_defect_max": float(defect.max()), **measures,
        "versions": {"jaxmorph": __import__("jaxmorph").__version__, "jax": jax.__version__,
                     "numpy": np.__version__, "matplotlib": matplotlib.__version__,
                     "python": platform.python_version()},
        "machine": f"{platform.machine()}, {__import__('os').cpu_count()} cores",
        "problem": problem.to_dict(),
    }
    io.save_bundle(out / "design.npz", m, {"fibre": fibre, "a": a},
                   {"kind": "design", "case": problem.name, "objective": f,
                    **{k: v for k, v in measures.items() if isinstance(v, float)}})
    io.write_json(out / "summary.json", summary, default=float)
    return summary


def unrolled_fibres(mesh, fibre):
    """`(N, 2)` unit fibre directions in the unrolled `uv` coordinates: `c = J⁺ f` with `J` the
    node-averaged `∂X/∂(u, v)` (triangles across the seam of a closed surface are left out)."""
    X = np.asarray(mesh.points)
    uv = np.asarray(mesh.uv)
    tri = np.asarray(mesh.triangles)
    E = np.stack([X[tri[:, 1]] - X[tri[:, 0]], X[tri[:, 2]] - X[tri[:, 0]]], axis=2)  # (M,3,2)
    D = np.stack([uv[tri[:, 1]] - uv[tri[:, 0]], uv[tri[:, 2]] - uv[tri[:, 0]]], axis=2)  # (M,2,2)
    span = np.abs(D).max(axis=(1, 2))
    ok = (np.abs(np.linalg.det(D)) > 1e-12) & (span < 4 * np.median(span))
    J = np.zeros((len(tri), 3, 2))
    J[ok] = E[ok] @ np.linalg.inv(D[ok])
    Jn = np.zeros((mesh.n_nodes, 3, 2))
    for k in range(3):
        np.add.at(Jn, tri[ok, k], J[ok])
    # least-squares uv components of each tangent fibre: (JᵀJ) c = Jᵀ f, node by node
    JtJ = np.einsum("nki,nkj->nij", Jn, Jn) + 1e-12 * np.eye(2)
    c = np.linalg.solve(JtJ, np.einsum("nki,nk->ni", Jn, fibre)[..., None])[..., 0]
    return c / np.maximum(np.linalg.norm(c, axis=1, keepdims=True), 1e-12)


def _plots(out, hist, m, fibre, frames, name):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.5))
    it = [h[0] for h in hist]
    ax.semilogy(it, [max(h[1], 1e-300) for h in hist], "o-")
    ax.set_xlabel("MMA iteration")
    ax.set_ylabel("objective")
    ax.set_title(f"{name}: convergence")
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    io.save_figure(fig, out / "history.png", dpi=120)
    plt.close(fig)

    uv = np.asarray(m.uv)
    c = unrolled_fibres(m, fibre)
    fig, ax = plt.subplots(figsize=(8, 4))
    ang = np.degrees(np.arctan2(c[:, 1], c[:, 0]))
    ang = (ang + 90.0) % 180.0 - 90.0
    scale = 0.45 * np.sqrt((np.ptp(uv[:, 0]) * np.ptp(uv[:, 1])) / max(m.n_nodes, 1))
    seg = np.stack([uv - scale * c, uv + scale * c], axis=1)
    from matplotlib.collections import LineCollection

    lc = LineCollection(seg, array=np.abs(ang), cmap="viridis", linewidths=1.5)
    lc.set_clim(0, 90)
    ax.add_collection(lc)
    ax.autoscale()
    ax.set_aspect("equal")
    ax.set_xlabel("u (mm, along the surface)")
    ax.set_ylabel("v (mm)")
    ax.set_title(f"{name}: fibre field on the unrolled surface")
    fig.colorbar(lc, ax=ax, label="|angle from u| (deg)")
    fig.tight_layout()
    io.save_figure(fig, out / "fibres_unrolled.png", dpi=120)
    plt.close(fig)
