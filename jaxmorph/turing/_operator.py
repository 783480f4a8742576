"""P1 finite elements for anisotropic diffusion on triangle surface meshes.

Per triangle: tangent gradients of the three hat functions, `∇φ_i = n × e_i / (2A)` with `e_i`
the edge opposite corner i (counter-clockwise), so no local 2D frame is needed on a curved,
faceted surface; element stiffness `K_e = A ∇φ D_e ∇φᵀ` with the tangent diffusion tensor
`D_e = (L − W) a_e + W P_e` (model.md §4), `a_e` the mean of the nodal orientation tensors
projected onto the triangle's plane and renormalised to unit trace; lumped (row-sum) mass
`m_i = Σ A_e / 3`. A closed surface (a capped tube, a torus) has no boundary and is periodic by
topology; on an open surface the natural boundary condition is zero flux.

The assembled stiffness is stored row-wise in a padded neighbour ("ELL") layout, slot-major:
`nbr (K, N)` node indices (slot padding points at the node itself with coefficient 0) and
`stiff (2, K, N)` coefficients for U and V. Applying it is one gather and a sum over the K slots
— no scatter-add per time step; the slot-major layout keeps every slot's gather and multiply
contiguous over the nodes (2.5× faster than node-major on CPU, measured at 1e5 nodes).

All lengths inside the operator are model units (mesh mm / `TuringModel.length_unit`).
"""

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._host_arrays import traced
from ..materials import fibre_orientation_tensor
from ..mesh import element_geometry
from ._native import candidate_orders, choose_order
from ._model import TuringModel, tangent_orientation


class PeriodicGrid(eqx.Module):
    """A doubly periodic flat grid `[0, lx) × [0, ly)` (mm) of `nx × ny` nodes, split into right
    triangles (a flat torus: it has no embedding in 3D, so it is described by its triangles'
    unwrapped corner coordinates). Used for the linear-stability tests and the benchmarks.

    **Fields:** `points (N, 3)` node coordinates (z = 0), `triangles (M, 3)`, `corners (M, 3, 3)`
    unwrapped corner coordinates, `nx`, `ny`, `lx`, `ly` (static).
    """

    points: jax.Array
    triangles: jax.Array
    corners: jax.Array
    nx: int = eqx.field(static=True)
    ny: int = eqx.field(static=True)
    lx: float = eqx.field(static=True)
    ly: float = eqx.field(static=True)

    @property
    def n_nodes(self) -> int:
        return self.nx * self.ny

    def element_points(self):
        return self.corners


def periodic_grid(nx, ny, lx, ly) -> PeriodicGrid:
    """Build a `PeriodicGrid` with spacing `lx/nx`, `ly/ny` (mm); nodes ordered `i * ny + j`.

    Every square is cut along the same diagonal, so for a diagonal (axis-aligned) diffusion
    tensor the P1 operator with lumped mass is exactly the 5-point finite-difference stencil.
    """
    for name, v in (("nx", nx), ("ny", ny)):
        if int(v) != v or v < 3:
            raise ValueError(f"{name} must be an integer ≥ 3, got {v!r}")
    for name, v in (("lx", lx), ("ly", ly)):
        if not np.isfinite(v) or v <= 0:
            raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
    nx, ny = int(nx), int(ny)
    hx, hy = lx / nx, ly / ny
    i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    i, j = i.ravel(), j.ravel()
    node = lambda a, b: (a % nx) * ny + (b % ny)
    # corners as unwrapped integer offsets (di, dj) from (i, j)
    offs = np.array([[[0, 0], [1, 0], [1, 1]], [[0, 0], [1, 1], [0, 1]]])
    tris, corners = [], []
    for o in offs:
        tris.append(np.stack([node(i + o[k, 0], j + o[k, 1]) for k in range(3)], 1))
        corners.append(np.stack([np.stack([(i + o[k, 0]) * hx, (j + o[k, 1]) * hy,
                                           np.zeros(len(i))], 1) for k in range(3)], 1))
    pts = np.stack([i * hx, j * hy, np.zeros(len(i))], 1)
    return PeriodicGrid(jnp.asarray(pts), jnp.asarray(np.concatenate(tris).astype(np.int32)),
                        jnp.asarray(np.concatenate(corners)), nx, ny, float(lx), float(ly))


