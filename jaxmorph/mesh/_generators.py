"""Mesh generators for the geometries of the paper and the validation problems.

Every generator returns a validated `TriMesh` with outward normals, named node and element sets,
and surface coordinates `uv` (mm) for unrolling. Lengths in mm.
"""

import math

import numpy as np

from ._revolve import revolve
from ._trimesh import TriMesh


def _positive(name, v, integer=False, minimum=None):
    if integer:
        if int(v) != v or (minimum is not None and v < minimum):
            raise ValueError(f"{name} must be an integer ≥ {minimum}, got {v!r}")
        return int(v)
    if not np.isfinite(v) or v <= 0:
        raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
    return float(v)


def _line_sets(rings, angles_deg, prefix="line_"):
    """Per ring, the node nearest to each angle: generator lines named `line_<deg>`."""
    sets = {}
    for deg in angles_deg:
        th = np.radians(deg)
        nodes = []
        for idx, ang in rings:
            d = np.abs((ang - th + np.pi) % (2 * np.pi) - np.pi)
            nodes.append(idx[np.argmin(d)])
        sets[f"{prefix}{int(deg)}"] = np.array(nodes)
    return sets


def closed_tube(length=100.0, radius=10.0, n_circ=32, n_axial=None, caps="flat", n_cap=None,
                diagonals="uniform"):
    """A closed tube along +z from z = 0 (clamped end) to z = `length` (tip), with end caps.

    **Arguments:**
    - `length`, `radius`: of the cylindrical wall, mm.
    - `n_circ`: nodes around the circumference (≥ 6).
    - `n_axial`: element rows along the wall (default: square-ish elements).
    - `caps`: `"flat"` (discs) or `"hemisphere"` (domes of the tube radius beyond each end).
    - `n_cap`: rings on each cap (default: matched to the circumferential spacing).
    - `diagonals`: how the wall's quads are cut (`revolve`): `"uniform"` (default, every quad
      the same way: a handed mesh, which bends an inflated tube out of its plane of symmetry,
      measured 0.75 mm of 8 mm tip travel on the quick tube, benchmarks/README.md) or
      `"alternate"` (checkerboard cuts, no handedness; the c-shape case's default).

    **Node sets:** `clamped` (the whole base cap, z ≤ 0), `tip` (the whole tip cap, z ≥ L),
    `base_ring`, `tip_ring` (the wall's end rings), `base_center`, `tip_center` (the poles),
    `line_0`, `line_90`, `line_180`, `line_270` (wall nodes along generator lines at those
    angles from +x, counter-clockwise about +z).
    **Element sets:** `wall`, `cap_base`, `cap_tip`.
    **uv:** `u` = arc length along the generator (0 at the base ring, `length` at the tip ring,
    negative on the base cap), `v` = `radius · θ`.
    """
    L = _positive("length", length)
    R = _positive("radius", radius)
    n_circ = _positive("n_circ", n_circ, integer=True, minimum=6)
    h = 2 * np.pi * R / n_circ
    n_axial = max(1, int(round(L / h))) if n_axial is None else _positive(
        "n_axial", n_axial, integer=True, minimum=1)
    if caps not in ("flat", "hemisphere"):
        raise ValueError(f"caps must be 'flat' or 'hemisphere', got {caps!r}")
    quarter = np.pi * R / 2
    if n_cap is None:
        n_cap = max(1, int(round((R if caps == "flat" else quarter) / h)))
    n_cap = _positive("n_cap", n_cap, integer=True, minimum=1)

    k = np.arange(n_cap + 1)  # 0 = pole ... n_cap = wall end ring
    if caps == "flat":
        cap_r = R * k / n_cap
        cap_dz = np.zeros_like(cap_r)
        cap_s = R - cap_r  # arc length from the wall end ring
    else:
        phi = 0.5 * np.pi * k / n_cap
        cap_r = R * np.sin(phi)
        cap_dz = R * np.cos(phi)
        cap_s = R * (0.5 * np.pi - phi)
    cap_n = np.maximum(3, np.round(n_circ * cap_r / R)).astype(int)
    cap_n[-1] = n_circ
    wall_z = L * np.arange(n_axial + 1) / n_axial

    # Counter-clockwise in (r, z): base pole -> base ring -> up the wall -> tip ring -> tip pole.
    r = np.concatenate([cap_r, np.full(n_axial - 1, R), cap_r[::-1]])
    z = np.concatenate([-cap_dz, wall_z[1:-1], L + cap_dz[::-1]])
    n = np.concatenate([cap_n, np.full(n_axial - 1, n_circ), cap_n[::-1]])
    u_ring = np.concatenate([-cap_s, wall_z[1:-1], L + cap_s[::-1]])
    points, tris, rings, band = revolve(r, z, n, diagonals=diagonals)

    nr = len(rings)
    base_ring, tip_ring = n_cap, nr - 1 - n_cap
    uv = np.zeros((len(points), 2))
    for kk, (idx, th) in enumerate(rings):
        uv[idx, 0] = u_ring[kk]
        uv[idx, 1] = R * th
    node_sets = {
        "clamped": np.concatenate([rings[kk][0] for kk in range(base_ring + 1)]),
        "tip": np.concatenate([rings[kk][0] for kk in range(tip_ring, nr)]),
        "base_ring": rings[base_ring][0],
        "tip_ring": rings[tip_ring][0],
        "base_center": rings[0][0],
        "tip_center": rings[-1][0],
    }
    node_sets.update(_line_sets(rings[base_ring:tip_ring + 1], (0, 90, 180, 270)))
    element_sets = {
        "cap_base": np.flatnonzero(band < base_ring),
        "wall": np.flatnonzero((band >= base_ring) & (band < tip_ring)),
        "cap_tip": np.flatnonzero(band >= tip_ring),
    }
    return TriMesh.from_arrays(points, tris, node_sets, element_sets, uv)


