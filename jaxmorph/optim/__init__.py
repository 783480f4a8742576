"""Optimisers for the design stage: MMA and GCMMA in pure JAX, optax methods, one interface.

Problem form: min f(x) s.t. g(x) <= 0 (m constraints), lower <= x <= upper, given by
`fun(x) -> Evaluation(f, g, df, dg)` (or built by `make_fun(objective, constraints)`).

Interface (optax-like, state a pytree of arrays):

    opt = MMA()        # or GCMMA(), OptaxMethod(optax.adam(1e-2)), make_optimiser("lbfgs")
    state = opt.init(fun, x0, lower, upper, history=101)
    state = opt.update(fun, state)  # one outer iteration; jittable, vmappable

Drivers sharing that update:
- `solve(opt, fun, x0, lower, upper, Stopping(...))`: one `lax.while_loop`, for `jit` and
  `vmap` over problems (each stops on its own).
- `run_host(...)`: Python loop over a jitted step (or, `chunk=k`, over compiled
  `lax.while_loop` chunks of k iterations), with `callback` (progress) and checkpoints every k
  iterations, `resume=True` continuing bit for bit.

An objective that carries state between evaluations (warm starts of an inner solve) is a
`Carried(fun, aux0)`: `fun(x, aux) -> Evaluation(..., aux=new)`, the carry in `state.ev.aux`.
- `minimize(objective, x0, lower, upper, constraints=..., method="mma"|"gcmma"|"adam"|...)`.

Checkpoints of any pytree: `save_pytree`, `load_pytree` (signature + checksum verified,
`CheckpointError` on mismatch or corruption).

Subproblem solvers (Svanberg 2007): `solve_interior_point` (primal-dual), `solve_dual` (m << n,
a = 0). Everything runs in float64; float32 input is promoted with a warning.
"""

from ._base import AbstractOptimiser, Carried, Evaluation, History, OptState
from ._checkpoint import CheckpointError, load_metadata, load_pytree, save_pytree, tree_signature
from ._driver import Solution, Stopping, make_fun, make_optimiser, minimize, run, run_host, solve
from ._mma import GCMMA, MMA, MMAState, kkt_residual
from ._optax import OptaxMethod, OptaxState, projected_kkt
from ._subproblem import Subproblem, SubproblemSolution, solve_dual, solve_interior_point

__all__ = [
    "AbstractOptimiser", "Carried", "Evaluation", "History", "OptState",
    "MMA", "GCMMA", "MMAState", "kkt_residual",
    "OptaxMethod", "OptaxState", "projected_kkt",
    "Stopping", "Solution", "solve", "run", "run_host", "minimize", "make_fun", "make_optimiser",
    "save_pytree", "load_pytree", "load_metadata", "tree_signature", "CheckpointError",
    "Subproblem", "SubproblemSolution", "solve_interior_point", "solve_dual",
]
