"""MMA and GCMMA (Svanberg 2007, "MMA and GCMMA - two methods for nonlinear optimization").

The problem solved is Svanberg's extended form

    min f0(x) + a0 z + sum_i (c_i y_i + d_i y_i^2 / 2)
    s.t. f_i(x) - a_i z - y_i <= 0,   xmin <= x <= xmax,   y >= 0,   z >= 0,

where the artificial variables y (large c) make every subproblem feasible; the defaults a0 = 1,
a = 0, c = 1000, d = 1 recover the plain problem min f0 s.t. f_i <= 0 when it is feasible. With
a_i > 0 and f0 = 0 the form expresses min-max problems (z is the max).
"""

from __future__ import annotations

from typing import Callable, ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from .._checks import concrete
from ._base import AbstractOptimiser, Evaluation, OptState, evaluate, evaluate_values
from ._subproblem import Subproblem, SubproblemSolution, solve_dual, solve_interior_point


class MMAState(eqx.Module):
    """MMA's own state: previous iterates, asymptotes, the last subproblem's multipliers (used
    for the KKT residual), and (GCMMA) the inner-iteration count of the last outer step."""

    xold1: Float[Array, " n"]
    xold2: Float[Array, " n"]
    low: Float[Array, " n"]
    upp: Float[Array, " n"]
    y: Float[Array, " m"]
    z: Float[Array, ""]
    lam: Float[Array, " m"]
    xsi: Float[Array, " n"]
    eta: Float[Array, " n"]
    mu: Float[Array, " m"]
    zet: Float[Array, ""]
    s: Float[Array, " m"]
    subproblem_iterations: Int[Array, ""]
    inner_iterations: Int[Array, ""]


def kkt_residual(ev: Evaluation, x, lower, upper, a0, a, c, d, mult) -> Float[Array, ""]:
    """Euclidean norm of the KKT residual of the extended problem (Svanberg 2007, Section 6).

    **Arguments:** `ev`: values and gradients at `x`; bounds `lower, upper (n,)`; `a0, a, c, d`
    as in `MMA`; `mult`: any object with fields `y, z, lam, xsi, eta, mu, zet, s`
    (e.g. `MMAState` or `SubproblemSolution`).
    """
    parts = (
        ev.df + mult.lam @ ev.dg - mult.xsi + mult.eta,
        c + d * mult.y - mult.mu - mult.lam,
        jnp.reshape(a0 - mult.zet - jnp.dot(a, mult.lam), (1,)),
        ev.g - a * mult.z - mult.y + mult.s,
        mult.xsi * (x - lower),
        mult.eta * (upper - x),
        mult.mu * mult.y,
        jnp.reshape(mult.zet * mult.z, (1,)),
        mult.lam * mult.s,
    )
    return jnp.sqrt(sum(jnp.sum(p * p) for p in parts))


