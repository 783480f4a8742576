"""Inverse design (issue 6): built-in cases reduce their objectives, the C-shape bends in its
plane, the S-shape has two opposite curvatures, resume = uninterrupted run, gradient check of the
whole design chain (filter → parameterisation → nonlinear shell → adjoint), the Helmholtz filter
against its Fourier symbol, target curves against closed forms, config validation, the CLI.

Small meshes (a 24 mm tube with 6 nodes around, ~100 elements; a 12 × 6 torus) and few MMA
iterations; all tube cases share one compiled forward model."""

import json
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmorph import design, linalg, mesh, optim, shell
from jaxmorph.cli import main as cli_main
from jaxmorph.testing import check_gradient

# the tiny tube at the load case its thresholds were measured at (40 kPa, tip weight 1; the
# c-shape case itself now designs at 60 kPa with tip weight 10 on a slender tube)
# The uniform axial start and the unscored sections, the ones the reductions below were measured
# from (the S and 3-D C cases now start from the bending layout, `design.bending_start`, tested on its closed forms in
# test_shape_objectives.py and measured at the default resolution in benchmarks/README.md).
TINY_TUBE = {"geometry": {"length": 24.0, "radius": 4.0, "n_circ": 6},
             "load": {"pressure_kpa": 40.0},
             "objective": {"weight_tangent": 1.0, "weight_sections": 0.0},
             "newton": {"n_steps": 3}, "design": {"initial": "uniform"}}
TINY_RING = {"geometry": {"major_radius": 16.0, "minor_radius": 4.0, "n_major": 12, "n_minor": 6},
             "newton": {"n_steps": 3}}
ITERS = 2
# Stated reductions J0 / J of the best iterate after ITERS MMA iterations from the uniform axial
# initial design (measured with the curve score of issue 14: 1.51, 2.87, 1.74, 1.8 (ring, its
# objective unchanged), 2.62; with the former arc-length objectives 1.7, 2.7, 2.1, 1.8, 7.8).
REDUCTION = {"c-shape": 1.4, "s-shape": 2.0, "c-shape-3d": 1.5, "ring-saddle": 1.3, "twist": 1.5}


def _over(case, **extra):
    base = TINY_RING if case == "ring-saddle" else TINY_TUBE
    d = {k: dict(v) for k, v in base.items()}
    d["optimiser"] = {"method": "mma", "max_iter": ITERS, "checkpoint_every": 1}
    for sec, vals in extra.items():
        d.setdefault(sec, {}).update(vals)
    return d


_RESULTS = {}


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    """`results(case)` -> (summary, directory), each case run once, on first use."""

    def get(case):
        if case not in _RESULTS:
            p = design.builtin_problem(case, overrides=_over(case))
            d = tmp_path_factory.mktemp(case)
            _RESULTS[case] = (design.run_design(p, d, progress=None), d)
        return _RESULTS[case]

    return get


@pytest.mark.parametrize("case", list(design.BUILTIN_CASES))
def test_builtin_case_reduces_objective(results, case):
    s, d = results(case)
    assert s["iterations"] == ITERS
    assert s["objective_initial"] / s["objective"] >= REDUCTION[case], s["reduction"]
    # outputs of the design directory
    for f in ("design.npz", "orientation.vtu", "deformed.vtu", "history.csv", "history.png",
              "fibres_unrolled.png", "summary.json", "checkpoint.npz"):
        assert (d / f).is_file(), f
    hist = np.loadtxt(d / "history.csv", delimiter=",", skiprows=1)
    assert hist.shape == (ITERS + 1, 4)
    assert hist[0, 1] == pytest.approx(s["objective_initial"])


def test_design_directory_is_read_by_the_turing_stage(results):
    from jaxmorph.turing import read_design

    s, d = results("c-shape")
    m, fibre, meta = read_design(d)
    assert m.n_nodes == s["nodes"]
    assert np.allclose(np.linalg.norm(fibre, axis=1), 1.0)
    # fibres lie in the tangent plane
    n = np.asarray(mesh.node_normals(m))
    assert np.max(np.abs(np.sum(fibre * n, axis=1))) < 1e-8


