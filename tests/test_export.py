"""Printable output: thickened per-material solids are closed and consistently oriented, their
volumes are the closed-form ones and add up to the whole shell, STL/3MF round trips, and
`jaxmorph export` on a pattern directory made by the Turing stage."""

import json

import numpy as np
import pytest

from jaxmorph import export as E, mesh, turing as T
from jaxmorph.cli import main
from jaxmorph.io import save_bundle


def _checker(m, cell=1.0):
    c = np.asarray(m.points)[np.asarray(m.triangles)].mean(1)
    return ((np.floor(c[:, 0] / cell) + np.floor(c[:, 1] / cell)) % 2).astype(int)


def test_flat_checkerboard_bodies_closed_and_exact_volume():
    """Flat sheet, checkerboard phase (cells touching at single nodes): each body watertight
    (edge-manifold after splitting the touching nodes) and its volume exactly area × t."""
    s = mesh.flat_sheet(3.0, 2.0, 6, 4)
    X, Tr = np.asarray(s.points), np.asarray(s.triangles)
    ph = _checker(s)
    t = 0.3
    bodies = E.material_bodies(X, Tr, ph, t)
    area = np.asarray(mesh.triangle_areas(s.points, s.triangles))
    for k, name in enumerate(("soft", "stiff")):
        b = bodies[name]
        assert b.watertight(), name
        assert b.volume == pytest.approx(area[ph == k].sum() * t, rel=1e-12)
        # outward: the top skin's normals point along +z (the sheet's normal)
        p = b.vertices[b.faces]
        n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
        zc = p[:, :, 2].mean(1)
        assert np.all(n[zc > t / 2 - 1e-12, 2] > 0) and np.all(n[zc < -t / 2 + 1e-12, 2] < 0)
    whole = E.thicken(X, Tr, t)
    assert whole.watertight() and whole.volume == pytest.approx(6.0 * t, rel=1e-12)


def test_closed_tube_stripes_bodies_add_up_to_the_shell():
    """Closed tube with helical stripes: both bodies closed, their volumes add up to the
    thickened shell's, which is area × t to 0.1 % (mitred offset at the cap edges; measured
    0.008 % at n_circ = 24), and the interface walls are shared (conformal)."""
    tube = mesh.closed_tube(length=20.0, radius=5.0, n_circ=24)
    X, Tr = np.asarray(tube.points), np.asarray(tube.triangles)
    uv = np.asarray(tube.uv)[Tr].mean(1)
    ph = (np.sin(2 * np.pi * (uv[:, 0] + uv[:, 1]) / 6.0) > 0).astype(int)
    t = 0.2
    bodies = E.material_bodies(X, Tr, ph, t)
    whole = E.thicken(X, Tr, t)
    assert whole.watertight() and all(b.watertight() for b in bodies.values())
    assert sum(b.volume for b in bodies.values()) == pytest.approx(whole.volume, rel=1e-12)
    assert whole.volume == pytest.approx(float(mesh.surface_area(tube)) * t, rel=1e-3)
    # conformal: the interface walls of one body are those of the other, reversed
    def walls(b):
        nu = len(b.vertices) // 2
        f = b.faces
        side = np.any(f < nu, axis=1) & np.any(f >= nu, axis=1)
        return {tuple(np.round(np.sort(b.vertices[tri], axis=0).ravel(), 9)) for tri in f[side]}
    assert walls(bodies["soft"]) == walls(bodies["stiff"])  # closed surface: no free boundary


def test_stl_and_3mf_round_trip(tmp_path):
    s = mesh.flat_sheet(2.0, 1.0, 4, 2)
    X, Tr = np.asarray(s.points), np.asarray(s.triangles)
    bodies = E.material_bodies(X, Tr, _checker(s, 0.5), 0.25)
    b = bodies["stiff"]
    E.write_stl(tmp_path / "b.stl", b.vertices, b.faces)
    tri, nrm = E.read_stl(tmp_path / "b.stl")
    np.testing.assert_allclose(tri, b.vertices[b.faces], atol=1e-6)  # float32
    np.testing.assert_allclose(np.linalg.norm(nrm, axis=1), 1.0, atol=1e-6)
    V, F = E.weld(tri)
    assert E.signed_volume(V, F) == pytest.approx(b.volume, rel=1e-5)
    E.write_3mf(tmp_path / "p.3mf", bodies)
    back = E.read_3mf(tmp_path / "p.3mf")
    assert set(back) == {"soft", "stiff"}
    for name, (V3, F3, mat) in back.items():
        assert mat == name
        np.testing.assert_allclose(V3, bodies[name].vertices, rtol=1e-8, atol=1e-9)
        np.testing.assert_array_equal(F3, bodies[name].faces)
    (tmp_path / "bad.stl").write_bytes(b"x" * 90)
    with pytest.raises(ValueError, match="binary STL"):
        E.read_stl(tmp_path / "bad.stl")