class SurfaceOperator(eqx.Module):
    """Lumped-mass P1 diffusion operators of U and V on one mesh (model units).

    **Fields:**
    - `nbr`: `(K, N)` int, neighbour node indices of each row i (padding = i itself).
    - `stiff`: `(2, K, N)` stiffness coefficients `K_s[i, nbr[k, i]]` of U (0) and V (1).
    - `mass`: `(N,)` lumped nodal areas.
    - `triangles`: `(M, 3)`; `grads`: `(M, 3, 3)` tangent gradients of the hat functions;
      `areas`: `(M,)`; `normals`: `(M, 3)`; `orientation`: `(M, 3, 3)` unit-trace tangent
      orientation tensor per triangle (used by the S5 statistics).
    - `order`: `(N,)` int32 node order for the compiled explicit steps (`_native`): narrow
      band, most four-row blocks read without gathers (`_native.choose_order` among reverse
      Cuthill–McKee, the mesh's own, breadth-first levels and (u, v) order), or None (then
      `_native.prepare` chooses).
    """

    nbr: jax.Array
    stiff: jax.Array
    mass: jax.Array
    triangles: jax.Array
    grads: jax.Array
    areas: jax.Array
    normals: jax.Array
    orientation: jax.Array
    order: jax.Array | None = None

    @property
    def n_nodes(self) -> int:
        return self.mass.shape[0]

    def apply(self, x):
        """`K x` for `x` of shape `(2, N)` (U and V): the padded-row sum unrolled over the K
        slots — one 1D gather, multiply and add per slot, which XLA fuses into one pass —
        instead of a `(2, K, N)` gathered temporary and a reduction (2.5× faster at 1e5 nodes,
        `benchmarks/README.md`)."""
        acc = 0.0
        for k in range(self.nbr.shape[0]):  # K ≈ 7–10 slots, static
            acc = acc + self.stiff[:, k] * x[:, self.nbr[k]]
        return acc

    def diffusion_rate(self, x):
        """`−M⁻¹ K x`, `(2, N)`: the semi-discrete diffusion term."""
        return -self.apply(x) / self.mass

    def diagonal(self):
        """`(2, N)` diagonal of the stiffness matrices."""
        self_slot = self.nbr == jnp.arange(self.n_nodes, dtype=self.nbr.dtype)[None, :]
        return jnp.sum(jnp.where(self_slot, self.stiff, 0.0), axis=1)


def _nodal_tensors(orientation, n_nodes):
    o = jnp.asarray(orientation, dtype=jnp.float64)
    if o.shape == (n_nodes, 3):
        norm = jnp.linalg.norm(o, axis=-1)
        if np.any(np.asarray(norm) <= 0) or not np.all(np.isfinite(np.asarray(norm))):
            raise ValueError("orientation: fibre vectors must be finite and non-zero at every node")
        return fibre_orientation_tensor(o)
    if o.shape == (n_nodes, 3, 3):
        return 0.5 * (o + jnp.swapaxes(o, -1, -2))
    raise ValueError(f"orientation must be fibre vectors (N, 3) or orientation tensors (N, 3, 3) "
                     f"with N = {n_nodes} nodes, got shape {o.shape}")


def padded_layout(triangles, n):
    """Host-side padded row layout and the scatter map from element entries to it."""
    t = np.asarray(triangles, dtype=np.int64)
    if t.ndim != 2 or t.shape[1] != 3:
        raise ValueError(f"triangles must have shape (M, 3), got {t.shape}")
    used = np.zeros(n, bool)
    used[t.ravel()] = True
    if not used.all():
        raise ValueError(f"{int((~used).sum())} nodes belong to no triangle (e.g. node "
                         f"{int(np.flatnonzero(~used)[0])}); remove them before building the operator")
    rows = np.broadcast_to(t[:, :, None], t.shape + (3,)).ravel()
    cols = np.broadcast_to(t[:, None, :], t.shape + (3,)).ravel()
    keys = rows * n + cols
    uniq, inv = np.unique(keys, return_inverse=True)
    r, c = uniq // n, uniq % n
    start = np.searchsorted(r, np.arange(n))
    slot = np.arange(len(uniq)) - start[r]
    width = int(slot.max()) + 1
    nbr = np.repeat(np.arange(n)[:, None], width, axis=1)
    nbr[r, slot] = c
    pos = (r * width + slot)[inv.ravel()].reshape(t.shape + (3,))
    return nbr.astype(np.int32), pos.astype(np.int32), width