def test_c_shape_bends_in_the_intended_plane(results):
    s, _ = results("c-shape")
    tip = np.asarray(s["tip_centroid_mm"])
    assert tip[0] > 1.0  # towards +x (the target's side), mm
    assert abs(tip[1]) < 0.15 * tip[0]  # and stays in the xz plane
    assert s["centreline_tip_angle_deg"] > 5.0  # the axis turns towards +x at the tip
    assert s["initial_bend_angle_deg"] < 0.5  # the uniform start does not bend


def test_s_shape_has_two_opposite_curvatures(results):
    import meshio

    _, d = results("s-shape")
    b = design.builtin_problem("s-shape", overrides=_over("s-shape")).build()
    x = meshio.read(d / "deformed.vtu").points
    assert x.shape == (b.mesh.n_nodes, 3)
    c = np.asarray(b.sections.centroids(jnp.asarray(x)))
    z = np.asarray(b.sections.weights @ np.asarray(b.mesh.points))[:, 2]
    # curvature of the centreline in the xz plane: second derivative of x along the axis
    kappa = np.gradient(np.gradient(c[:, 0], z), z)
    half = len(z) // 2
    assert np.mean(kappa[1:half]) > 0 > np.mean(kappa[half:-1])
    assert c[half, 0] > 0.2  # the first half bends towards +x


def test_resume_equals_uninterrupted(tmp_path):
    over = _over("c-shape", optimiser={"max_iter": 3})
    p = design.builtin_problem("c-shape", overrides=over)
    ev = design.DesignEvaluator(p)
    full = design.run_design(p, tmp_path / "full", progress=None, evaluator=ev)
    part = design.run_design(p, tmp_path / "part", progress=None, evaluator=ev, stop_after=1)
    assert part["iterations"] == 1
    resumed = design.run_design(p, tmp_path / "part", resume=True, progress=None, evaluator=ev)
    assert resumed["iterations"] == 3
    assert resumed["objective"] == full["objective"]  # bit for bit
    from jaxmorph.io import load_bundle

    a = load_bundle(tmp_path / "full" / "design.npz").fields["a"]
    b = load_bundle(tmp_path / "part" / "design.npz").fields["a"]
    assert np.array_equal(a, b)
    # a finished 2-iteration run resumed with a budget of 3 (`--max-iter` is not part of the
    # problem's signature) continues to the uninterrupted run's end
    short = design.builtin_problem("c-shape", overrides=_over("c-shape", optimiser={"max_iter": 2}))
    assert design.run_design(short, tmp_path / "short", progress=None, evaluator=ev)["iterations"] == 2
    longer = design.run_design(p, tmp_path / "short", resume=True, progress=None, evaluator=ev)
    assert longer["iterations"] == 3 and longer["objective"] == full["objective"]
    # the absolute objective-change test reaches the run (`[optimiser] fatol`, mm²): a change
    # below 1e9 mm² ends it after one iteration, converged; without it the budget ends it
    loose = design.builtin_problem("c-shape", overrides=_over(
        "c-shape", optimiser={"max_iter": 3, "ftol": 0.0, "fatol": 1e9}))
    s1 = design.run_design(loose, tmp_path / "loose", progress=None, evaluator=ev)
    assert s1["iterations"] == 1 and s1["converged"] and not full["converged"]
    # (the resumed runs continue the warm-start chain from warm_start.npz: without it the
    # equilibria after the restart would start cold and differ in the last bits)
    # A warm start (the default `[newton] warm_start`): the same objective and gradient as a
    # cold solve of the same design, in fewer Newton iterations.
    x = jnp.asarray(np.load(tmp_path / "full" / "best_x.npy"))
    assert float(jnp.abs(x - ev.x0).max()) > 0.1
    ev.reset_warm_start()
    ev.value_and_grad(ev.x0)
    n = ev.newton_iterations
    fw, gw = ev.value_and_grad(x)
    warm = ev.newton_iterations - n
    ev.reset_warm_start()
    n = ev.newton_iterations
    fc, gc = ev.value_and_grad(x)
    cold = ev.newton_iterations - n
    assert warm < cold, (warm, cold)
    np.testing.assert_allclose(fw, fc, rtol=1e-7)
    np.testing.assert_allclose(gw, gc, rtol=1e-5, atol=1e-7 * float(jnp.abs(gc).max()))


