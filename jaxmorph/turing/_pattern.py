"""From a steady pattern to two materials, and the S5 pattern–orientation comparison.

- `threshold`: the level `c` at which the P1 super-level set `{U > c}` covers the target stiff
  area fraction (exact area of the set per triangle for linear U, then bisection), the per-element
  stiff fraction, and a 0/1 phase per element chosen so that its area also hits the target (to
  within one element's area).
- `isolines`: marching triangles on the P1 field: one straight segment per triangle the level
  crosses (seed S5, Figure S3a: "edge lines of the Turing pattern discretised into line
  elements").
- `orientation_statistics`: angle δ ∈ [0°, 90°] between each segment and the fibre direction of
  its triangle (0° aligned, 90° perpendicular), length-weighted: histogram, mean, fraction within
  15°, the order parameter ⟨cos 2δ⟩ (1 aligned, 0 random, −1 perpendicular), and the stripe period
  `2 · area / iso-line length` (exact for parallel stripes: two iso-lines per period; biased low
  where the mesh does not resolve the activator fronts, width ≈ √(W_u/d_u), because the P1
  iso-lines then zig-zag).
- `alignment_score`: a differentiable counterpart of ⟨cos 2δ⟩ that needs no iso-line
  extraction: the iso-lines of U are perpendicular to ∇U, so `cos 2δ = 1 − 2 (n·ĝ)²` at every
  point; averaged with weight |∇U| (the coarea formula: iso-line length over all levels).
- `connectivity`: connected components of each phase across shared triangle edges and, given
  two end node sets, the share of each phase that spans from one end to the other (Figure S2d).
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..mesh import edge_adjacency
from ._operator import SurfaceOperator


def _check_field(name, U, n):
    U = jnp.asarray(U, dtype=jnp.float64)
    if U.shape != (n,):
        raise ValueError(f"{name} must be a nodal field of shape ({n},), got {U.shape}")
    if not np.all(np.isfinite(np.asarray(U))):
        raise ValueError(f"{name} has non-finite values")
    return U


@jax.jit  # also called eagerly (`threshold`): one program, not one per operation
def element_fraction_above(Ue, level):
    """`(M,)` exact area fraction of each triangle where the linear field with corner values
    `Ue (M, 3)` exceeds `level`."""
    u = jnp.sort(Ue, axis=-1)
    u0, u1, u2 = u[:, 0], u[:, 1], u[:, 2]
    c = level
    safe = lambda d: jnp.where(d > 0, d, 1.0)
    upper = (u2 - c) ** 2 / safe((u2 - u0) * (u2 - u1))  # u1 ≤ c < u2: a corner triangle above
    lower = 1.0 - (c - u0) ** 2 / safe((u1 - u0) * (u2 - u0))  # u0 < c < u1: one below
    return jnp.where(c >= u2, 0.0, jnp.where(c <= u0, 1.0, jnp.where(c >= u1, upper, lower)))


@jax.jit
def level_for_fraction(Ue, areas, target):
    total = jnp.sum(areas)
    frac = lambda c: jnp.sum(areas * element_fraction_above(Ue, c)) / total

    def body(_, lohi):
        lo, hi = lohi
        mid = 0.5 * (lo + hi)
        above = frac(mid) > target  # fraction decreases with the level
        return jnp.where(above, mid, lo), jnp.where(above, hi, mid)

    lo, hi = jax.lax.fori_loop(0, 200, body, (jnp.min(Ue) - 1e-12, jnp.max(Ue) + 1e-12))
    c = 0.5 * (lo + hi)
    return c, frac(c)


class Thresholded(eqx.Module):
    """Two-material pattern: `level` (the U threshold), `stiff_fraction (M,)` in [0, 1] (exact
    area fraction of `{U > level}` per triangle), `phase (M,)` int32 (1 = stiff, 0 = soft),
    `area_fraction` (of `{U > level}`), `phase_area_fraction` (area share of phase 1),
    `target`."""

    level: jax.Array
    stiff_fraction: jax.Array
    phase: jax.Array
    area_fraction: jax.Array
    phase_area_fraction: jax.Array
    target: float = eqx.field(static=True)


def threshold(U, op: SurfaceOperator, fraction=0.5) -> Thresholded:
    """Threshold the nodal field `U (N,)` so that the stiff phase (U above the level) covers
    `fraction` of the area (default 0.5, as in the paper).

    The phase of a triangle is 1 for the triangles with the largest stiff fraction (ties broken
    by the mean U) up to the target area, so the element phase hits the target to within the
    area of one triangle, not only on average.
    """
    if not 0.0 < fraction < 1.0:
        raise ValueError(f"fraction must lie in (0, 1), got {fraction!r}")
    U = _check_field("U", U, op.n_nodes)
    Ue = U[op.triangles]
    level, achieved = level_for_fraction(Ue, op.areas, fraction)
    sf = element_fraction_above(Ue, level)
    a = np.asarray(op.areas)
    mean_u = np.asarray(jnp.mean(Ue, axis=1))
    span = max(float(np.ptp(mean_u)), 1e-300)
    key = np.asarray(sf) + 1e-9 * (mean_u - mean_u.min()) / span
    order = np.argsort(-key, kind="stable")
    cum = np.cumsum(a[order]) / a.sum()
    k = int(np.argmin(np.abs(np.concatenate([[0.0], cum]) - fraction)))
    phase = np.zeros(len(a), np.int32)
    phase[order[:k]] = 1
    return Thresholded(level, sf, jnp.asarray(phase), achieved,
                       jnp.asarray(float(a[phase == 1].sum() / a.sum())), float(fraction))


@jax.jit
def _isolines(corners, Ue, level):
    s = Ue > level  # (M, 3) classification of the corners
    i0 = jnp.array([0, 1, 2])
    i1 = jnp.array([1, 2, 0])
    cross = s[:, i0] != s[:, i1]  # (M, 3) edges crossed
    ua, ub = Ue[:, i0], Ue[:, i1]
    t = (level - ua) / jnp.where(cross, ub - ua, 1.0)
    pts = corners[:, i0] + t[..., None] * (corners[:, i1] - corners[:, i0])  # (M, 3 edges, 3)
    valid = jnp.sum(cross, axis=1) == 2  # 0 or 2 crossings for a 0/1 classification
    # the two crossed edges: first and last True in each row
    first = jnp.argmax(cross, axis=1)
    last = 2 - jnp.argmax(cross[:, ::-1], axis=1)
    seg = jnp.stack([jnp.take_along_axis(pts, first[:, None, None], 1)[:, 0],
                     jnp.take_along_axis(pts, last[:, None, None], 1)[:, 0]], axis=1)
    return seg, valid


def isolines(geometry, U, level):
    """Iso-line segments of the P1 field `U (N,)` at `level`.

    **Returns:** `(segments (S, 2, 3), elements (S,))`: segment end points (mm, in the
    geometry's coordinates; unwrapped on a `PeriodicGrid`) and the triangle of each segment.
    """
    U = _check_field("U", U, int(geometry.n_nodes))
    tri = jnp.asarray(geometry.triangles)
    seg, valid = _isolines(jnp.asarray(geometry.element_points(), jnp.float64), U[tri],
                           jnp.asarray(level, jnp.float64))
    idx = np.flatnonzero(np.asarray(valid))
    return np.asarray(seg)[idx], idx


def element_fibres(op: SurfaceOperator):
    """`(M, 3)` unit fibre direction per triangle: the principal eigenvector of its tangent
    orientation tensor."""
    _, vecs = jnp.linalg.eigh(op.orientation)
    return vecs[..., -1]


def segment_angles(segments, elements, op: SurfaceOperator):
    """`(angles_deg (S,), lengths (S,))`: angle in [0°, 90°] between each segment and the fibre
    of its triangle, and the segment lengths (units of `segments`)."""
    d = segments[:, 1] - segments[:, 0]
    length = np.linalg.norm(d, axis=1)
    t = d / np.maximum(length, 1e-300)[:, None]
    n = np.asarray(element_fibres(op))[elements]
    c = np.clip(np.abs(np.sum(t * n, axis=1)), 0.0, 1.0)
    return np.degrees(np.arccos(c)), length


def orientation_statistics(geometry, op: SurfaceOperator, U, level, bins=18,
                           length_unit=1.0):
    """S5 statistics of the iso-line at `level` against the orientation field (length-weighted).

    **Returns:** dict: `mean_angle_deg`, `median_angle_deg`, `fraction_within_15deg`,
    `order_parameter` (⟨cos 2δ⟩), `n_segments`, `isoline_length_mm`, `stripe_period_mm`
    (`2 · area / length`), `stripe_period_model` (the same in model units, `length_unit` mm
    each), `histogram` (`bins` length-weighted densities over [0°, 90°]) and `bin_edges_deg`;
    plus `angles_deg`, `lengths_mm` arrays (for plotting; not JSON).
    """
    segs, el = isolines(geometry, U, level)
    area_mm2 = float(jnp.sum(op.areas)) * length_unit**2
    if len(el) == 0:
        raise ValueError("the level does not cross the field anywhere: no iso-line (a uniform "
                         "pattern?)")
    ang, ln = segment_angles(segs, el, op)
    w = ln / ln.sum()
    hist, edges = np.histogram(ang, bins=bins, range=(0.0, 90.0), weights=w)
    order = np.argsort(ang)
    cdf = np.cumsum(w[order])
    L = float(ln.sum())
    return {
        "mean_angle_deg": float(np.sum(w * ang)),
        "median_angle_deg": float(ang[order][np.searchsorted(cdf, 0.5)]),
        "fraction_within_15deg": float(np.sum(w[ang <= 15.0])),
        "order_parameter": float(np.sum(w * np.cos(2 * np.radians(ang)))),
        "n_segments": int(len(el)),
        "isoline_length_mm": L,
        "stripe_period_mm": 2.0 * area_mm2 / L,
        "stripe_period_model": 2.0 * area_mm2 / L / length_unit,
        "histogram": (hist / (edges[1] - edges[0])).tolist(),
        "bin_edges_deg": edges.tolist(),
        "angles_deg": ang,
        "lengths_mm": ln,
    }


def alignment_score(op: SurfaceOperator, U, eps=1e-12):
    """Differentiable stripe–orientation alignment in [−1, 1] (jittable, `grad` w.r.t. `U` and
    through `op.orientation`):

        S = Σ_e A_e |g_e| (1 − 2 g_eᵀ a_e g_e / |g_e|²) / Σ_e A_e |g_e|,   g_e = ∇U on triangle e

    with `a_e` the unit-trace tangent orientation tensor. For a rank-one `a = n⊗n` the bracket is
    `cos 2δ` of the local iso-line (⊥ ∇U) against n, so S is the |∇U|-weighted ⟨cos 2δ⟩ over all
    levels: +1 for stripes along the fibres, −1 across them. `eps` (squared-gradient units)
    regularises |g| at flat spots.
    """
    g = jnp.einsum("ei,eia->ea", U[op.triangles], op.grads)
    g2 = jnp.sum(g * g, axis=-1)
    mag = jnp.sqrt(g2 + eps)
    gag = jnp.einsum("ea,eab,eb->e", g, op.orientation, g)
    w = op.areas * mag
    return jnp.sum(op.areas * (mag - 2.0 * gag / mag)) / jnp.sum(w)


def _components(triangles, member):
    """Labels of the connected components of the triangles in `member (M,)` (edge-connected)."""
    adj, _ = edge_adjacency(np.asarray(triangles))
    inner = adj[(adj[:, 1] >= 0)]
    pairs = inner[member[inner[:, 0]] & member[inner[:, 1]]]
    lab = np.arange(len(member))
    while True:  # min-label propagation with pointer jumping (vectorised; O(log diameter) rounds)
        m = np.minimum(lab[pairs[:, 0]], lab[pairs[:, 1]])
        new = lab.copy()
        np.minimum.at(new, pairs[:, 0], m)
        np.minimum.at(new, pairs[:, 1], m)
        new = new[new]
        if np.array_equal(new, lab):
            break
        lab = new
    return np.where(member, lab, -1)


def connectivity(triangles, phase, areas, ends=None):
    """Connectivity of both phases (edge-connected triangles).

    **Arguments:** `triangles (M, 3)`, `phase (M,)` (1 = stiff, 0 = soft), `areas (M,)`;
    `ends`: optional pair `(nodes_a, nodes_b)` of node-index arrays, e.g. the two end rings
    of a tube section (`node_sets["bottom"]`, `node_sets["top"]`).

    **Returns:** dict with, for `stiff` and `soft`: `components` (count), `largest_share` (area
    of the largest component / area of the phase); with `ends` also `spanning_share`: the area
    share of the phase in components that touch both ends (a triangle touches an end when one of
    its corners is in it). A fully connected stiff network has `largest_share = 1`; isolated
    stiff spots give many components and a small share. On a tube with stripes along a helix
    every stripe is its own component (`largest_share ≈ 1 / stripes`) but spans the tube
    (`spanning_share = 1`); broken stripes and spots do not span (Figure S2d).
    """
    tri = np.asarray(triangles)
    phase = np.asarray(phase).astype(bool)
    a = np.asarray(areas)
    touch = None
    if ends is not None:
        if len(ends) != 2:
            raise ValueError(f"ends must be a pair (nodes_a, nodes_b), got {len(ends)} items")
        n = int(tri.max()) + 1
        touch = []
        for k, nodes in enumerate(ends):
            nodes = np.asarray(nodes)
            if nodes.ndim != 1 or nodes.size == 0 or not np.issubdtype(nodes.dtype, np.integer):
                raise ValueError(f"ends[{k}] must be a non-empty 1-D integer array of node "
                                 f"indices, got shape {nodes.shape}, dtype {nodes.dtype}")
            if nodes.min() < 0 or nodes.max() >= n:
                raise ValueError(f"ends[{k}] has node indices outside [0, {n})")
            inside = np.zeros(n, bool)
            inside[nodes] = True
            touch.append(inside[tri].any(axis=1))
    out = {}
    for name, member in (("stiff", phase), ("soft", ~phase)):
        lab = _components(tri, member)
        if not member.any():
            out[name] = {"components": 0, "largest_share": 0.0}
            if touch is not None:
                out[name]["spanning_share"] = 0.0
            continue
        _, inv = np.unique(lab[member], return_inverse=True)
        comp_area = np.bincount(inv, weights=a[member])
        out[name] = {"components": int(len(comp_area)),
                     "largest_share": float(comp_area.max() / comp_area.sum())}
        if touch is not None:
            both = np.intersect1d(lab[member & touch[0]], lab[member & touch[1]])
            spans = member & np.isin(lab, both)
            out[name]["spanning_share"] = float(a[spans].sum() / a[member].sum())
    return out
