"""Shape objectives free of reference arc length and arbitrary target curves (issue 14, item 1).

Each new objective's gradient w.r.t. the node positions against central finite differences (a
small synthetic deformed state: no shell solve); the curve reader (a good file is resampled,
aligned and scaled; each bad file raises a clear error naming the file and line); a config
with a CSV curve builds a problem; the schema checks the new fields. Tiny meshes (n_circ 6)."""

import jax.numpy as jnp
import numpy as np
import pytest

from jaxmorph import design, mesh, shell, tube
from jaxmorph.design._curves import CURVE_POINTS, arc_length
from jaxmorph.testing import check_gradient

L, R = 24.0, 4.0
TINY = {"geometry": {"length": L, "radius": R, "n_circ": 6}}


@pytest.fixture(scope="module")
def tiny():
    m = mesh.closed_tube(L, R, n_circ=6)
    t = tube.Tube.from_mesh(m)
    X = np.asarray(m.points)
    # a synthetic deformed state: bent towards +x, slightly twisted, lengthened, and noisy
    k = np.radians(30.0) / L
    x = X.copy()
    x[:, 0] += 0.5 * k * X[:, 2] ** 2
    x[:, 2] *= 1.05
    x[:, 1] += 0.02 * X[:, 0] * X[:, 2] / L
    x += 0.05 * np.random.default_rng(0).normal(size=x.shape)
    curve = design.target_centreline("arc", 60.0, L, np.linspace(0, L, 65))
    return m, t, jnp.asarray(X), jnp.asarray(x), curve


def _rings(X, W):
    return np.stack([tube.order_ring(X, np.flatnonzero(row)) for row in W[1:]])


def _objectives(t, X, curve):
    W = np.asarray(t.sections.weights)
    ring = np.asarray(t.tip_ring)
    return {
        "sections": design.SectionTangents(_rings(X, W), W, curve, R),
        "curve": design.CurveDistance(W, curve),
        "tip": design.TipPosition(W[-1], curve[-1]),
        "tangent": design.TipTangent(ring, curve[-1] - curve[-2], R),
        "length": design.LengthChange(W, float(arc_length(curve)[-1])),
        "twist": design.TipTwist(ring, np.asarray(X)[ring], np.radians(20.0), R),
        "sum": design.tube_shape_objective(W, ring, X, curve, {"curve": 1.0, "tip": 0.5,
                                           "tangent": 2.0, "length": 1.0, "twist": 0.3},
                                           R, np.radians(20.0)),
    }


@pytest.mark.parametrize("name", ["curve", "tip", "tangent", "length", "twist", "sections",
                                  "sum"])
def test_gradient_of_each_objective_matches_finite_differences(tiny, name):
    m, t, X, x, curve = tiny
    J = _objectives(t, X, curve)[name]
    triads = jnp.zeros((m.n_nodes, 3, 3))

    def f(y):
        return J(shell.ShellState(x=y, triads=triads), None)

    assert float(f(x)) > 0
    res = check_gradient(f, x, n_directions=4, steps=(1e-3, 1e-4, 1e-5, 1e-6))
    assert res.passed(1e-6), f"{name}:\n{res}"


