"""The printed stripe pattern as one homogeneous shell law: a fine laminate of two Neo-Hookean
phases whose stripes run along the orientation field (a print-aware design law).

The print is a two-material pattern of stiff and soft stripes along the fibre direction `t`
of the design (seed S4–S7); verify models it element by element (`two_phase`). Where the
stripes are fine compared with the structure, each point of the print is a laminate: the
phases, side by side across the stripes, share the deformation along the stripes and may
differ across them. In the shell's lamina strains, rotated to the stripe axes `(t, n, e3)`
(`ε' = T ε`, shell Voigt `(E_tt, E_nn, γ_tn, γ_t3, γ_n3)`), the phases share `E_tt` and
`γ_t3` and jump in `J = (E_nn, γ_tn, γ_n3)`:

    ε_s = ε' + (1 − φ) P Δ,   ε_f = ε' − φ P Δ     (the mean is ε'),

with `φ` the stiff area fraction and `Δ` the jump that equalises the phases' tractions across
the interface, `s_s[J] = s_f[J]` (each phase in plane stress by its own thickness solve). That
is the stationary point of `W̄ = φ W_s(ε_s) + (1 − φ) W_f(ε_f)`; its stress is
`s' = φ s_s + (1 − φ) s_f` and its tangent

    C' = A − φ (1 − φ) B H⁻¹ Bᵀ,   A = φ C_s + (1 − φ) C_f,   B = (C_s − C_f)[:, J],
    H = (1 − φ) C_s[J, J] + φ C_f[J, J].

At small strains this is the classical laminate (Voigt along the stripes, Reuss across); at
the print's large strains it carries the phases' Neo-Hookean response, which the design's
linear composite does not. `Δ` is found by damped Newton steps from the iso-strain state
(each step halved until the traction mismatch falls and both phases stay admissible: the full
steps overshoot once the soft phase stretches tens of percent more than the stiff one), the
converged value held (`stop_gradient`) and one more Newton step taken with derivatives (exact
first derivatives at the solution, as the phases' thickness solve). The jump is linear in the
Green–Lagrange strain, the small-strain laminate's kinematics carried to finite strain (the
rank-one compatible laminate would jump the deformation gradient; its mean strain differs at
second order in the jump): a design law, checked against the print it stands for.
"""

from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._checks import check_range
from ..materials import SOFT, STIFF, NeoHookean
from ._materials import AbstractShellMaterial, shell_strain_vector, shell_voigt_to_lamina

from ._neohookean import NeoHookeanShell

_JUMP = np.array([1, 2, 4])  # E_nn, γ_tn, γ_n3 of (E_tt, E_nn, γ_tn, γ_t3, γ_n3)
_HALVINGS = 20  # step halvings tried per damped Newton step of the jump
_FINAL_STEP = 1e-10  # the differentiated last step is taken when |dΔ| ≤ this (1 + |Δ|)


def stripe_rotation(frame, a):
    """`T` `(5, 5)`: shell Voigt lamina strains → strains on the stripe axes `(t, n)`, `t` the
    principal direction of the in-plane part of `a` in the lamina `frame` (rows e1, e2, e3)."""
    al = frame @ a @ frame.T
    c2, s2 = al[0, 0] - al[1, 1], 2.0 * al[0, 1]
    r = jnp.sqrt(c2 * c2 + s2 * s2 + 1e-30)
    # the eigenvector of the larger eigenvalue, in the branch that stays away from zero
    v = jnp.where(c2 >= 0.0, jnp.stack([c2 + r, s2]), jnp.stack([s2, r - c2]))
    c, s = v / jnp.linalg.norm(v)
    z = jnp.zeros_like(c)
    return jnp.stack([
        jnp.stack([c * c, s * s, c * s, z, z]),
        jnp.stack([s * s, c * c, -c * s, z, z]),
        jnp.stack([-2.0 * c * s, 2.0 * c * s, c * c - s * s, z, z]),
        jnp.stack([z, z, z, c, s]),
        jnp.stack([z, z, z, -s, c])])


