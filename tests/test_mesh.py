"""Surface meshes: topology, orientation, convergence to analytic geometry, quality, rejection."""

import jax.numpy as jnp
import numpy as np
import pytest

from jaxmorph import mesh as M


def _edge_counts(tris):
    _, counts, _ = M.unique_edges(np.asarray(tris))
    return counts


GENERATORS = {
    "tube_flat": lambda: M.closed_tube(40.0, 5.0, 16),
    "tube_hemi": lambda: M.closed_tube(40.0, 5.0, 16, caps="hemisphere"),
    "tube_alternate": lambda: M.closed_tube(40.0, 5.0, 16, diagonals="alternate"),
    "open_cylinder_alternate": lambda: M.open_cylinder(20.0, 5.0, 16, diagonals="alternate"),
    "open_cylinder": lambda: M.open_cylinder(20.0, 5.0, 16),
    "panel": lambda: M.cylindrical_panel(),
    "hemisphere": lambda: M.hemisphere(10.0, 24),
    "hemisphere_hole": lambda: M.hemisphere(10.0, 24, hole_angle=np.radians(18)),
    "hemisphere_quarter": lambda: M.hemisphere(10.0, 9, theta_range=(0, np.pi / 2)),
    "ring": lambda: M.ring_tube(30.0, 5.0, 32, 12),
    "sheet": lambda: M.flat_sheet(10.0, 4.0, 10, 4),
    "sealed": lambda: M.sealed_sheet(10.0, 4.0, 10, 4, 0.5),
}
CLOSED = {"tube_flat", "tube_hemi", "tube_alternate", "ring", "sealed"}


@pytest.mark.parametrize("name", sorted(GENERATORS))
def test_generators_give_valid_consistent_meshes(name):
    m = GENERATORS[name]()
    M.check_mesh(m.points, m.triangles)  # no degenerate, non-manifold or flipped triangles
    counts = _edge_counts(m.triangles)
    assert counts.max() == 2
    assert m.closed == (name in CLOSED) == bool(np.all(counts == 2))
    assert m.uv is not None and m.uv.shape == (m.n_nodes, 2)
    used = np.unique(np.asarray(m.triangles))
    assert len(used) == m.n_nodes  # every node belongs to a triangle
    for k, v in m.node_sets.items():
        assert len(v) > 0, k


@pytest.mark.parametrize("name", sorted(CLOSED))
def test_closed_meshes_point_outward(name):
    m = GENERATORS[name]()
    assert float(M.enclosed_volume(m)) > 0
    # Translating a closed surface leaves its volume unchanged.
    shifted = m.points + jnp.array([3.0, -7.0, 11.0])
    assert float(M.enclosed_volume(m, shifted)) == pytest.approx(float(M.enclosed_volume(m)), rel=1e-12)


def _wall_edges_mirrored(m):
    """Whether the tube wall's set of edges maps onto itself under the mirror y -> -y."""
    X = np.asarray(m.points)
    wall = np.asarray(m.triangles)[np.asarray(m.element_sets["wall"])]
    e = np.sort(np.concatenate([wall[:, [0, 1]], wall[:, [1, 2]], wall[:, [2, 0]]]), axis=1)
    key = {tuple(np.round(X[i], 9)): i for i in range(len(X))}
    image = np.array([key.get(tuple(np.round(p * [1, -1, 1], 9)), -1) for p in X])
    assert np.all(image >= 0)  # the nodes are mirror-symmetric either way
    edges = {tuple(r) for r in e.tolist()}
    return all(tuple(sorted((int(image[a]), int(image[b])))) in edges for a, b in edges)


def test_alternate_diagonals_make_the_wall_mirror_symmetric():
    """A handed (uniform) cut of the wall's quads is not its own mirror image; the checkerboard
    cut is, for an even number of nodes around (the mirror maps gap q to gap n − 1 − q: the
    parity and the cut both flip). Same nodes, same number of triangles."""
    u, a = M.closed_tube(40.0, 5.0, 16), M.closed_tube(40.0, 5.0, 16, diagonals="alternate")
    np.testing.assert_array_equal(u.points, a.points)
    assert u.n_elements == a.n_elements
    assert not _wall_edges_mirrored(u)
    assert _wall_edges_mirrored(a)
    with pytest.raises(ValueError, match="diagonals"):
        M.closed_tube(40.0, 5.0, 16, diagonals="random")