def test_gradient_check_at_a_design_point():
    # the whole chain: Helmholtz filter → in-plane vector → nonlinear shell → adjoint
    over = _over("c-shape", design={"parameterisation": "vector", "filter_radius": 3.0},
                 newton={"n_steps": 3, "rtol": 1e-13})
    p = design.builtin_problem("c-shape", overrides=over)
    ev = design.DesignEvaluator(p)
    rng = np.random.default_rng(1)
    x = ev.x0 + 0.3 * jnp.asarray(rng.uniform(-1, 1, ev.x0.shape))  # a non-uniform design
    f, g = ev.value_and_grad(x)
    res = check_gradient(lambda y: ev.value_and_grad(y)[0], x, grad=g, steps=(1e-4, 1e-5),
                         n_directions=1)
    assert res.passed(1e-5), str(res)
    # the production gradient (autodiff through `sensitivity.converged`) equals the hand-written
    # adjoint (`[design] gradient = "adjoint"`) at the same solve, to round-off
    assert ev.gradient == "autodiff"
    from jaxmorph.design._run import _gradient_jit

    sv = ev._solved_at(ev._commit(x))
    fa, ga = _gradient_jit(sv["a"], sv["xf"], sv["state"], sv["fact"], ev.params, ev.model,
                           ev.solver, ev.built.objective, ev.parameterisation, ev.built.frames)
    ga = jnp.ravel(ev.filter.transpose(ga))
    np.testing.assert_allclose(fa, f, rtol=1e-14)
    np.testing.assert_allclose(g, ga, rtol=0, atol=1e-10 * float(jnp.abs(ga).max()))


def test_tensor_parameterisation_constraints_and_rank_one(tmp_path):
    over = _over("c-shape", design={"parameterisation": "tensor"}, optimiser={"max_iter": 2})
    p = design.builtin_problem("c-shape", overrides=over)
    s = design.run_design(p, tmp_path, progress=None)
    # g2 = 0 is enforced as a pair of inequalities through MMA's artificial variables (c = 1000):
    # the reported design (the best iterate within 1e-2 of g1/g2) is feasible and rank one
    assert s["max_violation"] <= 1e-2
    assert s["rank_one_defect_max"] < 0.1
    # Measured: in 2 MMA iterations the iterates that improve J violate g2 by ~1.2e-2, so the
    # best feasible design may still be the start; it is never worse than the start.
    assert s["objective"] <= s["objective_initial"]


def test_projected_tensor_variables_are_feasible_and_rank_one_at_every_iterate(tmp_path):
    """The paper's six components through `ProjectedTensor` (no g1/g2 constraints: the nearest
    rank-one unit-trace tangent tensor): the design is rank one to O(ε²) and improves J."""
    over = _over("c-shape", design={"parameterisation": "tensor-projected"},
                 optimiser={"max_iter": 2})
    s = design.run_design(design.builtin_problem("c-shape", overrides=over), tmp_path,
                          progress=None)
    assert s["max_violation"] == 0.0  # no constraints to violate
    assert s["rank_one_defect_max"] < 1e-5
    assert s["objective"] < s["objective_initial"]


