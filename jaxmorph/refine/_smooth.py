"""The differentiable link from a nodal pattern field to two-material element properties.

- `area_level`: the level `c` at which the P1 super-level set `{U > c}` covers a target area
  fraction (the same level as `turing.threshold`), with its exact implicit derivative w.r.t.
  `U`: `turing.threshold`'s bisection on stopped-gradient values, then one Newton step taken
  *with* derivatives,
  `c = c* − (f(c*) − target) / f'(c*)` (at `f(c*) = target` this carries
  `dc/dU = −(∂f/∂U)/(∂f/∂c)` — the bisection loop is never differentiated).
- `smooth_phase`: the per-element stiff fraction `φ_e ∈ [0, 1]` = the exact area share of
  `{U > c}` in each triangle (linear U). It is 0 or 1 away from the iso-line and fractional in
  the triangles the iso-line crosses, so it moves continuously as the iso-line moves: the
  smooth counterpart of the 0/1 `phase`, equal to it everywhere except one band of triangles.
- `mixed_law`: a `verify.NeoHookeanShell` with per-element `C10` and bulk modulus `K = 2/D1`
  mixed linearly in `φ` (rule of mixtures on both moduli; `φ = 0/1` gives the two materials
  exactly).
"""

import jax
import jax.numpy as jnp

from ..materials import SOFT, STIFF, NeoHookean
from ..turing import element_fraction_above
from ..turing import level_for_fraction
from ..shell import NeoHookeanShell


def area_level(Ue, areas, fraction=0.5):
    """Level `c` (scalar) with `area{U > c} = fraction · area`, differentiable w.r.t. `Ue`.

    **Arguments:** `Ue` `(M, 3)` corner values of U per triangle; `areas` `(M,)`; `fraction`
    in (0, 1). The level itself is `turing.threshold`'s bisection (on stopped gradients).
    """
    c = jax.lax.stop_gradient(level_for_fraction(jax.lax.stop_gradient(Ue), areas, fraction)[0])
    f = lambda level: jnp.sum(areas * element_fraction_above(Ue, level)) / jnp.sum(areas)  # noqa: E731
    return c - (f(c) - fraction) / jax.grad(f)(c)


def smooth_phase(U, triangles, areas, fraction=0.5):
    """`(φ (M,), level)`: per-element stiff share of `{U > level}` at the level that gives the
    target stiff area `fraction`; differentiable w.r.t. the nodal `U (N,)`."""
    Ue = U[triangles]
    c = area_level(Ue, areas, fraction)
    return element_fraction_above(Ue, c), c


def mixed_law(phi, stiff: NeoHookean = STIFF, soft: NeoHookean = SOFT) -> NeoHookeanShell:
    """Neo-Hookean shell law with `C10 = φ C10_stiff + (1 − φ) C10_soft` and
    `2/D1 = φ 2/D1_stiff + (1 − φ) 2/D1_soft` per element (`phi (M,)` in [0, 1])."""
    C10 = soft.C10 + phi * (stiff.C10 - soft.C10)
    K = 2.0 / soft.D1 + phi * (2.0 / stiff.D1 - 2.0 / soft.D1)
    return NeoHookeanShell(C10, 2.0 / K)
