"""Objectives: scalar functions of the converged shell state, `J(state, params)`.

Each objective is an equinox Module called as `objective(state, params)` -> scalar (units in the
docstring). They are pure JAX and differentiable in the state (and in `params` where they use
it), so `jax.grad` through `jaxmorph.sensitivity.equilibrium` gives design gradients, and the
hand-written adjoint takes their state derivative as its right-hand side.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._host_arrays import to_device
from ..mesh import TriMesh
from ..tube import angle_between, section_normal, twist_angle


def _nodes(mesh: TriMesh, nodes):
    if isinstance(nodes, str):
        if nodes not in mesh.node_sets:
            raise ValueError(f"unknown node set {nodes!r}; the mesh has {sorted(mesh.node_sets)}")
        return to_device(mesh.node_sets[nodes])
    idx = np.atleast_1d(np.asarray(nodes))
    if idx.size == 0 or idx.min() < 0 or idx.max() >= mesh.n_nodes:
        raise ValueError(f"node indices must be non-empty and lie in [0, {mesh.n_nodes})")
    return to_device(idx, np.int32)


class NodeDisplacement(eqx.Module):
    """Mean displacement (mm) of a node set along `direction` (normalised): `mean (x − X)·e`."""

    nodes: jax.Array
    direction: jax.Array

    def __init__(self, mesh: TriMesh, nodes, direction):
        self.nodes = _nodes(mesh, nodes)
        d = np.asarray(direction, float)
        if d.shape != (3,) or not np.linalg.norm(d) > 0:
            raise ValueError(f"direction must be a non-zero 3-vector, got {direction!r}")
        self.direction = to_device(d / np.linalg.norm(d))

    @eqx.filter_jit
    def __call__(self, state, params):
        u = state.x[self.nodes] - params.X[self.nodes]
        return jnp.mean(u @ self.direction)


class NodeDistance(eqx.Module):
    """Distance (mm) between the centroids of two node sets in the deformed state."""

    first: jax.Array
    second: jax.Array

    def __init__(self, mesh: TriMesh, first, second):
        self.first, self.second = _nodes(mesh, first), _nodes(mesh, second)

    @eqx.filter_jit
    def __call__(self, state, params):
        d = jnp.mean(state.x[self.first], 0) - jnp.mean(state.x[self.second], 0)
        return jnp.sqrt(jnp.sum(d * d))


class TargetPositions(eqx.Module):
    """Target-shape mismatch (mm²): `½ mean_i |x_i − x̂_i|²` over a node set with target
    positions `target` `(k, 3)` — the general form of the paper's node-distance objectives."""

    nodes: jax.Array
    target: jax.Array

    def __init__(self, mesh: TriMesh, nodes, target):
        self.nodes = _nodes(mesh, nodes)
        t = np.asarray(target, float)
        if t.shape != (self.nodes.shape[0], 3):
            raise ValueError(f"target must have shape ({self.nodes.shape[0]}, 3), got {t.shape}")
        self.target = to_device(t)

    @eqx.filter_jit
    def __call__(self, state, params):
        r = state.x[self.nodes] - self.target
        return 0.5 * jnp.mean(jnp.sum(r * r, axis=1))


class EnclosedVolume(eqx.Module):
    """Enclosed volume (mm³) of the deformed closed surface."""

    triangles: jax.Array

    def __init__(self, mesh: TriMesh):
        if not mesh.closed:
            raise ValueError("EnclosedVolume needs a closed mesh")
        self.triangles = mesh.triangles

    @eqx.filter_jit
    def __call__(self, state, params):
        x = state.x[self.triangles]
        return jnp.sum(jnp.einsum("ei,ei->e", x[:, 0], jnp.cross(x[:, 1], x[:, 2]))) / 6.0