@pytest.fixture(scope="module")
def pattern_dir(tmp_path_factory):
    """A real pattern directory: the Turing stage on a synthetic design (constant fibres on a
    flat 20 mm sheet, 3200 triangles, 2 × 2 model units at the default 10 mm)."""
    root = tmp_path_factory.mktemp("pat")
    sheet = mesh.flat_sheet(20.0, 20.0, 40, 40)
    run = T.run_pattern(sheet, np.tile([1.0, 0.0, 0.0], (sheet.n_nodes, 1)))
    T.write_pattern(root / "pattern", run, T.TuringModel())
    return root, sheet, np.asarray(run["thresholded"].phase)


def test_export_cli_on_pattern_directory(pattern_dir, capsys):
    root, sheet, phase = pattern_dir
    out = root / "print"
    assert main(["export", str(root / "pattern"), "-o", str(out), "--thickness", "0.5"]) == 0
    man = json.loads((out / "export.json").read_text())
    assert man["units"] == "mm" and man["thickness_mm"] == 0.5
    for f in ("soft.stl", "stiff.stl", "shell.stl", "pattern.3mf"):
        assert (out / f).stat().st_size > 84, f
    area = np.asarray(mesh.triangle_areas(sheet.points, sheet.triangles))
    for k, name in enumerate(("soft", "stiff")):
        assert man["bodies"][name]["watertight"]
        assert man["bodies"][name]["volume_mm3"] == pytest.approx(area[phase == k].sum() * 0.5,
                                                                  rel=1e-9)
    assert man["total_volume_mm3"] == pytest.approx(400.0 * 0.5, rel=1e-9)
    tri, _ = E.read_stl(out / "stiff.stl")
    assert len(tri) == man["bodies"]["stiff"]["triangles"]
    assert "watertight True" in capsys.readouterr().out
    # layer images are off by default: no layers/, no layers entry, the same files
    assert "layers" not in man and not (out / "layers").exists()
    assert man["files"] == ["soft.stl", "stiff.stl", "shell.stl", "pattern.3mf", "export.json"]


def test_export_bad_input(tmp_path, pattern_dir):
    root, sheet, _ = pattern_dir
    with pytest.raises(ValueError, match="pattern.npz"):
        E.export_pattern(tmp_path / "missing", tmp_path / "o")
    with pytest.raises(ValueError, match="thickness"):
        E.export_pattern(root / "pattern", tmp_path / "o", thickness=0.0)
    with pytest.raises(ValueError, match="formats"):
        E.export_pattern(root / "pattern", tmp_path / "o", formats=("obj",))
    save_bundle(tmp_path / "p2" / "pattern.npz", sheet, {"phase": np.full(sheet.n_elements, 2)})
    with pytest.raises(ValueError, match="only 0"):
        E.export_pattern(tmp_path / "p2", tmp_path / "o")
    save_bundle(tmp_path / "p3" / "pattern.npz", sheet, {"U": np.zeros(sheet.n_nodes)})
    with pytest.raises(ValueError, match="'phase'"):
        E.read_pattern(tmp_path / "p3")
    assert main(["export", str(tmp_path / "missing"), "-o", str(tmp_path / "o")]) == 1


# --------------------------------------------------------------------------------------------
# Layer images (grayscale DLP). Accuracy bound of pixel-centre sampling (derived in
# jaxmorph/export/_layers.py): |pixel area − area| ≤ (p/2)(P_u + P_v) + O(p²) ≤ p · P for a
# cross-section of perimeter P, p the pixel size; the voxel volume adds the mid-plane sampling
# error h · TV(A) of the area A along the build axis.