def test_tube_wall_normals_point_away_from_axis():
    m = M.closed_tube(40.0, 5.0, 16)
    n = np.asarray(M.element_normals(m))
    c = np.asarray(m.points)[np.asarray(m.triangles)].mean(1)
    wall = np.asarray(m.element_sets["wall"])
    radial = c[wall] * np.array([1, 1, 0])
    assert np.all(np.einsum("ei,ei->e", n[wall], radial) > 0)
    assert np.all(n[np.asarray(m.element_sets["cap_base"]), 2] < -0.99)
    assert np.all(n[np.asarray(m.element_sets["cap_tip"]), 2] > 0.99)


@pytest.mark.parametrize("caps", ["flat", "hemisphere"])
def test_tube_volume_and_area_converge(caps):
    L, R = 60.0, 8.0
    V = np.pi * R**2 * L + (4 / 3 * np.pi * R**3 if caps == "hemisphere" else 0.0)
    A = 2 * np.pi * R * L + (4 * np.pi * R**2 if caps == "hemisphere" else 2 * np.pi * R**2)
    errs = []
    for n in (12, 24, 48):
        m = M.closed_tube(L, R, n, caps=caps)
        errs.append((abs(float(M.enclosed_volume(m)) / V - 1), abs(float(M.surface_area(m)) / A - 1)))
    errs = np.array(errs)
    assert errs[-1].max() < 5e-3
    # Second-order convergence of the faceted surface: halving h quarters the error (±).
    assert np.all(errs[:-1] / errs[1:] > 3.0)


def test_torus_and_hemisphere_converge():
    R0, r0 = 30.0, 5.0
    e = [abs(float(M.enclosed_volume(M.ring_tube(R0, r0, 2 * n, n))) / (2 * np.pi**2 * R0 * r0**2) - 1)
         for n in (8, 16, 32)]
    assert e[-1] < 1e-2 and e[0] / e[1] > 3 and e[1] / e[2] > 3
    a = [abs(float(M.surface_area(M.hemisphere(10.0, n))) / (2 * np.pi * 100) - 1) for n in (12, 24, 48)]
    assert a[-1] < 5e-3 and a[0] / a[1] > 3 and a[1] / a[2] > 3


def test_tube_named_sets():
    L, R = 40.0, 5.0
    m = M.closed_tube(L, R, 16)
    p = np.asarray(m.points)
    assert np.all(p[np.asarray(m.node_sets["clamped"]), 2] <= 1e-12)
    assert np.all(p[np.asarray(m.node_sets["tip"]), 2] >= L - 1e-12)
    assert len(m.node_sets["base_ring"]) == 16
    np.testing.assert_allclose(p[np.asarray(m.node_sets["tip_center"])], [[0, 0, L]], atol=1e-12)
    line = p[np.asarray(m.node_sets["line_90"])]
    np.testing.assert_allclose(line[:, :2], np.tile([0, R], (len(line), 1)), atol=1e-9)
    np.testing.assert_allclose(np.sort(line[:, 2]), np.linspace(0, L, len(line)), atol=1e-9)
    uv = np.asarray(m.uv)
    wall_nodes = np.unique(np.asarray(m.triangles)[np.asarray(m.element_sets["wall"])])
    np.testing.assert_allclose(uv[wall_nodes, 0], p[wall_nodes, 2], atol=1e-9)
    theta = np.arctan2(p[wall_nodes, 1], p[wall_nodes, 0]) % (2 * np.pi)
    np.testing.assert_allclose(uv[wall_nodes, 1], R * theta, atol=1e-9)


def test_frames_are_orthonormal_and_right_handed():
    m = M.closed_tube(40.0, 5.0, 16)
    for F in (M.node_frames(m), M.element_frames(m)):
        F = np.asarray(F)
        np.testing.assert_allclose(F @ F.transpose(0, 2, 1), np.broadcast_to(np.eye(3), F.shape),
                                   atol=1e-12)
        np.testing.assert_allclose(np.linalg.det(F), 1.0, atol=1e-12)
    F = np.asarray(M.node_frames(m))
    wall = np.unique(np.asarray(m.triangles)[np.asarray(m.element_sets["wall"])])
    interior = wall[(np.asarray(m.points)[wall, 2] > 1e-9) & (np.asarray(m.points)[wall, 2] < 40 - 1e-9)]
    np.testing.assert_allclose(np.abs(F[interior, 0, 2]), 1.0, atol=1e-9)  # e1 = axial on the wall