class StripeLaminate(AbstractShellMaterial):
    """A fine laminate of two Neo-Hookean phases, stripes along the orientation `a`.

    **Fields:** `stiff`, `soft` (`NeoHookeanShell`); `fraction` the stiff area fraction
    `φ ∈ (0, 1)` (default ½, the pattern stage's target); static `newton_steps` for the jump
    (the most damped Newton steps; default 25, it stops once converged). On CPU the compiled shell kernel evaluates it (`native_law`, `native_data`).
    """

    stiff: NeoHookeanShell
    soft: NeoHookeanShell
    fraction: float | jax.Array = 0.5
    newton_steps: int = eqx.field(static=True, default=25)
    native_law: ClassVar[str] = "laminate"

    def __check_init__(self):
        check_range("fraction", self.fraction, 1e-6, 1.0 - 1e-6, "StripeLaminate: ")

    @classmethod
    def of(cls, stiff: NeoHookean = STIFF, soft: NeoHookean = SOFT, fraction=0.5, **kw):
        """The laminate of two `materials.NeoHookean` (default the seed S7 pair)."""
        return cls(NeoHookeanShell.of(stiff), NeoHookeanShell.of(soft), fraction, **kw)

    def _phases(self, e, delta):
        phi = jnp.asarray(self.fraction, e.dtype)
        jump = jnp.zeros_like(e).at[_JUMP].set(delta)
        return e + (1.0 - phi) * jump, e - phi * jump

    def _jump(self, e):
        """The traction-equalising jump `Δ` `(3,)` at rotated strain `e`: damped Newton steps
        from the iso-strain state on held inputs (`_solve_jump`), then one step with
        derivatives (exact first derivatives at the solution; skipped, the jump held, where
        the solve stopped short of it)."""
        d = jax.lax.stop_gradient(_solve_jump(*jax.lax.stop_gradient((self, e))))
        r, H = _mismatch(self, e, d)
        dd = jnp.linalg.solve(H, r)
        # where the damped solve stopped short (a far Newton iterate of the shell), the full
        # step could leave the phases' admissible range: then the held jump, finite
        converged = jnp.linalg.norm(jax.lax.stop_gradient(dd)) <= _FINAL_STEP * (1.0 + jnp.linalg.norm(d))
        return jnp.where(converged, d - dd, d)

    def laminate_stress_and_tangent(self, e):
        """`(s', C')` on the stripe axes at rotated strain `e` `(5,)` (module notes)."""
        phi = jnp.asarray(self.fraction, e.dtype)
        es, ef = self._phases(e, self._jump(e))
        ss, Cs = self.stiff.stress_and_tangent(es)
        sf, Cf = self.soft.stress_and_tangent(ef)
        s = phi * ss + (1.0 - phi) * sf
        B = (Cs - Cf)[:, _JUMP]
        H = (1.0 - phi) * Cs[_JUMP][:, _JUMP] + phi * Cf[_JUMP][:, _JUMP]
        C = phi * Cs + (1.0 - phi) * Cf - phi * (1.0 - phi) * B @ jnp.linalg.solve(H, B.T)
        return s, 0.5 * (C + C.T)

    def native_data(self, T):
        """`(..., 160)` for the compiled shell kernel: the stripe rotations `T` `(..., 6, 5, 5)`
        (`prepare` at the element's six points) and `(C10, D1, √k)` of the stiff and the soft
        phase, `φ`, the phases' and the jump's Newton steps (leaves broadcast to `T`'s
        leading axes)."""
        lead = T.shape[:-3]
        f64 = jnp.float64
        const = [self.stiff.native_constants(), self.soft.native_constants(),
                 jnp.asarray(self.fraction, f64)[..., None],
                 jnp.full((1,), float(self.stiff.newton_steps), f64),
                 jnp.full((1,), float(self.soft.newton_steps), f64),
                 jnp.full((1,), float(self.newton_steps), f64)]
        const = jnp.concatenate([jnp.broadcast_to(c, lead + c.shape[-1:]) for c in const], -1)
        return jnp.concatenate([T.reshape(lead + (150,)), const], -1)

    def prepare(self, frame, a):
        """The stripe rotation `T` `(5, 5)` at this point (once per orientation)."""
        return stripe_rotation(frame, a)

    def stress_and_tangent_prepared(self, eps, T):
        s, C = self.laminate_stress_and_tangent(T @ eps)
        return T.T @ s, T.T @ C @ T

    def stress_and_tangent(self, eps, frame, a):
        return self.stress_and_tangent_prepared(eps, self.prepare(frame, a))

    def energy_density(self, E, frame, a):
        phi = jnp.asarray(self.fraction, E.dtype)
        e = stripe_rotation(frame, a) @ shell_strain_vector(E)
        es, ef = self._phases(e, self._jump(e))
        lam = lambda v: shell_voigt_to_lamina(v)
        return (phi * self.stiff.energy_density(lam(es), None, None)
                + (1.0 - phi) * self.soft.energy_density(lam(ef), None, None))


def _mismatch(law: StripeLaminate, e, delta):
    """`(r, H)`: the phases' traction mismatch `s_s[J] − s_f[J]` `(3,)` at jump `delta` and
    its Jacobian `H` `(3, 3)` in `delta`."""
    phi = jnp.asarray(law.fraction, e.dtype)
    es, ef = law._phases(e, delta)
    ss, Cs = law.stiff.stress_and_tangent(es)
    sf, Cf = law.soft.stress_and_tangent(ef)
    H = (1.0 - phi) * Cs[_JUMP][:, _JUMP] + phi * Cf[_JUMP][:, _JUMP]
    return ss[_JUMP] - sf[_JUMP], H


def _solve_jump(law: StripeLaminate, e):
    """The jump by at most `law.newton_steps` damped Newton steps from 0: each step `−H⁻¹r`
    halved (up to `_HALVINGS` times) until `|r|` falls with finite phases; stops when the step
    is round-off (`|dΔ| ≤ 1e-15 (1 + |Δ|)`) or no halving lowers `|r|`. The compiled shell
    kernel (`_native_mitc3.cc`, `laminate_law`) takes the same steps."""
    norm = jnp.linalg.norm

    def outer(c):
        k, d, r, H, done = c
        dd = jnp.linalg.solve(H, r)
        small = norm(dd) <= 1e-15 * (1.0 + norm(d))

        def search(c):
            j, _, dn, rn, Hn = c
            cand = d - jnp.asarray(0.5, e.dtype) ** j.astype(e.dtype) * dd
            rc, Hc = _mismatch(law, e, cand)
            ok = jnp.all(jnp.isfinite(rc)) & jnp.all(jnp.isfinite(Hc)) & (norm(rc) < norm(r))
            return j + 1, ok, jnp.where(ok, cand, dn), jnp.where(ok, rc, rn), jnp.where(ok, Hc, Hn)

        _, ok, d, r, H = jax.lax.while_loop(lambda c: (c[0] < _HALVINGS) & ~c[1], search,
                                            (jnp.int32(0), small, d, r, H))
        return k + 1, d, r, H, small | ~ok

    d0 = jnp.zeros(3, e.dtype)
    r0, H0 = _mismatch(law, e, d0)
    _, d, _, _, _ = jax.lax.while_loop(lambda c: (c[0] < int(law.newton_steps)) & ~c[4], outer,
                                       (jnp.int32(0), d0, r0, H0, jnp.bool_(False)))
    return d
