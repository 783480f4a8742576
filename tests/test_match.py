"""The print-vs-design comparison at a matched load (`jaxmorph.verify._match`): locating points
on a surface, the bend-angle bracket, and the comparison itself on closed forms (a tube matches
itself; a rigidly moved copy is off by exactly the motion; a subdivided mesh carries the
design's shape exactly where the shape is linear)."""

import numpy as np
import pytest

from jaxmorph import mesh, turing
from jaxmorph.verify._match import bracket, carried, locate, match_design


@pytest.fixture(scope="module")
def tubes():
    m = mesh.closed_tube(24.0, 4.0, n_circ=6)
    fine, _ = turing.subdivide(m, np.zeros((m.n_nodes, 3)) + [0.0, 0.0, 1.0])
    return m, fine


def test_locate_finds_each_node_of_a_subdivision_on_its_parent_triangle(tubes):
    m, fine = tubes
    X, Xf = np.asarray(m.points), np.asarray(fine.points)
    tri, w, gap = locate(Xf, X, m.triangles)
    assert gap.max() < 1e-10  # midpoints of chords lie on the parent triangles
    np.testing.assert_allclose(w.sum(1), 1.0, atol=1e-14)
    assert w.min() >= 0.0
    np.testing.assert_allclose(carried(X, m.triangles, tri, w), Xf, atol=1e-10)
    # a linear (affine) deformation is carried exactly to the subdivided nodes
    A = np.array([[1.1, 0.2, 0.0], [0.0, 0.9, 0.3], [0.1, 0.0, 1.2]])
    np.testing.assert_allclose(carried(X @ A.T + 1.0, m.triangles, tri, w), Xf @ A.T + 1.0,
                               atol=1e-10)


def test_bracket_interpolates_the_first_crossing_or_says_not_reached():
    assert bracket([0.0, 10.0, 30.0], 20.0) == (1, 0.5)
    assert bracket([0.0, 10.0, 30.0], 10.0) == (1, 0.0)
    assert bracket([0.0, 10.0, 5.0, 30.0], 20.0) == (2, 0.6)
    assert bracket([0.0, 10.0, 30.0], 31.0) is None


def test_a_tube_matches_itself_and_a_moved_copy_is_off_by_the_motion(tubes):
    m, fine = tubes
    X, Xf = np.asarray(m.points), np.asarray(fine.points)
    # a design "deformed" by a uniform stretch along z; the print's path passes through it
    stretch = lambda Y, s: Y * [1.0, 1.0, s]  # noqa: E731
    design_x = stretch(X, 1.2)
    path = np.stack([stretch(Xf, s) for s in (1.0, 1.1, 1.3)])
    bends = np.array([0.0, 10.0, 30.0])  # the path's bend angles, the design's is 20°
    mt = match_design(Xf, path, bends, [1.0, 2.0, 3.0], [1.0, 1.1, 1.3], X, design_x,
                      m.triangles, 20.0)
    assert mt.reached and mt.load_kPa == pytest.approx(2.5) and mt.bend_deg == pytest.approx(20.0)
    # halfway between stretches 1.1 and 1.3: exactly the design's stretch 1.2
    assert mt.rms_mm < 1e-10 and mt.max_mm < 1e-10
    # the same print 0.5 mm to the side: every point is 0.5 mm off
    moved = match_design(Xf, path + [0.5, 0.0, 0.0], bends, [1.0, 2.0, 3.0], [1.0] * 3, X,
                         design_x, m.triangles, 20.0)
    assert moved.rms_mm == pytest.approx(0.5, abs=1e-10)
    assert moved.max_mm == pytest.approx(0.5, abs=1e-10)
    # not reached: the closest (last) state is compared and the summary says so
    far = match_design(Xf, path, bends, [1.0, 2.0, 3.0], [1.0] * 3, X, design_x, m.triangles,
                       45.0)
    assert not far.reached and far.load_kPa == 3.0
    s = far.summary(24.0)
    assert s["reached"] is False and s["rms_over_length"] == pytest.approx(far.rms_mm / 24.0)
    assert not mt.past_pressure_maximum and s["past_pressure_maximum"] is False
    # a path followed past its bend maximum (30°, then 25°): not reached, the closest state
    # is the peak, not the last
    over = match_design(Xf, np.concatenate([path, path[1:2]]), [0.0, 10.0, 30.0, 25.0],
                        [1.0, 2.0, 3.0, 2.8], [1.0] * 4, X, design_x, m.triangles, 45.0)
    assert not over.reached and over.load_kPa == 3.0 and over.bend_deg == 30.0
    # a path through a pressure maximum (3 kPa, then 2.5 kPa): the 20° state at 2.75 kPa comes
    # after a higher pressure, so pressure control cannot reach it
    past = match_design(Xf, path, bends, [1.0, 3.0, 2.5], [1.0, 1.1, 1.3], X, design_x,
                        m.triangles, 20.0)
    assert past.reached and past.load_kPa == pytest.approx(2.75) and past.past_pressure_maximum
    # the path's slope dp/dV at the match over the initial one: 1 kPa per 0.1 first (the first
    # state is not inflated), 1 kPa per 0.2 at the 20° state's segment
    assert mt.path_stiffness_ratio == pytest.approx(0.5)


