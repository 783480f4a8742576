"""One interface for every optimiser: an optax-like `init` / `update` pair over a pytree state.

The problem is, in Svanberg's standard form,

    min f(x)   s.t.   g_i(x) <= 0 (i = 1..m),   lower <= x <= upper,

given by a function `fun(x) -> Evaluation(f, g, df, dg)` (values and gradients). An optimiser is
an immutable `eqx.Module` of hyper-parameters; `state = opt.init(fun, x0, lower, upper)`
evaluates the start point, `state = opt.update(fun, state)` performs one outer iteration. The
same `update` serves the host loop (progress bar, checkpoints), the jitted `lax.while_loop`
driver and `vmap` over problems (`_driver.py`).
"""

from __future__ import annotations

import abc
import warnings
from typing import Any, Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from .._checks import concrete


class Evaluation(eqx.Module):
    """Objective and constraint values with gradients at one point.

    - `f`: scalar objective; `df`: `Float[Array, "n"]`.
    - `g`: `Float[Array, "m"]` constraint values (feasible when <= 0); `dg`: `Float[Array, "m n"]`.
    - `aux`: what a `Carried` objective hands to its next evaluation (any pytree of arrays, e.g.
      a converged equilibrium to warm start from); `None` for plain objectives.
    """

    f: Float[Array, ""]
    g: Float[Array, " m"]
    df: Float[Array, " n"]
    dg: Float[Array, "m n"]
    aux: Any = None


class Carried(eqx.Module):
    """An objective that carries state from one evaluation to the next: `fun(x, aux) ->
    Evaluation(f, g, df, dg, aux=new_aux)`, first called with `aux0`. Every optimiser passes the
    carry of its **current iterate** (`state.ev.aux`), so trial points that are rejected (GCMMA's
    inner loop, a line search) do not advance it, and the carry lives in `OptState`: it is
    checkpointed, restored and carried through `lax.while_loop` and `vmap` like the rest of the
    state (its structure must not change between calls). The use: warm starts of an iterative
    solve inside a compiled design loop (`jaxmorph.design.solve_compiled`).

    **Fields:** `fun`; `aux0` (a pytree of arrays, the first call's carry); `values_fun`
    (optional `values_fun(x, aux) -> (f, g)`: the bound objective's `values`, see
    `evaluate_values`).
    """

    fun: Callable
    aux0: Any
    values_fun: Callable | None = None

    def bind(self, aux):
        """The plain objective `x -> fun(x, aux)` (with `values` when given)."""
        cls = _Bound if self.values_fun is None else _BoundWithValues
        return cls(self, self.aux0 if aux is None else aux)


class _Bound(eqx.Module):
    carried: Carried
    aux: Any

    def __call__(self, x):
        out = self.carried.fun(x, self.aux)
        if not isinstance(out, Evaluation) or out.aux is None:
            raise ValueError("a Carried objective must return an Evaluation with its aux set "
                             "(the carry for the next evaluation)")
        return out


class _BoundWithValues(eqx.Module):
    # GCMMA tests `hasattr(fun, "values")`: only a carried objective with `values_fun` has it
    carried: Carried
    aux: Any

    def __call__(self, x):
        return _Bound(self.carried, self.aux)(x)

    def values(self, x):
        return self.carried.values_fun(x, self.aux)


def bind(fun: Callable, aux=None) -> Callable:
    """`fun` itself, or for a `Carried` objective the plain `x -> fun(x, aux)` (`aux0` when
    `aux` is None): what the optimisers call."""
    return fun.bind(aux) if isinstance(fun, Carried) else fun


def as_float64(tree, what="the optimiser input"):
    """Promote floating leaves that are not float64 to float64, warning once (the MMA subproblem
    stalls in float32; see the engineering notes)."""
    leaves = jax.tree.leaves(tree)
    low = [l.dtype for l in leaves if hasattr(l, "dtype") and jnp.issubdtype(l.dtype, jnp.floating)
           and l.dtype != jnp.float64]
    if low:
        warnings.warn(
            f"{what} has dtype {low[0]}; promoting to float64 (MMA's interior-point subproblem "
            "stalls in float32)",
            UserWarning,
            stacklevel=3,
        )
        tree = jax.tree.map(
            lambda l: l.astype(jnp.float64)
            if hasattr(l, "dtype") and jnp.issubdtype(l.dtype, jnp.floating)
            else l,
            tree,
        )
    return tree