@jax.jit
def assemble_stiffness(corners, a_nodes, triangles, D_coef):
    grads, areas, normals = element_geometry(corners)
    a_e = jnp.mean(a_nodes[triangles], axis=1)
    at = tangent_orientation(a_e, normals)
    P = jnp.eye(3) - normals[:, :, None] * normals[:, None, :]

    def species(L, W):
        D = (L - W) * at + W * P
        Ke = areas[:, None, None] * jnp.einsum("eia,eab,ejb->eij", grads, D, grads)
        return Ke

    Ke = jnp.stack([species(D_coef[0], D_coef[1]), species(D_coef[2], D_coef[3])])
    return Ke, grads, areas, normals, at


def surface_operator(geometry, orientation, model: TuringModel = TuringModel()) -> SurfaceOperator:
    """Build the lumped-mass P1 operators of U and V.

    **Arguments:**
    - `geometry`: a `jaxmorph.mesh.TriMesh` (open or closed) or a `PeriodicGrid`; lengths in mm.
    - `orientation`: nodal fibre vectors `(N, 3)` (any length, any sign: `n⊗n/|n|²` is used) or
      orientation tensors `(N, 3, 3)`.
    - `model`: supplies the diffusivities (`Diffusion.coefficients`, reading of Eq. 12) and the
      length unit in mm.

    **Returns:** `SurfaceOperator` in model units.
    """
    n = int(geometry.n_nodes)
    triangles = np.asarray(geometry.triangles)
    nbr, pos, width = padded_layout(triangles, n)
    a_nodes = _nodal_tensors(orientation, n)
    D_coef = jnp.asarray(model.diffusion.coefficients(), dtype=jnp.float64)
    tri = jnp.asarray(triangles, dtype=jnp.int32)
    corners = jnp.asarray(geometry.element_points(), dtype=jnp.float64) / model.length_unit
    stiff, grads, areas, normals, at = _assembled(corners, tri, a_nodes, D_coef,
                                                  jnp.asarray(pos), n, width)
    if np.any(np.asarray(areas) <= 0):
        raise ValueError("geometry has degenerate (zero-area) triangles")
    # eager, as it always was: inside the program XLA fuses the division into the scatter and
    # the lumped masses move by an ulp, and with them every pattern
    mass = jnp.zeros(n).at[tri.reshape(-1)].add(jnp.repeat(areas / 3.0, 3))
    return SurfaceOperator(jnp.asarray(nbr.T), stiff, mass, tri, grads, areas, normals, at,
                           jnp.asarray(choose_order(nbr.T, candidate_orders(nbr.T, _concrete_uv(
                               geometry))), jnp.int32))


@functools.partial(jax.jit, static_argnames=("n", "width"))
def _assembled(corners, tri, a_nodes, D_coef, pos, n, width):
    """The operator's arrays from the triangles' `corners` `(M, 3, 3)` (model units; a
    periodic grid's unwrapped), `tri` `(M, 3)` and the nodal tensors: `(stiff (2, width, N),
    grads, areas, normals, at)` in model units. One program (built eagerly, its dozen
    operations compiled one by one for every new mesh: the pattern stage meets several)."""
    Ke, grads, areas, normals, at = assemble_stiffness(corners, a_nodes, tri, D_coef)
    stiff = jnp.zeros((2, n * width)).at[:, pos.reshape(-1)].add(Ke.reshape(2, -1))
    return jnp.swapaxes(stiff.reshape(2, n, width), 1, 2), grads, areas, normals, at


