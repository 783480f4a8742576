"""MITC3+ element option (jaxmorph/shell/_mitc3plus.py), validation on meshes: the membrane
patch test and the linear and nonlinear references of ../shared/reference/validation.md next to
MITC3 (tables in benchmarks/README.md, section "MITC3 vs MITC3+"; bounds are the measured errors
rounded up). The element-level checks are in test_mitc3plus.py (split in two files so that the
two test workers share the load)."""

import importlib.util
import pathlib

import jax.numpy as jnp
import numpy as np
import pytest

from jaxmorph import materials, shell

_spec = importlib.util.spec_from_file_location(
    "bench_shell_convergence",
    pathlib.Path(__file__).resolve().parents[1] / "benchmarks" / "bench_shell_convergence.py")
bench = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench)


def test_membrane_patch_test(membrane_patch):
    """A distorted flat patch under a homogeneous membrane deformation (displacement control)
    reproduces it exactly at the interior nodes with constant stress."""
    m, X, interior, F, bcs = membrane_patch
    model = shell.ShellModel.build(m, bcs, element="mitc3+")
    params = model.init_params(shell.StVenantKirchhoff(materials.rule_of_mixtures()), 0.1,
                               a=materials.fibre_orientation_tensor(jnp.array([0.6, 0.8, 0.0])))
    res = shell.solve(model, params, n_steps=2)
    np.testing.assert_allclose(res.state.x, X @ F.T, atol=1e-10)
    np.testing.assert_allclose(res.state.directors, np.tile([0.0, 0.0, 1.0], (m.n_nodes, 1)), atol=1e-9)
    _, _, Sg = shell.element_stresses(model, res.state, params)
    np.testing.assert_allclose(Sg, np.broadcast_to(Sg[0], Sg.shape), atol=1e-8 * np.abs(Sg).max())


# Linear references on one coarse mesh each: (problem, n, MITC3+ bound %). Measured (MITC3 /
# MITC3+): Scordelis–Lo n = 8 −19.8 / −14.4 %, pinched cylinder n = 16 −19.5 / −10.9 %,
# hemisphere n = 16 −22.1 / −1.74 %.
@pytest.mark.parametrize("problem, n, bound", [
    (bench.scordelis, 8, 15.5),
    (bench.pinched, 16, 12.0),
    (bench.hemisphere, 16, 2.5),
], ids=["scordelis_lo", "pinched_cylinder", "pinched_hemisphere"])
def test_linear_references_more_accurate_than_mitc3(problem, n, bound):
    v3, ref, _ = problem(n, element="mitc3")
    vp, _, _ = problem(n, element="mitc3+")
    e3, ep = 100 * (v3 / ref - 1), 100 * (vp / ref - 1)
    assert -bound < ep < 0.5, f"{problem.__name__}: MITC3+ {vp:.5g} vs {ref:.5g} ({ep:.2f} %)"
    assert abs(ep) < abs(e3), (e3, ep)


def test_cantilever_end_shear_elastica():
    """Sze et al. (2004) at P = 4 on the 10 × 1 mesh, 10 load steps: within 1 % (measured
    +0.35 % / +0.24 %, MITC3 +0.27 % / +0.19 %), quadratic final Newton iterations."""
    (U, W), (Ur, Wr), res = bench.cantilever(10, 1, element="mitc3+")
    assert abs(U / Ur - 1) < 0.01 and abs(W / Wr - 1) < 0.01, (U, W)
    r = res.history[-1].residual_norms
    assert r[-1] < 1e-3 * r[-2] and r[-2] < 1e-2 * r[-3]


def test_rollup_half_circle():
    """End moment on 48 × 1: within 1 % (of L) of the exact circle at M/M_max = 0.5 (measured
    0.109 %, as MITC3), every load step converged. Known limit: beyond M/M_max ≈ 0.75 the
    MITC3+ strip leaves the planar path for a lateral mode (a zero eigenvalue of its tangent on
    the planar path; benchmarks/README.md, "MITC3 vs MITC3+"), so the full circle is not
    asserted."""
    out, res = bench.rollup(48, n_steps=10, element="mitc3+")
    u, exact = out[0.5]
    assert np.linalg.norm(u - exact) / 12.0 < 0.01, (u, exact)
    assert all(h.converged for h in res.history)
