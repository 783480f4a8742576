"""The tube's conventions: clamped base, ordered tip ring, wall cross-sections, bend and twist.

A tube (`mesh.closed_tube`, or an open `mesh.open_cylinder`) runs along +z from its clamped base
(z = 0) to its tip (z = L). Every stage that measures a tube (design, verify, sweep, refine, the
report) takes these from here, so they all measure the same thing.

- **Clamped set:** the node set `clamped` (the whole base cap of a `closed_tube`; `bottom` of an
  open cylinder), all five DOFs fixed (`boundary_conditions`).
- **Tip ring:** the wall's end ring at the tip (node set `tip_ring`; `top` of an open cylinder),
  ordered counter-clockwise about +z in the reference configuration, so its loop normal points
  along +z. A subdivided mesh (`turing.subdivide`) appends the ring's new midpoints at the end
  of the set; `tip_ring` sorts them back into the loop.
- **Sections:** the wall's node rings (equal reference z), with centroid weights `(K, N)`
  (1/|ring| on a ring's nodes) and reference arc lengths `(K,)` (their z, mm).
- **Bend angle (seed S8):** the rotation of the tip section: the angle between the deformed and
  the reference normal of the tip ring (Newell's vector-area normal of the ordered loop: exact
  for a planar loop, the least-squares plane normal of a warped one), `atan2(|n × n₀|, n · n₀)`
  in [0°, 180°] (accurate near 0 and 180°, unlike `arccos`; the gradient is finite, zero, at
  exactly 0). A C-shape whose tip turns back towards the base passes 90°.
- **Twist angle:** the rotation of the tip section about its own normal: the swing (the minimal
  rotation taking n₀ to n, i.e. the bend) is removed from the centred deformed ring, and the
  remaining in-plane rotation is the least-squares (2-D Kabsch) angle
  `atan2(Σ n₀·(Pᵢ × qᵢ), Σ Pᵢ·qᵢ)`, in (−180°, 180°], positive counter-clockwise about +z.
  Exact for a rigid rotation (the swing–twist decomposition about the initial axis). The 5-DOF
  shell has no drilling rotation, so nodal triads cannot measure it.

Shapes: `x`, `x0` `(N, 3)` deformed and reference node positions (mm); rings are `(n,)` int
node indices. Angles in degrees unless `degrees=False`. All measures are pure `jax.numpy`:
jittable, vmappable and differentiable.
"""

from __future__ import annotations

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..mesh import TriMesh
from .._host_arrays import to_device

#: Node-set names of the clamped base and the tip ring, closed tube first, open cylinder second.
CLAMPED_SETS = ("clamped", "bottom")
TIP_SETS = ("tip_ring", "top")
BASE_SETS = ("base_ring", "bottom")


def _node_set(mesh: TriMesh, names, what):
    for n in names:
        if n in mesh.node_sets:
            return np.asarray(mesh.node_sets[n], np.int64)
    raise ValueError(f"the mesh has no {' / '.join(map(repr, names))} node set ({what}); "
                     f"node sets: {sorted(mesh.node_sets)}")


def clamped_nodes(mesh: TriMesh) -> np.ndarray:
    """`(m,)` node indices of the clamped base (node set `clamped`, or `bottom` of an open
    cylinder); `ValueError` naming the sets when the mesh has neither."""
    return _node_set(mesh, CLAMPED_SETS, "the clamped base of the tube")


def boundary_conditions(mesh: TriMesh) -> tuple:
    """The tube's supports as shell boundary conditions: the clamped base, all five DOFs fixed
    (`shell.clamped`)."""
    from .. import shell

    clamped_nodes(mesh)  # raises, naming the sets, when the mesh has none
    return (shell.clamped(next(n for n in CLAMPED_SETS if n in mesh.node_sets)),)