def _concrete_uv(geometry):
    """The geometry's surface coordinates `uv` as a host array, or None (none, or traced)."""
    uv = getattr(geometry, "uv", None)
    return None if uv is None or traced(uv) else np.asarray(uv)


def to_dense_stiffness(op: SurfaceOperator):
    """`(2, N, N)` dense stiffness matrices (small meshes and tests)."""
    width, n = op.nbr.shape
    rows = jnp.tile(jnp.arange(n), width)
    return jnp.zeros((2, n, n)).at[:, rows, op.nbr.reshape(-1)].add(op.stiff.reshape(2, -1))


@eqx.filter_jit
def _power_iteration(op, iters):
    x = jax.random.normal(jax.random.PRNGKey(0), (2, op.n_nodes))
    s = jnp.sqrt(op.mass)

    def sym(y):  # M^{-1/2} K M^{-1/2}: symmetric, same spectrum as M⁻¹K
        return op.apply(y / s) / s

    def body(_, y):
        z = sym(y)
        return z / jnp.linalg.norm(z, axis=-1, keepdims=True)

    y = jax.lax.fori_loop(0, iters, body, x / jnp.linalg.norm(x, axis=-1, keepdims=True))
    return jnp.sum(y * sym(y), axis=-1)


def max_eigenvalue(op: SurfaceOperator, iters=500):
    """`(2,)` largest eigenvalue of `M⁻¹ K_s` for U and V (per model time), by power iteration
    on the symmetric `M^{-1/2} K M^{-1/2}` (a lower bound that converges from below)."""
    return np.asarray(_power_iteration(op, int(iters)))


def gershgorin_bound(op: SurfaceOperator):
    """`(2,)` guaranteed upper bound `max_i Σ_j |K_ij| / m_i` on the spectrum of `M⁻¹ K_s`."""
    return np.asarray(jnp.max(jnp.sum(jnp.abs(op.stiff), axis=1) / op.mass, axis=-1))


class GridOperator(eqx.Module):
    """The same P1 operator as a `SurfaceOperator` on a `PeriodicGrid`, applied as a stencil:
    shifted views of a periodically padded array instead of a gather (the fast path for the
    benchmarks; explicit scheme and `"cg"`).

    **Fields:** `coef` `(2, S, nx, ny)`, or `(2, S, 1, 1)` when every node has the same stencil
    (a uniform grid and fibre field; equal to 1e-12 relative); `mass (N,)` lumped nodal areas as
    in the `SurfaceOperator`; `grid_mass` the same masses as `(nx, ny)`, or `(1, 1)` when uniform
    to 1e-12 relative (used by the explicit grid steps); `offsets` (static, the stencil's
    `(di, dj)` in {−1, 0, 1}² with a non-zero coefficient somewhere, always `(0, 0)`); `shape`
    (static `(nx, ny)`).

    Periodicity is a halo: `halo(X, h)` pads a `(..., nx, ny)` field with `h` wrapped rows and
    columns, and `stencil(P, c)` applies the stencil to the interior of a padded array. The
    explicit integrator pads once per block of `h` steps and lets the valid region shrink by
    one node per step (ghost-zone blocking), so a step is one fused pass per species.
    """

    coef: jax.Array
    mass: jax.Array
    grid_mass: jax.Array
    offsets: tuple = eqx.field(static=True)
    shape: tuple = eqx.field(static=True)

    @property
    def n_nodes(self) -> int:
        return self.mass.shape[0]

    def halo(self, X, h):
        """`(..., nx + 2h, ny + 2h)`: `X (..., nx, ny)` with `h` periodic ghost rows and columns
        on each side (`1 ≤ h ≤ min(nx, ny)`)."""
        nx, ny = self.shape
        if not 1 <= h <= min(nx, ny):
            raise ValueError(f"halo width must lie in [1, {min(nx, ny)}], got {h}")
        X = jnp.concatenate([X[..., nx - h:, :], X, X[..., :h, :]], axis=-2)
        return jnp.concatenate([X[..., ny - h:], X, X[..., :h]], axis=-1)

    def padded_fields(self, h):
        """`(coef, grid_mass)` padded by `h` like the state (unchanged where stored once)."""
        c = self.coef if self.coef.shape[-1] == 1 else self.halo(self.coef, h)
        m = self.grid_mass if self.grid_mass.shape[-1] == 1 else self.halo(self.grid_mass, h)
        return c, m

    def stencil(self, P, c):
        """Stencil of one species on the interior of a padded field: `P (a + 2, b + 2)` ->
        `(a, b)`, `Σ_k c[k] P[shifted by offsets[k]]`; `c (S, a, b)` or `(S, 1, 1)`."""
        a, b = P.shape[-2] - 2, P.shape[-1] - 2
        acc = 0.0
        for k, (di, dj) in enumerate(self.offsets):
            acc = acc + c[k] * P[..., 1 + di:1 + di + a, 1 + dj:1 + dj + b]
        return acc

    def apply(self, x):
        """`K x` for `x` of shape `(2, N)` (U and V), per species one fused 2D stencil pass."""
        nx, ny = self.shape
        X = x.reshape(2, nx, ny)
        out = [self.stencil(self.halo(X[s], 1), self.coef[s]) for s in range(2)]
        return jnp.stack(out).reshape(2, -1)

    def diffusion_rate(self, x):
        return -self.apply(x) / self.mass

    def diagonal(self):
        """`(2, N)` diagonal of the stiffness matrices."""
        k = self.offsets.index((0, 0))
        return jnp.broadcast_to(self.coef[:, k], (2,) + self.shape).reshape(2, -1)