_FRAME = {"z": [0, 1, 2], "x": [1, 2, 0], "y": [2, 0, 1]}  # (u, v, w) in model indices


def _annulus_prism(n, r_out, r_in, length, phi):
    """A closed prism along z over the regular n-gon annulus (circumradii r_out > r_in, first
    vertex at angle phi), z in [0, length]; outward faces."""
    a = phi + 2 * np.pi * np.arange(n) / n
    ring = lambda r, z: np.stack([r * np.cos(a), r * np.sin(a), np.full(n, z)], 1)
    V = np.concatenate([ring(r_out, 0), ring(r_out, length), ring(r_in, 0), ring(r_in, length)])
    k, k1 = np.arange(n), (np.arange(n) + 1) % n
    ob, ot, ib, it = k, k + n, k + 2 * n, k + 3 * n
    ob1, ot1, ib1, it1 = k1, k1 + n, k1 + 2 * n, k1 + 3 * n
    quads = [(ob, ob1, ot1, ot), (ib1, ib, it, it1), (ob1, ob, ib, ib1), (ot, ot1, it1, it)]
    F = np.concatenate([np.concatenate([np.stack([q[0], q[1], q[2]], 1),
                                        np.stack([q[0], q[2], q[3]], 1)]) for q in quads])
    return V, F


def _in_ngon(x, y, n, r, phi):
    """Signed distance-like margin: > 0 inside the regular n-gon (circumradius r)."""
    b = phi + (2 * np.arange(n) + 1) * np.pi / n  # edge normal angles
    return r * np.cos(np.pi / n) - np.max(x[..., None] * np.cos(b) + y[..., None] * np.sin(b),
                                          axis=-1)


def _chord(c, n, r, phi):
    """The y-interval of the regular n-gon on the line x = c (empty: lo > hi)."""
    b = phi + (2 * np.arange(n) + 1) * np.pi / n
    h = r * np.cos(np.pi / n) - c * np.cos(b)
    s = np.sin(b)
    return np.max(h[s < 0] / s[s < 0]), np.min(h[s > 0] / s[s > 0])


def _section(V, F, axis, w):
    """Independent exact cross-section of a closed outward body at the plane w (Green's theorem
    on the oriented triangle–plane segments). **Returns:** `(area, perimeter)` (mm², mm)."""
    P = V[:, _FRAME[axis]][F]
    s = P[:, :, 2] - w
    area, perim = 0.0, 0.0
    cut = (s.max(1) >= 0) & (s.min(1) < 0)
    for tri, d in zip(P[cut], s[cut]):
        pts = []
        for a, b in ((0, 1), (1, 2), (2, 0)):
            if (d[a] >= 0) != (d[b] >= 0):
                t = d[a] / (d[a] - d[b])
                pts.append(tri[a, :2] + t * (tri[b, :2] - tri[a, :2]))
        q0, q1 = pts
        nrm = np.cross(tri[1] - tri[0], tri[2] - tri[0])
        if np.dot(q1 - q0, [-nrm[1], nrm[0]]) < 0:  # counter-clockwise seen from +w
            q0, q1 = q1, q0
        area += 0.5 * (q0[0] * q1[1] - q0[1] * q1[0])
        perim += np.linalg.norm(q1 - q0)
    return area, perim


def _read_layers(folder):
    from PIL import Image

    man = json.loads((folder / "layers.json").read_text())
    ims = []
    for layer in man["layers"]:
        im = Image.open(folder / layer["file"])
        assert im.mode == "L" and im.size == tuple(man["image_size_px"]), layer["file"]
        ims.append(np.asarray(im))
    return man, np.stack(ims)