def order_ring(points, ring) -> np.ndarray:
    """`ring` `(n,)` sorted counter-clockwise about +z around its own centroid in the
    reference positions `points` `(N, 3)` (host, NumPy)."""
    ring = np.unique(np.asarray(ring, np.int64))
    p = np.asarray(points, float)[ring]
    c = p.mean(0)
    return ring[np.argsort(np.arctan2(p[:, 1] - c[1], p[:, 0] - c[0]), kind="stable")]


def tip_ring(mesh: TriMesh) -> np.ndarray:
    """`(n,)` node indices of the wall's tip ring, ordered counter-clockwise about +z."""
    return order_ring(mesh.points, _node_set(mesh, TIP_SETS, "the tube's tip ring, needed for "
                                             "the S8 bend angle"))


def base_ring(mesh: TriMesh) -> np.ndarray:
    """`(n,)` node indices of the wall's base ring, ordered counter-clockwise about +z."""
    return order_ring(mesh.points, _node_set(mesh, BASE_SETS, "the tube's base ring"))


class Sections(eqx.Module):
    """The wall's cross-sections (node rings of equal reference z).

    **Fields:** `weights` `(K, N)` centroid weights (1/|ring| on the ring's nodes, so the
    centroids are `weights @ x`), `s` `(K,)` reference arc lengths along the axis (mm, 0 at the
    base ring, L at the tip ring).
    """

    weights: jax.Array
    s: jax.Array

    def centroids(self, x):
        """`(K, 3)` section centroids of node positions `x` `(N, 3)`."""
        return self.weights @ x

    @property
    def n_sections(self) -> int:
        return self.weights.shape[0]


def sections(mesh: TriMesh) -> Sections:
    """The wall's sections of a tube mesh (element set `wall`): every level of reference z
    (rounded to 1e-9 mm) on the wall's nodes is one section."""
    if "wall" not in mesh.element_sets:
        raise ValueError(f"the tube mesh has no 'wall' element set; element sets: "
                         f"{sorted(mesh.element_sets)}")
    X = np.asarray(mesh.points)
    wall = np.zeros(mesh.n_nodes, bool)
    wall[np.asarray(mesh.triangles)[np.asarray(mesh.element_sets["wall"])].ravel()] = True
    z = np.round(X[:, 2], 9)
    levels = np.unique(z[wall])
    W = np.zeros((len(levels), mesh.n_nodes))
    for k, zk in enumerate(levels):
        idx = np.flatnonzero(wall & (z == zk))
        W[k, idx] = 1.0 / len(idx)
    return Sections(to_device(W), to_device(levels - levels[0]))


def section_ring(points, sections: Sections, s) -> np.ndarray:
    """`(n,)` node ring of the section nearest the reference arc length `s` (mm), ordered as
    `order_ring` (host, NumPy). With `bend_angle(x, x0, section_ring(X, sec, L / 2))` and
    `bend_angle(x, x0, tip, base_ring=section_ring(...))` the two halves of an S or a 3-D C are
    measured apart (`jaxmorph design`'s summary: `bend_first_half_deg`,
    `bend_second_half_deg`)."""
    k = int(np.argmin(np.abs(np.asarray(sections.s) - float(s))))
    return order_ring(points, np.flatnonzero(np.asarray(sections.weights)[k]))


def section_normal(x, ring):
    """Unit normal `(3,)` of the closed loop through `x[ring]` (in order around the loop):
    Newell's vector area `½ Σ pᵢ × pᵢ₊₁` of the centred points, normalised. Differentiable."""
    p = x[ring]
    p = p - jnp.mean(p, 0)
    a = 0.5 * jnp.sum(jnp.cross(p, jnp.roll(p, -1, axis=0)), 0)
    return a / jnp.linalg.norm(a)


def _safe_norm(v):
    s = jnp.sum(v * v)
    ok = s > 0
    return jnp.where(ok, jnp.sqrt(jnp.where(ok, s, 1.0)), 0.0)  # gradient 0, not NaN, at 0


