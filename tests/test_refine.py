"""Pattern refinement (`jaxmorph.refine`): the smooth threshold and its implicit level
derivative, the mixture law, the end-to-end gradient (fibre rotation → reaction–diffusion →
smooth threshold → Neo-Hookean equilibrium → centreline error) against central differences, and
`jaxmorph refine` on a small pattern directory."""

import json

import jax.numpy as jnp
import numpy as np
import pytest

from jaxmorph import design, materials, refine, tube, turing as T, verify
from jaxmorph.cli import main
from jaxmorph.io import load_bundle
from jaxmorph.testing import check_gradient

MODEL = T.TuringModel(diffusion=T.Diffusion(l_u=0.1, l_v=0.1, w=0.1))  # period ≈ 6 mm


@pytest.fixture(scope="module")
def pattern_dir(tmp_path_factory):
    """A steady pattern (converged, |dx/dt| < 1e-5) on the quick C-shape tube refined once
    (354 nodes, ≈ 2 mm edges), fibres along the axis: six axial stiff stripes."""
    problem = design.builtin_problem("c-shape", quick=True, overrides={"geometry": {"length": 40.0}})
    m0 = problem.build().mesh
    m, _ = T.subdivide(m0, T.helical_fibres(m0, 0.0))
    f = np.asarray(T.helical_fibres(m, 0.0))
    run = T.run_pattern(m, f, MODEL, t_max=3000.0, t_min=1000.0)
    assert run["result"].converged
    d = tmp_path_factory.mktemp("refine") / "pattern"
    T.write_pattern(d, run, MODEL, {"design": {"directory": None}})
    return d, problem


@pytest.fixture(scope="module")
def forward(pattern_dir):
    d, problem = pattern_dir
    m, U, phase, fibre, meta = verify.read_pattern(d)
    V = load_bundle(d / "pattern.npz").fields["V"]
    obj = refine.target_objective(problem, m)
    return refine.build_forward(m, U, V, fibre, MODEL, obj, pressure=2e-3, t_relax=100.0,
                                filter_radius=2.0), m, phase


def test_area_level_hits_the_fraction_and_has_the_implicit_derivative():
    rng = np.random.default_rng(0)
    Ue = jnp.asarray(rng.normal(size=(200, 3)))
    areas = jnp.asarray(rng.uniform(0.5, 1.5, 200))
    for frac in (0.3, 0.5):
        c = refine.area_level(Ue, areas, frac)
        share = jnp.sum(areas * T.element_fraction_above(Ue, c)) / jnp.sum(areas)
        assert abs(float(share) - frac) < 1e-12
    # d level / d U by the one differentiated Newton step == central differences of the
    # bisection result (which has no derivative path of its own)
    chk = check_gradient(lambda u: refine.area_level(u, areas, 0.5), Ue, n_directions=3,
                         steps=(1e-4, 1e-5, 1e-6))
    assert np.all(chk.best_error < 1e-7), chk.best_error


def test_smooth_phase_matches_the_pattern_threshold(forward):
    fwd, m, _ = forward
    U = fwd.x0[0]
    phi, level = refine.smooth_phase(U, fwd.op.triangles, fwd.op.areas, 0.5)
    th = T.threshold(U, fwd.op, 0.5)  # independent: turing's own bisection
    assert abs(float(level) - float(th.level)) < 1e-9
    np.testing.assert_allclose(phi, th.stiff_fraction, atol=1e-9)
    # φ is 0/1 away from the iso-line: exactly the triangles it crosses are fractional
    frac = np.asarray((phi > 1e-12) & (phi < 1 - 1e-12))
    Ue = np.asarray(U)[np.asarray(fwd.op.triangles)]
    crossed = (Ue.min(1) < float(level)) & (Ue.max(1) > float(level))
    np.testing.assert_array_equal(frac, crossed)


