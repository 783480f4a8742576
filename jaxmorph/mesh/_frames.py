"""Local tangent frames on triangle meshes (jittable).

A frame is a `(..., 3, 3)` orthonormal matrix whose rows are `(e1, e2, e3)` in global
components: `e3` the unit outward normal, `e1` the projection of a reference direction onto the
tangent plane, `e2 = e3 × e1`. Where the reference direction is (nearly) normal to the surface,
a fallback direction is used, so the frame is always defined.
"""

import jax
import jax.numpy as jnp

from ._trimesh import TriMesh, triangle_normals


def _unit(v, eps=1e-300):
    return v / jnp.maximum(jnp.linalg.norm(v, axis=-1, keepdims=True), eps)


# Jitted (here and in `triangle_normals`): run eagerly at set-up, each jnp operation would be
# compiled on its own (about 1 s of a model's build on a small tube); under a trace it inlines.
@jax.jit
def frames_from_normals(normals, reference):
    """Frames `(..., 3, 3)` from unit normals `(..., 3)` and reference directions `(..., 3)` or
    `(3,)`: `e1` = reference projected on the tangent plane (fallback: the global axis least
    aligned with the normal)."""
    n = _unit(normals)
    ref = jnp.broadcast_to(jnp.asarray(reference, dtype=n.dtype), n.shape)
    t = ref - jnp.sum(ref * n, -1, keepdims=True) * n
    axes = jnp.eye(3, dtype=n.dtype)
    fallback = axes[jnp.argmin(jnp.abs(n), axis=-1)]
    fallback = fallback - jnp.sum(fallback * n, -1, keepdims=True) * n
    weak = jnp.linalg.norm(t, axis=-1, keepdims=True) < 1e-6 * jnp.maximum(
        jnp.linalg.norm(ref, axis=-1, keepdims=True), 1e-300)
    e1 = _unit(jnp.where(weak, fallback, t))
    e2 = jnp.cross(n, e1)
    return jnp.stack([e1, e2, n], axis=-2)


def element_normals(mesh: TriMesh, points=None):
    """`(M, 3)` unit outward normals of the triangles."""
    return _unit(triangle_normals(mesh.points if points is None else points, mesh.triangles))


def node_normals(mesh: TriMesh, points=None):
    """`(N, 3)` unit node normals: the area-weighted mean of the adjacent triangle normals."""
    return _node_normals(mesh.points if points is None else points, mesh.triangles)


@jax.jit
def _node_normals(x, triangles):
    a = triangle_normals(x, triangles)  # area-weighted already
    acc = jnp.zeros_like(x).at[triangles.reshape(-1)].add(jnp.repeat(a, 3, axis=0))
    return _unit(acc)


def element_frames(mesh: TriMesh, reference=None, points=None):
    """`(M, 3, 3)` triangle frames. `reference` `(3,)` or `(M, 3)`; default: each triangle's first
    edge `x1 − x0`."""
    x = (mesh.points if points is None else points)[mesh.triangles]
    ref = x[:, 1] - x[:, 0] if reference is None else reference
    return frames_from_normals(element_normals(mesh, points), ref)


def node_frames(mesh: TriMesh, reference=(0.0, 0.0, 1.0), points=None):
    """`(N, 3, 3)` node frames from the node normals; `reference` `(3,)` or `(N, 3)`, default
    the z axis (the tube axis of `closed_tube`: `e1` is then the axial direction on the wall)."""
    return frames_from_normals(node_normals(mesh, points), reference)