class MMA(AbstractOptimiser):
    """The method of moving asymptotes (Svanberg 1987; the 2007 note's version).

    **Hyper-parameters** (defaults are Svanberg's):
    - `move = 0.5`: move limit as a fraction of (xmax - xmin).
    - `albefa = 0.1`: the move limits stay this fraction of the way from the asymptotes.
    - `asyinit = 0.5`, `asyincr = 1.2`, `asydecr = 0.7`: asymptote initialisation and adaptation.
    - `asymin = 0.01`: the asymptotes stay at least this fraction of (xmax - xmin) from x
      (Svanberg's clamp). MMA steps nearly to the move limits, so a sequence whose minimum lies
      between two iterates can settle into a 2-cycle of step `(1 - albefa) · asymin` that
      never shrinks further (measured on the quick C design: 30 iterations alternating between
      J = 12.22 and 16.28); a smaller `asymin` lets the oscillating variables' asymptotes keep
      closing in, so the cycle contracts to its minimum.
    - `raa0 = 1e-5`: the regularising term in p, q (keeps the approximation strictly convex).
    - `epsimin = 1e-7`: final relaxation in the subproblem's interior-point solver.
    - `a0 = 1`, `a = 0`, `c = 1000`, `d = 1`: artificial-variable coefficients; `a, c, d`
      scalars (same for every constraint) or `(m,)`.
    - `subproblem`: `"interior_point"` (Svanberg's primal-dual method, any a, d) or `"dual"`
      (Lagrangian dual in m unknowns, faster for m << n; needs a = 0, d > 0).
    """

    move: float = 0.5
    albefa: float = 0.1
    asyinit: float = 0.5
    asyincr: float = 1.2
    asydecr: float = 0.7
    asymin: float = 0.01
    raa0: float = 1e-5
    epsimin: float = 1e-7
    a0: float = 1.0
    a: Float[Array, "..."] | float = 0.0
    c: Float[Array, "..."] | float = 1000.0
    d: Float[Array, "..."] | float = 1.0
    subproblem: str = eqx.field(static=True, default="interior_point")

    requires_finite_bounds: ClassVar[bool] = True

    def __check_init__(self):
        where = f"{type(self).__name__}: "
        if self.subproblem not in ("interior_point", "dual"):
            raise ValueError(f"{where}subproblem must be 'interior_point' or 'dual', "
                             f"got {self.subproblem!r}")
        for name, lo, hi in (("move", 0.0, 1.0), ("albefa", 0.0, 1.0), ("asyinit", 0.0, 10.0),
                             ("asydecr", 0.0, 1.0), ("asymin", 0.0, 1.0)):
            v = getattr(self, name)
            if not (lo < v <= hi):
                raise ValueError(f"{where}{name} must lie in ({lo}, {hi}], got {v}")
        if not self.asyincr >= 1.0:
            raise ValueError(f"{where}asyincr must be >= 1, got {self.asyincr}")
        if not (self.a0 > 0 and self.raa0 > 0 and self.epsimin > 0):
            raise ValueError(f"{where}a0, raa0 and epsimin must be > 0")
        for name in ("a", "c", "d"):
            v = concrete(getattr(self, name))
            if v is not None and (not (v >= 0).all() or not np.all(np.isfinite(v))):
                raise ValueError(f"{where}{name} must be finite and >= 0, got {v}")
        if self.subproblem == "dual":
            a, d = concrete(self.a), concrete(self.d)
            if a is not None and (a != 0).any():
                raise ValueError(f"{where}subproblem='dual' needs a = 0 (use 'interior_point')")
            if d is not None and not (d > 0).all():
                raise ValueError(f"{where}subproblem='dual' needs d > 0 (use 'interior_point')")

    # -- pieces shared with GCMMA -------------------------------------------------------------

    def _coefficients(self, m):
        f = lambda v: jnp.broadcast_to(jnp.asarray(v, jnp.float64), (m,))  # noqa: E731
        return jnp.asarray(self.a0, jnp.float64), f(self.a), f(self.c), f(self.d)

    def _asymptotes(self, state: OptState):
        """Asymptotes (2007 note, Eqs. 3.11-3.14) and move limits (Eqs. 3.15-3.16)."""
        x, xmin, xmax, ms = state.x, state.lower, state.upper, state.method
        xrange = xmax - xmin
        zzz = (x - ms.xold1) * (ms.xold1 - ms.xold2)
        gamma = jnp.where(zzz > 0, self.asyincr, jnp.where(zzz < 0, self.asydecr, 1.0))
        low = x - gamma * (ms.xold1 - ms.low)
        upp = x + gamma * (ms.upp - ms.xold1)
        low = jnp.clip(low, x - 10.0 * xrange, x - self.asymin * xrange)
        upp = jnp.clip(upp, x + self.asymin * xrange, x + 10.0 * xrange)
        # first two iterations: symmetric asymptotes at asyinit * range
        first = state.iteration < 2
        low = jnp.where(first, x - self.asyinit * xrange, low)
        upp = jnp.where(first, x + self.asyinit * xrange, upp)
        alpha = jnp.maximum(jnp.maximum(xmin, low + self.albefa * (x - low)),
                            x - self.move * xrange)
        beta = jnp.minimum(jnp.minimum(xmax, upp - self.albefa * (upp - x)),
                           x + self.move * xrange)
        return low, upp, alpha, beta

    def _subproblem(self, state: OptState, low, upp, alpha, beta, rho0, rho) -> Subproblem:
        """p, q, r of the approximations (2007 note, Eqs. 3.3-3.6 / 4.3-4.5): rho0 (scalar) and
        rho (m,) multiply 1/(xmax - xmin) in the convexifying term (raa0 for MMA)."""
        x, ev = state.x, state.ev
        xmami = jnp.maximum(state.upper - state.lower, 1e-5)
        ux = upp - x
        xl = x - low

        def pq(df, rh):
            dpos = jnp.maximum(df, 0.0)
            dneg = jnp.maximum(-df, 0.0)
            reg = rh / xmami
            return ux**2 * (1.001 * dpos + 0.001 * dneg + reg), xl**2 * (
                0.001 * dpos + 1.001 * dneg + reg
            )

        p0, q0 = pq(ev.df, rho0)
        P, Q = pq(ev.dg, rho[:, None])
        r0 = ev.f - jnp.sum(p0 / ux + q0 / xl)
        r = ev.g - (P @ (1.0 / ux) + Q @ (1.0 / xl))
        a0, a, c, d = self._coefficients(ev.g.shape[0])
        return Subproblem(p0, q0, P, Q, r0, r, low, upp, alpha, beta, a0, a, c, d)

    def _solve(self, sp: Subproblem) -> SubproblemSolution:
        if self.subproblem == "dual":
            return solve_dual(sp)
        return solve_interior_point(sp, epsimin=self.epsimin)

    def _method_state(self, state, sol, low, upp, inner):
        return MMAState(
            xold1=state.x, xold2=state.method.xold1, low=low, upp=upp,
            y=sol.y, z=sol.z, lam=sol.lam, xsi=sol.xsi, eta=sol.eta, mu=sol.mu, zet=sol.zet,
            s=sol.s, subproblem_iterations=sol.iterations,
            inner_iterations=jnp.asarray(inner, jnp.int32),
        )

    def _kkt(self, ev, x, lower, upper, ms):
        a0, a, c, d = self._coefficients(ev.g.shape[0])
        return kkt_residual(ev, x, lower, upper, a0, a, c, d, ms)

    # -- AbstractOptimiser --------------------------------------------------------------------

    def _init_method(self, ev, x, lower, upper):
        m, n = ev.dg.shape
        zn, zm = jnp.zeros((n,), jnp.float64), jnp.zeros((m,), jnp.float64)
        zero = jnp.zeros((), jnp.float64)
        return MMAState(
            xold1=x, xold2=x, low=lower, upp=upper,
            y=zm, z=zero, lam=zm, xsi=zn, eta=zn, mu=zm, zet=zero,
            s=zm, subproblem_iterations=jnp.asarray(0, jnp.int32),
            inner_iterations=jnp.asarray(0, jnp.int32),
        )

    def _initial_kkt(self, ev, x, lower, upper, method_state):
        # no multipliers yet: the residual is undefined at the start point
        return jnp.asarray(jnp.inf, jnp.float64)

    def _step(self, fun: Callable, state: OptState):
        low, upp, alpha, beta = self._asymptotes(state)
        m = state.ev.g.shape[0]
        sp = self._subproblem(state, low, upp, alpha, beta, jnp.asarray(self.raa0),
                              jnp.full((m,), self.raa0))
        sol = self._solve(sp)
        ev = evaluate(fun, sol.x)
        ms = self._method_state(state, sol, low, upp, 0)
        return sol.x, ev, ms, self._kkt(ev, sol.x, state.lower, state.upper, ms), 1