def test_helmholtz_filter_matches_its_fourier_symbol():
    # continuous filter: cos(kx) -> cos(kx) / (1 + r² k²); P1 on a fine sheet is close to it
    m = mesh.flat_sheet(40.0, 4.0, 80, 8)
    r, k = 2.0, 2 * np.pi / 20.0
    F = design.helmholtz_filter(m, r)
    x = np.asarray(m.points)[:, 0]
    y = np.asarray(F(jnp.asarray(np.cos(k * x))[:, None]))[:, 0]
    interior = (x > 10) & (x < 30)  # away from the zero-flux ends
    ratio = y[interior] @ np.cos(k * x[interior]) / (np.cos(k * x[interior]) @ np.cos(k * x[interior]))
    assert ratio == pytest.approx(1.0 / (1.0 + (r * k) ** 2), rel=0.02)
    # constants pass unchanged; M F is symmetric (F = (r²K + M)⁻¹ M)
    assert np.allclose(F(jnp.ones((m.n_nodes, 2))), 1.0)
    K, M = design._filter.p1_matrices(m)
    MF = M @ np.asarray(F.matrix)
    assert np.allclose(MF, MF.T, atol=1e-12 * np.abs(MF).max())


def test_target_curves_match_closed_forms():
    L, phi = 40.0, np.radians(60.0)
    s = np.linspace(0, L, 9)
    R = L / phi
    arc = design.target_centreline("arc", 60.0, L, s)
    assert np.allclose(arc[:, 0], R * (1 - np.cos(s / R)), atol=1e-3)
    assert np.allclose(arc[:, 2], R * np.sin(s / R), atol=1e-3)
    assert np.allclose(arc[:, 1], 0.0)
    S = design.target_centreline("s", 30.0, L, s)
    assert abs(S[-1, 0] - 2 * S[4, 0]) < 1e-3  # point-symmetric about the middle
    c3 = design.target_centreline("3d-c", 60.0, L, s)
    assert np.allclose(c3[:5], arc[:5], atol=1e-6) and c3[-1, 1] > 1.0
    poly = design.target_centreline([[0, 0, 0], [0, 0, 10], [5, 0, 10]], 0.0, L, np.array([0, 20, 40.]))
    assert np.allclose(poly, [[0, 0, 0], [0, 0, 7.5], [5, 0, 10]])  # by arc-length fraction


def test_user_objective_function():
    def factory(m):
        tip = jnp.asarray(m.node_sets["tip_center"])
        return lambda state, params: -jnp.mean(state.x[tip, 0])

    over = _over("c-shape", objective={"kind": "function", "function": factory})
    p = design.builtin_problem("c-shape", overrides=over)
    b = p.build()
    X = jnp.asarray(b.mesh.points)
    st = shell.ShellState(x=X + jnp.asarray([2.0, 0.0, 0.0]), triads=jnp.zeros((b.mesh.n_nodes, 3, 3)))
    assert float(b.objective(st, None)) == pytest.approx(-2.0)


BAD = [
    ({"geometry": {"radius": -1.0}}, "geometry.radius"),
    ({"geometry": {"n_circ": 4}}, "geometry.n_circ"),
    ({"geometry": {"kind": "sphere"}}, "geometry.kind"),
    ({"geometry": {"lenght": 3.0}}, "lenght"),
    ({"load": {"pressure_kpa": "30"}}, "load.pressure_kpa"),
    ({"material": {"nu": 0.5}}, "material.nu"),
    ({"design": {"parameterisation": "euler"}}, "design.parameterisation"),
    ({"design": {"filter_radius": -2.0}}, "design.filter_radius"),
    ({"objective": {"kind": "wiggle"}}, "objective.kind"),
    ({"objective": {"kind": "centreline", "curve": "zigzag"}}, "objective.curve"),
    ({"objective": {"kind": "centreline", "curve": [[0, 0, 0]]}}, "objective.curve"),
    ({"objective": {"kind": "displacement", "direction": [0, 0, 0]}}, "objective.direction"),
    ({"objective": {"kind": "saddle"}}, "objective.kind"),
    ({"optimiser": {"method": "newton"}}, "optimiser.method"),
    ({"optimiser": {"max_iter": 2.5}}, "optimiser.max_iter"),
    ({"newton": {"n_steps": 0}}, "newton.n_steps"),
    ({"solver": {}}, "solver"),
    ({"design": {"parameterisation": "tensor"}, "optimiser": {"method": "adam"}}, "optimiser.method"),
]