def test_layers_prism_exact_cross_sections(tmp_path):
    """A closed n-gon annulus prism: along its axis every pixel matches the exact point-in-
    polygon oracle, the layer areas match the closed form within p · P and the voxel volume
    matches `signed_volume`; lying down (axis x, through `write_layers` and the manifest's own
    pixel-centre formula) likewise with the exact chord-length areas."""
    n, ro, ri, L, phi = 9, 2.0, 1.6, 1.0, 0.1
    V, F = _annulus_prism(n, ro, ri, L, phi)
    assert E.is_watertight(F)
    area = 0.5 * n * np.sin(2 * np.pi / n) * (ro**2 - ri**2)
    assert E.signed_volume(V, F) == pytest.approx(area * L, rel=1e-12)
    perim = 2 * n * np.sin(np.pi / n) * (ro + ri)
    p, h = 0.05, 0.1
    g = E.layer_grid([(V, F)], layer_height=h, pixel=p, axis="z")
    ext = V.max(0) - V.min(0)  # footprint plus one pixel each side, centred
    assert g.n_layers == 10 and g.shape[1:] == (int(np.ceil(ext[1] / p)) + 2,
                                                int(np.ceil(ext[0] / p)) + 2)
    assert g.origin[0] + g.shape[2] * p / 2 == pytest.approx(V[:, 0].min() + ext[0] / 2)
    m = E.slice_solid(V, F, g)
    U, W = g.pixel_centers()
    mo, mi = _in_ngon(U, W, n, ro, phi), _in_ngon(U, W, n, ri, phi)
    oracle = (mo > 0) & (mi <= 0)
    sure = (np.abs(mo) > 1e-9) & (np.abs(mi) > 1e-9)
    assert np.all(m[:, sure] == oracle[sure])  # every layer, every unambiguous pixel
    err = np.abs(m.sum((1, 2)) * p * p - area)
    assert np.all(err <= p * perim), (err.max(), p * perim)  # measured 0.0072 vs 1.11 mm²
    vox = m.sum() * p * p * h
    assert abs(vox - E.signed_volume(V, F)) <= g.n_layers * h * p * perim

    # lying down: build axis x, frame (u, v, w) = (y, z, x); the PNGs and the manifest's geometry
    man = E.write_layers({"soft": (V[:0], F[:0]), "stiff": (V, F)}, tmp_path / "lay",
                         layer_height=h, pixel=p, axis="x", grey_stiff=200)
    man2, ims = _read_layers(tmp_path / "lay")
    assert man2 == json.loads(json.dumps(man))
    assert man["image_axes"] == {"columns": "+y", "rows": "-z", "build": "+x"}
    nx, ny = man["image_size_px"]
    o = np.asarray(man["origin_mm"])
    r, i = np.meshgrid(np.arange(ny), np.arange(nx), indexing="ij")
    y = o[1] + (i + 0.5) * p  # the manifest's pixel_centre formula
    z = o[2] + (ny - r - 0.5) * p
    assert set(np.unique(ims)) <= {0, 200}
    perims = []
    for k, layer in enumerate(man["layers"]):
        x = o[0] + (k + 0.5) * h
        assert layer["w_mm"] == pytest.approx(x, abs=1e-12)
        mo, mi = _in_ngon(np.full_like(y, x), y, n, ro, phi), _in_ngon(np.full_like(y, x), y, n,
                                                                        ri, phi)
        inz = (z > 0) & (z < L)
        oracle = inz & (mo > 0) & (mi <= 0)
        sure = (np.abs(mo) > 1e-9) & (np.abs(mi) > 1e-9)
        img = ims[k] == 200
        assert np.all(img[sure] == oracle[sure]), k
        assert layer["stiff_px"] == img.sum() and layer["soft_px"] == 0
        a, b = _chord(x, n, ro, phi)
        c, d = _chord(x, n, ri, phi)
        pieces = [b - a] if not (c < d) else [c - a, b - d]
        pieces = [w for w in pieces if w > 0]
        exact = L * sum(pieces)
        P_k = sum(2 * (L + w) for w in pieces)
        e = abs(img.sum() * p * p - exact)
        assert e <= p * P_k, (k, e, p * P_k)
        perims.append(P_k)
    # volume: Σ_k h p P_k + h · TV(A); A = L (chord_out − chord_in) with concave chords, so
    # TV(A) ≤ 2 L (max chord_out + max chord_in) (maxima at the polygons' vertices)
    cmax = lambda r: max(np.subtract(*_chord(xv, n, r, phi)[::-1])
                         for xv in r * np.cos(phi + 2 * np.pi * np.arange(n) / n))
    tv = 2 * L * (cmax(ro) + cmax(ri))
    vox = man["voxel_volume_mm3"]["stiff"]
    assert abs(vox - area * L) <= h * (p * sum(perims) + tv)  # measured 0.0097 vs 2.5 mm³
    assert man["overlap_px"] == 0 and man["voxel_volume_mm3"]["soft"] == 0