def test_objectives_have_their_closed_forms(tiny):
    m, t, X, _, _ = tiny
    triads = jnp.zeros((m.n_nodes, 3, 3))
    st = shell.ShellState(x=X, triads=triads)
    straight = np.linspace([0.0, 0, 0], [0.0, 0, L], 9)
    o = _objectives(t, X, straight)
    # the undeformed tube lies on a straight target of its own length: every term is zero
    for k in ("curve", "tip", "tangent", "length"):
        assert abs(float(o[k](st, None))) < 1e-20, k
    # free of reference arc length: sliding along the curve costs nothing in `curve`
    assert float(o["curve"](shell.ShellState(x=X.at[:, 2].multiply(0.7), triads=triads),
                            None)) < 1e-20
    # ... but a longer one is scored by `length` (½ ΔΛ²) and `tip`
    x = X.at[:, 2].multiply(1.1)
    assert float(o["length"](shell.ShellState(x=x, triads=triads), None)) == \
        pytest.approx(0.5 * (0.1 * L) ** 2)
    # a sideways shift of d: ½ d² in `curve` and `tip`
    xs = X + jnp.asarray([0.3, 0.0, 0.0])
    assert float(o["curve"](shell.ShellState(x=xs, triads=triads), None)) == pytest.approx(0.045)
    # tangent: ℓ² (1 − cos δ) for a tip tilted by δ; twist: ℓ² (1 − cos(θ − θ̂))
    from scipy.spatial.transform import Rotation

    Xn = np.asarray(X)
    ring = np.asarray(t.tip_ring)
    xt = Xn.copy()
    xt[ring] = Rotation.from_euler("y", 40.0, degrees=True).apply(Xn[ring] - [0, 0, L]) + [0, 0, L]
    st_t = shell.ShellState(x=jnp.asarray(xt), triads=triads)
    assert float(o["tangent"](st_t, None)) == pytest.approx(R ** 2 * (1 - np.cos(np.radians(40))))
    assert float(o["tangent"].angle(st_t.x)) == pytest.approx(40.0)
    xw = Xn.copy()
    xw[ring] = Rotation.from_euler("z", 50.0, degrees=True).apply(Xn[ring])
    st_w = shell.ShellState(x=jnp.asarray(xw), triads=triads)
    assert float(o["twist"](st_w, None)) == pytest.approx(R ** 2 * (1 - np.cos(np.radians(30))))
    s = o["sum"]
    parts = s.parts(st_w, None)
    assert float(s(st_w, None)) == pytest.approx(sum(w * float(parts[k])
                                                     for k, w in zip(s.names, s.weights)))
    with pytest.raises(ValueError, match="zero"):
        design.WeightedSum({"tip": o["tip"]}, {"tip": 0.0})
    # sections: 0 on the straight target; the whole tube tilted rigidly by δ about its base:
    # every section by δ, ℓ² (1 − cos δ); a pure sideways shear (sections stay horizontal while
    # the centroids follow a slanted line) costs the slant angle, while `curve` is zero
    assert abs(float(o["sections"](st, None))) < 1e-20
    xr = Rotation.from_euler("y", 25.0, degrees=True).apply(Xn)
    assert float(o["sections"](shell.ShellState(x=jnp.asarray(xr), triads=triads), None)) == \
        pytest.approx(R ** 2 * (1 - np.cos(np.radians(25.0))))
    slant = np.linspace([0.0, 0, 0], [0.2 * L, 0, L], 9)
    xsh = Xn + np.outer(Xn[:, 2] / L, [0.2 * L, 0, 0])
    o2 = _objectives(t, X, slant)
    st_sh = shell.ShellState(x=jnp.asarray(xsh), triads=triads)
    assert float(o2["curve"](st_sh, None)) < 1e-20
    np.testing.assert_allclose(o2["sections"].angles(st_sh.x), np.degrees(np.arctan(0.2)),
                               rtol=1e-12)


def _write(path, text):
    path.write_text(text)
    return path


def test_curve_reader_resamples_aligns_and_scales(tmp_path):
    # a quarter circle of radius 0.05 m in a tilted, shifted frame, metres, with a header
    th = np.linspace(0, np.pi / 2, 7)
    local = np.stack([0.05 * (1 - np.cos(th)), np.zeros_like(th), 0.05 * np.sin(th)], 1)
    from scipy.spatial.transform import Rotation

    Rm = Rotation.from_euler("xyz", [20.0, -35.0, 70.0], degrees=True)
    pts = Rm.apply(local) + [1.0, 2.0, -0.5]
    body = "\n".join(",".join(f"{v:.12g}" for v in p) for p in pts)
    f = _write(tmp_path / "quarter.csv", "# a quarter circle\nx,y,z\n" + body + "\n\n")
    raw = design.read_curve(f, units="m")
    assert raw.shape == (7, 3)
    assert np.allclose(raw, pts * 1000.0)
    c = design.prepare_curve(raw)
    assert c.shape == (CURVE_POINTS, 3)
    assert np.allclose(c[0], 0.0)
    t0 = (c[1] - c[0]) / np.linalg.norm(c[1] - c[0])
    assert np.allclose(t0, [0.0, 0.0, 1.0], atol=1e-12)
    seg = np.linalg.norm(np.diff(c, axis=0), axis=1)
    # equally spaced in arc length (a chord across one of the raw polyline's 5 corners is a
    # little shorter than its arc)
    assert np.sum(~np.isclose(seg, seg.max(), rtol=1e-9)) <= 5
    assert np.allclose(seg, seg.max(), rtol=2e-2)
    assert arc_length(c)[-1] == pytest.approx(arc_length(raw)[-1], rel=1e-3)
    # scale_to_length: arc length = the tube's length
    cs = design.prepare_curve(raw, length=L)
    assert arc_length(cs)[-1] == pytest.approx(L)
    # the same curve from a problem config (units cm: 5 cm radius) — whitespace columns
    f2 = _write(tmp_path / "quarter_cm.csv", "\n".join(" ".join(f"{v:.12g}" for v in p)
                                                       for p in pts * 100.0))
    o = design.builtin_problem("c-shape", overrides={
        **TINY, "objective": {"curve_file": str(f2), "units": "cm", "scale_to_length": True}
    }).objective
    g = design.target_curve(o, L)
    assert np.allclose(g, cs, atol=1e-9)
    # an aligned chord of the quarter circle: its end point is fixed by the geometry
    end = c[-1]
    chord = np.linalg.norm(end)
    assert chord == pytest.approx(50.0 * np.sqrt(2.0), rel=1e-3)


