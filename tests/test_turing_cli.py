"""Turing stage, files: design directory round trip, mesh subdivision, `jaxmorph pattern DIR`
(pattern directory contents), `jaxmorph pattern study` parser, bad input."""

import json

import numpy as np
import pytest

from jaxmorph import mesh, turing as T
from jaxmorph.cli import build_parser, main
from jaxmorph.io import load_bundle, read_mesh, save_bundle


def test_design_directory_round_trip_fibre_and_tensor(tmp_path):
    tube = mesh.closed_tube(length=20.0, n_circ=12)
    f = np.asarray(T.helical_fibres(tube, np.radians(30.0)))
    T.write_design(tmp_path / "d1", tube, fibre=3.0 * f, metadata={"case": "helix"})
    m, fib, meta = T.read_design(tmp_path / "d1")
    np.testing.assert_allclose(fib, f, atol=1e-12)  # normalised
    assert meta["case"] == "helix" and m.n_nodes == tube.n_nodes
    # only `a` given: the principal eigenvector is the fibre (up to sign)
    a = np.einsum("ni,nj->nij", f, f)
    T.write_design(tmp_path / "d2", tube, a=a)
    _, fib2, _ = T.read_design(tmp_path / "d2")
    np.testing.assert_allclose(np.abs(np.sum(fib2 * f, axis=1)), 1.0, atol=1e-10)
    # on the wall the helix makes 30° with the axis (end rings excluded: their node normals
    # lean towards the caps)
    wall = np.asarray(tube.node_sets["line_0"])[1:-1]
    np.testing.assert_allclose(f[wall, 2], np.cos(np.radians(30.0)), atol=1e-6)


def test_design_directory_errors(tmp_path):
    with pytest.raises(ValueError, match="not a directory"):
        T.read_design(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="design.npz"):
        T.read_design(tmp_path / "empty")
    sheet = mesh.flat_sheet(1.0, 1.0, 2, 2)
    save_bundle(tmp_path / "nofib" / "design.npz", sheet, {"thickness": np.ones(9)})
    with pytest.raises(ValueError, match="'fibre'"):
        T.read_design(tmp_path / "nofib")
    with pytest.raises(ValueError, match="shape"):
        T.write_design(tmp_path / "bad", sheet, fibre=np.ones((4, 3)))
    assert main(["pattern", str(tmp_path / "empty"), "-o", str(tmp_path / "o")]) == 1


def test_subdivide_preserves_area_sets_and_fibres():
    tube = mesh.closed_tube(length=20.0, n_circ=12)
    f = np.asarray(T.helical_fibres(tube, 0.4))
    fine, ff = T.subdivide(tube, f)
    assert fine.n_elements == 4 * tube.n_elements
    assert float(mesh.surface_area(fine)) == pytest.approx(float(mesh.surface_area(tube)),
                                                          rel=1e-12)  # midpoints on chords
    mesh.check_mesh(np.asarray(fine.points), np.asarray(fine.triangles))
    assert fine.closed
    np.testing.assert_allclose(np.linalg.norm(ff, axis=1), 1.0, atol=1e-12)
    n_ring = len(tube.node_sets["base_ring"])
    assert len(fine.node_sets["base_ring"]) == 2 * n_ring  # ring edges gain their midpoints
    assert len(fine.element_sets["wall"]) == 4 * len(tube.element_sets["wall"])


@pytest.fixture(scope="module")
def pattern_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("pattern")
    sheet = mesh.flat_sheet(20.0, 20.0, 40, 40)  # 2 × 2 model units at the default 10 mm
    T.write_design(root / "design", sheet, fibre=np.tile([1.0, 0.0, 0.0], (sheet.n_nodes, 1)))
    rc = main(["pattern", str(root / "design"), "-o", str(root / "out"), "--quiet"])
    assert rc == 0
    return root, sheet