def test_quality_metrics():
    eq = np.array([[0, 0, 0], [1, 0, 0], [0.5, np.sqrt(3) / 2, 0]])
    assert M.min_angles(eq, [[0, 1, 2]])[0] == pytest.approx(60.0)
    assert M.aspect_ratios(eq, [[0, 1, 2]])[0] == pytest.approx(1.0)
    right = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]])
    assert M.min_angles(right, [[0, 1, 2]])[0] == pytest.approx(45.0)
    sliver = np.array([[0, 0, 0], [1, 0, 0], [0.5, 0.01, 0]])
    assert M.aspect_ratios(sliver, [[0, 1, 2]])[0] > 20
    good = M.quality_report(*(lambda m: (m.points, m.triangles))(M.flat_sheet(4, 4, 4, 4)))
    assert good["min_angle_deg"] == pytest.approx(45.0)
    assert good["max_aspect_ratio"] == pytest.approx(np.sqrt(2) / (2 * np.sqrt(3) * (1 - 1 / np.sqrt(2))), rel=1e-9)  # right isosceles


SQUARE = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)


@pytest.mark.parametrize("points, tris, match", [
    (SQUARE, [[0, 1, 2], [0, 2, 5]], "outside"),
    (SQUARE, [[0, 1, 1], [0, 2, 3]], "repeat a node"),
    (np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0]], float), [[0, 1, 2]], r"degenerate triangles \[0\]"),
    (SQUARE, [[0, 1, 2], [0, 2, 1]], "duplicate"),
    (SQUARE, [[0, 1, 2], [0, 3, 2]], r"inconsistent orientation: triangles \[0, 1\]"),
    (np.vstack([SQUARE, [[0.5, 0.5, 1.0]]]), [[0, 1, 2], [2, 3, 0], [0, 2, 4]], "non-manifold"),
    (np.array([[0, 0, 0], [1, 0, np.nan], [0, 1, 0]]), [[0, 1, 2]], r"non-finite coordinates at nodes \[1\]"),
])
def test_bad_meshes_are_rejected_with_the_offending_elements(points, tris, match):
    with pytest.raises(M.MeshError, match=match):
        M.TriMesh.from_arrays(points, np.array(tris))


def test_generator_arguments_validated():
    with pytest.raises(ValueError, match="radius"):
        M.closed_tube(radius=0.0)
    with pytest.raises(ValueError, match="n_circ"):
        M.closed_tube(n_circ=3)
    with pytest.raises(ValueError, match="caps"):
        M.closed_tube(caps="cone")
    with pytest.raises(ValueError, match="minor_radius"):
        M.ring_tube(5.0, 6.0)


def test_coincident_nodes_refused_unless_the_cut_is_intended():
    """A slit annulus (the polar map of a flat sheet) has two lips of coincident nodes: refused as
    duplicate nodes by default, accepted with `coincident_nodes=True`."""
    s = M.flat_sheet(2 * np.pi, 4.0, 8, 2)
    uv = np.asarray(s.points)[:, :2]
    r = 6.0 + uv[:, 1]
    X = np.stack([r * np.cos(uv[:, 0]), r * np.sin(uv[:, 0]), np.zeros_like(r)], 1)
    tri = np.asarray(s.triangles)[:, ::-1]
    with pytest.raises(M.MeshError, match="duplicate nodes.*coincident_nodes=True"):
        M.TriMesh.from_arrays(X, tri)
    m = M.TriMesh.from_arrays(X, tri, coincident_nodes=True)
    assert m.n_nodes == len(X) and not m.closed


def test_estimated_nodes_follows_the_generators():
    # the memory guards' node count (no mesh built) against the generated meshes: within 10 %
    # for tubes (flat or hemispherical caps; the caps' ring count is rounded), exact for rings
    from jaxmorph import mesh

    for L, R, n, caps in [(80, 5, 8, "flat"), (80, 8, 12, "flat"), (24, 4, 6, "flat"),
                          (60, 10, 16, "hemisphere"), (40, 5, 24, "flat")]:
        m = mesh.closed_tube(L, R, n, caps=caps)
        est = mesh.estimated_nodes({"kind": "tube", "length": L, "radius": R, "n_circ": n,
                                    "caps": caps})
        assert abs(est / m.n_nodes - 1) < 0.1, (L, R, n, caps, est, m.n_nodes)
    assert mesh.estimated_nodes({"kind": "ring", "n_major": 24, "n_minor": 10}) == \
        mesh.ring_tube(40, 8, 24, 10).n_nodes
    assert mesh.estimated_nodes({"kind": "tube", "length": 80, "radius": -1, "n_circ": 8}) == 0
    assert mesh.estimated_nodes({"kind": "tube", "length": 1e7, "radius": 1e-3,
                                 "n_circ": 8}) > 1e10  # astronomically large, not an overflow