class TargetDisplacements(eqx.Module):
    """Target-displacement mismatch (mm²): `½ mean_i Σ_c (u_ic − û_ic)²` over a node set and the
    displacement components `c` in `components` (0 = x, 1 = y, 2 = z), `u = x − X`. Leaving out
    components lets a target prescribe, e.g., only the heights of a saddle or only the in-plane
    rotation of a twisted tip, while the free components (inflation) are not penalised."""

    nodes: jax.Array
    target: jax.Array
    mask: jax.Array

    def __init__(self, mesh: TriMesh, nodes, displacement, components=(0, 1, 2)):
        self.nodes = _nodes(mesh, nodes)
        t = np.asarray(displacement, float)
        if t.shape != (self.nodes.shape[0], 3):
            raise ValueError(f"displacement must have shape ({self.nodes.shape[0]}, 3), "
                             f"got {t.shape}")
        comps = sorted(set(int(c) for c in components))
        if not comps or comps[0] < 0 or comps[-1] > 2:
            raise ValueError(f"components must be a non-empty subset of (0, 1, 2), got {components!r}")
        self.target = to_device(t)
        self.mask = to_device(np.isin(np.arange(3), comps).astype(float))

    @eqx.filter_jit
    def __call__(self, state, params):
        r = (state.x[self.nodes] - params.X[self.nodes] - self.target) * self.mask
        return 0.5 * jnp.mean(jnp.sum(r * r, axis=1))


class CentrelineTarget(eqx.Module):
    """Target-curve mismatch (mm²) of a tube's centreline: `½ mean_k |c_k − ĉ_k|²`, with `c_k`
    the deformed centroid of cross-section k (a ring of nodes) and `ĉ_k` its target position.

    The general target-shape objective the paper's in-house code lacked (seed S6): any centreline
    curve, sampled at the sections' reference arc lengths. `weights` `(K, N)` holds the centroid
    weights (1/|ring| on the ring's nodes), so `c = W x`.
    """

    weights: jax.Array
    target: jax.Array

    def __init__(self, weights, target):
        W = np.asarray(weights, float)
        t = np.asarray(target, float)
        if W.ndim != 2 or t.shape != (W.shape[0], 3):
            raise ValueError(f"weights must be (K, N) and target (K, 3); got {W.shape}, {t.shape}")
        self.weights, self.target = to_device(W), to_device(t)

    def centroids(self, x):
        """`(K, 3)` section centroids of node positions `x` `(N, 3)`."""
        return self.weights @ x

    @eqx.filter_jit
    def __call__(self, state, params):
        r = self.centroids(state.x) - self.target
        return 0.5 * jnp.mean(jnp.sum(r * r, axis=1))


class Scaled(eqx.Module):
    """`scale · J(state, params)` for any objective `J` (e.g. −1 to maximise)."""

    objective: eqx.Module
    scale: float

    @eqx.filter_jit
    def __call__(self, state, params):
        return self.scale * self.objective(state, params)


# ---------------------------------------------------------------------------------------------
# Shape objectives of a tube against a target space curve, free of reference arc length.
#
# The centroids c_k of the wall's sections (`jaxmorph.tube.sections`) are scored against the
# target *curve* Γ, not against points at their reference arc lengths: a tube that bends the
# right way but lengthens is no longer scored as if every section were late along the curve.
# The tip's position and direction and the centreline's length are scored separately, so a
# straight tube lying along part of the curve is not a match. Every term is in mm² (angles
# times a length scale `scale`, the tube radius by default), so the weights are plain numbers.


def _segment_distances2(c, a, b):
    """`(K, M−1)` squared distances of points `c` `(K, 3)` to the segments `a → b` `(M−1, 3)`
    (orthogonal projection, clipped to the segment's ends)."""
    d = b - a
    t = jnp.clip(jnp.einsum("kmi,mi->km", c[:, None, :] - a[None], d) / jnp.sum(d * d, 1), 0.0, 1.0)
    r = c[:, None, :] - (a[None] + t[..., None] * d[None])
    return jnp.sum(r * r, -1)