def test_pattern_directory_contents(pattern_dir):
    root, sheet = pattern_dir
    out = root / "out"
    for name in ("pattern.npz", "pattern.vtu", "pattern_unrolled.png", "s5_histogram.png",
                 "stats.json"):
        assert (out / name).stat().st_size > 0, name
    b = load_bundle(out / "pattern.npz")
    n, m = sheet.n_nodes, sheet.n_elements
    assert b.fields["U"].shape == (n,) and b.fields["V"].shape == (n,)
    assert b.fields["phase"].shape == (m,) and b.fields["phase"].dtype == np.int32
    assert set(np.unique(b.fields["phase"])) == {0, 1}
    sf = b.fields["stiff_fraction"]
    assert sf.shape == (m,) and sf.min() >= 0.0 and sf.max() <= 1.0
    np.testing.assert_allclose(b.fields["fibre"], np.tile([1.0, 0.0, 0.0], (n, 1)))
    np.testing.assert_array_equal(np.asarray(b.mesh.triangles), np.asarray(sheet.triangles))
    area = np.asarray(mesh.triangle_areas(b.mesh.points, b.mesh.triangles))
    assert abs(area[b.fields["phase"] == 1].sum() / area.sum() - 0.5) < 0.01
    meta = b.metadata
    assert meta["model"]["eq12_reading"] == "lateral"
    assert meta["model"]["length_unit_mm"] == 10.0
    assert meta["threshold"]["target_fraction"] == 0.5
    assert meta["steps"] > 0 and meta["time_stepping"]["converged"]
    s5 = meta["s5"]
    assert s5["order_parameter"] > 0.9 and 3.6 < s5["stripe_period_mm"] < 4.2
    stats = json.loads((out / "stats.json").read_text())
    assert stats["s5"]["order_parameter"] == pytest.approx(s5["order_parameter"])
    vtu, pd, cd = read_mesh(out / "pattern.vtu")
    assert {"U", "V"} <= set(pd) and "phase" in cd


def test_pattern_help_names_both_forms(capsys):
    with pytest.raises(SystemExit):
        build_parser().parse_args(["pattern", "--help"])
    text = capsys.readouterr().out
    assert "pattern DIR -o OUT" in text and "pattern study -o OUT" in text
    args = build_parser().parse_args(["pattern", "study", "-o", "x", "--quick"])
    assert args.target == "study" and args.quick


def test_study_cases_change_the_named_parameters():
    base = T.TuringModel()
    cases = T.study_cases(base)
    assert list(cases) == ["a_original", "b_smaller_w", "c_larger_w", "d_smaller_b_u"]
    assert cases["b_smaller_w"].diffusion.w < base.diffusion.w < cases["c_larger_w"].diffusion.w
    assert cases["d_smaller_b_u"].kinetics.b_u < base.kinetics.b_u
    assert cases["d_smaller_b_u"].diffusion.w == base.diffusion.w
    for m in cases.values():  # every panel keeps a homogeneous state inside the clamps
        T.homogeneous_state(m.kinetics)


