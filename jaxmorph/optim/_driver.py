"""Drivers: a fully jitted `lax.while_loop` (`solve`, vmappable), a host loop with callbacks
and checkpoints (`run_host`), and the `minimize` entry point that picks a method by name.

All three step the optimiser with the same `opt.update(fun, state)`.
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

from ._base import AbstractOptimiser, Evaluation, OptState, check_bounds
from ._checkpoint import load_pytree, save_pytree, saved_leaf_shape
from ._mma import GCMMA, MMA
from ._optax import OptaxMethod


class Stopping(eqx.Module):
    """Stopping rules, checked after every iteration (any one stops).

    - `max_iter = 100`: iteration cap.
    - `kkt_tol = 1e-6`: KKT residual norm at or below this.
    - `ftol = 0.0`, `fatol = 0.0`: objective change |f_k - f_{k-1}| <= ftol * |f_{k-1}| + fatol
      (relative and absolute, in the objective's units) while the constraint violation is
      <= `feas_tol` (both 0 disables). The absolute part ends runs whose objective falls
      towards zero by factors, where no relative change ever gets small.
    - `feas_tol = 1e-6`.
    """

    max_iter: int = 100
    kkt_tol: float = 1e-6
    ftol: float = 0.0
    feas_tol: float = 1e-6
    fatol: float = 0.0

    def __check_init__(self):
        if not (isinstance(self.max_iter, int) and self.max_iter >= 0):
            raise ValueError(f"Stopping: max_iter must be an int >= 0, got {self.max_iter!r}")
        for name in ("kkt_tol", "ftol", "feas_tol", "fatol"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"Stopping: {name} must be >= 0, got {getattr(self, name)}")

    def converged(self, state: OptState) -> Bool[Array, ""]:
        by_kkt = state.kkt <= self.kkt_tol
        change = jnp.abs(state.ev.f - state.f_prev)
        small = change <= self.ftol * jnp.maximum(jnp.abs(state.f_prev), 1e-30) + self.fatol
        by_f = ((self.ftol > 0) | (self.fatol > 0)) & (state.iteration > 0) & small & (
            state.violation <= self.feas_tol
        )
        return by_kkt | by_f

    def done(self, state: OptState) -> Bool[Array, ""]:
        failed = ~jnp.isfinite(state.ev.f) | ~jnp.all(jnp.isfinite(state.x))
        return self.converged(state) | (state.iteration >= self.max_iter) | failed


@eqx.filter_jit  # the host loop's test: one program, not one per operation and iteration
def _done(stop: Stopping, state: OptState):
    return stop.done(state)


class Solution(eqx.Module):
    """Result of a driver: `x (n,)`, `f`, `g (m,)`, `kkt`, `iterations`, `n_evals`,
    `converged` (a stopping tolerance was met, as opposed to the iteration cap or a non-finite
    value), and the final `state` (with `state.history`)."""

    x: Float[Array, " n"]
    f: Float[Array, ""]
    g: Float[Array, " m"]
    kkt: Float[Array, ""]
    iterations: Int[Array, ""]
    n_evals: Int[Array, ""]
    converged: Bool[Array, ""]
    state: OptState


@eqx.filter_jit  # also called eagerly by the host loop: one program, not one per operation
def _solution(state: OptState, stop: Stopping) -> Solution:
    return Solution(state.x, state.ev.f, state.ev.g, state.kkt, state.iteration, state.n_evals,
                    stop.converged(state), state)


def run(opt: AbstractOptimiser, fun: Callable, state: OptState, stop: Stopping,
        steps=None) -> OptState:
    """Iterate `opt.update` in a `lax.while_loop` until `stop.done`, or at most `steps`
    iterations (an int, may be traced: one compiled chunk of a longer run, see `run_host`'s
    `chunk`); pure and jittable.

    Under `vmap` (independent problems) each problem stops on its own: the loop runs while any
    is unfinished and finished ones keep their state.
    """
    end = None if steps is None else state.iteration + jnp.asarray(steps, jnp.int32)

    def cond(s):
        return ~stop.done(s) if end is None else ~stop.done(s) & (s.iteration < end)

    return jax.lax.while_loop(cond, lambda s: opt.update(fun, s), state)


def solve(opt: AbstractOptimiser, fun: Callable, x0, lower=None, upper=None,
          stop: Stopping = Stopping()) -> Solution:
    """`init` + `run`: the whole optimisation as one pure function, to call under `jax.jit`
    (close over `fun`) and `jax.vmap` over problems.

    **Arguments:** `opt`; `fun(x) -> Evaluation`; `x0 (n,)`; bounds scalars or `(n,)`; `stop`.
    The history buffers hold `stop.max_iter + 1` entries.

    **Returns:** `Solution`.
    """
    state = opt.init(fun, x0, lower, upper, history=stop.max_iter + 1)
    return _solution(run(opt, fun, state, stop), stop)


def run_host(opt: AbstractOptimiser, fun: Callable, x0, lower=None, upper=None,
             stop: Stopping = Stopping(), *, callback: Callable | None = None,
             checkpoint=None, checkpoint_every: int = 0, resume: bool = False,
             step=None, metadata: dict | None = None, chunk: int = 1) -> Solution:
    """Python loop over a jitted `opt.update`: for expensive objectives, progress output and
    checkpoints.

    **Arguments:**
    - `callback(state)`: called after every iteration (e.g. a progress bar); return True to stop.
    - `checkpoint`: path of the checkpoint file; `checkpoint_every = k > 0` saves the state
      every k iterations and at the end.
    - `resume`: if True and `checkpoint` exists, continue from it (its structure must match
      this problem's state, else `CheckpointError`; a larger `stop.max_iter` than the saved
      run's is allowed: its history buffers grow).
    - `metadata`: JSON-able dict stored in every checkpoint beside the iteration and method
      (e.g. the problem's signature, which `jaxmorph.design.run_design` checks on resume).
    - `step(fun, state)`: the jitted update (default: a module-level `eqx.filter_jit` of
      `opt.update`, compiled once per optimiser/`fun` pair).
    - `chunk = k > 1`: each host step is one compiled `lax.while_loop` of up to `k` iterations
      (`run(..., steps=k)`): the loop stays on the device between host visits, and `callback`
      and checkpoints see the state after each chunk (a checkpoint when the iteration count
      passed a multiple of `checkpoint_every`). The iterates are those of `chunk = 1`.

    Resuming reproduces the uninterrupted run bit for bit (the same compiled step is applied to
    the same restored bits).
    """
    if checkpoint_every < 0:
        raise ValueError(f"checkpoint_every must be >= 0, got {checkpoint_every}")
    if (checkpoint_every > 0 or resume) and checkpoint is None:
        raise ValueError("checkpoint_every > 0 or resume=True needs a checkpoint path")
    if not (isinstance(chunk, int) and chunk >= 1):
        raise ValueError(f"chunk must be an int >= 1, got {chunk!r}")
    if step is None and chunk > 1:
        step = lambda f, s: _run_jit(opt, f, s, stop, jnp.asarray(chunk, jnp.int32))  # noqa: E731
    elif step is None:
        step = lambda f, s: _update_jit(opt, f, s)  # noqa: E731
    hist = stop.max_iter + 1
    state = None
    if resume and checkpoint is not None and Path(checkpoint).is_file():
        # a run may continue with another iteration budget: load the saved history's length,
        # then grow it (never shrink: the records already made are kept)
        saved = saved_leaf_shape(checkpoint, ".history.f")
        size = saved[0] if saved is not None and len(saved) == 1 else hist
        like = eqx.filter_eval_shape(lambda x: opt.init(fun, x, lower, upper, history=size), x0)
        state, _ = load_pytree(checkpoint, like)
        if size < hist:
            state = eqx.tree_at(lambda s: s.history, state, state.history.resized(hist))
    if state is None:
        state = _init_jit(opt, fun, x0, lower, upper, hist)

    def save(s):
        save_pytree(checkpoint, s, {**(metadata or {}), "iteration": int(s.iteration),
                                    "method": type(opt).__name__})

    while not bool(_done(stop, state)):
        k0 = int(state.iteration)
        state = step(fun, state)
        k = int(state.iteration)
        if checkpoint_every and k // checkpoint_every > k0 // checkpoint_every:
            save(state)
        if callback is not None and callback(state):
            break
    if checkpoint_every:
        save(state)
    return _solution(state, stop)


def _update(opt, fun, state):
    return opt.update(fun, state)


def _init(opt, fun, x0, lower, upper, history):
    return opt.init(fun, x0, lower, upper, history=history)


# Module-level jitted entry points: the optimiser's float hyper-parameters, `fun` (by identity)
# and the Stopping rules are static, so repeated calls with the same objects reuse one compile.
_update_jit = eqx.filter_jit(_update)
_init_jit = eqx.filter_jit(_init)
_run_jit = eqx.filter_jit(run)
_solve_jit = eqx.filter_jit(lambda opt, fun, x0, lo, up, stop: solve(opt, fun, x0, lo, up, stop))


_OPTAX_NAMES = ("adam", "adamw", "sgd", "rmsprop", "adagrad", "lbfgs", "nadam", "adabelief")


def make_optimiser(method, options: dict | None = None) -> AbstractOptimiser:
    """An optimiser from a name: "mma", "gcmma" (options = MMA/GCMMA fields), an optax name
    ("adam", "sgd", "lbfgs", ...; options: learning_rate and the optax arguments, plus
    `penalty`, `multiplier_every`), an `optax.GradientTransformation`, or an
    `AbstractOptimiser` instance (returned as is)."""
    import optax  # imported on use: 60 ms of `import jaxmorph.design` otherwise

    options = dict(options or {})
    if isinstance(method, AbstractOptimiser):
        if options:
            raise ValueError("options are not used when method is an optimiser instance")
        return method
    al = {k: options.pop(k) for k in ("penalty", "multiplier_every") if k in options}
    if isinstance(method, optax.GradientTransformation):
        if options:
            raise ValueError(f"unused options {sorted(options)} for an optax transformation")
        return OptaxMethod(method, **al)
    if not isinstance(method, str):
        raise ValueError(f"method must be a name, an optax transformation or an optimiser, got "
                         f"{type(method).__name__}")
    name = method.lower()
    if name in ("mma", "gcmma"):
        if al:
            raise ValueError(f"options {sorted(al)} apply to optax methods only")
        cls = MMA if name == "mma" else GCMMA
        try:
            return cls(**options)
        except TypeError as e:
            raise ValueError(f"bad option for {name}: {e}") from None
    if name in _OPTAX_NAMES:
        if name != "lbfgs":
            options.setdefault("learning_rate", 1e-2)
        return OptaxMethod(getattr(optax, name)(**options), **al)
    raise ValueError(f"unknown method {method!r}; allowed: 'mma', 'gcmma', "
                     f"{', '.join(repr(n) for n in _OPTAX_NAMES)}, an optax transformation or an "
                     "AbstractOptimiser")


@functools.lru_cache(maxsize=128)
def make_fun(objective: Callable, constraints: Callable | None = None, jac: bool = False):
    """Build `fun(x) -> Evaluation` from an objective and optional constraints g(x) <= 0.

    With `jac=False`, `objective(x) -> scalar` and `constraints(x) -> (m,)` are differentiated
    by JAX (`value_and_grad`, `jacrev`); with `jac=True` they return `(f, df)` and `(g, dg)`.
    Without constraints, m = 0. Cached on the identity of its arguments, so repeated
    `minimize` calls with the same callables reuse their compiled loops.
    """

    def fun(x):
        if jac:
            f, df = objective(x)
        else:
            f, df = jax.value_and_grad(objective)(x)
        if constraints is None:
            g, dg = jnp.zeros((0,), x.dtype), jnp.zeros((0, x.shape[0]), x.dtype)
        elif jac:
            g, dg = constraints(x)
        else:
            g = jnp.atleast_1d(constraints(x))
            dg = jax.jacrev(lambda v: jnp.atleast_1d(constraints(v)))(x)
        return Evaluation(jnp.asarray(f), jnp.asarray(g), jnp.asarray(df), jnp.asarray(dg))

    return fun


def minimize(objective: Callable, x0, lower=None, upper=None, *, constraints=None,
             method="mma", jac: bool = False, max_iter: int = 100, kkt_tol: float = 1e-6,
             ftol: float = 0.0, fatol: float = 0.0, loop: str = "jit", callback=None,
             checkpoint=None, checkpoint_every: int = 0, resume: bool = False,
             options: dict | None = None) -> Solution:
    """Minimise `objective` subject to `constraints(x) <= 0` and `lower <= x <= upper`.

    **Arguments:**
    - `objective(x) -> scalar` (or `(f, df)` with `jac=True`); `constraints(x) -> (m,)` (or
      `(g, dg)`), feasible when <= 0.
    - `x0 (n,)`; `lower, upper`: scalars or `(n,)` (MMA and GCMMA need finite bounds).
    - `method`: "mma", "gcmma", "adam", "lbfgs", ... (see `make_optimiser`), an optax
      transformation or an optimiser instance; `options`: its hyper-parameters.
    - `max_iter`, `kkt_tol`, `ftol`, `fatol`: `Stopping` rules.
    - `loop`: "jit" (one `lax.while_loop` under `jit`) or "host" (Python loop over a jitted
      step; needed for `callback` and checkpoints).
    - `callback(state)`, `checkpoint`, `checkpoint_every`, `resume`: see `run_host`.

    **Returns:** `Solution`.
    """
    opt = make_optimiser(method, options)
    # validate bounds eagerly: inside jit the values are tracers and cannot be checked
    x0, lower, upper = check_bounds(x0, lower, upper, opt.requires_finite_bounds, "minimize: ")
    stop = Stopping(max_iter=max_iter, kkt_tol=kkt_tol, ftol=ftol, fatol=fatol)
    fun = make_fun(objective, constraints, jac)
    host_only = callback is not None or checkpoint is not None or resume or checkpoint_every
    if loop not in ("jit", "host"):
        raise ValueError(f"loop must be 'jit' or 'host', got {loop!r}")
    if loop == "jit" and host_only:
        raise ValueError("callback and checkpoints need loop='host'")
    if loop == "host":
        return run_host(opt, fun, x0, lower, upper, stop, callback=callback,
                        checkpoint=checkpoint, checkpoint_every=checkpoint_every, resume=resume)
    return _solve_jit(opt, fun, x0, lower, upper, stop)
