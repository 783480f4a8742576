"""The print-aware design law `verify.StripeLaminate` (two Neo-Hookean phases as a fine stripe
laminate along the orientation): the small-strain laminate of an independent linear
computation, the Neo-Hookean law when the phases are equal, stress = ∂W/∂ε, tangent =
∂s/∂ε, equal tractions across the stripes, in-plane objectivity, and its use by designs."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmorph import design, materials, verify
from jaxmorph.shell import shell_voigt_to_lamina

STIFF, SOFT = verify.modulus_ratio_materials(20.0)
LAW = verify.StripeLaminate.of(STIFF, SOFT, 0.4)
EPS = jnp.array([0.25, -0.08, 0.15, 0.04, -0.03])  # a finite lamina strain (shell Voigt)


def _fibre(angle):
    n = jnp.array([jnp.cos(angle), jnp.sin(angle), 0.2])
    return jnp.outer(n, n) / jnp.dot(n, n)


def _rotation(angle):
    c, s = jnp.cos(angle), jnp.sin(angle)
    return jnp.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])


def _E_nu(m):
    mu, K = 2.0 * float(m.C10), 2.0 / float(m.D1)
    return 9 * K * mu / (3 * K + mu), (3 * K - 2 * mu) / (2 * (3 * K + mu))


def test_small_strains_give_the_linear_laminate():
    """At ε = 0 the in-plane tangent on the stripe axes is that of a linear laminate of the two
    plane-stress phases (strain along the stripes shared, tractions across equal), solved here
    independently; along the stripes it is the Voigt mean."""
    phi = 0.4
    Q = []
    for m in (STIFF, SOFT):
        E, nu = _E_nu(m)
        Q.append(E / (1 - nu**2) * np.array([[1, nu, 0], [nu, 1, 0], [0, 0, (1 - nu) / 2]]))
    Qs, Qf = Q
    Qbar = np.zeros((3, 3))
    for k in range(3):  # mean strain e_k; unknowns the stiff phase's (ε_nn, γ_tn)
        e = np.eye(3)[k]
        # ε_f = (e − φ ε_s)/(1 − φ) on the jumping components, shared ε_tt
        def phases(u):
            es = np.array([e[0], u[0], u[1]])
            ef = np.array([e[0], (e[1] - phi * u[0]) / (1 - phi), (e[2] - phi * u[1]) / (1 - phi)])
            return es, ef
        A = np.zeros((2, 2))
        b0 = (Qs @ phases(np.zeros(2))[0] - Qf @ phases(np.zeros(2))[1])[1:]
        for j in range(2):
            u = np.eye(2)[j]
            A[:, j] = (Qs @ phases(u)[0] - Qf @ phases(u)[1])[1:] - b0
        es, ef = phases(np.linalg.solve(A, -b0))
        Qbar[:, k] = phi * Qs @ es + (1 - phi) * Qf @ ef
    _, C = LAW.laminate_stress_and_tangent(jnp.zeros(5))
    assert np.max(np.abs(np.asarray(C[:3, :3]) - Qbar)) < 1e-9 * np.max(np.abs(Qbar))
    E_L = 1.0 / np.linalg.inv(np.asarray(C[:3, :3]))[0, 0]
    assert E_L == pytest.approx(phi * _E_nu(STIFF)[0] + (1 - phi) * _E_nu(SOFT)[0], rel=1e-9)


def test_equal_phases_are_the_neo_hookean_law():
    same = verify.StripeLaminate.of(STIFF, STIFF, 0.4)
    nh = verify.NeoHookeanShell.of(STIFF)
    s, C = same.stress_and_tangent(EPS, jnp.eye(3), _fibre(0.7))
    s0, C0 = nh.stress_and_tangent(EPS)
    assert float(jnp.max(jnp.abs(s - s0))) < 1e-12 * float(jnp.max(jnp.abs(s0)))
    assert float(jnp.max(jnp.abs(C - C0))) < 1e-11 * float(jnp.max(jnp.abs(C0)))


@jax.jit
def _derivatives(frame, a):
    """The law's stress and tangent, `jax.grad` of its energy, `jax.jacfwd` of its stress, and
    the tractions' jump across the stripes at the solution (one program for every angle: the
    law eager compiles ≈ 280 one-op programs per call)."""
    W = lambda e: LAW.energy_density(shell_voigt_to_lamina(e), frame, a)  # noqa: E731
    s, C = LAW.stress_and_tangent(EPS, frame, a)
    Cj = jax.jacfwd(lambda e: LAW.stress_and_tangent(e, frame, a)[0])(EPS)
    e = verify.stripe_rotation(frame, a) @ EPS
    es, ef = LAW._phases(e, LAW._jump(e))
    jump = LAW.stiff.stress_and_tangent(es)[0] - LAW.soft.stress_and_tangent(ef)[0]
    return s, C, jax.grad(W)(EPS), Cj, jump


@pytest.mark.parametrize("angle", [0.0, 0.7, np.pi / 2, 2.5])
def test_stress_and_tangent_are_the_energy_derivatives(angle):
    s, C, dW, Cj, jump = _derivatives(_rotation(0.3), _fibre(angle))
    assert float(jnp.max(jnp.abs(s - dW))) < 1e-10 * float(jnp.max(jnp.abs(s)))
    assert float(jnp.max(jnp.abs(C - Cj))) < 1e-9 * float(jnp.max(jnp.abs(C)))
    # the tractions across the stripes are equal in the two phases at the solution
    assert float(jnp.max(jnp.abs(jump[jnp.array([1, 2, 4])]))) < 1e-12
    assert float(jnp.max(jnp.abs(jump[jnp.array([0, 3])]))) > 1e-3  # shared strain, not stress


def test_objective_in_plane_and_differentiable_in_the_orientation():
    """Turning the lamina frame and the stripes together leaves the energy unchanged; the
    stress's derivative w.r.t. the stripe angle matches a central difference."""
    # one program (the law's jump solve is costly to compile)
    @jax.jit
    def energies_and_slope(beta, t, h):
        E = shell_voigt_to_lamina(EPS)
        W0 = LAW.energy_density(E, jnp.eye(3), _fibre(t))
        # the same strain seen from a frame turned by β, the stripes turned with it
        R = _rotation(beta)
        W1 = LAW.energy_density(E, R, R.T @ _fibre(t) @ R)
        f = lambda t: jnp.sum(LAW.stress_and_tangent(EPS, jnp.eye(3), _fibre(t))[0])  # noqa: E731
        return W0, W1, jax.grad(f)(t), (f(t + h) - f(t - h)) / (2 * h)

    W0, W1, slope, central = energies_and_slope(0.9, 0.4, 1e-6)
    assert float(W1) == pytest.approx(float(W0), rel=1e-12)
    assert float(slope) == pytest.approx(float(central), rel=1e-6)


