"""optax optimisers behind the same `init` / `update` interface as MMA.

Bounds are enforced by projection (clipping after each step); constraints g(x) <= 0 by the
augmented Lagrangian for inequalities (Nocedal & Wright, Numerical Optimization, 2nd ed.,
Eq. 17.65):

    L_A(x; lam, rho) = f(x) + sum_i [ rho/2 max(0, g_i + lam_i/rho)^2 - lam_i^2 / (2 rho) ],

with gradient df + sum_i max(0, lam_i + rho g_i) dg_i, and the first-order multiplier update
lam_i <- max(0, lam_i + rho g_i) every `multiplier_every` steps.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Callable, ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, Int

if TYPE_CHECKING:
    import optax

from ._base import AbstractOptimiser, Evaluation, OptState, evaluate


def _optax_promotion():
    # optax mixes Python floats and int32 step counts (e.g. b1 ** count in adam's bias
    # correction), which the strict dtype-promotion mode (our tests' setting) rejects; its
    # internals are traced under the standard rules. Our own code stays strict.
    return jax.numpy_dtype_promotion("standard")


class OptaxState(eqx.Module):
    """The optax state, the augmented-Lagrangian multipliers `lam (m,)` and a step counter."""

    opt_state: Any
    lam: Float[Array, " m"]
    count: Int[Array, ""]


def _al_value(f, g, lam, rho):
    return f + jnp.sum(0.5 * rho * jnp.maximum(0.0, g + lam / rho) ** 2 - lam**2 / (2.0 * rho))


def projected_kkt(ev: Evaluation, x, lower, upper, lam) -> Float[Array, ""]:
    """KKT residual norm with multipliers lam (m,) >= 0 for g <= 0 and bounds by projection:
    ||x - clip(x - grad L)||, ||max(g, 0)||, ||lam * g|| combined in the Euclidean norm."""
    gl = ev.df + lam @ ev.dg
    r1 = x - jnp.clip(x - gl, lower, upper)
    r2 = jnp.maximum(ev.g, 0.0)
    r3 = lam * ev.g
    return jnp.sqrt(jnp.sum(r1 * r1) + jnp.sum(r2 * r2) + jnp.sum(r3 * r3))


class OptaxMethod(AbstractOptimiser):
    """Any `optax.GradientTransformation` as a bound- and inequality-constrained optimiser.

    **Fields:**
    - `transform`: the optax transformation (e.g. `optax.adam(1e-2)`, `optax.lbfgs()`); it gets
      `value`, `grad` and `value_fn` (of the augmented Lagrangian) as extra arguments, which
      line-search methods such as `optax.lbfgs` use.
    - `penalty = 10.0`: rho of the augmented Lagrangian.
    - `multiplier_every = 10`: optax steps between multiplier updates.
    """

    transform: optax.GradientTransformation = eqx.field(static=True)
    penalty: float = 10.0
    multiplier_every: int = eqx.field(static=True, default=10)

    requires_finite_bounds: ClassVar[bool] = False

    def __check_init__(self):
        if not self.penalty > 0:
            raise ValueError(f"OptaxMethod: penalty must be > 0, got {self.penalty}")
        if not self.multiplier_every >= 1:
            raise ValueError(f"OptaxMethod: multiplier_every must be >= 1, got "
                             f"{self.multiplier_every}")

    def _init_method(self, ev, x, lower, upper):
        m = ev.g.shape[0]
        with _optax_promotion():
            opt_state = self.transform.init(x)
        return OptaxState(opt_state, jnp.zeros((m,)), jnp.asarray(0, jnp.int32))

    def _initial_kkt(self, ev, x, lower, upper, ms):
        return projected_kkt(ev, x, lower, upper, jnp.maximum(0.0, ms.lam + self.penalty * ev.g))

    def _step(self, fun: Callable, state: OptState):
        ms, ev, x = state.method, state.ev, state.x
        rho = self.penalty
        lo, hi = state.lower, state.upper
        lam_eff = jnp.maximum(0.0, ms.lam + rho * ev.g)
        grad = ev.df + lam_eff @ ev.dg
        value = _al_value(ev.f, ev.g, ms.lam, rho)

        def value_fn(xx):
            e = evaluate(fun, jnp.clip(xx, lo, hi))
            return _al_value(e.f, e.g, ms.lam, rho)

        with _optax_promotion():
            updates, opt_state = self.transform.update(
                grad, ms.opt_state, x, value=value, grad=grad, value_fn=value_fn
            )
        import optax  # imported on use (an `OptaxMethod` holds a transformation: loaded)

        x_new = jnp.clip(optax.apply_updates(x, updates), lo, hi)
        ev_new = evaluate(fun, x_new)
        count = ms.count + 1
        lam = jnp.where(count % self.multiplier_every == 0,
                        jnp.maximum(0.0, ms.lam + rho * ev_new.g), ms.lam)
        kkt = projected_kkt(ev_new, x_new, lo, hi, jnp.maximum(0.0, lam + rho * ev_new.g))
        return x_new, ev_new, OptaxState(opt_state, lam, count), kkt, 1
