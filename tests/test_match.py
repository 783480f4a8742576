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


def test_match_refuses_a_mesh_of_another_tube(tubes):
    m, fine = tubes
    other = np.asarray(fine.points) * [1.0, 1.0, 2.0]  # twice as long
    with pytest.raises(ValueError, match="does not lie on the design's reference surface"):
        match_design(other, other[None], [0.0], [1.0], [1.0], np.asarray(m.points),
                     np.asarray(m.points), m.triangles, 0.0)
