"""The Newton solver's cheap convergence check (`newton.Newton(cheap_check=True)`, the default):
a nearly converged iterate is tested with its residual and the previous factorisation before a
new tangent is assembled and factorised. It must give the same path (iterates, iteration counts,
solution) as linearising every iterate, with one factorisation fewer per increment."""

import importlib.util
import pathlib

import numpy as np

from jaxmorph import linalg, shell

_spec = importlib.util.spec_from_file_location(
    "bench_shell", pathlib.Path(__file__).parents[1] / "benchmarks" / "bench_shell.py")
bench_shell = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench_shell)


def test_cheap_check_saves_one_factorisation_per_increment_and_changes_nothing_else():
    _, model, params = bench_shell.build(8, 10e-3)
    runs = {}
    for cheap in (False, True):
        solver = linalg.make_solver(model.pattern, "superlu")
        r = shell.solve(model, params, n_steps=5, solver=solver, factor_at_solution=False,
                        cheap_check=cheap)
        assert r.converged
        runs[cheap] = (r, solver.stats["factor"], solver.stats["solve"])
    (off, f_off, _), (on, f_on, s_on) = runs[False], runs[True]
    n_inc = len(on.history)
    assert on.iterations == off.iterations and n_inc == 5
    # every increment's last iterate was accepted by the check: no tangent there, and the
    # records say how many checks each increment tried
    assert all(a.checks >= 1 for a in on.history) and all(b.checks == 0 for b in off.history)
    assert f_off - f_on == n_inc, (f_off, f_on)
    assert f_off == sum(off.iterations) + n_inc
    # one solve per linearisation plus one per check
    assert s_on == f_on + n_inc
    np.testing.assert_allclose(on.state.x, off.state.x, rtol=0, atol=1e-12)
    for a, b in zip(on.history, off.history):
        # the same residual at every iterate (the check evaluates the true residual) ...
        np.testing.assert_allclose(a.residual_norms, b.residual_norms, rtol=1e-6, atol=1e-15)
        # ... and its modified-Newton energy norm is the Newton one to leading order
        assert a.energy_norms[-1] <= 10 * b.energy_norms[-1] + 1e-30
    # quadratic to the end: the accepted residual is far below the one before it
    last = on.history[-1].residual_norms
    assert last[-1] < 1e-3 * last[-2]