def open_cylinder(length=100.0, radius=10.0, n_circ=32, n_axial=None, theta_range=None,
                  diagonals="uniform"):
    """An open cylindrical wall along +z (or a sector of it when `theta_range = (θ0, θ1)` rad);
    `diagonals` as for `closed_tube` (default `"uniform"`).

    **Node sets:** `bottom` (z = 0), `top` (z = L); for a sector also `theta0`, `theta1`
    (the straight edges); `line_0`, `line_90`, `line_180`, `line_270` for a full cylinder.
    **Element sets:** `wall`. **uv:** `(z, R θ)`.
    """
    L = _positive("length", length)
    R = _positive("radius", radius)
    n_circ = _positive("n_circ", n_circ, integer=True, minimum=2 if theta_range else 6)
    if theta_range is not None:
        t0, t1 = map(float, theta_range)
        if not t1 > t0 or t1 - t0 >= 2 * np.pi:
            raise ValueError(f"theta_range must satisfy θ0 < θ1 < θ0 + 2π, got {theta_range}")
        h = R * (t1 - t0) / (n_circ - 1)
    else:
        h = 2 * np.pi * R / n_circ
    n_axial = max(1, int(round(L / h))) if n_axial is None else _positive(
        "n_axial", n_axial, integer=True, minimum=1)
    z = L * np.arange(n_axial + 1) / n_axial
    points, tris, rings, _ = revolve(np.full_like(z, R), z, np.full(len(z), n_circ), theta_range,
                                     diagonals=diagonals)
    uv = np.zeros((len(points), 2))
    for kk, (idx, th) in enumerate(rings):
        uv[idx] = np.stack([np.full_like(th, z[kk]), R * th], 1)
    node_sets = {"bottom": rings[0][0], "top": rings[-1][0]}
    if theta_range is None:
        node_sets.update(_line_sets(rings, (0, 90, 180, 270)))
    else:
        node_sets["theta0"] = np.array([idx[0] for idx, _ in rings])
        node_sets["theta1"] = np.array([idx[-1] for idx, _ in rings])
    return TriMesh.from_arrays(points, tris, node_sets, {"wall": np.arange(len(tris))}, uv)


def cylindrical_panel(radius=25.0, length=50.0, theta_range=(-np.radians(40), np.radians(40)),
                      n_circ=9, n_axial=None):
    """A cylindrical panel (e.g. the Scordelis–Lo roof): the sector `theta_range` of an open
    cylinder about the z axis, θ measured from +x (the crown at θ = 0 lies on +x).

    Same sets as `open_cylinder` with a sector: `bottom`, `top` (curved edges at z = 0, L),
    `theta0`, `theta1` (straight edges).
    """
    return open_cylinder(length, radius, n_circ, n_axial, theta_range)