def _collapse_uniform(field, axes):
    """`field` reduced to size 1 along `axes` when it is constant there to 1e-12 relative."""
    scale = np.abs(field).max()
    if np.ptp(field, axis=axes).max() <= 1e-12 * scale:
        idx = tuple(slice(0, 1) if i in axes else slice(None) for i in range(field.ndim))
        return field[idx]
    return field


def grid_operator(op: SurfaceOperator, grid: PeriodicGrid) -> GridOperator:
    """Re-express `op` (built on `grid`) as a `GridOperator`; the two apply the same matrix."""
    nx, ny = grid.nx, grid.ny
    if op.n_nodes != nx * ny:
        raise ValueError(f"operator has {op.n_nodes} nodes, grid has {nx * ny}")
    nb = np.asarray(op.nbr)
    node = np.arange(nx * ny)
    di = (nb // ny - node // ny + 1) % nx - 1
    dj = (nb % ny - node % ny + 1) % ny - 1
    st = np.asarray(op.stiff)
    offsets = sorted(set(zip(di.ravel().tolist(), dj.ravel().tolist())) | {(0, 0)})
    if any(abs(a) > 1 or abs(b) > 1 for a, b in offsets):
        raise ValueError("operator couples nodes more than one grid step apart")
    coef = np.zeros((2, len(offsets), nx * ny))
    first_self = np.argmax(nb == node[None, :], axis=0)
    for k, (a, b) in enumerate(offsets):
        hit = (di == a) & (dj == b)
        if (a, b) == (0, 0):  # keep the real diagonal entry only, not the padding repeats
            hit = np.arange(nb.shape[0])[:, None] == first_self[None, :]
        coef[:, k] = np.sum(np.where(hit[None], st, 0.0), axis=1)
    # Offsets whose entries are exactly zero everywhere (e.g. the diagonal neighbours of an
    # axis-aligned tensor) are not part of the matrix: drop them from the stencil.
    keep = [k for k, o in enumerate(offsets) if o == (0, 0) or np.any(coef[:, k] != 0.0)]
    offsets, coef = [offsets[k] for k in keep], coef[:, keep]
    coef = _collapse_uniform(coef.reshape(2, len(offsets), nx, ny), (2, 3))
    grid_mass = _collapse_uniform(np.asarray(op.mass).reshape(nx, ny), (0, 1))
    return GridOperator(jnp.asarray(coef), op.mass, jnp.asarray(grid_mass), tuple(offsets),
                        (nx, ny))