def test_layers_thickened_tube_areas_and_volume():
    """The thickened closed tube (hemispherical caps, the real `thicken` output) upright and
    lying: each layer's pixel area is within p · P of the exact section (independent Green's-
    theorem oracle), and the voxel volume is within Σ h p P_k + h · TV(A) of `signed_volume`."""
    tube = mesh.closed_tube(length=4.0, radius=1.5, n_circ=12, caps="hemisphere")
    S = E.thicken(np.asarray(tube.points), np.asarray(tube.triangles), 0.3)
    assert S.watertight()
    p, h = 0.05, 0.1
    for axis in ("z", "y"):
        g = E.layer_grid([S], layer_height=h, pixel=p, axis=axis)
        m = E.slice_solid(S.vertices, S.faces, g)
        pix = m.sum((1, 2)) * p * p
        sec = np.array([_section(S.vertices, S.faces, axis, w) for w in g.layer_positions()])
        assert np.all(np.abs(pix - sec[:, 0]) <= p * sec[:, 1]), axis
        tv = np.abs(np.diff(np.concatenate([[0], sec[:, 0], [0]]))).sum()  # sampled TV(A)
        vox, vol = pix.sum() * h, S.volume
        assert abs(vox - vol) <= h * (p * sec[:, 1].sum() + tv), axis  # 1.1 % vs 35 %
        # the slabs cover the part from the build plate (layer 0 is not empty) up
        wv = S.vertices[:, _FRAME[axis][2]]
        assert g.origin[2] == wv.min() and g.origin[2] + g.n_layers * h >= wv.max() > (
            g.origin[2] + (g.n_layers - 1) * h)
        assert m[0].any()


@pytest.fixture(scope="module")
def half_tube(tmp_path_factory):
    """A small closed tube (flat caps) whose stiff half is x > 0, as a pattern directory."""
    root = tmp_path_factory.mktemp("half")
    tube = mesh.closed_tube(length=4.0, radius=2.0, n_circ=12)
    c = np.asarray(tube.points)[np.asarray(tube.triangles)].mean(1)
    phase = (c[:, 0] > 0).astype(int)
    save_bundle(root / "pattern" / "pattern.npz", tube, {"phase": phase})
    return root, tube, phase


def test_layers_two_phase_tile_the_shell(half_tube):
    """Stiff/soft pixels of every layer: no pixel in both, together exactly the shell's slice
    (shell.stl read back, too), each material's area within p · P of its exact section, and on
    the regular part of the wall (1 < z < 3) the stiff area is the phase field's half of the
    annulus within the bound. PNGs: 8-bit grayscale, the manifest's size and counts."""
    root, tube, phase = half_tube
    out = root / "print"
    t, p, h, gs, gt = 0.4, 0.05, 0.1, 100, 250
    man = E.export_pattern(root / "pattern", out, thickness=t, layers=True, layer_height=h,
                           pixel=p, grey_soft=gs, grey_stiff=gt, layers_zip=True)
    lm, ims = _read_layers(out / "layers")
    L = man["layers"]
    assert L["overlap_px"] == 0 and L["grey_levels"] == {"outside": 0, "soft": gs, "stiff": gt}
    assert ims.shape == (L["n_layers"], L["image_size_px"][1], L["image_size_px"][0])
    assert set(np.unique(ims)) == {0, gs, gt}
    import zipfile

    with zipfile.ZipFile(out / "layers.zip") as z:
        assert sorted(z.namelist()) == sorted(lm["files"])
    X, Tr = np.asarray(tube.points), np.asarray(tube.triangles)
    bodies = E.material_bodies(X, Tr, phase, t)
    shell = E.thicken(X, Tr, t)
    g = E.layer_grid(bodies, layer_height=h, pixel=p, axis="z")
    ms = {k: E.slice_solid(b.vertices, b.faces, g) for k, b in bodies.items()}
    np.testing.assert_array_equal(ims == gs, ms["soft"])
    np.testing.assert_array_equal(ims == gt, ms["stiff"])
    assert not np.any(ms["soft"] & ms["stiff"])
    whole = E.slice_solid(shell.vertices, shell.faces, g)
    np.testing.assert_array_equal(ms["soft"] | ms["stiff"], whole)
    Vs, Fs = E.weld(E.read_stl(out / "shell.stl")[0])  # float32 file: same pixels here
    np.testing.assert_array_equal(E.slice_solid(Vs, Fs, g), whole)
    for k, layer in enumerate(lm["layers"]):
        assert layer["soft_px"] == ms["soft"][k].sum() and layer["stiff_px"] == ms["stiff"][k].sum()
    ws = g.layer_positions()
    n, c = 12, np.cos(np.pi / 12)
    ring = 0.5 * n * np.sin(2 * np.pi / n) * ((2 + t / 2 / c) ** 2 - (2 - t / 2 / c) ** 2)
    for name, b in bodies.items():
        sec = np.array([_section(b.vertices, b.faces, "z", w) for w in ws])
        pix = ms[name].sum((1, 2)) * p * p
        assert np.all(np.abs(pix - sec[:, 0]) <= p * sec[:, 1]), name
        wall = (ws > 1.0) & (ws < 3.0)
        assert wall.sum() == 20
        # expected from the phase field: 6 of the 12 wall sectors are stiff -> half the annulus
        np.testing.assert_allclose(sec[wall, 0], ring / 2, rtol=1e-12)
        # measured 0.045 mm² (pixel-centre sampling of the thin 12-gon wall) vs bound 0.66
        assert np.all(np.abs(pix[wall] - ring / 2) <= p * sec[wall, 1]), name
    assert L["voxel_volume_mm3"]["stiff"] == pytest.approx(bodies["stiff"].volume, rel=0.02)