BAD_FILES = [
    ("x,y,z\n", "at least 2 points"),
    ("0,0,0\n", "at least 2 points"),
    ("0,0,0\n0,0,1,5\n", r"line 2: expected 3 columns"),
    ("0,0\n0,0,1\n", r"line 1: expected 3 columns"),
    ("x,y\n0,0,1\n0,0,2\n", r"line 1: the header has 2 columns"),
    ("0,0,0\n0,zero,1\n", r"line 2: not a number: 'zero'"),
    ("0,0,0\n0,0,nan\n", r"line 2: non-finite"),
    ("0,0,0\n0,0,inf\n0,0,2\n", r"line 2: non-finite"),
    ("1,2,3\n1,2,3\n1,2,3\n", "identical"),
    ("0,0,0\n0,0,1\n0,0,1\n0,1,1\n", r"line 3: point .* repeats the point before it \(line 2\)"),
]


@pytest.mark.parametrize("text,message", BAD_FILES)
def test_bad_curve_files_raise_clear_errors(tmp_path, text, message):
    f = _write(tmp_path / "bad.csv", text)
    with pytest.raises(ValueError, match=message) as e:
        design.read_curve(f)
    assert "bad.csv" in str(e.value)
    # a config naming the file fails at validation, with the same message
    with pytest.raises(ValueError, match=message):
        design.builtin_problem("c-shape", overrides={"objective": {"curve_file": str(f)}})


def test_missing_and_binary_curve_files(tmp_path):
    with pytest.raises(ValueError, match="nowhere.csv: no such curve file"):
        design.read_curve(tmp_path / "nowhere.csv")
    f = tmp_path / "bin.csv"
    f.write_bytes(b"\xff\xfe\x00\x81")
    with pytest.raises(ValueError, match="bin.csv: not a text"):
        design.read_curve(f)
    with pytest.raises(ValueError, match="units"):
        design.read_curve(tmp_path / "nowhere.csv", units="inch")


BAD_FIELDS = [
    ({"objective": {"units": "inch"}}, "objective.units"),
    ({"objective": {"scale_to_length": 1}}, "objective.scale_to_length"),
    ({"objective": {"match": "nearest"}}, "objective.match"),
    ({"objective": {"weight_tip": -1.0}}, "objective.weight_tip"),
    ({"objective": {"weight_curve": 0.0, "weight_tip": 0, "weight_tangent": 0,
                    "weight_length": 0}}, "objective.weight_curve"),
    ({"objective": {"curve": [[0, 0, 0], [0, 0, 0]]}}, "objective.curve"),
    ({"objective": {"curve": [[0, 0, 0], [0, 0, 1], [0, 0, 1]]}}, r"objective\.curve, point 2"),
    ({"objective": {"curve": [[0, 0, 0], [0, 0, float("nan")]]}}, "objective.curve"),
    ({"objective": {"curve": [[0, 0, 0], [0, 1]]}}, "objective.curve"),
    ({"objective": {"curve": [[0, 0, 0], [0, 0, 1]], "curve_file": "c.csv"}},
     "objective.curve_file"),
    ({"objective": {"twist_deg": "none"}}, "objective.twist_deg"),
    ({"objective": {"twist_deg": float("inf")}}, "objective.twist_deg"),
    ({"objective": {"twist_deg": 0.0, "match": "arc_length"}}, "objective.twist_deg"),
]