def test_mixed_law_is_exact_at_the_pure_phases():
    phase = np.array([0, 1, 1, 0])
    a = refine.mixed_law(jnp.asarray(phase, float))
    b = verify.two_phase(phase)
    np.testing.assert_allclose(a.C10, b.C10, rtol=1e-14)
    np.testing.assert_allclose(a.D1, b.D1, rtol=1e-14)
    half = refine.mixed_law(jnp.array([0.5]))
    s, w = materials.STIFF, materials.SOFT
    assert abs(float(half.C10[0]) - 0.5 * (s.C10 + w.C10)) < 1e-14
    assert abs(2 / float(half.D1[0]) - (1 / s.D1 + 1 / w.D1)) < 1e-12


def test_relax_keeps_a_steady_pattern_at_zero_rotation(forward):
    fwd, _, _ = forward
    x = refine._forward.relaxed(fwd, jnp.zeros(fwd.n_nodes))
    res = float(jnp.max(jnp.abs(x - fwd.x0)))
    # the pattern stage stops at |dx/dt| < 1e-5: t_relax = 100 moves it by ≲ 1e-3
    assert res < 1e-2 * float(jnp.max(jnp.abs(fwd.x0[0] - jnp.mean(fwd.x0[0]))))


def test_end_to_end_gradient_matches_central_differences(forward):
    """∂J/∂z through the whole chain (reverse mode; equilibrium VJP by implicit
    differentiation) against central differences of the forward map in random directions."""
    fwd, _, _ = forward
    rng = np.random.default_rng(1)
    z = jnp.asarray(rng.uniform(-0.2, 0.2, fwd.n_nodes))
    f, g, _ = refine.value_and_grad(fwd, z, None)
    assert np.isfinite(float(f)) and float(jnp.linalg.norm(g)) > 0
    J = lambda v: refine.loss(fwd, v)[0]  # noqa: E731
    chk = check_gradient(J, z, grad=g, n_directions=2, steps=(1e-3, 1e-4, 1e-5))
    assert np.all(chk.best_error < 1e-4), chk.best_error


def test_volume_controlled_forward_matches_pressure_control_and_its_gradient(forward):
    """`build_forward(volume_ratio=)` (refinement near a pressure maximum): at the cavity volume
    of the 2 kPa pressure-controlled print it finds that state and 2 kPa again, and its
    end-to-end gradient (the bordered implicit VJP) matches central differences."""
    fwd, m, phase = forward
    tip = tube.tip_ring(m)
    err, state = refine.printed_error(fwd, phase, tip)
    X = jnp.asarray(m.points)
    ratio = float(verify.cavity_volume(m.triangles, state.x) / verify.cavity_volume(m.triangles, X))
    fv = refine.build_forward(m, fwd.x0[0], fwd.x0[1], fwd.fibre0, MODEL, fwd.objective,
                              pressure=2e-3, t_relax=100.0, filter_radius=2.0, volume_ratio=ratio)
    err_v, state_v = refine.printed_error(fv, phase, tip)
    assert abs(err_v["pressure_kPa"] / 2.0 - 1) < 1e-9 and err["pressure_kPa"] == 2.0
    assert float(jnp.max(jnp.abs(state_v.x - state.x))) < 1e-8
    rng = np.random.default_rng(2)
    z = jnp.asarray(rng.uniform(-0.2, 0.2, fv.n_nodes))
    f, g, warm = refine.value_and_grad(fv, z, None)
    assert len(warm) == 2  # (state, pressure): the next evaluation's warm start
    chk = check_gradient(lambda v: refine.loss(fv, v)[0], z, grad=g, n_directions=2,
                         steps=(1e-3, 1e-4, 1e-5))
    assert np.all(chk.best_error < 1e-4), chk.best_error
    with pytest.raises(ValueError, match="volume_ratio must be finite and > 1"):
        refine.build_forward(m, fwd.x0[0], fwd.x0[1], fwd.fibre0, MODEL, fwd.objective,
                             volume_ratio=0.9)