def test_layers_bad_input(tmp_path, half_tube):
    root, _, _ = half_tube
    V, F = _annulus_prism(6, 2.0, 1.0, 1.0, 0.0)
    b = {"soft": (V, F), "stiff": (V[:0], F[:0])}
    bad = [(dict(layer_height=0.0), "layer_height"), (dict(layer_height=-1), "layer_height"),
           (dict(layer_height=float("nan")), "layer_height"), (dict(pixel=0), "pixel"),
           (dict(pixel=(0.05, -1.0)), "pixel"), (dict(pixel="big"), "pixel"),
           (dict(axis="w"), "axis"), (dict(axis="Z"), "axis"),
           (dict(grey_soft=0), "grey_soft"), (dict(grey_soft=256), "grey_soft"),
           (dict(grey_stiff=-3), "grey_stiff"), (dict(grey_soft=12.5), "grey_soft"),
           (dict(grey_soft=255), "grey_soft and grey_stiff must differ"),
           (dict(resolution=(0, 10)), "resolution"), (dict(resolution=(10, 10)), "resolution")]
    for kw, msg in bad:
        with pytest.raises(ValueError, match=msg):
            E.write_layers(b, tmp_path / "w", **kw)
        with pytest.raises(ValueError, match=msg):  # checked before anything is written
            E.export_pattern(root / "pattern", tmp_path / "e", layers=True, **kw)
        assert not (tmp_path / "e").exists()
    with pytest.raises(ValueError, match="'soft' and 'stiff'"):
        E.write_layers({"stiff": (V, F)}, tmp_path / "w")
    # the printer frame: fits at 100 x 100 px of 0.05 mm (5 mm ⊇ the 4 mm part), centred
    man = E.write_layers(b, tmp_path / "w", pixel=0.05, layer_height=0.25, resolution=(100, 90))
    assert man["image_size_px"] == [100, 90] and man["resolution_px"] == [100, 90]
    assert man["origin_mm"][:2] == pytest.approx([-2.5, -2.25]) and man["n_layers"] == 4
    assert main(["export", str(root / "pattern"), "-o", str(tmp_path / "c"), "--layers",
                 "--grey-soft", "0"]) == 1
    with pytest.raises(SystemExit):
        main(["export", str(root / "pattern"), "-o", str(tmp_path / "c"), "--axis", "w"])