def test_shape_rule_finds_the_closest_blend_of_the_path(tubes):
    """`match_design(rule="shape")`: the least-RMS blend of consecutive states (closed form on
    each segment); a path that passes the design's shape finds it exactly, one that ends
    before it compares its last state, not reached; a bad rule is refused."""
    from jaxmorph.verify._match import closest_shape

    m, fine = tubes
    X, Xf = np.asarray(m.points), np.asarray(fine.points)
    B = np.array([[0.0, 0.0, 0.1], [0.0, 0.0, 0.05], [0.0, 0.02, 0.0]])  # shear along z
    u = Xf @ B.T  # affine: carried exactly from the coarse design mesh to the fine one
    design_x = X + 1.3 * (X @ B.T)
    s_path = [0.0, 0.5, 1.0, 1.5, 2.0]
    path = np.stack([Xf + s * u for s in s_path])
    # the closed form on the segment: s = 1.3 -> segment 2, w = 0.6, distance 0
    k, w, r = closest_shape(path, Xf + 1.3 * u)
    assert (k, w) == (2, pytest.approx(0.6, abs=1e-12)) and r < 1e-12
    flat = [0.0] * 5  # the tip does not turn: the bend rule has nothing to find
    mt = match_design(Xf, path, flat, [1, 2, 3, 4, 5], [1.0] * 5, X, design_x, m.triangles,
                      0.0, rule="shape")
    assert mt.reached and mt.load_kPa == pytest.approx(3.6, abs=1e-10) and mt.rms_mm < 1e-10
    short = match_design(Xf, path[:3], flat[:3], [1, 2, 3], [1.0] * 3, X, design_x,
                         m.triangles, 0.0, rule="shape")
    assert not short.reached and short.load_kPa == 3.0
    with pytest.raises(ValueError, match="rule must be one of"):
        match_design(Xf, path, flat, [1] * 5, [1.0] * 5, X, design_x, m.triangles, 0.0,
                     rule="volume")


def test_match_refuses_a_mesh_of_another_tube(tubes):
    m, fine = tubes
    other = np.asarray(fine.points) * [1.0, 1.0, 2.0]  # twice as long
    with pytest.raises(ValueError, match="does not lie on the design's reference surface"):
        match_design(other, other[None], [0.0], [1.0], [1.0], np.asarray(m.points),
                     np.asarray(m.points), m.triangles, 0.0)