class CurveDistance(eqx.Module):
    """Distance of a tube's centreline to a target curve (mm²): `½ mean_k d(c_k, Γ)²`, `c_k =
    W x` the deformed section centroids and `d(c, Γ)` the exact distance to the polyline Γ
    (`curve` `(M, 3)`, densely resampled: `prepare_curve`), i.e. the minimum over its segments of
    the distance to the clipped orthogonal projection.

    Differentiable: `∇_c ½ d² = c − f(c)` with `f` the nearest point of Γ, continuous in `c`
    (at a vertex both segments give the same foot point); only where two distinct parts of Γ
    are equally near (its medial axis, far from the curve for the tube's cases) does `d` have a
    kink. Chosen over a soft minimum over the points of Γ, which underestimates the distance by
    `τ log(number of near points)` and needs a temperature; the projection needs none.
    """

    weights: jax.Array
    curve: jax.Array

    def __init__(self, weights, curve):
        W, g = np.asarray(weights, float), np.asarray(curve, float)
        if W.ndim != 2 or g.ndim != 2 or g.shape[1] != 3 or len(g) < 2:
            raise ValueError(f"weights must be (K, N) and curve (M ≥ 2, 3); got {W.shape}, {g.shape}")
        self.weights, self.curve = to_device(W), to_device(g)

    @eqx.filter_jit  # a measure called eagerly (summaries): one program, not one per operation
    def distances(self, x):
        """`(K,)` distances (mm) of the section centroids of `x` `(N, 3)` to the curve."""
        d2 = _segment_distances2(self.weights @ x, self.curve[:-1], self.curve[1:])
        return jnp.sqrt(jnp.min(d2, axis=1))

    @eqx.filter_jit
    def __call__(self, state, params):
        d2 = _segment_distances2(self.weights @ state.x, self.curve[:-1], self.curve[1:])
        return 0.5 * jnp.mean(jnp.min(d2, axis=1))


class TipPosition(eqx.Module):
    """Tip position mismatch (mm²): `½ |c_tip − p̂|²`, `c_tip = w · x` the centroid of the tip
    section (`weights` `(N,)`, e.g. the last row of the sections' weights), `target` `(3,)`
    (mm; the end of the target curve)."""

    weights: jax.Array
    target: jax.Array

    def __init__(self, weights, target):
        w, t = np.asarray(weights, float), np.asarray(target, float)
        if w.ndim != 1 or t.shape != (3,):
            raise ValueError(f"weights must be (N,) and target (3,); got {w.shape}, {t.shape}")
        self.weights, self.target = to_device(w), to_device(t)

    @eqx.filter_jit
    def __call__(self, state, params):
        r = self.weights @ state.x - self.target
        return 0.5 * jnp.sum(r * r)


class TipTangent(eqx.Module):
    """Tip direction mismatch (mm²): `½ ℓ² |n − t̂|²` = `ℓ² (1 − cos δ)`, `n` the deformed tip
    section's normal (`jaxmorph.tube.section_normal` of the ordered `ring`), `t̂` `target` the
    unit end tangent of the target curve, `δ` the angle between them, `ℓ` `scale` (mm; the tube
    radius: ℓ δ is then how far the tip ring's points move when the section tilts by δ)."""

    ring: jax.Array
    target: jax.Array
    scale: float

    def __init__(self, ring, target, scale):
        t = np.asarray(target, float)
        if t.shape != (3,) or not np.linalg.norm(t) > 0:
            raise ValueError(f"target must be a non-zero 3-vector, got {target!r}")
        self.ring = to_device(np.asarray(ring), np.int32)
        self.target = to_device(t / np.linalg.norm(t))
        self.scale = float(scale)

    @eqx.filter_jit
    def angle(self, x):
        """Angle (degrees) between the tip section's normal and the target tangent."""
        return jnp.degrees(angle_between(section_normal(x, self.ring), self.target))

    @eqx.filter_jit
    def __call__(self, state, params):
        r = section_normal(state.x, self.ring) - self.target
        return 0.5 * self.scale ** 2 * jnp.sum(r * r)