def test_layers_ties_on_pixel_centres_and_vertices_on_planes():
    """Degenerate but exact: a thickened checkerboard sheet (0.25 mm cells) whose cell walls and
    outer faces pass through pixel centres (odd frame, pixel 0.125 mm) and, lying on its side,
    whose node columns and interface walls lie in the slicing planes. The documented tie rule
    (a centre on a boundary belongs to the +u / +v side; a vertex on a plane counts as above)
    then gives the exact raster: each cell owns its lower-left-closed pixel centres."""
    s = mesh.flat_sheet(1.5, 0.75, 6, 3)
    X, Tr = np.asarray(s.points), np.asarray(s.triangles)
    ph = _checker(s, 0.25)
    bodies = E.material_bodies(X, Tr, ph, 0.5)  # z in [-0.25, 0.25]
    shell = E.thicken(X, Tr, 0.5)
    cell = lambda a, b: ((np.floor(a / 0.25) + np.floor(b / 0.25)) % 2).astype(int)
    for axis, h, res in (("z", 0.25, (13, 7)), ("x", 0.5, (7, 5))):
        g = E.layer_grid(bodies, layer_height=h, pixel=0.125, axis=axis, resolution=res)
        U, V = g.pixel_centers()
        if axis == "z":  # (u, v) = (x, y); both layers alike
            inside = (U >= 0) & (U < 1.5) & (V >= 0) & (V < 0.75)
            want = [np.where(inside, cell(U, V), -1)] * g.n_layers
        else:  # (u, v) = (y, z); plane x_k = 0.25 + 0.5 k lies on a wall: cut just below it
            assert np.allclose(g.layer_positions(), [0.25, 0.75, 1.25])
            inside = (U >= 0) & (U < 0.75) & (V >= -0.25) & (V < 0.25)
            want = [np.where(inside, cell(np.full_like(U, xk - 0.125), U), -1)
                    for xk in g.layer_positions()]
        ms = {name: E.slice_solid(b.vertices, b.faces, g) for name, b in bodies.items()}
        for k in range(g.n_layers):
            np.testing.assert_array_equal(ms["soft"][k], want[k] == 0, err_msg=f"{axis} {k}")
            np.testing.assert_array_equal(ms["stiff"][k], want[k] == 1, err_msg=f"{axis} {k}")
        np.testing.assert_array_equal(ms["soft"] | ms["stiff"],
                                      E.slice_solid(shell.vertices, shell.faces, g))
        img = E.layer_images(bodies, g, grey_soft=60, grey_stiff=190)
        np.testing.assert_array_equal(img, np.where(np.stack(want) == 1, 190,
                                                    np.where(np.stack(want) == 0, 60, 0)))


def test_layers_cli(half_tube, capsys):
    """`jaxmorph export --layers` with every layer option; --help lists them."""
    root, _, _ = half_tube
    out = root / "cli"
    assert main(["export", str(root / "pattern"), "-o", str(out), "--thickness", "0.4",
                 "--zip", "--layer-height", "0.2", "--pixel", "0.1", "--axis", "x",
                 "--resolution", "60", "70", "--grey-soft", "90", "--grey-stiff", "200"]) == 0
    text = capsys.readouterr().out
    assert "layers: " in text and "overlap 0 px" in text
    man, ims = _read_layers(out / "layers")
    assert man["build_axis"] == "x" and man["image_size_px"] == [60, 70]
    assert man["layer_height_mm"] == 0.2 and man["pixel_size_mm"] == [0.1, 0.1]
    assert man["grey_levels"] == {"outside": 0, "soft": 90, "stiff": 200}
    assert ims.shape == (man["n_layers"], 70, 60) and set(np.unique(ims)) == {0, 90, 200}
    assert (out / "layers.zip").exists()
    exp = json.loads((out / "export.json").read_text())
    tri, _ = E.read_stl(out / "shell.stl")
    height = np.ptp(tri[:, :, 0])  # along the build axis x
    assert exp["layers"]["n_layers"] == man["n_layers"] == int(np.ceil(height / 0.2))
    assert all(abs(e) < 0.05 for e in exp["layers"]["voxel_volume_rel_error"].values())
    with pytest.raises(SystemExit):
        main(["export", "--help"])
    helptext = capsys.readouterr().out
    for opt in ("--layers", "--layer-height", "--pixel", "--resolution", "--axis",
                "--grey-soft", "--grey-stiff", "--zip", "layers.json", "layer_00000.png"):
        assert opt in helptext, opt