def test_connectivity_spanning_share_between_two_ends():
    """Closed forms on a 4 × 1 sheet: stripes along x span x = 0 → 4, stripes across x do
    not (except a phase that touches both ends)."""
    sheet = mesh.flat_sheet(4.0, 1.0, 16, 4)
    op = T.surface_operator(sheet, np.tile([1.0, 0.0, 0.0], (sheet.n_nodes, 1)))
    c = np.asarray(sheet.points)[np.asarray(sheet.triangles)].mean(axis=1)
    ends = (np.asarray(sheet.node_sets["x0"]), np.asarray(sheet.node_sets["x1"]))
    along = (c[:, 1] < 0.5).astype(np.int32)  # stiff lower half, soft upper half: both span
    r = T.connectivity(op.triangles, along, op.areas, ends=ends)
    assert r["stiff"]["spanning_share"] == 1.0 and r["soft"]["spanning_share"] == 1.0
    across = ((c[:, 0] // 1.0) % 2 == 0).astype(np.int32)  # x in [0,1), [2,3) stiff
    r = T.connectivity(op.triangles, across, op.areas, ends=ends)
    assert r["stiff"]["components"] == 2 and r["soft"]["components"] == 2
    assert r["stiff"]["spanning_share"] == 0.0 and r["soft"]["spanning_share"] == 0.0
    # a stiff bar along y = 0.5 broken by one soft column: neither half spans; soft joins
    bar = ((np.abs(c[:, 1] - 0.5) < 0.25) & (np.abs(c[:, 0] - 2.0) > 0.25)).astype(np.int32)
    r = T.connectivity(op.triangles, bar, op.areas, ends=ends)
    assert r["stiff"]["components"] == 2 and r["stiff"]["spanning_share"] == 0.0
    assert r["soft"]["components"] == 1 and r["soft"]["spanning_share"] == 1.0
    assert "spanning_share" not in T.connectivity(op.triangles, bar, op.areas)["stiff"]
    with pytest.raises(ValueError, match="pair"):
        T.connectivity(op.triangles, bar, op.areas, ends=(ends[0],))
    with pytest.raises(ValueError, match=r"ends\[1\].*outside"):
        T.connectivity(op.triangles, bar, op.areas, ends=(ends[0], np.array([10**6])))
    with pytest.raises(ValueError, match=r"ends\[0\].*integer"):
        T.connectivity(op.triangles, bar, op.areas, ends=(np.array([0.5]), ends[1]))


def test_study_panel_d_breaks_the_stiff_phase_with_equal_anisotropy(tmp_path):
    """Figure S2 (d) on the quick tube section: with Eq. 12 as printed and l_u = l_v = 8 (U
    and V equally anisotropic), b_u − 0.02 moves F* from 0.50 to 0.40 F_max and the stiff
    stripes break: less of the stiff phase spans the tube end to end and more stiff
    components; the soft phase joins into fewer, larger components. (With the default lateral
    reading, l = 0.1, the stripes stay unbroken: spanning 1.0 / 1.0 in both panels; see
    benchmarks/README.md.)"""
    base = T.TuringModel(diffusion=T.Diffusion(l_u=8.0, l_v=8.0, reading="literal"))
    table = T.study(tmp_path, quick=True, base=base, panels=("a_original", "d_smaller_b_u"))
    a, d = table["panels"]["a_original"], table["panels"]["d_smaller_b_u"]
    assert a["F_star_over_F_max"] == pytest.approx(0.496, abs=1e-3)
    assert d["F_star_over_F_max"] == pytest.approx(0.396, abs=1e-3)
    assert a["order_parameter"] > 0.9  # panel (a): stripes along the helix
    assert a["stiff_spanning_share"] > 0.95  # ... that run end to end
    assert d["stiff_spanning_share"] < 0.8 * a["stiff_spanning_share"]
    assert d["stiff_components"] > a["stiff_components"]
    assert d["soft_components"] < a["soft_components"]
    assert d["soft_largest_share"] > a["soft_largest_share"]
    assert d["soft_spanning_share"] >= a["soft_spanning_share"]
    assert d["natural_stiff_fraction"] < a["natural_stiff_fraction"] - 0.03  # U > U*
    saved = json.loads((tmp_path / "study.json").read_text())
    assert saved["panels"]["d_smaller_b_u"]["stiff_spanning_share"] == d["stiff_spanning_share"]
    stats = json.loads((tmp_path / "d_smaller_b_u" / "stats.json").read_text())
    assert stats["s5"]["connectivity"]["stiff"]["spanning_share"] == d["stiff_spanning_share"]
    assert (tmp_path / "study.png").stat().st_size > 0
    with pytest.raises(ValueError, match="panels"):
        T.study(tmp_path / "x", quick=True, panels=("e_unknown",))


def test_model_from_metadata_inverts_model_metadata():
    m = T.TuringModel(kinetics=T.Kinetics(b_u=-0.1), diffusion=T.Diffusion(l_u=0.05, l_v=0.2,
                      w=0.07, reading="literal"), length_unit=7.5)
    back = T.model_from_metadata({"model": T.model_metadata(m)})
    assert T.model_metadata(back) == T.model_metadata(m)
    with pytest.raises(ValueError, match="Turing model"):
        T.model_from_metadata({"kind": "pattern"})


def test_pattern_refine_auto_resolves_the_stripe_period(tmp_path):
    """`jaxmorph pattern --refine auto` (the default) subdivides until the mesh has at least 6
    edges per expected stripe period: the fewest levels k with edge / 2^k <= period / 6."""
    from jaxmorph.cli._pattern import _resolution

    args = build_parser().parse_args(["pattern", "D", "-o", "x"])
    assert args.refine == "auto"
    assert build_parser().parse_args(["pattern", "D", "-o", "x", "--refine", "2"]).refine == 2
    with pytest.raises(SystemExit):
        build_parser().parse_args(["pattern", "D", "-o", "x", "--refine", "-1"])
    m = mesh.closed_tube(40.0, 5.0, n_circ=8)
    T.write_design(tmp_path, m, fibre=np.asarray(T.helical_fibres(m, 0.0)))
    model = T.TuringModel()
    x = np.asarray(m.points)[np.asarray(m.triangles)]
    edge = float(np.linalg.norm(x - x[:, [1, 2, 0]], axis=-1).mean())
    period = T.expected_period(model)
    k, warning = _resolution(tmp_path, model, "auto")
    assert edge / 2.0**k <= period / 6.0 < edge / 2.0**(k - 1) and k >= 1
    assert warning is None and k == T.refine_levels(m, model)
    assert _resolution(tmp_path, model, k) == (k, None)
    assert f"add --refine {k}" in _resolution(tmp_path, model, k - 1)[1]


def test_default_anisotropy_forms_aligned_stripes_on_the_quick_c_layout(tmp_path):
    # The pattern stage's default l (turing.PATTERN_L = 0.05) on the quick C-shape tube's
    # two-sided bending layout (what its designs resemble): stripes along the fibres. With the
    # former default 0.1 the same run is poorly aligned (order 0.64, period 9.3 mm), and on the
    # optimised C and S designs no pattern forms at all (benchmarks/README.md, "The pattern
    # stage's defaults"); the Figure S2 study keeps its 0.1.
    from jaxmorph import design
    from jaxmorph.design._problem import bending_start

    p = design.builtin_problem("c-shape", quick=True)
    b = p.build()
    theta = bending_start(p.objective, p.geometry["length"], np.asarray(b.mesh.points))
    f = np.asarray(b.frames)
    T.write_design(tmp_path / "d", b.mesh,
                   fibre=np.cos(theta)[:, None] * f[:, 0] + np.sin(theta)[:, None] * f[:, 1])
    order = {}
    for name, extra in (("default", []), ("0.1", ["--l", "0.1"])):
        out = tmp_path / name
        assert main(["pattern", str(tmp_path / "d"), "-o", str(out), "--refine", "2",
                     "--quiet"] + extra) == 0
        s5 = json.loads((out / "stats.json").read_text())["s5"]
        order[name] = s5["order_parameter"]
        if name == "default":
            assert s5["order_parameter"] > 0.85 and s5["fraction_within_15deg"] > 0.8, s5
            assert 3.5 < s5["stripe_period_mm"] < 5.0, s5
            meta = json.loads((out / "stats.json").read_text())["model"]["diffusion"]
            assert meta["l_u"] == meta["l_v"] == T.PATTERN_L == 0.05
    assert order["0.1"] < order["default"] - 0.15, order
    assert float(T.STUDY_BASE.diffusion.l_u) == 0.1