def test_refine_cli_improves_the_smooth_objective_and_writes_a_pattern(pattern_dir, tmp_path):
    d, problem = pattern_dir
    toml = tmp_path / "p.toml"
    toml.write_text('[geometry]\nlength = 40.0\nradius = 5.0\nn_circ = 8\n'
                    '[objective]\nkind = "centreline"\ncurve = "arc"\nangle_deg = 60.0\n')
    out = tmp_path / "refined"
    # at 2 kPa, the load these checks were set up at (the default is the matched load now), and
    # the forward fixture's relaxation time: its compiled evaluation is reused
    rc = main(["refine", str(d), "-o", str(out), "--problem", str(toml), "--iterations", "2",
               "--no-steady", "--quiet", "--pressure", "2", "--t-relax", "100"])
    assert rc == 0
    s = json.loads((out / "refine.json").read_text())
    assert s["smooth_J_best"] <= s["smooth_J_initial"]
    assert s["evaluations"] >= 2
    for f in ("pattern.npz", "pattern.vtu", "stats.json", "history.csv", "history.png",
              "before_after.png"):
        assert (out / f).exists(), f
    m, U, phase, fibre, meta = verify.read_pattern(out)  # readable by the verify stage
    assert abs(verify._pipeline._area_fraction(m, phase) - 0.5) < 0.02
    np.testing.assert_allclose(np.linalg.norm(fibre, axis=1), 1.0, atol=1e-12)
    assert meta["refined"]["before"]["rms_mm"] > 0
    assert load_bundle(out / "pattern.npz").fields["rotation_deg"].shape == (m.n_nodes,)
    # the checkpoint lets a second call resume (it only re-evaluates the final iterate)
    rc = main(["refine", str(d), "-o", str(out), "--problem", str(toml), "--iterations", "2",
               "--no-steady", "--quiet", "--resume", "--pressure", "2", "--t-relax", "100"])
    assert rc == 0


def test_refine_bad_input(pattern_dir, tmp_path, capsys):
    d, problem = pattern_dir
    with pytest.raises(ValueError, match="iterations"):
        refine.refine_pattern(d, tmp_path / "o", problem=problem, iterations=0)
    with pytest.raises(ValueError, match="max_angle_deg"):
        refine.refine_pattern(d, tmp_path / "o", problem=problem, max_angle_deg=120)
    with pytest.raises(ValueError, match="method"):
        refine.refine_pattern(d, tmp_path / "o", problem=problem, method="adam")
    ring = design.builtin_problem("ring-saddle", quick=True)
    m, *_ = verify.read_pattern(d)
    with pytest.raises(ValueError, match="centreline"):
        refine.target_objective(ring, m)
    # no design directory recorded and no problem given: a clear error from the CLI
    assert main(["refine", str(d), "-o", str(tmp_path / "o2"), "--quiet"]) == 1
    assert "--case" in capsys.readouterr().err


def test_gcmma_trials_start_from_the_accepted_iterate(monkeypatch):
    # Under GCMMA the evaluations of an outer iteration are trials: each warm starts from the
    # accepted iterate's state (set by the per-iteration callback), never from another trial's;
    # under MMA each evaluation is the next iterate and starts from the previous one
    from jaxmorph.refine import _run

    seen = []

    def fake(fwd, z, guess):
        seen.append(guess)
        return float(jnp.sum(z * z)), 2 * z, ("state at", float(z[0]))

    monkeypatch.setattr(_run, "value_and_grad", fake)

    class At:  # an optimiser state: its `x`
        def __init__(self, v):
            self.x = np.full(2, v)

    ev = _run._Evaluations(None, None, guess="matched", anchored=True)
    for v in (0.0, 1.0, 2.0):  # the start point, then two trials of iteration 1
        ev(np.full(2, v))
    assert ev.accept(At(2.0)) is False  # the last trial accepted
    ev(np.full(2, 3.0))
    assert seen == ["matched", ("state at", 0.0), ("state at", 0.0), ("state at", 2.0)]
    ev.accept(At(9.0))  # a point not evaluated last (GCMMA stayed put): the anchor stays
    ev(np.full(2, 4.0))
    assert seen[-1] == ("state at", 2.0)
    seen.clear()
    ev = _run._Evaluations(None, None, guess="matched")
    for v in (0.0, 1.0, 2.0):
        ev(np.full(2, v))
    assert seen == ["matched", ("state at", 0.0), ("state at", 1.0)]