@pytest.mark.parametrize("bad,field", BAD)
def test_bad_configs_are_rejected_naming_the_field(bad, field):
    with pytest.raises(ValueError, match=field.replace(".", r"\.")):
        design.builtin_problem("c-shape", overrides=bad)


def test_objective_is_required_and_node_sets_are_checked():
    with pytest.raises(ValueError, match=r"objective\.kind"):
        design.problem_from_dict({})
    p = design.problem_from_dict({"objective": {"kind": "displacement", "nodes": "nowhere"}})
    with pytest.raises(ValueError, match=r"objective\.nodes.*nowhere"):
        p.build()


def test_toml_config_and_cli(tmp_path, capsys):
    cfg = tmp_path / "tiny.toml"
    cfg.write_text("""
name = "tiny-c"
[geometry]
length = 24.0
radius = 4.0
n_circ = 6
[objective]
kind = "centreline"
curve = [[0.0, 0.0, 0.0], [0.0, 0.0, 12.0], [4.0, 0.0, 22.0]]
[optimiser]
max_iter = 1
[newton]
n_steps = 3
""")
    p = design.load_problem(cfg)
    assert p.name == "tiny-c" and p.geometry["n_circ"] == 6 and p.load["pressure_kpa"] == 40.0
    rc = cli_main(["design", "custom", "-c", str(cfg), "-o", str(tmp_path / "out"), "--quiet"])
    assert rc == 0
    line = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert line["iterations"] == 1 and line["objective"] < line["objective_initial"]
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["versions"]["jax"] and summary["problem"]["name"] == "tiny-c"
    bad = tmp_path / "bad.toml"
    bad.write_text("[load]\nthickness = 0\n")
    assert cli_main(["design", "c-shape", "-c", str(bad), "-o", str(tmp_path / "x")]) == 1
    assert "load.thickness" in capsys.readouterr().err
    bad.write_text("[load\n")
    assert cli_main(["design", "c-shape", "-c", str(bad), "-o", str(tmp_path / "x")]) == 1
    assert "invalid TOML" in capsys.readouterr().err
    assert cli_main(["design", "banana", "-o", str(tmp_path / "x")]) == 1
    assert "built-in cases" in capsys.readouterr().err


def test_trial_points_start_from_the_current_iterate():
    # GCMMA's trials (`value`) warm start from the last full evaluation (the iterate), never from
    # each other: a near trial gives the same J, bit for bit, after a far one as alone; the
    # accepted point's `value_and_grad` reuses its trial's solve and moves the warm start there
    p = design.builtin_problem("c-shape", overrides=_over("c-shape"))
    ev = design.DesignEvaluator(p)
    x0 = ev.x0
    far = jnp.clip(x0 + 0.6, ev.lower, ev.upper)
    near = jnp.clip(x0 + 0.01, ev.lower, ev.upper)
    ev.value_and_grad(x0)
    anchor = np.asarray(ev.warm_state()[0])
    alone = float(ev.value(near))
    np.testing.assert_array_equal(ev.warm_state()[0], anchor)
    ev.value(far)
    np.testing.assert_array_equal(ev.warm_state()[0], anchor)
    n = ev.n_evals
    assert float(ev.value(near)) == alone  # solved again (the far trial was the last solve)
    assert ev.n_evals == n + 1
    n = ev.n_evals
    ev.value_and_grad(near)  # accepted: no new solve, the warm start moves to its state
    assert ev.n_evals == n
    np.testing.assert_array_equal(ev.warm_state()[0], np.asarray(ev.last.x))
    assert float(np.abs(ev.warm_state()[0] - anchor).max()) > 0