def angle_between(a, b):
    """Angle (rad) between unit vectors `a`, `b`: `atan2(|a × b|, a · b)`, in [0, π]."""
    return jnp.arctan2(_safe_norm(jnp.cross(a, b)), jnp.dot(a, b))


# The measures are jitted: called eagerly (summaries, reports, sweeps) each jnp operation would
# otherwise compile on its own; under an outer trace they inline.
@functools.partial(jax.jit, static_argnames="degrees")
def bend_angle(x, x0, ring, base_ring=None, degrees=True):
    """THE bend angle of a tube (seed S8): the rotation of the tip section.

    **Arguments:** `x`, `x0` `(N, 3)` deformed and reference positions (mm); `ring` `(n,)` the
    tip ring in loop order (`tip_ring(mesh)`); `base_ring` optional: for a base that is not
    clamped, the angle between the tip and base normals minus its reference value;
    `degrees`.

    **Returns:** a scalar in [0, 180°].
    """
    n, n0 = section_normal(x, ring), section_normal(x0, ring)
    if base_ring is None:
        ang = angle_between(n, n0)
    else:
        b, b0 = section_normal(x, base_ring), section_normal(x0, base_ring)
        ang = angle_between(n, b) - angle_between(n0, b0)
    return jnp.degrees(ang) if degrees else ang


def _unswing(v, n, n0):
    """Rotate `v` `(n, 3)` by the minimal rotation taking unit `n` to unit `n0` (Rodrigues with
    `w = n × n0`, `c = n · n0`: `R v = c v + w × v + (w · v) w / (1 + c)`, smooth at w = 0)."""
    w, c = jnp.cross(n, n0), jnp.dot(n, n0)
    return c * v + jnp.cross(w, v) + (v @ w)[:, None] * w / (1.0 + c)


@functools.partial(jax.jit, static_argnames="degrees")
def twist_angle(x, x0, ring, degrees=True):
    """Twist of the tip section about its own normal (see the module notes): `(−180°, 180°]`,
    positive counter-clockwise about +z. `x`, `x0` `(N, 3)`, `ring` `(n,)` as for
    `bend_angle`; undefined for a bend of exactly 180°."""
    p, P = x[ring], x0[ring]
    p, P = p - jnp.mean(p, 0), P - jnp.mean(P, 0)
    n, n0 = section_normal(x, ring), section_normal(x0, ring)
    q = _unswing(p, n, n0)
    t = jnp.arctan2(jnp.sum(jnp.cross(P, q) @ n0), jnp.sum(P * q))
    return jnp.degrees(t) if degrees else t


class Tube(eqx.Module):
    """A tube mesh's conventions in one pytree (build with `Tube.from_mesh(mesh)`).

    **Fields:** `clamped` `(m,)` node indices of the clamped base, `tip_ring` `(n,)` and
    `base_ring` `(n,)` the wall's end rings in loop order, `sections` (`Sections`).
    Methods `bend_angle(x, x0)`, `twist_angle(x, x0)` (degrees), `centroids(x)` `(K, 3)`,
    `boundary_conditions(mesh)`.
    """

    clamped: jax.Array
    tip_ring: jax.Array
    base_ring: jax.Array
    sections: Sections

    @classmethod
    def from_mesh(cls, mesh: TriMesh) -> "Tube":
        return cls(to_device(clamped_nodes(mesh), np.int32), to_device(tip_ring(mesh), np.int32),
                   to_device(base_ring(mesh), np.int32), sections(mesh))

    def bend_angle(self, x, x0, degrees=True):
        return bend_angle(x, x0, self.tip_ring, degrees=degrees)

    def twist_angle(self, x, x0, degrees=True):
        return twist_angle(x, x0, self.tip_ring, degrees=degrees)

    def centroids(self, x):
        return self.sections.centroids(x)

    @staticmethod
    def boundary_conditions(mesh: TriMesh) -> tuple:
        return boundary_conditions(mesh)