def evaluate(fun: Callable, x) -> Evaluation:
    """Call `fun(x)`, accept an `Evaluation` or a tuple `(f, g, df, dg)`, check shapes, promote
    to float64."""
    out = fun(x)
    if not isinstance(out, Evaluation):
        if not (isinstance(out, tuple) and len(out) == 4):
            raise ValueError(
                "fun(x) must return an Evaluation(f, g, df, dg) or a tuple (f, g, df, dg); got "
                f"{type(out).__name__}"
            )
        f, g, df, dg = out
        out = Evaluation(jnp.asarray(f), jnp.asarray(g), jnp.asarray(df), jnp.asarray(dg))
    n = x.shape[0]
    m = out.g.shape[0] if out.g.ndim == 1 else -1
    if out.f.shape != () or out.g.ndim != 1 or out.df.shape != (n,) or out.dg.shape != (m, n):
        raise ValueError(
            f"fun(x) with x of shape ({n},) must return f (), g (m,), df ({n},), dg (m, {n}); got "
            f"f {out.f.shape}, g {out.g.shape}, df {out.df.shape}, dg {out.dg.shape}"
        )
    return as_float64(out, "fun(x)")


def evaluate_values(fun: Callable, x):
    """`(f, g)` at a trial point `x` that the optimiser may reject, from `fun.values(x)`. An
    objective may offer `values(x) -> (f, g)` beside `__call__` when its gradient is costly (an
    adjoint solve): GCMMA then evaluates its inner iterations' trial points with `values` and
    calls `fun` once, at the accepted point. Only for objects that have `values`."""
    f, g = fun.values(x)
    f, g = jnp.asarray(f), jnp.asarray(g)
    if f.shape != () or g.ndim != 1:
        raise ValueError(f"fun.values(x) must return f () and g (m,); got {f.shape}, {g.shape}")
    return as_float64((f, g), "fun.values(x)")


class History(eqx.Module):
    """Fixed-size per-iteration records; entry k is the state after k iterations (0 = start).
    Unused entries are NaN. Each field `Float[Array, "H"]`."""

    f: Float[Array, " H"]
    violation: Float[Array, " H"]
    kkt: Float[Array, " H"]
    step: Float[Array, " H"]

    @staticmethod
    def empty(size: int) -> "History":
        nan = jnp.full((size,), jnp.nan, jnp.float64)
        return History(nan, nan, nan, nan)

    def resized(self, size: int) -> "History":
        """The same records in buffers of `size` entries (≥ the current size; NaN-padded)."""
        if size < self.f.shape[0]:
            raise ValueError(f"History.resized: {size} < {self.f.shape[0]} entries held")
        pad = lambda b: jnp.concatenate([b, jnp.full((size - b.shape[0],), jnp.nan, b.dtype)])  # noqa: E731
        return History(pad(self.f), pad(self.violation), pad(self.kkt), pad(self.step))

    def record(self, k, f, violation, kkt, step) -> "History":
        if self.f.shape[0] == 0:
            return self
        # mode="drop": writes past the buffer end (more iterations than entries) are ignored
        put = lambda buf, v: buf.at[k].set(v, mode="drop")  # noqa: E731
        return History(put(self.f, f), put(self.violation, violation), put(self.kkt, kkt),
                       put(self.step, step))


class OptState(eqx.Module):
    """State shared by every optimiser (a pytree of arrays only, so it checkpoints as is).

    - `x (n,)`, `ev`: current iterate and its `Evaluation`; `lower, upper (n,)` bounds.
    - `iteration` (int32): outer iterations done; `n_evals` (int32): calls to `fun`.
    - `kkt`: KKT residual norm at `x` (method-specific multipliers); `violation`: max(0, max g);
      `step`: max |x_k - x_{k-1}|; `f_prev`: objective at the previous iterate.
    - `method`: the optimiser's own state (asymptotes, multipliers, optax state, ...).
    - `history`: `History`.
    """

    x: Float[Array, " n"]
    ev: Evaluation
    lower: Float[Array, " n"]
    upper: Float[Array, " n"]
    iteration: Int[Array, ""]
    n_evals: Int[Array, ""]
    kkt: Float[Array, ""]
    violation: Float[Array, ""]
    step: Float[Array, ""]
    f_prev: Float[Array, ""]
    method: Any
    history: History


def violation(g):
    return jnp.maximum(jnp.max(g, initial=0.0), 0.0)


