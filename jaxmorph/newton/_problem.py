"""What a problem gives the Newton solver: a first iterate, a linearisation, an update."""

from __future__ import annotations

import abc

import equinox as eqx
import jax
import jax.numpy as jnp


class RESULTS(eqx.Enumeration):
    """Why a solve stopped (the `reason` of every result; `RESULTS[item]` is its message)."""

    successful = ""
    max_iterations = "Newton did not converge within max_iter iterations"
    diverged = "the residual or the Newton step became non-finite or grew past the divergence bound"
    max_cutbacks = "the increment was cut back max_cutbacks times without convergence"
    max_steps = "the path did not reach its end within max_steps increments"
    stopped = "stopped by the callback"


class Linearisation(eqx.Module):
    """One linearisation of the problem at an iterate (all scalars are 0-d arrays).

    **Fields:**
    - `step`: the Newton step `δ` (a pytree shaped like the iterate).
    - `residual`: `‖R‖` over the free unknowns (force units).
    - `energy`: the energy norm `|δ·R|` of the step (force × length).
    - `floor`: the round-off floor of `‖R‖`, e.g. `eps · ‖|K| h‖` (force units): the smallest
      residual float64 can resolve at this iterate, whatever the tolerance.
    - `scale`: a force magnitude the tolerances are relative to, beside the solver's own (the
      largest first residual of any increment); `0` if the problem has none.
    - `satisfied`: an extra condition the iterate must meet to count as converged (e.g. a
      volume constraint), `True` if none.
    - `factorisation`: the factorised tangent the step was solved with (any pytree), for
      `AbstractProblem.check` at the next iterate; `None` if the problem offers no check.
    - `step_scale`: the fraction of `step` to apply, in (0, 1] (a step-length limit, e.g. on
      the rotation increment of a shell); `1` for a full Newton step. The norms above are those
      of the full step.
    """

    step: object
    residual: jax.Array
    energy: jax.Array
    floor: jax.Array
    scale: jax.Array = eqx.field(default_factory=lambda: jnp.asarray(0.0))
    satisfied: jax.Array = eqx.field(default_factory=lambda: jnp.asarray(True))
    factorisation: object = None
    step_scale: jax.Array = eqx.field(default_factory=lambda: jnp.asarray(1.0))


class AbstractProblem(eqx.Module):
    """A nonlinear problem `R(base, t, u) = 0` along a path parameter `t`.

    `base` is the last converged state (any pytree), `u` the iterate: the increment from
    `base` (any pytree supporting `+` and scaling leaf by leaf), `t` a scalar (a load factor, a
    volume ratio). Subclasses implement:

    - `initial(base, t, guess) -> u`: the first iterate at `t`; `guess` is a predicted
      increment shaped like `u` (a secant from the last two converged states) or `None`
      (start from zero). Constraints that `t` prescribes (prescribed displacements) are imposed
      here.
    - `linearise(base, t, u) -> Linearisation`: residual, its norms and the Newton step.
    - `advance(base, u) -> base`: the converged state reached by the increment `u`.

    All three must be traceable (pure JAX): the jitted driver runs them inside
    `lax.while_loop`, the host driver calls them through `jax.jit`.

    Optionally, a problem whose linearisation returns its `factorisation` can also implement

    - `check(base, t, u, factorisation) -> Linearisation`: the residual at `u` and the step
      solved with an earlier iterate's `factorisation` (a modified-Newton step: its energy
      norm `|δ·R|` equals the Newton one to first order near the solution); no new tangent;
    - `empty_factorisation() -> pytree`: zeros shaped like `Linearisation.factorisation`.

    Then `Newton` tests a nearly converged iterate with `check` first and linearises only if
    that test fails: the last iteration of every increment costs a residual and a solve instead
    of an assembly and a factorisation.
    """

    def check(self, base, t, u, factorisation) -> Linearisation | None:
        """See the class notes; `None` (the default): the problem offers no cheap check."""
        return None

    def empty_factorisation(self):
        """See the class notes; `None` (the default): the problem offers no cheap check."""
        return None

    @abc.abstractmethod
    def initial(self, base, t, guess): ...

    @abc.abstractmethod
    def linearise(self, base, t, u) -> Linearisation: ...

    @abc.abstractmethod
    def advance(self, base, u): ...