def hemisphere(radius=10.0, n_circ=32, n_rings=None, hole_angle=None, theta_range=None):
    """A hemispherical dome over the equator z = 0, pole at +z, normals outward.

    **Arguments:**
    - `hole_angle`: polar half-angle of a hole at the pole (rad), e.g. `np.radians(18)`; `None`
      closes the pole.
    - `theta_range`: `(θ0, θ1)` for a sector (e.g. `(0, π/2)` for a quarter model).

    **Node sets:** `equator`, and `pole` (no hole) or `hole` (the hole's edge); for a sector
    also `theta0`, `theta1`. **uv:** (arc length from the equator along the meridian, R θ).
    """
    R = _positive("radius", radius)
    n_circ = _positive("n_circ", n_circ, integer=True, minimum=3 if theta_range else 6)
    phi0 = 0.0 if hole_angle is None else float(hole_angle)
    if not 0.0 <= phi0 < 0.5 * np.pi:
        raise ValueError(f"hole_angle must lie in [0, π/2), got {hole_angle!r}")
    span = 2 * np.pi if theta_range is None else float(theta_range[1] - theta_range[0])
    h = R * span / (n_circ if theta_range is None else n_circ - 1)
    if n_rings is None:
        n_rings = max(1, int(round(R * (0.5 * np.pi - phi0) / h)))
    phi = np.linspace(0.5 * np.pi, phi0, n_rings + 1)  # equator -> pole: counter-clockwise
    r = R * np.sin(phi)
    if hole_angle is None:
        r[-1] = 0.0
    z = R * np.cos(phi)
    frac = np.sin(phi)
    n = np.maximum(3 if theta_range is None else 2, np.round(n_circ * frac)).astype(int)
    n[0] = n_circ
    points, tris, rings, _ = revolve(r, z, n, theta_range)
    uv = np.zeros((len(points), 2))
    for kk, (idx, th) in enumerate(rings):
        uv[idx] = np.stack([np.full_like(th, R * (0.5 * np.pi - phi[kk])), R * th], 1)
    node_sets = {"equator": rings[0][0], ("hole" if hole_angle is not None else "pole"): rings[-1][0]}
    if theta_range is not None:
        node_sets["theta0"] = np.array([idx[0] for idx, _ in rings])
        node_sets["theta1"] = np.array([idx[-1] for idx, _ in rings])
    return TriMesh.from_arrays(points, tris, node_sets, {"shell": np.arange(len(tris))}, uv)


def ring_tube(major_radius=40.0, minor_radius=8.0, n_major=64, n_minor=16):
    """A torus (the paper's ring structure, S9): centre-line circle of `major_radius` in the
    xy plane, circular cross-section of `minor_radius`; closed, outward normals.

    **Node sets:** `outer`, `inner`, `top`, `bottom` (the four lines of latitude at φ = 0, π,
    π/2, 3π/2 on the cross-section), `line_0`, `line_90`, `line_180`, `line_270` (the cross-
    section rings at those angles about z). **uv:** (R0 θ, r φ).
    """
    R0 = _positive("major_radius", major_radius)
    r0 = _positive("minor_radius", minor_radius)
    if not r0 < R0:
        raise ValueError(f"minor_radius ({r0}) must be smaller than major_radius ({R0})")
    n_major = _positive("n_major", n_major, integer=True, minimum=6)
    n_minor = _positive("n_minor", n_minor, integer=True, minimum=6)
    phi = 2 * np.pi * np.arange(n_minor) / n_minor  # counter-clockwise in (r, z)
    points, tris, rings, _ = revolve(R0 + r0 * np.cos(phi), r0 * np.sin(phi),
                                     np.full(n_minor, n_major), closed_profile=True)
    uv = np.zeros((len(points), 2))
    for kk, (idx, th) in enumerate(rings):
        uv[idx] = np.stack([R0 * th, np.full_like(th, r0 * phi[kk])], 1)
    by_phi = {name: rings[int(round(f * n_minor)) % n_minor][0]
              for name, f in (("outer", 0.0), ("top", 0.25), ("inner", 0.5), ("bottom", 0.75))}
    sections = {}
    for deg in (0, 90, 180, 270):
        th = np.radians(deg)
        sections[f"line_{deg}"] = np.array(
            [idx[np.argmin(np.abs((ang - th + np.pi) % (2 * np.pi) - np.pi))] for idx, ang in rings])
    return TriMesh.from_arrays(points, tris, {**by_phi, **sections}, {"wall": np.arange(len(tris))}, uv)


def _grid_triangles(nx, ny, node):
    """Triangles of an (nx × ny)-cell grid with alternating diagonals (no preferred direction)."""
    i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    i, j = i.ravel(), j.ravel()
    a, b, c, d = node(i, j), node(i + 1, j), node(i + 1, j + 1), node(i, j + 1)
    flip = (i + j) % 2 == 1
    t1 = np.where(flip[:, None], np.stack([a, b, d], 1), np.stack([a, b, c], 1))
    t2 = np.where(flip[:, None], np.stack([b, c, d], 1), np.stack([a, c, d], 1))
    return np.concatenate([t1, t2])


def flat_sheet(width=100.0, height=20.0, nx=50, ny=10):
    """A flat rectangular sheet `[0, width] × [0, height]` in the xy plane, normal +z.

    **Node sets:** `x0`, `x1`, `y0`, `y1` (the four edges). **uv:** (x, y).
    """
    W = _positive("width", width)
    H = _positive("height", height)
    nx = _positive("nx", nx, integer=True, minimum=1)
    ny = _positive("ny", ny, integer=True, minimum=1)
    x, y = np.meshgrid(np.linspace(0, W, nx + 1), np.linspace(0, H, ny + 1), indexing="ij")
    points = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], 1)
    node = lambda i, j: i * (ny + 1) + j
    tris = _grid_triangles(nx, ny, node)
    ii, jj = np.meshgrid(np.arange(nx + 1), np.arange(ny + 1), indexing="ij")
    ii, jj = ii.ravel(), jj.ravel()
    sets = {"x0": np.flatnonzero(ii == 0), "x1": np.flatnonzero(ii == nx),
            "y0": np.flatnonzero(jj == 0), "y1": np.flatnonzero(jj == ny)}
    return TriMesh.from_arrays(points, tris, sets, {"sheet": np.arange(len(tris))}, points[:, :2])