def test_a_failed_compiled_solve_is_followed_again_on_the_host():
    # the compiled forward (warm start, then the load path with max_halvings cut-backs) fails:
    # the host's path follower solves the same design from the undeformed state, its
    # equilibrium (and its factorisation) is used, the gradient is the one of a normal solve;
    # where the host fails too, the compiled solve's error is raised
    import equinox as eqx

    p = design.builtin_problem("c-shape", overrides=_over("c-shape"))
    ev = design.DesignEvaluator(p)
    x = jnp.clip(ev.x0 + 0.05, ev.lower, ev.upper)
    f0, g0 = ev.value_and_grad(x)
    ev.reset_warm_start()
    real = ev._forward
    boom = eqx.EquinoxRuntimeError("equilibrium: Newton could not reach load factor 1")

    def failing(*a):
        raise boom

    ev._forward = failing
    ev._solved = None
    f1, g1 = ev.value_and_grad(x)
    assert ev.n_host_solves == 1 and ev.guess[1]
    np.testing.assert_allclose(f1, f0, rtol=1e-8)
    np.testing.assert_allclose(g1, g0, rtol=0, atol=1e-6 * float(jnp.abs(g0).max()))
    ev._forward = real
    ev.host_path = lambda a: type("R", (), {"reason": "cut back", "load_factor": 0.5})()
    ev._forward = failing
    ev._solved = None
    with pytest.raises(eqx.EquinoxRuntimeError, match="could not reach load factor 1"):
        ev.value_and_grad(jnp.clip(x + 0.01, ev.lower, ev.upper))
    assert ev.n_host_solves == 1


def test_gcmma_design_survives_a_failed_equilibrium(tmp_path):
    # a trial design whose shell solve fails is +inf to GCMMA (a shorter step is tried), not the
    # end of the run; here the 3rd evaluation fails as a failed Newton solve does
    import equinox as eqx

    p = design.builtin_problem("c-shape", overrides=_over("c-shape", optimiser={
        "method": "gcmma", "max_iter": 2}))
    ev = design.DesignEvaluator(p)
    real, calls = ev._solve, []

    def flaky(a):
        calls.append(1)
        if len(calls) == 3:
            raise eqx.EquinoxRuntimeError("equilibrium: Newton could not reach load factor 1")
        return real(a)

    ev._solve = flaky
    s = design.run_design(p, tmp_path, progress=None, evaluator=ev)
    assert s["iterations"] == 2 and s["failed_evaluations"] == 1
    assert np.isfinite(s["objective"]) and s["objective"] < s["objective_initial"]
    # GCMMA's trial points are solved without the adjoint: gradients only at the start and the
    # accepted points (the iterates are unchanged by this: tests/test_mma.py)
    assert s["gradients"] == s["iterations"] + 1 and len(calls) == 4, (s, len(calls))
    # MMA has no inner loop to recover with: there the failure stays an error
    assert not design.DesignEvaluator(p).tolerate_failures