class SectionTangents(eqx.Module):
    """Direction mismatch of the sections along the tube (mm²): `½ ℓ² mean_k |n_k − t̂_k|²` =
    `ℓ² mean_k (1 − cos δ_k)` over the wall's sections but the clamped base, `n_k` the deformed
    section's normal (`jaxmorph.tube.section_normal` of its ordered ring), `t̂_k` the unit
    tangent of the target curve's segment nearest the section's deformed centroid (the choice
    of segment is piecewise constant and not differentiated), `ℓ` `scale` (mm, the radius).

    The centreline terms alone let a tube reach an S by shearing: on the default S (80 × 5 mm,
    60 kPa) GCMMA matched the centreline to 0.53 mm RMS while the mid-length section turned by
    7.7° instead of 30° (benchmarks/README.md). This term asks every section to stay normal to
    the curve, i.e. to bend.

    **Fields:** `rings` `(K − 1, n)` ordered section rings, `weights` `(K, N)` centroid weights,
    `curve` `(M, 3)`, `scale`."""

    rings: jax.Array
    weights: jax.Array
    curve: jax.Array
    scale: float

    def __init__(self, rings, weights, curve, scale):
        r, W, g = np.asarray(rings), np.asarray(weights, float), np.asarray(curve, float)
        if r.ndim != 2 or W.ndim != 2 or len(W) != len(r) + 1 or g.ndim != 2 or len(g) < 2:
            raise ValueError(f"rings (K-1, n), weights (K, N) and curve (M >= 2, 3) expected; got "
                             f"{r.shape}, {W.shape}, {g.shape}")
        self.rings = to_device(r, np.int32)
        self.weights, self.curve, self.scale = to_device(W), to_device(g), float(scale)

    def _normals_and_targets(self, x):
        n = jax.vmap(lambda ring: section_normal(x, ring))(self.rings)
        a, b = self.curve[:-1], self.curve[1:]
        c = jax.lax.stop_gradient(self.weights[1:] @ x)
        nearest = jnp.argmin(_segment_distances2(c, a, b), axis=1)
        t = (b - a)[nearest]
        return n, t / jnp.linalg.norm(t, axis=1, keepdims=True)

    @eqx.filter_jit
    def angles(self, x):
        """`(K − 1,)` angles (degrees) between the section normals and their curve tangents."""
        n, t = self._normals_and_targets(x)
        return jnp.degrees(jax.vmap(angle_between)(n, t))

    @eqx.filter_jit
    def __call__(self, state, params):
        n, t = self._normals_and_targets(state.x)
        return 0.5 * self.scale ** 2 * jnp.mean(jnp.sum((n - t) ** 2, axis=1))


class LengthChange(eqx.Module):
    """Centreline length mismatch (mm²): `½ (Λ − Λ̂)²`, `Λ = Σ_k |c_{k+1} − c_k|` the length of
    the polyline through the deformed section centroids (`weights` `(K, N)`, in order along the
    axis), `target` `Λ̂` (mm; the target curve's arc length)."""

    weights: jax.Array
    target: jax.Array  # an array, not a float: batched designs differ in it (design.solve_batch)

    def __init__(self, weights, target):
        self.weights = to_device(np.asarray(weights, float))
        self.target = to_device(float(target))

    @eqx.filter_jit
    def length(self, x):
        """`Λ` (mm) of node positions `x` `(N, 3)`."""
        return jnp.sum(jnp.linalg.norm(jnp.diff(self.weights @ x, axis=0), axis=1))

    @eqx.filter_jit
    def __call__(self, state, params):
        return 0.5 * (self.length(state.x) - self.target) ** 2