@pytest.mark.parametrize("bad,field", BAD_FIELDS)
def test_new_objective_fields_are_validated(bad, field):
    with pytest.raises(ValueError, match=field.replace(".", r"\.") if "\\" not in field else field):
        design.builtin_problem("c-shape", overrides=bad)


def test_config_with_a_csv_curve_builds_a_problem(tmp_path):
    """A TOML config naming a CSV curve (relative to the TOML's folder) builds the curve score;
    the example in examples/ is such a file."""
    import shutil
    from pathlib import Path

    ex = Path(__file__).resolve().parents[1] / "examples"
    shutil.copy(ex / "target_curve.csv", tmp_path / "target_curve.csv")
    cfg = tmp_path / "custom.toml"
    cfg.write_text("""
name = "custom-curve"
[geometry]
length = 24.0
radius = 4.0
n_circ = 6
[objective]
kind = "centreline"
curve_file = "target_curve.csv"
units = "mm"
scale_to_length = true
weight_tangent = 2.0
""")
    p = design.load_problem(cfg)
    assert Path(p.objective["curve_file"]).parent == tmp_path
    b = p.build()
    assert isinstance(b.objective, design.WeightedSum)
    assert b.objective.names == ("curve", "tip", "tangent", "length")
    assert b.objective.weights == (1.0, 1.0, 2.0, 1.0)
    cd = b.objective.terms[0]
    g = np.asarray(cd.curve)
    assert np.allclose(g[0], 0.0) and arc_length(g)[-1] == pytest.approx(24.0)
    X = jnp.asarray(b.mesh.points)
    st = shell.ShellState(x=X, triads=jnp.zeros((b.mesh.n_nodes, 3, 3)))
    assert np.isfinite(float(b.objective(st, None))) and float(b.objective(st, None)) > 0
    # the signature records the curve's content: editing the file makes another problem
    h0 = design.problem_signature(p)["hash"]
    (tmp_path / "target_curve.csv").write_text("0,0,0\n0,0,10\n3,0,20\n")
    assert design.problem_signature(p)["hash"] != h0
    # the former arc-length match is still available
    q = design.problem_from_dict({**TINY, "objective": {"kind": "centreline", "match": "arc_length",
                                                         "curve": "arc", "angle_deg": 60.0}})
    assert isinstance(q.build().objective, design.CentrelineTarget)


def test_centreline_twist_target_scores_the_tip_frame():
    """`twist_deg` (default "free": not scored) adds `TipTwist` to the centreline score: the
    tip frame, not only its tangent. Its value at a rigid twist of the tip ring is the closed
    form `w ℓ² (1 − cos(θ − θ̂))`; the twist case refuses it (its target is `angle_deg`)."""
    free = design.builtin_problem("c-shape", overrides=TINY).build().objective
    assert "twist" not in free.names
    over = {**TINY, "objective": {"twist_deg": 10.0, "weight_twist": 2.0}}
    b = design.builtin_problem("c-shape", overrides=over).build()
    assert b.objective.names[-1] == "twist" and b.objective.weights[-1] == 2.0
    term = b.objective.terms[-1]
    assert float(term.target) == pytest.approx(np.radians(10.0))
    X = np.asarray(b.mesh.points)
    ring = np.asarray(term.ring)
    c = X[ring].mean(0)
    th = np.radians(25.0)  # the tip ring turned by 25° about the axis (+z) through its centre
    R = np.array([[np.cos(th), -np.sin(th), 0], [np.sin(th), np.cos(th), 0], [0, 0, 1]])
    x = X.copy()
    x[ring] = (X[ring] - c) @ R.T + c
    assert float(term.angle(jnp.asarray(x))) == pytest.approx(th, rel=1e-10)
    ell = term.scale
    assert float(term(shell.ShellState(x=jnp.asarray(x), triads=None), None)) == pytest.approx(
        ell ** 2 * (1 - np.cos(np.radians(15.0))), rel=1e-10)
    with pytest.raises(ValueError, match="twist kind"):
        design.builtin_problem("twist", overrides={"objective": {"twist_deg": 5.0}})