def sealed_sheet(width=100.0, height=20.0, nx=50, ny=10, gap=1.0):
    """The sealed two-layer sheet of the fabric actuators: two rectangular layers joined along
    their whole boundary (the seam), forming one closed pouch.

    The layers bulge apart by `±gap/2 · sin(πx/W) sin(πy/H)` (mm) so the pouch has a positive
    enclosed volume and a well-defined outward normal before inflation; `gap` must be > 0.

    **Node sets:** `seam` (the shared boundary), `x0`, `x1` (seam nodes at the short edges),
    `top_center`, `bottom_center`. **Element sets:** `top`, `bottom`. **uv:** (x, y) on both.
    """
    W = _positive("width", width)
    H = _positive("height", height)
    g = _positive("gap", gap)
    nx = _positive("nx", nx, integer=True, minimum=2)
    ny = _positive("ny", ny, integer=True, minimum=2)
    xs, ys = np.linspace(0, W, nx + 1), np.linspace(0, H, ny + 1)
    ii, jj = np.meshgrid(np.arange(nx + 1), np.arange(ny + 1), indexing="ij")
    ii, jj = ii.ravel(), jj.ravel()
    boundary = (ii == 0) | (ii == nx) | (jj == 0) | (jj == ny)
    # Top layer: all grid nodes; bottom layer: its own interior nodes, the seam shared.
    top_id = np.arange(len(ii))
    n_int = int((~boundary).sum())
    bot_id = top_id.copy()
    bot_id[~boundary] = len(ii) + np.arange(n_int)
    x, y = xs[ii], ys[jj]
    bulge = 0.5 * g * np.sin(np.pi * x / W) * np.sin(np.pi * y / H)
    points = np.concatenate([np.stack([x, y, bulge], 1),
                             np.stack([x, y, -bulge], 1)[~boundary]])
    grid = lambda i, j: i * (ny + 1) + j
    t_top = top_id[_grid_triangles(nx, ny, grid)]
    t_bot = bot_id[_grid_triangles(nx, ny, grid)][:, ::-1]  # reversed: normal −z, outward
    tris = np.concatenate([t_top, t_bot])
    uv = np.concatenate([np.stack([x, y], 1), np.stack([x, y], 1)[~boundary]])
    centre = grid(nx // 2, ny // 2)
    sets = {"seam": np.flatnonzero(boundary), "x0": np.flatnonzero(ii == 0),
            "x1": np.flatnonzero(ii == nx), "top_center": np.array([top_id[centre]]),
            "bottom_center": np.array([bot_id[centre]])}
    esets = {"top": np.arange(len(t_top)), "bottom": len(t_top) + np.arange(len(t_bot))}
    return TriMesh.from_arrays(points, tris, sets, esets, uv)


def estimated_nodes(g: dict) -> float:
    """Approximate node count of the mesh that `closed_tube` (`kind = "tube"`: `length`,
    `radius`, `n_circ`, optional `n_axial`, `caps`) or `ring_tube` (`kind = "ring"`: `n_major`,
    `n_minor`) would generate from a geometry table (a design problem's `[geometry]`), by their
    spacing rules, without building it (float: it may be astronomically large; the memory
    guards use it before allocating). Invalid values (non-finite, not positive) give 0: the
    generator then raises its own error naming the argument."""
    keys = (("length", "radius", "n_circ") if g.get("kind", "tube") == "tube"
            else ("n_major", "n_minor"))
    vals = [g.get(k) for k in keys] + ([g["n_axial"]] if g.get("n_axial") is not None else [])
    if not all(isinstance(v, (int, float)) and math.isfinite(v) and v > 0 for v in vals):
        return 0.0
    if g.get("kind", "tube") == "tube":
        h = 2 * math.pi * g["radius"] / g["n_circ"]
        n_axial = g.get("n_axial") or max(1, round(g["length"] / h))
        q = math.pi * g["radius"] / 2 if g.get("caps") == "hemisphere" else g["radius"]
        n_cap = max(1, round(q / h))
        return float(g["n_circ"]) * (n_axial - 1) + 2 * (g["n_circ"] * (n_cap + 1) / 2 + 3)
    return float(g["n_major"]) * g["n_minor"]