def test_pure_objective_and_the_design_loop_in_lax(tmp_path):
    # `objective_function`: J(x) closes over the problem (no registry, no cache), its gradient
    # by jax.grad (implicit differentiation) equals the evaluator's; `solve_compiled`: the whole
    # MMA design (Newton solves warm started from the previous evaluation's equilibrium,
    # gradients, MMA steps) in one lax.while_loop with the (jittable) dense solver follows the
    # host loop (the evaluator through its callback, warm starts, the same solver) to
    # round-off; a vmapped batch of four start designs equals the four single designs; the
    # same design in checkpointed compiled chunks, interrupted and resumed, ends where it does.
    over = _over("c-shape", design={"parameterisation": "vector"}, newton={"n_steps": 3},
                 optimiser={"max_iter": 3})
    p = design.builtin_problem("c-shape", overrides=over)
    assert p.newton["warm_start"]
    solve, su = design.solve_compiled(p, solver="dense")
    assert isinstance(su.solver, linalg.DenseLU)
    rng = np.random.default_rng(5)
    ev = design.DesignEvaluator(p, solver=su.solver)
    opt = design._run.make_optimiser(p, False)
    stop = design._run.make_stopping(p)  # the problem's max_iter = 3
    host = optim.run_host(opt, ev.fun, su.x0, ev.lower, ev.upper, stop)
    # one compiled while-loop chunk of three iterations: the whole design (the same compiled
    # programs serve the singles and the checkpointed chunks below; `jax.vmap(solve)` the batch)

    def single(x):
        return solve.chunks(x, chunk=3)

    lax = single(su.x0)
    assert int(host.iterations) == int(lax.iterations) == 3
    np.testing.assert_allclose(lax.state.history.f[:4], host.state.history.f[:4], rtol=1e-10)
    np.testing.assert_allclose(lax.x, host.x, rtol=0, atol=1e-10)
    # the carry is the last equilibrium (the next warm start), as the evaluator's
    st, warm = lax.state.ev.aux
    assert bool(warm) and ev.guess[1]
    np.testing.assert_allclose(st.x, ev.guess[0].x, rtol=0, atol=1e-9)
    # the pure objective and its gradient at the host's last iterate
    J, _ = design.objective_function(p, solver=su.solver)
    ev.reset_warm_start()
    f, g = ev.value_and_grad(host.x)
    fj, gj = jax.jit(jax.value_and_grad(J))(host.x)
    np.testing.assert_allclose(fj, f, rtol=1e-10)
    np.testing.assert_allclose(gj, g, rtol=0, atol=1e-8 * float(jnp.abs(g).max()))
    # a batch of four designs in one program equals the four single designs (perturbed starts:
    # from the symmetric uniform start x0 the design's direction is a round-off decision, and a
    # batched program's round-off is not the single one's)
    starts = jnp.stack([
        jnp.clip(su.x0 + 0.3 * jnp.asarray(rng.uniform(-1, 1, su.x0.shape)), su.lower, su.upper)
        for _ in range(4)])
    # (`solve_batch`: `jax.vmap` of the same loop over the stacked set-ups, one compiled program
    # shared with the batch command's test below)
    sols = design.solve_batch([p] * 4, solver="dense", starts=starts)[0]()
    for i in range(4):
        one = single(starts[i])
        assert int(sols.iterations[i]) == int(one.iterations) == 3
        np.testing.assert_allclose(sols.state.history.f[i], one.state.history.f, rtol=1e-10)
        np.testing.assert_allclose(sols.x[i], one.x, rtol=0, atol=1e-10)
        assert float(sols.f[i]) < float(sols.state.history.f[i][0])
    assert not np.allclose(sols.x[0], sols.x[1])
    # compiled chunks of two iterations with a checkpoint after each: stopped after the
    # first chunk, resumed from the checkpoint, the same design as in one chunk
    ck = tmp_path / "design_state.npz"
    first = solve.chunks(su.x0, chunk=2, checkpoint=ck, callback=lambda s: True)
    assert int(first.iterations) == 2
    resumed = solve.chunks(su.x0, chunk=2, checkpoint=ck, resume=True)
    assert int(resumed.iterations) == 3
    np.testing.assert_allclose(resumed.x, lax.x, rtol=0, atol=1e-10)
    np.testing.assert_allclose(resumed.state.ev.aux[0].x, st.x, rtol=0, atol=1e-9)


_BATCH_CONFIG = """
[geometry]
length = 24.0
radius = 4.0
n_circ = 6
[load]
pressure_kpa = 40.0
[objective]
weight_tangent = 1.0
[newton]
n_steps = 3
[design]
parameterisation = "vector"
initial = "bending"
[optimiser]
method = "mma"
max_iter = 3
checkpoint_every = 1
"""