def test_matched_load_recovers_the_load_of_a_print_matching_itself(tubes):
    """`verify.matched_load` (the load `jaxmorph refine` works at by default): a half-stiff
    print's "design" is its own pressure-controlled state at 3 kPa; following the print by
    volume control, the matched load is 3 kPa to the linear interpolation between the volume
    steps, where the two shapes agree."""
    from jaxmorph import materials, refine, verify

    m, _ = tubes
    X = np.asarray(m.points)
    c = X[np.asarray(m.triangles)].mean(1)
    phase = (c[:, 0] > 0).astype(int)
    ps, states, bend, _, _ = verify.inflate_pattern(m, phase, [1.5e-3, 3e-3], thickness=1.0)
    assert ps[-1] == pytest.approx(3e-3) and bend[-1] > 1.0  # it bends: the match is not trivial
    target = (X, np.asarray(states[-1].x), np.asarray(m.triangles), float(bend[-1]), 3.0, 1.0)
    mt = verify.matched_load(m, phase, target, thickness=1.0, pressure_kpa=6.0, steps=6,
                             rule="bend")
    assert mt.reached and not mt.past_pressure_maximum
    assert mt.bend_deg == pytest.approx(bend[-1], rel=1e-9)
    assert mt.load_kPa == pytest.approx(3.0, rel=0.02), mt.load_kPa
    assert mt.rms_mm < 0.01 * float(np.sqrt(np.mean(np.sum((states[-1].x - X) ** 2, 1))))
    assert 0.3 < mt.path_stiffness_ratio <= 1.0  # well below this tube's pressure maximum
    # with a design to match, the requested pressure only sizes the first step: asked for
    # 1.5 kPa, volume control goes on to the design's bend (3 kPa) instead of stopping there
    low = verify.matched_load(m, phase, target, thickness=1.0, pressure_kpa=1.5, steps=3,
                              rule="bend")
    assert low.reached and low.load_kPa == pytest.approx(3.0, rel=0.02), low.load_kPa
    # the shape rule on the same print: volume control stops once the distance to the design
    # has grown past its least value (ShapeStop); the closest shape is the 3 kPa state again
    from jaxmorph.verify._match import match_design as match
    stop = verify.ShapeStop(np.asarray(states[-1].x))
    ps2, st2, b2, _, _ = verify.inflate_pattern(m, phase, [1e-3, 2e-3], thickness=1.0,
                                                control="volume", until=stop)
    assert len(stop.rms) == len(st2) and np.argmin(stop.rms) < len(st2) - 2
    assert stop.rms[-1] >= (1 + verify.SHAPE_RISE) * min(stop.rms)  # it stopped for that
    sh = match(X, np.stack([np.asarray(s.x) for s in st2]), b2, 1e3 * ps2, np.ones(len(ps2)),
               X, np.asarray(states[-1].x), m.triangles, float(bend[-1]), rule="shape")
    assert sh.reached and sh.rule == "shape" and sh.summary(24.0)["rule"].startswith("closest")
    assert sh.load_kPa == pytest.approx(3.0, rel=0.02), sh.load_kPa
    assert sh.rms_mm <= mt.rms_mm * (1 + 1e-9) + 1e-12  # the least-RMS blend: never worse
    # matched_load (refine's load) under the same rule: the default (auto) picks it, this
    # design's tip turning less than BEND_RULE_MIN_DEG
    assert bend[-1] < verify.BEND_RULE_MIN_DEG and mt.rule == "bend"
    ms = verify.matched_load(m, phase, target, thickness=1.0, pressure_kpa=2.0, steps=2)
    assert ms.rule == "shape" and ms.reached and ms.load_kPa == pytest.approx(3.0, rel=0.02)
    # the converged path state nearest the match comes with it (refinement starts there)
    assert ms.state.x.shape == (m.n_nodes, 3) and not ms.past_volume_fold
    assert ms.state_pressure_kPa == pytest.approx(ms.load_kPa, rel=0.5)
    with pytest.raises(ValueError, match="match_rule must be one of"):
        verify.matched_load(m, phase, target, rule="closest")
    # refine's load: a given pressure as it is; no design recorded: the geometry's default
    meta = {"design": {"directory": None}}
    assert refine.verification_load(m, phase, meta, pressure_kpa=3.0) == {
        "pressure_kPa": 3.0, "source": "given", "control": "pressure"}
    geo = refine.verification_load(m, phase, meta, thickness=0.5)
    assert geo["source"] == "geometry"
    assert geo["pressure_kPa"] == pytest.approx(
        verify.default_pressure_kpa(m, 0.5, materials.SOFT))