class TipTwist(eqx.Module):
    """Tip twist mismatch (mm²): `ℓ² (1 − cos(θ − θ̂))` (= `½ ℓ² |e^{iθ} − e^{iθ̂}|²`, no
    wrap-around), `θ` the twist of the tip section about its normal (`jaxmorph.tube.
    twist_angle` of the ordered `ring` against its `reference` positions `(n, 3)`), `target`
    `θ̂` (rad), `ℓ` `scale` (mm; the tube radius: ℓ θ is the tip ring's in-plane travel)."""

    ring: jax.Array
    reference: jax.Array
    target: jax.Array  # an array: batched designs differ in it (design.solve_batch)
    scale: float

    def __init__(self, ring, reference, target, scale):
        self.ring = to_device(np.asarray(ring), np.int32)
        self.reference = to_device(np.asarray(reference, float))
        self.target, self.scale = to_device(float(target)), float(scale)

    def angle(self, x):
        """Twist (rad) of the tip section of node positions `x` `(N, 3)`."""
        local = jnp.arange(self.ring.shape[0])
        return twist_angle(x[self.ring], self.reference, local, degrees=False)

    @eqx.filter_jit
    def __call__(self, state, params):
        return self.scale ** 2 * (1.0 - jnp.cos(self.angle(state.x) - self.target))


class WeightedSum(eqx.Module):
    """`Σ_i w_i J_i(state, params)` of objectives `terms` with weights `weights`, keyed by
    `names`; `parts(state, params)` gives each unweighted term."""

    terms: tuple
    weights: tuple = eqx.field(static=True)
    names: tuple = eqx.field(static=True)

    def __init__(self, terms: dict, weights: dict):
        names = tuple(k for k in terms if weights.get(k, 0.0) != 0.0)
        if not names:
            raise ValueError("WeightedSum: every weight is zero; nothing to minimise")
        self.names = names
        self.terms = tuple(terms[k] for k in names)
        self.weights = tuple(float(weights[k]) for k in names)

    def parts(self, state, params) -> dict:
        return {k: t(state, params) for k, t in zip(self.names, self.terms)}

    @eqx.filter_jit
    def __call__(self, state, params):
        return sum(w * t(state, params) for w, t in zip(self.weights, self.terms))


def tube_shape_objective(sections_weights, tip_ring, reference, curve, weights: dict,
                         scale: float, twist_rad: float | None = None,
                         section_rings=None) -> WeightedSum:
    """The shape score of a tube against the target `curve` `(M, 3)` (mm, in the tube's frame,
    starting at the base centre): a `WeightedSum` of `curve` (`CurveDistance`), `tip`
    (`TipPosition` at the curve's end), `tangent` (`TipTangent`, the curve's end tangent),
    `length` (`LengthChange`, the curve's arc length), when `section_rings` `(K − 1, n)` (the
    ordered rings of the sections but the base) are given `sections` (`SectionTangents`) and,
    when `twist_rad` is given, `twist` (`TipTwist`), with `weights` (by those names; a zero
    weight drops the term). `sections_weights` `(K, N)`, `tip_ring` `(n,)` ordered, `reference`
    `(N, 3)` node positions, `scale` (mm) the length scale of the angle terms."""
    W = np.asarray(sections_weights, float)
    g = np.asarray(curve, float)
    X = np.asarray(reference, float)
    ring = np.asarray(tip_ring)
    terms = {"curve": CurveDistance(W, g), "tip": TipPosition(W[-1], g[-1]),
             "tangent": TipTangent(ring, g[-1] - g[-2], scale),
             "length": LengthChange(W, float(np.sum(np.linalg.norm(np.diff(g, axis=0), axis=1))))}
    if section_rings is not None and weights.get("sections", 0.0) > 0:
        terms["sections"] = SectionTangents(section_rings, W, g, scale)
    if twist_rad is not None:
        terms["twist"] = TipTwist(ring, X[ring], twist_rad, scale)
    return WeightedSum(terms, weights)