def test_designs_choose_the_print_laminate_and_bad_combinations_are_refused():
    law = design.shell_law({"law": "print-laminate", "ratio": None, "fraction": 0.5})
    assert isinstance(law, verify.StripeLaminate)
    assert float(law.soft.C10) == pytest.approx(float(materials.SOFT.C10))
    law20 = design.shell_law({"law": "print-laminate", "ratio": 20.0, "fraction": 0.3})
    assert float(law20.stiff.C10 / law20.soft.C10) == pytest.approx(20.0)
    assert float(law20.fraction) == 0.3
    svk = design.shell_law({"Ef": 30.0, "Em": 0.7, "Vf": 0.5, "nu": 0.49})  # old tables: composite
    assert float(svk.constants.E1) == pytest.approx(15.35)
    with pytest.raises(ValueError, match="design.gradient: 'adjoint'.*needs material.law"):
        design.builtin_problem("c-shape", overrides={"material": {"law": "print-laminate"},
                                                      "design": {"gradient": "adjoint"}})
    with pytest.raises(ValueError, match="material.law"):
        design.builtin_problem("c-shape", overrides={"material": {"law": "foam"}})
    with pytest.raises(ValueError, match="StripeLaminate: fraction"):
        verify.StripeLaminate.of(STIFF, SOFT, 1.0)


def _print_law_programs():
    """The default print laminate's stress and tangent with its jump solve's mismatch, the
    mismatch at a given jump, and one full Newton step of the jump solve: jitted once for the
    three strains below."""
    from jaxmorph.shell._laminate import _mismatch

    law = verify.StripeLaminate.of()

    def solved(e):
        s, C = law.laminate_stress_and_tangent(e)
        return s, C, _mismatch(law, e, law._jump(e))[0]

    def full_step(e, d):
        r_d, H_d = _mismatch(law, e, d)
        return d - jnp.linalg.solve(H_d, r_d)

    return jax.jit(solved), jax.jit(lambda e, d: _mismatch(law, e, d)), jax.jit(full_step)


_PRINT_LAW_SOLVED, _PRINT_LAW_MISMATCH, _PRINT_LAW_FULL_STEP = _print_law_programs()


@pytest.mark.parametrize("eps", [[0.2, 0.5, 0.05, 0.01, 0.0], [0.0, 1.0, 0.05, 0.01, 0.0],
                                 [0.0, -0.2, 0.05, 0.01, 0.0]])
def test_large_strains_equal_the_tractions_where_full_newton_steps_diverge(eps):
    """At the print's strains (the soft stripes stretched far beyond the stiff ones; seed S7
    pair, half stiff) the damped jump solve equalises the phases' tractions across the stripes
    to round-off, with finite stresses; plain full Newton steps from the iso-strain state
    (the undamped solve) diverge or stall there at the first two strains."""
    e = jnp.asarray(eps)
    s, C, r = _PRINT_LAW_SOLVED(e)
    assert np.isfinite(np.asarray(s)).all() and np.isfinite(np.asarray(C)).all()
    assert float(jnp.linalg.norm(r)) <= 1e-12 * float(jnp.abs(s).max())
    if eps[1] > 0:
        d = jnp.zeros(3)
        for _ in range(10):  # full Newton steps
            d = _PRINT_LAW_FULL_STEP(e, d)
        r_full, _ = _PRINT_LAW_MISMATCH(e, d)
        assert not float(jnp.linalg.norm(r_full)) <= 1e-6 * float(jnp.abs(s).max())