def check_bounds(x0, lower, upper, require_finite: bool, where: str):
    """Broadcast bounds to x0's shape, check lower <= x0 <= upper (when concrete)."""
    x0 = jnp.asarray(x0)
    if x0.ndim != 1:
        raise ValueError(f"{where}x0 must be a 1-D array of design variables, got shape {x0.shape}")
    if not jnp.issubdtype(x0.dtype, jnp.floating):
        x0 = x0.astype(jnp.float64)
    lower = jnp.broadcast_to(jnp.asarray(-jnp.inf if lower is None else lower, x0.dtype), x0.shape)
    upper = jnp.broadcast_to(jnp.asarray(jnp.inf if upper is None else upper, x0.dtype), x0.shape)
    x0, lower, upper = as_float64((x0, lower, upper), f"{where}x0/bounds")
    # strong dtypes (astype drops weak typing, e.g. of jnp.full(n, 0.2)): the state's pytree
    # signature must not change between iterations, or every early step would recompile
    x0, lower, upper = (v.astype(jnp.float64) for v in (x0, lower, upper))
    lo, up, xv = concrete(lower), concrete(upper), concrete(x0)
    if lo is not None and up is not None:
        if require_finite and not (np.all(np.isfinite(lo)) and np.all(np.isfinite(up))):
            raise ValueError(f"{where}needs finite lower and upper bounds on every variable")
        if np.any(lo >= up):
            raise ValueError(f"{where}lower < upper is required; violated at indices "
                             f"{np.argwhere(lo >= up)[:5].ravel().tolist()}")
        if xv is not None and (np.any(xv < lo) or np.any(xv > up)):
            raise ValueError(f"{where}x0 must lie within [lower, upper]; outside at indices "
                             f"{np.argwhere((xv < lo) | (xv > up))[:5].ravel().tolist()}")
    return x0, lower, upper


class AbstractOptimiser(eqx.Module):
    """Base of all optimisers. Subclasses provide `_init_method(ev, x, lower, upper)` and
    `_step(fun, state) -> (x_new, ev_new, method_state, kkt, n_evals)`; `init` and `update` are
    shared so history, counters and stopping data are uniform across methods."""

    requires_finite_bounds: eqx.AbstractClassVar[bool]

    @abc.abstractmethod
    def _init_method(self, ev: Evaluation, x, lower, upper):
        ...

    @abc.abstractmethod
    def _step(self, fun: Callable, state: OptState):
        ...

    @abc.abstractmethod
    def _initial_kkt(self, ev: Evaluation, x, lower, upper, method_state):
        ...

    def init(self, fun: Callable, x0, lower=None, upper=None, *, history: int = 0) -> OptState:
        """Evaluate `fun` at `x0` and build the state.

        **Arguments:** `fun(x) -> Evaluation`; `x0 (n,)`; `lower, upper`: scalars or `(n,)`
        (None = unbounded, allowed only for methods without `requires_finite_bounds`);
        `history`: length of the history buffers (use max_iter + 1 to keep every iteration).

        **Returns:** `OptState`.
        """
        name = type(self).__name__
        x0, lower, upper = check_bounds(x0, lower, upper, self.requires_finite_bounds, f"{name}: ")
        ev = evaluate(bind(fun), x0)
        method = self._init_method(ev, x0, lower, upper)
        kkt = self._initial_kkt(ev, x0, lower, upper, method)
        viol = violation(ev.g)
        zero = jnp.asarray(0.0, jnp.float64)
        return OptState(
            x=x0, ev=ev, lower=lower, upper=upper,
            iteration=jnp.asarray(0, jnp.int32), n_evals=jnp.asarray(1, jnp.int32),
            kkt=kkt, violation=viol, step=zero, f_prev=jnp.asarray(jnp.nan, jnp.float64),
            method=method,
            history=History.empty(history).record(0, ev.f, viol, kkt, zero),
        )

    def update(self, fun: Callable, state: OptState) -> OptState:
        """One outer iteration; pure, jittable (`eqx.filter_jit(opt.update)`), vmappable."""
        x, ev, method, kkt, evals = self._step(bind(fun, state.ev.aux), state)
        k = state.iteration + 1
        viol = violation(ev.g)
        step = jnp.max(jnp.abs(x - state.x), initial=0.0)
        return OptState(
            x=x, ev=ev, lower=state.lower, upper=state.upper,
            iteration=k, n_evals=state.n_evals + evals,
            kkt=kkt, violation=viol, step=step, f_prev=state.ev.f,
            method=method,
            history=state.history.record(k, ev.f, viol, kkt, step),
        )
