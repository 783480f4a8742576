"""The triangle surface mesh, a pytree."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._host_arrays import to_device


class MeshError(ValueError):
    """A mesh is degenerate, non-manifold, inconsistently oriented, or otherwise unusable."""


class TriMesh(eqx.Module):
    """A triangle surface mesh.

    **Fields:**
    - `points`: `(N, 3)` float, node coordinates in mm.
    - `triangles`: `(M, 3)` int, node indices, counter-clockwise seen from the outward (positive)
      side, so `(x1 − x0) × (x2 − x0)` is the outward normal.
    - `node_sets`: name -> `(k,)` int node indices (e.g. `"clamped"`, `"tip"`, `"line_0"`).
    - `element_sets`: name -> `(k,)` int triangle indices (e.g. `"wall"`, `"cap_base"`).
    - `uv`: `(N, 2)` float surface coordinates in mm for unrolling (for a tube: arc length along
      the generator, and circumferential arc length `R θ`), or `None`.
    - `closed`: whether the surface encloses a volume (no boundary edges).

    Everything is a JAX array (a pytree leaf) except `closed`, which is static. Build meshes with
    the generators in `jaxmorph.mesh` or `TriMesh.from_arrays`, which validates the input.
    """

    points: jax.Array
    triangles: jax.Array
    node_sets: dict
    element_sets: dict
    uv: jax.Array | None
    closed: bool = eqx.field(static=True)

    @classmethod
    def from_arrays(cls, points, triangles, node_sets=None, element_sets=None, uv=None,
                    check=True, coincident_nodes=False):
        """Build a mesh from arrays (validated by `check_mesh` unless `check=False`;
        `coincident_nodes=True` accepts distinct nodes at one position, e.g. a slit)."""
        points = np.asarray(points, dtype=float)
        triangles = np.asarray(triangles)
        if check:
            from ._quality import check_mesh

            check_mesh(points, triangles, coincident_nodes=coincident_nodes)
        from ._topology import boundary_edges

        closed = len(boundary_edges(triangles)) == 0
        ns = {k: np.asarray(v, dtype=np.int32) for k, v in (node_sets or {}).items()}
        es = {k: np.asarray(v, dtype=np.int32) for k, v in (element_sets or {}).items()}
        for kind, sets, n in (("node", ns, len(points)), ("element", es, len(triangles))):
            for k, v in sets.items():  # checked in NumPy: eager jnp reductions compile one by one
                if v.size and (int(v.min()) < 0 or int(v.max()) >= n):
                    raise MeshError(f"{kind} set {k!r} has indices outside [0, {n})")
        ns = {k: to_device(v) for k, v in ns.items()}  # no `stage` program per set size
        es = {k: to_device(v) for k, v in es.items()}
        return cls(
            points=to_device(points),
            triangles=to_device(triangles, np.int32),
            node_sets=ns,
            element_sets=es,
            uv=None if uv is None else to_device(uv, float),
            closed=closed,
        )

    @property
    def n_nodes(self) -> int:
        return self.points.shape[0]

    @property
    def n_elements(self) -> int:
        return self.triangles.shape[0]

    def element_points(self, points=None) -> jax.Array:
        """`(M, 3, 3)` corner coordinates `[element, corner, xyz]` (of `points` if given)."""
        return _corners(self.points if points is None else points, self.triangles)

    def with_points(self, points) -> "TriMesh":
        """The same topology and sets with new node coordinates (e.g. a deformed shape)."""
        return eqx.tree_at(lambda m: m.points, self, jnp.asarray(points))


@jax.jit  # eager calls (set-up): one program, not a gather and its index arithmetic
def _corners(x, triangles):
    return x[triangles]


@jax.jit
def triangle_normals(points, triangles) -> jax.Array:
    """`(M, 3)` area vectors `(x1 − x0) × (x2 − x0) / 2` (outward for an outward-oriented mesh)."""
    x = points[triangles]
    return 0.5 * jnp.cross(x[:, 1] - x[:, 0], x[:, 2] - x[:, 0])


def triangle_areas(points, triangles) -> jax.Array:
    """`(M,)` triangle areas (mm²)."""
    return jnp.linalg.norm(triangle_normals(points, triangles), axis=-1)


def surface_area(mesh: TriMesh, points=None) -> jax.Array:
    """Total area (mm²)."""
    return jnp.sum(triangle_areas(mesh.points if points is None else points, mesh.triangles))


def enclosed_volume(mesh: TriMesh, points=None) -> jax.Array:
    """Signed enclosed volume (mm³) by the divergence theorem, `Σ x0 · ((x1−x0)×(x2−x0)) / 6`.

    Positive for a closed, outward-oriented mesh; exact for the flat-faceted surface; invariant
    to translation only when the mesh is closed. Differentiable in `points`.
    """
    x = (mesh.points if points is None else points)[mesh.triangles]
    return jnp.sum(jnp.einsum("ei,ei->e", x[:, 0], jnp.cross(x[:, 1], x[:, 2]))) / 6.0


def element_geometry(corners):
    """P1 geometry of triangles with corners `(M, 3, 3)`: `(grads (M, 3, 3), areas (M,),
    normals (M, 3))`, `grads[e, i]` the tangent gradient of hat function i,
    `n × e_i / (2A)` with `e_i` the edge opposite corner i (no local 2D frame needed)."""
    x0, x1, x2 = corners[:, 0], corners[:, 1], corners[:, 2]
    nvec = jnp.cross(x1 - x0, x2 - x0)
    a2 = jnp.linalg.norm(nvec, axis=-1)
    n = nvec / a2[:, None]
    opp = jnp.stack([x2 - x1, x0 - x2, x1 - x0], axis=1)  # edge opposite each corner
    grads = jnp.cross(n[:, None, :], opp) / a2[:, None, None]
    return grads, 0.5 * a2, n