def test_builtin_cases_use_the_curve_score():
    for case in ("c-shape", "s-shape", "c-shape-3d", "twist"):
        b = design.builtin_problem(case, overrides=TINY).build()
        assert isinstance(b.objective, design.WeightedSum), case
        assert ("twist" in b.objective.names) == (case == "twist")
        g = np.asarray(b.objective.terms[0].curve)
        assert np.allclose(g[0], 0.0) and arc_length(g)[-1] == pytest.approx(L, rel=1e-4)


def test_bending_start_lays_fibres_along_the_target_bends():
    """`design.initial = "bending"` (and `"bending-mirror"`): the two-sided layout along the
    target curve — for the C
    (bending towards +x) fibres along the axis on the +x generator and around it on −x, for
    the S the mirrored pair (the layout of benchmarks/reachable_s.py), for a curve given as
    points in another plane the same layout turned with it; the start point of the evaluator;
    and a clear error where there is no curve to follow."""
    from jaxmorph.design import bending_start

    m = mesh.closed_tube(L, R, n_circ=8)
    X = np.asarray(m.points)
    phi = np.arctan2(X[:, 1], X[:, 0])
    c = design.builtin_problem("c-shape", overrides=TINY).objective
    th = bending_start(c, L, X)
    np.testing.assert_allclose(th, np.pi / 4 * (1 - np.cos(phi)), atol=1e-12)
    line0 = np.asarray(m.node_sets["line_0"])
    line180 = np.asarray(m.node_sets["line_180"])
    assert np.allclose(th[line0], 0.0) and np.allclose(th[line180], np.pi / 2)
    # the mirror layout: the same fibres on the bend's inside and outside, helices of opposite
    # hand on its flanks — its own mirror image in the bending plane (y -> -y: θ -> -θ)
    thm = bending_start(c, L, X, mirror=True)
    np.testing.assert_allclose(thm, np.pi / 4 * (1 - np.cos(phi)) * np.sign(np.sin(phi)),
                               atol=1e-12)
    mirror = np.array([np.argmin(np.linalg.norm(X - x * [1, -1, 1], axis=1)) for x in X])
    flank = np.abs(np.sin(phi)) > 1e-9
    np.testing.assert_allclose(thm[mirror][flank], -thm[flank], atol=1e-12)
    assert np.allclose(np.cos(2 * thm[line180]), -1.0)  # ±90°: the one hoop fibre
    s = design.builtin_problem("s-shape", overrides=TINY).objective
    first = X[:, 2] < L / 2
    off = np.abs(X[:, 2] - L / 2) > 1e-9  # the inflection's own ring may take either side
    np.testing.assert_allclose(bending_start(s, L, X)[off],
                               np.where(first, np.pi / 4 * (1 - np.cos(phi)),
                                        np.pi / 4 * (1 + np.cos(phi)))[off], atol=1e-12)
    # the C's curve turned by 90° about the axis (bending towards +y): φ₀ = 90°
    pts = np.asarray(design.target_curve(c, L)) @ np.array([[0, 1, 0], [-1, 0, 0], [0, 0, 1.0]])
    turned = {**c, "curve": pts.tolist()}
    np.testing.assert_allclose(bending_start(turned, L, X),
                               np.pi / 4 * (1 - np.cos(phi - np.pi / 2)), atol=1e-3)
    p = design.builtin_problem("c-shape", overrides={**TINY, "design": {"initial": "bending"}})
    ev = design.DesignEvaluator(p)
    a = np.asarray(ev.tensor(ev.x0))  # fibre on +x along the axis (e1 = z), on −x around it
    n0, n180 = (np.asarray(ev.built.mesh.node_sets[k])[2] for k in ("line_0", "line_180"))
    assert a[n0, 2, 2] == pytest.approx(1.0) and a[n180, 2, 2] == pytest.approx(0.0, abs=1e-12)
    with pytest.raises(ValueError, match="design.initial: 'bending' .* needs objective.kind"):
        design.builtin_problem("twist", overrides={"design": {"initial": "bending"}})
    straight = {**c, "curve": [[0, 0, 0], [0, 0, 10.0], [0, 0, 20.0]]}
    with pytest.raises(ValueError, match="the target curve is straight"):
        bending_start(straight, L, X)
