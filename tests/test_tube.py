"""The tube's conventions (issue 14, item 3): one bend angle (seed S8) and twist angle, the
clamped set, the ordered tip ring and the sections, shared by design, verify, sweep and refine.

Closed forms: a rigid rotation of the tip ring (or of the whole tube) by a known angle gives
exactly that bend; a translation gives 0; the gradient is finite at 0; the former call sites
(design's summary, verify, sweep's `tube_measures`) agree on one deformed state. Tiny meshes."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from jaxmorph import design, mesh, shell, tube, verify

ANGLES = [0.0, 1e-7, 0.5, 30.0, 90.0, 120.0, 179.0]


@pytest.fixture(scope="module")
def m():
    return mesh.closed_tube(24.0, 4.0, n_circ=6)


def _rotate(points, bend_deg, twist_deg=0.0, azimuth_deg=0.0, pivot=(0.0, 0.0, 0.0)):
    """Twist about z, then tilt by `bend_deg` towards azimuth `azimuth_deg`, about `pivot`."""
    R = (Rotation.from_euler("z", azimuth_deg, degrees=True)
         * Rotation.from_euler("y", bend_deg, degrees=True)
         * Rotation.from_euler("z", twist_deg - azimuth_deg, degrees=True))
    return R.apply(np.asarray(points) - pivot) + pivot


@pytest.mark.parametrize("deg", ANGLES)
def test_rigid_rotation_of_the_tip_ring_gives_its_angle(m, deg):
    X = np.asarray(m.points)
    ring = tube.tip_ring(m)
    x = X.copy()
    x[ring] = _rotate(X[ring], deg, azimuth_deg=37.0, pivot=(0.0, 0.0, 24.0)) + [1.0, -2.0, 0.5]
    a = float(tube.bend_angle(jnp.asarray(x), jnp.asarray(X), ring))
    assert a == pytest.approx(deg, abs=1e-9)
    # the whole tube rotated: the same bend, and relative to its base ring none
    xw = _rotate(X, deg, azimuth_deg=-60.0) + [3.0, 0.0, -1.0]
    t = tube.Tube.from_mesh(m)
    assert float(t.bend_angle(jnp.asarray(xw), jnp.asarray(X))) == pytest.approx(deg, abs=1e-9)
    rel = tube.bend_angle(jnp.asarray(xw), jnp.asarray(X), t.tip_ring, t.base_ring)
    assert abs(float(rel)) < 1e-9


@pytest.mark.parametrize("twist", [0.0, 15.0, -70.0, 160.0])
@pytest.mark.parametrize("bend", [0.0, 40.0, 100.0])
def test_twist_of_a_rigid_rotation_is_its_twist_about_the_axis(m, bend, twist):
    X = np.asarray(m.points)
    x = _rotate(X, bend, twist_deg=twist, azimuth_deg=20.0) + [0.3, 0.2, 0.1]
    t = tube.Tube.from_mesh(m)
    assert float(t.bend_angle(jnp.asarray(x), jnp.asarray(X))) == pytest.approx(bend, abs=1e-9)
    assert float(t.twist_angle(jnp.asarray(x), jnp.asarray(X))) == pytest.approx(twist, abs=1e-9)


def test_translation_gives_zero_and_the_gradient_is_finite_at_zero(m):
    X = jnp.asarray(m.points)
    t = tube.Tube.from_mesh(m)
    x = X + jnp.asarray([5.0, -3.0, 2.0])
    assert float(t.bend_angle(x, X)) == 0.0
    assert abs(float(t.twist_angle(x, X))) < 1e-12
    for f in (t.bend_angle, t.twist_angle):
        g = jax.grad(lambda y: f(y, X))(X)
        assert np.all(np.isfinite(np.asarray(g)))
    g = jax.jit(jax.grad(lambda y: t.bend_angle(y, X)))(x)
    assert np.all(np.isfinite(np.asarray(g)))
    # away from zero the bend's gradient is the finite-difference one
    from jaxmorph.testing import check_gradient

    xb = jnp.asarray(_rotate(np.asarray(X), 25.0, azimuth_deg=10.0))
    assert check_gradient(lambda y: t.bend_angle(y, X), xb).passed(1e-6)
    assert check_gradient(lambda y: t.twist_angle(y, X), xb + 0.01 * jnp.sin(xb)).passed(1e-6)


def test_conventions_of_the_mesh(m):
    t = tube.Tube.from_mesh(m)
    X = np.asarray(m.points)
    assert set(np.asarray(t.clamped)) == set(np.asarray(m.node_sets["clamped"]))
    ring = np.asarray(t.tip_ring)
    assert np.allclose(X[ring, 2], 24.0)
    th = np.unwrap(np.arctan2(X[ring, 1], X[ring, 0]))
    assert np.all(np.diff(th) > 0)  # counter-clockwise about +z
    s = np.asarray(t.sections.s)
    assert s[0] == 0.0 and s[-1] == pytest.approx(24.0) and np.all(np.diff(s) > 0)
    assert np.allclose(np.asarray(t.sections.weights).sum(1), 1.0)
    c = np.asarray(t.centroids(jnp.asarray(X)))
    assert np.allclose(c[:, :2], 0.0, atol=1e-12) and np.allclose(c[:, 2], s)
    (bc,) = tube.boundary_conditions(m)
    assert bc == shell.clamped("clamped")
    # an open cylinder: bottom / top
    oc = mesh.open_cylinder(10.0, 3.0, n_circ=6)
    assert set(tube.clamped_nodes(oc)) == set(np.asarray(oc.node_sets["bottom"]))
    assert len(tube.tip_ring(oc)) == 6
    bare = mesh.TriMesh.from_arrays(np.asarray(m.points), np.asarray(m.triangles))
    with pytest.raises(ValueError, match="tip_ring"):
        tube.tip_ring(bare)
    with pytest.raises(ValueError, match="clamped"):
        tube.boundary_conditions(bare)


def test_a_subdivided_mesh_keeps_the_loop_order(m):
    """`turing.subdivide` appends the ring's midpoints at the end of the set: the ring is
    sorted back into its loop, so the bend of a refined pattern mesh is still exact."""
    from jaxmorph.turing import subdivide

    m2, _ = subdivide(m, np.tile([0.0, 0.0, 1.0], (m.n_nodes, 1)))
    X = np.asarray(m2.points)
    assert len(tube.tip_ring(m2)) == 12
    x = _rotate(X, 50.0, azimuth_deg=80.0)
    assert float(tube.Tube.from_mesh(m2).bend_angle(jnp.asarray(x), jnp.asarray(X))) == \
        pytest.approx(50.0, abs=1e-9)
    assert float(verify.bend_angle(jnp.asarray(x), jnp.asarray(X), tube.tip_ring(m2))) == \
        pytest.approx(50.0, abs=1e-9)


def test_design_verify_and_sweep_measure_the_same_bend():
    """The three former definitions (design: Kabsch fit; verify: section normal; sweep: Newell
    normal against +z) are now one: on the same (non-rigid) deformed state they agree."""
    from jaxmorph import sweep

    sp = sweep.TubeSweep.build(radius=4.0, length=24.0, thickness=0.2, n_circ=6)
    m = sp.model.mesh
    X = np.asarray(m.points)
    z = X[:, 2] / 24.0
    # a bend towards +x growing along the axis, an ovalisation and a small twist: not rigid
    k = np.radians(35.0) / 24.0
    x = X.copy()
    x[:, 0] += 0.5 * k * X[:, 2] ** 2 + 0.05 * X[:, 0] * z
    x[:, 2] -= k * X[:, 2] * X[:, 0]
    x[:, 1] += 0.02 * X[:, 0] * z
    st = shell.ShellState(x=jnp.asarray(x), triads=jnp.zeros((m.n_nodes, 3, 3)))
    b_sweep = float(sweep.tube_measures(sp, st)["bend_deg"])
    b_verify = float(verify.bend_angle(st.x, jnp.asarray(X), m.node_sets["tip_ring"]))
    b_design = float(design.bend_angle(st.x, jnp.asarray(X), tube.tip_ring(m)))
    b_tube = float(tube.Tube.from_mesh(m).bend_angle(st.x, jnp.asarray(X)))
    assert 20.0 < b_tube < 50.0
    assert b_sweep == pytest.approx(b_tube, abs=1e-12)
    assert b_verify == pytest.approx(b_tube, abs=1e-12)
    assert b_design == pytest.approx(b_tube, abs=1e-12)
    # the sweep's measure stays jittable and vmappable
    f = jax.jit(jax.vmap(lambda s: sweep.tube_measures(sp, shell.ShellState(
        x=s, triads=st.triads))["bend_deg"]))
    assert np.allclose(np.asarray(f(jnp.stack([st.x, jnp.asarray(X)]))), [b_tube, 0.0], atol=1e-9)


def test_one_definition_in_the_package():
    """No stage defines its own bend/twist angle, tip ring or supports any more, and none
    imports the former private helpers across packages."""
    import pathlib
    import re

    import jaxmorph

    root = pathlib.Path(jaxmorph.__file__).parent
    defs, private = [], []
    for f in root.rglob("*.py"):
        text = f.read_text()
        rel = f.relative_to(root).as_posix()
        for name in re.findall(r"^def (bend_angle|twist_angle|_tip_rotation|_tip_ring|_bcs|"
                               r"_tube_sections|section_normal)\(", text, re.M):
            defs.append((rel, name))
        private += [(rel, m) for m in re.findall(r"import[^\n]*\b(_tube_sections|_bcs|_tip_ring)\b",
                                                 text)]
    assert {r for r, _ in defs} == {"tube/_tube.py"}, defs
    assert not private, private


def test_the_two_halves_are_measured_apart(m):
    # the whole tube tilted by 25°, its upper half (z > L/2) by a further 40° about the
    # mid-length section's centre: first half 25°, second half 40°, tip 65° — and an S (the
    # upper half tilted back by 50°) gives 25° and 50° with a tip of 25°
    X = np.asarray(m.points)
    sec = tube.sections(m)
    L = float(sec.s[-1])
    mid = tube.section_ring(X, sec, L / 2)
    assert np.allclose(X[mid, 2], L / 2) and len(mid) == 6
    tip = tube.tip_ring(m)
    upper = X[:, 2] > L / 2 + 1e-9  # the mid-length ring itself stays with the lower half
    for second, tip_deg in ((40.0, 65.0), (-50.0, 25.0)):
        x = X.copy()
        x[upper] = _rotate(X[upper], second, pivot=(0.0, 0.0, L / 2))
        x = _rotate(x, 25.0)
        x = jnp.asarray(x)
        assert float(tube.bend_angle(x, jnp.asarray(X), mid)) == pytest.approx(25.0, abs=1e-9)
        assert float(tube.bend_angle(x, jnp.asarray(X), tip, base_ring=mid)) == pytest.approx(
            abs(second), abs=1e-9)
        assert float(tube.bend_angle(x, jnp.asarray(X), tip)) == pytest.approx(tip_deg, abs=1e-9)