def test_refine_holds_the_volume_of_a_matched_load_near_the_pressure_maximum(tubes, monkeypatch):
    """Where the print's pressure–volume path has gone flat (slope below
    `refine.LIMIT_POINT_SLOPE` of its initial value) or past its maximum, refinement holds the
    matched state's cavity volume (`control="auto"`), and refuses with `control="pressure"`;
    past a fold of the volume it refuses under either control."""
    from jaxmorph import refine, verify
    from jaxmorph.refine import _run

    m, _ = tubes
    meta = {"design": {"directory": "somewhere"}}
    X = np.asarray(m.points)
    monkeypatch.setattr(_run, "pattern_design", lambda meta: (X, X, m.triangles, 20.0, 60.0))
    load = lambda **k: refine.verification_load(m, np.zeros(m.n_elements, int), meta, **k)  # noqa: E731

    def fake(ratio, past=False, fold=False):
        return lambda *a, **k: verify.Match(True, 7.28, 1.63, 20.0, 20.0, 1.0, 2.0, X, X[:, 0],
                                             X, past, ratio, past_volume_fold=fold)

    monkeypatch.setattr(_run, "matched_load", fake(0.09))
    with pytest.raises(ValueError, match=r"flat top of its pressure–volume path \(dp/dV there "
                       r"is 9 % of its initial value"):
        load(control="pressure")
    lines = []
    held = load(progress=lines.append)
    assert held["control"] == "volume" and held["volume_ratio"] == 1.63
    assert "holding its cavity volume V/V0 = 1.630 (dp/dV there is 9 %" in lines[-1]
    monkeypatch.setattr(_run, "matched_load", fake(0.5, past=True))
    with pytest.raises(ValueError, match="only past its pressure maximum"):
        load(control="pressure")
    assert load()["control"] == "volume"
    # never reached, its largest bend past the maximum: the message says which
    monkeypatch.setattr(_run, "matched_load", lambda *a, **k: verify.Match(
        False, 7.28, 1.63, 19.0, 20.0, 1.0, 2.0, X, X[:, 0], X, True, 0.5))
    with pytest.raises(ValueError, match=r"never bends as far as the design \(20.00°\); its "
                       r"largest bend, 19.00°, lies past its pressure maximum"):
        load(control="pressure")
    monkeypatch.setattr(_run, "matched_load", fake(0.5, past=True, fold=True))
    for control in ("auto", "volume", "pressure"):
        with pytest.raises(ValueError, match="past a fold of its cavity volume"):
            load(control=control)
    monkeypatch.setattr(_run, "matched_load", fake(0.5))
    held = load()
    assert held["source"] == "matched" and held["pressure_kPa"] == 7.28
    assert held["control"] == "pressure" and held["matched"]["path_stiffness_ratio"] == 0.5
    assert load(control="volume")["control"] == "volume"
    with pytest.raises(ValueError, match="control must be one of"):
        load(control="arc")


def test_bend_peak_says_where_the_path_passed_its_largest_bend(tubes):
    from types import SimpleNamespace

    from jaxmorph.verify._pipeline import BEND_DROP_DEG, bend_peak

    m, _ = tubes
    X, T = np.asarray(m.points), np.asarray(m.triangles)
    bulge = X.copy()
    bulge[7] *= [1.5, 1.5, 1.0]  # past the peak one node bulges out, the rest moves rigidly
    R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    states = [SimpleNamespace(x=X * s) for s in (1.0, 1.1)] + [SimpleNamespace(x=bulge @ R.T * 1.1)]
    ps, vol = np.array([1e-3, 2e-3, 1.5e-3]), np.array([1.0, 1.2, 1.25])
    peak = bend_peak(X, T, states, [0.0, 30.0, 30.0 - BEND_DROP_DEG], ps, vol)
    assert peak["passed"] and peak["bend_deg"] == 30.0 and peak["pressure_kPa"] == 2.0
    assert peak["volume_ratio"] == 1.2
    around = [X[t].mean(0).round(3).tolist() for t in T if 7 in t]
    assert peak["localised_at_mm"] in around  # an element of the bulging node
    assert peak["area_growth_max"] > 0.1 and abs(peak["area_growth_median"]) < 1e-12
    # still bending at the end: not passed, no localisation reported
    up = bend_peak(X, T, states, [0.0, 10.0, 30.0], ps, vol)
    assert not up["passed"] and up["bend_deg"] == 30.0 and "localised_at_mm" not in up