class GCMMA(MMA):
    """Globally convergent MMA (Svanberg 2002; 2007 note, Section 4): MMA with an inner loop that
    raises the convexifying parameters rho_i until every approximation is conservative at the
    candidate point (f~_i(x^) >= f_i(x^), i = 0..m), so iterates of a feasible start stay
    feasible and the objective decreases monotonically.

    Extra hyper-parameters: `max_inner = 15` inner iterations per outer one; `rho_min = 1e-6`
    floor of the initial rho; `conservative_tol` slack of the conservativity test (default
    0.5 * epsimin, as in Svanberg's examples). The slack is absolute: near an interior optimum,
    where f changes by ~|dx|^2, it limits the attainable accuracy to |dx| ~ sqrt(slack); pass
    `conservative_tol=0.0` for tight KKT tolerances.

    An objective with a `values(x) -> (f, g)` method (`optim.evaluate_values`) is evaluated
    without gradients at the trial points, and in full once, at the accepted one (the design
    runner: about six trials per accepted step, each gradient an adjoint solve).
    """

    max_inner: int = eqx.field(static=True, default=15)
    rho_min: float = 1e-6
    conservative_tol: float | None = None

    def _step(self, fun: Callable, state: OptState):
        low, upp, alpha, beta = self._asymptotes(state)
        x, ev0 = state.x, state.ev
        xrange = state.upper - state.lower
        n = x.shape[0]
        tol = 0.5 * self.epsimin if self.conservative_tol is None else self.conservative_tol
        # rho^(k,0) = 0.1/n sum_j |df_i/dx_j| (xmax_j - xmin_j), floored (2007 note, Eq. 4.7)
        rho0 = jnp.maximum(0.1 / n * jnp.sum(jnp.abs(ev0.df) * xrange), self.rho_min)
        rho = jnp.maximum(0.1 / n * (jnp.abs(ev0.dg) @ xrange), self.rho_min)

        lazy = hasattr(fun, "values")
        zeros = (jnp.zeros_like(ev0.df), jnp.zeros_like(ev0.dg))

        def attempt(rho0, rho):
            sp = self._subproblem(state, low, upp, alpha, beta, rho0, rho)
            sol = self._solve(sp)
            ev = (Evaluation(*evaluate_values(fun, sol.x), *zeros, aux=ev0.aux) if lazy
                  else evaluate(fun, sol.x))
            f0a, ga = sp.approximations(sol.x)
            conservative = (f0a + tol >= ev.f) & jnp.all(ga + tol >= ev.g)
            return sol, ev, f0a, ga, conservative

        def cond(c):
            return (~c[6]) & (c[7] < self.max_inner)

        def body(c):
            rho0, rho, sol, ev, f0a, ga, _, nu = c
            # raise rho where the approximation undershot (2007 note, Eqs. 4.9-4.11): d(x) is
            # the change of f~_i per unit rho_i, so rho_i + delta_i makes f~_i(x^) = f_i(x^)
            xh = sol.x
            dist = jnp.sum((upp - low) * (xh - x) ** 2
                           / ((upp - xh) * (xh - low) * jnp.maximum(xrange, 1e-5)))
            dist = jnp.maximum(dist, 1e-300)

            def raise_rho(r, fa, fv):
                delta = (fv - fa) / dist
                return jnp.where(fa + tol < fv, jnp.minimum(1.1 * (r + delta), 10.0 * r), r)

            rho0 = raise_rho(rho0, f0a, ev.f)
            rho = raise_rho(rho, ga, ev.g)
            return (rho0, rho, *attempt(rho0, rho), nu + 1)

        init = (rho0, rho, *attempt(rho0, rho), jnp.asarray(0, jnp.int32))
        _, _, sol, ev, _, _, _, nu = jax.lax.while_loop(cond, body, init)
        # an objective that cannot be evaluated there (+inf or NaN, e.g. a failed equilibrium)
        # even after max_inner raises of rho: stay at the current point
        bad = ~(jnp.isfinite(ev.f) & jnp.all(jnp.isfinite(ev.g)))
        sol = jax.tree.map(lambda a, b: jnp.where(bad, a, b),
                           eqx.tree_at(lambda s: s.x, sol, x), sol)
        if lazy:  # the gradients of the accepted point only
            ev = jax.lax.cond(bad, lambda _: ev0, lambda _: evaluate(fun, sol.x), None)
        else:
            ev = jax.tree.map(lambda a, b: jnp.where(bad, a, b), ev0, ev)
        ms = self._method_state(state, sol, low, upp, nu)
        return sol.x, ev, ms, self._kkt(ev, sol.x, state.lower, state.upper, ms), nu + 1