def test_batch_command_runs_variants_in_one_program(tmp_path, capsys):
    # `jaxmorph design CASE --batch FILE`: four variants of the tiny C (loads, target angle) in
    # one vmapped program; each member equals its own single compiled design, and its directory
    # holds run_design's files (design.npz for the pattern stage); malformed batches refused
    from jaxmorph.cli._design import batch_variants

    cfg, batch = tmp_path / "tiny.toml", tmp_path / "batch.toml"
    cfg.write_text(_BATCH_CONFIG)
    batch.write_text("""
[[variant]]
label = "p40"
[[variant]]
label = "p30"
load = { pressure_kpa = 30.0 }
[[variant]]
objective = { angle_deg = 45.0 }
[[variant]]
load = { pressure_kpa = 50.0 }
objective = { angle_deg = 75.0 }
""")
    out = tmp_path / "out"
    rc = cli_main(["design", "c-shape", "-c", str(cfg), "--batch", str(batch), "-o", str(out),
                   "--quiet"])
    assert rc == 0
    rows = json.loads((out / "batch.json").read_text())["designs"]
    assert [r["label"] for r in rows] == ["p40", "p30", "02", "03"]
    labels, overs = batch_variants(batch, design.read_toml(cfg))
    for r, o in zip(rows, overs):
        p = design.builtin_problem("c-shape", overrides=o)
        solve, su = design.solve_compiled(p, solver="dense")
        one = solve.chunks(su.x0, chunk=3)
        assert r["iterations"] == int(one.iterations) == 3
        np.testing.assert_allclose(r["objective"], float(one.f), rtol=1e-10)
        s = json.loads((out / r["label"] / "summary.json").read_text())
        assert s["objective"] == r["objective"] and s["problem"]["load"] == p.load
        assert (out / r["label"] / "design.npz").is_file()
    assert len({round(r["objective"], 6) for r in rows}) == 4  # four different designs
    # the first three variants on two host devices (padded to four, two per device), in a
    # subprocess (the device count is fixed at start): the same designs
    three = tmp_path / "three.toml"
    three.write_text(batch.read_text().split("[[variant]]\nload = { pressure_kpa = 50.0 }")[0])
    flags = os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2"
    env = dict(os.environ, XLA_FLAGS=flags.strip(), JAX_PLATFORMS="cpu")
    sub = subprocess.run([sys.executable, "-m", "jaxmorph.cli", "design", "c-shape", "-c", str(cfg),
                          "--batch", str(three), "-o", str(tmp_path / "sharded"), "--quiet"],
                         env=env, capture_output=True, text=True, timeout=600)
    assert sub.returncode == 0, sub.stdout[-2000:] + sub.stderr[-2000:]
    sh = json.loads((tmp_path / "sharded" / "batch.json").read_text())
    assert sh["n_devices"] == 2 and [r["label"] for r in sh["designs"]] == ["p40", "p30", "02"]
    for a, b in zip(sh["designs"], rows):
        np.testing.assert_allclose(a["objective"], b["objective"], rtol=1e-10)
    # refused: a variant of another shape (names it), a bad label, a file without variants
    batch.write_text('[[variant]]\n[[variant]]\ngeometry = { n_circ = 8 }\n')
    assert cli_main(["design", "c-shape", "-c", str(cfg), "--batch", str(batch), "-o",
                     str(tmp_path / "x"), "--quiet"]) == 1
    assert "problem 1 differs from problem 0 in its shape" in capsys.readouterr().err
    batch.write_text('[[variant]]\nlabel = "../up"\n')
    assert cli_main(["design", "c-shape", "--batch", str(batch), "-o", str(tmp_path / "x")]) == 1
    assert "label must be" in capsys.readouterr().err
    batch.write_text('[load]\npressure_kpa = 3.0\n')
    assert cli_main(["design", "c-shape", "--batch", str(batch), "-o", str(tmp_path / "x")]) == 1
    assert "[[variant]] tables only" in capsys.readouterr().err


def test_issue13_benchmark_config_is_the_former_quick_case():
    """`benchmarks/issue13_quick_c.toml` (`bench_quick_design.py` times it beside a4a5430) is
    that revision's quick C: the same problem fields, and the same objective at the start
    design as a4a5430 computed there (48.1064772943745, its history.csv)."""
    from pathlib import Path

    p = design.load_problem(Path(__file__).resolve().parents[1] / "benchmarks"
                            / "issue13_quick_c.toml")
    assert (p.geometry["length"], p.geometry["radius"], p.geometry["n_circ"]) == (40.0, 5.0, 8)
    assert p.objective["match"] == "arc_length" and p.optimiser["max_iter"] == 6
    assert p.newton["n_steps"] == 3 and p.newton["max_rotation"] == float("inf")
    ev = design.DesignEvaluator(p)
    assert abs(float(ev.value(ev.x0)) / 48.1064772943745 - 1.0) < 1e-10
