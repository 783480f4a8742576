"""The shell problem: boundary conditions, loads, parameters, state, energy, residual, tangent.

Unknowns per node (5 DOFs, global index `5 i + k`): the increment of the position `(ux, uy, uz)`
(global axes, mm) and two incremental rotations `(α, β)` (rad) about the axes `t1`, `t2` of the
node's converged triad `(t1, t2, d)`. Within a load step the director of the iterate is
`exp([α t1 + β t2]×) d` (exact Rodrigues map); after convergence `update_state` rotates the
triads and the next step starts again from zero increments, so total rotations are unbounded.

Total potential of the increment `Δ` from a converged `state` (N·mm):

    Π(Δ) = Σ_e U_e(x, d; params) − λ f·(x − X) − λ Σ_i m_i·θ_i − λ p V(x)      (closed surface)

with `x = state.x + Δu`, `θ_i = α_i t1_i + β_i t2_i`. Nodal moments enter the residual by their
virtual work on the director spin `ω = d × δd` (`−m·ω`), which does not depend on how the
rotation increments are parameterised; they have the potential `−λ m·θ` only for rotations
about a fixed axis (the roll-up benchmark), and otherwise contribute a load stiffness. On an open surface the follower pressure is the non-potential load
`f_i = λ p (x1−x0)×(x2−x0)/6` per node of each triangle, and the tangent includes its
(non-symmetric) load stiffness. Residual `R = ∂Π/∂Δ` (+ non-potential terms) and the exact
per-element tangents are derived from the element energy — through the Gram-matrix form of the
strains (`element_energy_gradient_hessian`: strains linear in `q qᵀ`, material derivatives by
the law, the director map by `jax.jacfwd`/`jax.hessian`) — vmapped over elements and scattered
through the precomputed `SparsityPattern`. `residual_and_tangent_ad` is the same by plain
`jax.jacfwd(jax.grad(...))` of the energy (slower; the reference the fast path is tested
against, together with finite differences and `jax.grad(total_energy)`).
"""

from __future__ import annotations

import dataclasses
import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .. import linalg
from .._host_arrays import as_float, to_device
from ..mesh import TriMesh, frames_from_normals, node_normals, triangle_areas
from ._element import (
    element_energy_gradient_hessian,
    element_gradient_tangent_prepared,
    element_material_work,
    element_strain_energy,
    mitc3_strains,
    prepare_element,
    prepared_strains,
)
from ._materials import AbstractShellMaterial
from . import _mitc3plus  # element option "mitc3+"
from . import _native  # the compiled CPU tangent kernel
from ._rotations import _skew, director_derivatives, rotate_director, rotate_triad

DOF_NAMES = ("ux", "uy", "uz", "rot1", "rot2")
_AXES = {"x": 0, "y": 1, "z": 2, 0: 0, 1: 1, 2: 2}


# ---------------------------------------------------------------------------------------------
# Boundary conditions (host-side descriptions, turned into masks by `ShellModel.build`)


@dataclasses.dataclass(frozen=True)
class BoundaryCondition:
    """A constraint on a node set. Build with `clamped`, `simply_supported`, `fix`,
    `symmetry` or `prescribed`.

    - `nodes`: node-set name of the mesh, or an index array.
    - `translations`: which of `(ux, uy, uz)` are fixed.
    - `rotations`: which of `(rot1, rot2)` are fixed (in the node triad), or `"all"`.
    - `symmetry_axis`: for a symmetry plane, the global axis (0, 1, 2) of its normal.
    - `value`: `(3,)` prescribed displacement (mm) at load factor 1 on the fixed translations.
    """

    nodes: object
    translations: tuple = (False, False, False)
    rotations: tuple = (False, False)
    symmetry_axis: int | None = None
    value: tuple = (0.0, 0.0, 0.0)


def clamped(nodes):
    """All five DOFs fixed (built-in edge)."""
    return BoundaryCondition(nodes, (True, True, True), (True, True))


def simply_supported(nodes, components=("ux", "uy", "uz")):
    """Translations fixed (default all three, "hard" support), rotations free. `components`
    selects a subset, e.g. `("ux", "uy")` for a rigid diaphragm in the z = const plane."""
    return BoundaryCondition(nodes, tuple(c in components for c in DOF_NAMES[:3]), (False, False))


def fix(nodes, dofs):
    """Fix any of `"ux", "uy", "uz", "rot1", "rot2"` (rotations about the node triad axes)."""
    bad = [d for d in dofs if d not in DOF_NAMES]
    if bad:
        raise ValueError(f"unknown DOF names {bad}; allowed: {DOF_NAMES}")
    return BoundaryCondition(nodes, tuple(c in dofs for c in DOF_NAMES[:3]),
                             tuple(c in dofs for c in DOF_NAMES[3:]))


def symmetry(nodes, axis):
    """Mirror symmetry about the plane with normal along global `axis` ("x"/"y"/"z" or 0/1/2):
    the normal displacement is fixed and the director stays in the plane (the rotation about the
    in-plane tangent `d × n` is fixed; the node triad is aligned with the plane for that)."""
    if axis not in _AXES:
        raise ValueError(f"symmetry axis must be one of x, y, z, 0, 1, 2; got {axis!r}")
    ax = _AXES[axis]
    tr = tuple(k == ax for k in range(3))
    return BoundaryCondition(nodes, tr, (False, False), symmetry_axis=ax)


def prescribed(nodes, displacement, components=None):
    """Prescribed displacement `(3,)` (mm, at load factor 1, scaled by the load factor: the
    displacement control of limit points). `components` (default: those of `displacement` that
    are not None) are fixed; others stay free."""
    disp = tuple(displacement)
    if len(disp) != 3:
        raise ValueError(f"displacement must have 3 components, got {displacement!r}")
    if components is None:
        fixed = tuple(v is not None for v in disp)
    else:
        fixed = tuple(c in components for c in DOF_NAMES[:3])
    value = tuple(0.0 if v is None else float(v) for v in disp)
    return BoundaryCondition(nodes, fixed, (False, False), value=value)


def _node_indices(mesh: TriMesh, nodes):
    if isinstance(nodes, str):
        if nodes not in mesh.node_sets:
            raise ValueError(f"unknown node set {nodes!r}; the mesh has {sorted(mesh.node_sets)}")
        idx = np.asarray(mesh.node_sets[nodes])
    else:
        idx = np.asarray(nodes).reshape(-1)
    if idx.size and (idx.min() < 0 or idx.max() >= mesh.n_nodes):
        raise ValueError(f"node indices must lie in [0, {mesh.n_nodes}), got {idx.min()}..{idx.max()}")
    return idx.astype(np.int64)


# ---------------------------------------------------------------------------------------------
# Loads (host helpers returning nodal arrays)


def point_load(mesh: TriMesh, nodes, force):
    """`(N, 3)` nodal forces: `force` `(3,)` (N) on *each* node of the set."""
    f = np.zeros((mesh.n_nodes, 3))
    np.add.at(f, _node_indices(mesh, nodes), np.asarray(force, float))
    return f


def _set_edges(mesh: TriMesh, idx):
    """Unique mesh edges with both ends in the node set."""
    tri = np.asarray(mesh.triangles)
    e = np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]])
    e = np.unique(np.sort(e, 1), axis=0)
    inset = np.zeros(mesh.n_nodes, bool)
    inset[idx] = True
    return e[inset[e[:, 0]] & inset[e[:, 1]]]


def line_load(mesh: TriMesh, nodes, force_per_length=None, total=None):
    """`(N, 3)` consistent nodal forces of a uniform line load along the mesh edges joining the
    nodes of the set (each edge gives half its length to each end). Give either
    `force_per_length` `(3,)` (N/mm) or the `total` force `(3,)` (N)."""
    idx = _node_indices(mesh, nodes)
    edges = _set_edges(mesh, idx)
    if len(edges) == 0:
        raise ValueError("line_load: the node set contains no mesh edge")
    X = np.asarray(mesh.points)
    le = np.linalg.norm(X[edges[:, 1]] - X[edges[:, 0]], axis=1)
    w = np.zeros(mesh.n_nodes)
    np.add.at(w, edges[:, 0], le / 2)
    np.add.at(w, edges[:, 1], le / 2)
    if (force_per_length is None) == (total is None):
        raise ValueError("line_load: give exactly one of force_per_length and total")
    q = np.asarray(force_per_length if total is None else np.asarray(total, float) / le.sum(), float)
    return w[:, None] * q[None, :]


def surface_load(mesh: TriMesh, force_per_area, elements=None):
    """`(N, 3)` consistent nodal forces of a dead load `force_per_area` `(3,)` (MPa = N/mm²) per
    unit reference area (e.g. self-weight), on all triangles or an element set / index array."""
    tri = np.asarray(mesh.triangles)
    if elements is not None:
        sel = np.asarray(mesh.element_sets[elements]) if isinstance(elements, str) else np.asarray(elements)
        tri = tri[sel]
    A = np.asarray(triangle_areas(mesh.points, jnp.asarray(tri)))
    f = np.zeros((mesh.n_nodes, 3))
    q = np.asarray(force_per_area, float)
    for k in range(3):
        np.add.at(f, tri[:, k], (A / 3.0)[:, None] * q[None, :])
    return f


# ---------------------------------------------------------------------------------------------
# Parameters and state


class ShellParams(eqx.Module):
    """Everything the equilibrium depends on and may be differentiated with respect to.

    **Fields:**
    - `X`: `(N, 3)` reference node coordinates (mm).
    - `V`: `(N, 3)` unit reference directors.
    - `thickness`: `(M,)` element thicknesses (mm).
    - `a`: `(N, 3, 3)` nodal fibre orientation tensors (global components).
    - `material`: an `AbstractShellMaterial` (scalar fields, or `(M, …)` per element).
    - `pressure`: internal pressure (MPa), scaled by the load factor, follower.
    - `forces`: `(N, 3)` dead nodal forces (N), scaled by the load factor.
    - `moments`: `(N, 3)` nodal moments (N·mm, global components), scaled by the load factor.
    """

    X: jax.Array
    V: jax.Array
    thickness: jax.Array
    a: jax.Array
    material: AbstractShellMaterial
    pressure: jax.Array
    forces: jax.Array
    moments: jax.Array


class ShellState(eqx.Module):
    """A converged configuration: `x` `(N, 3)` node positions (mm), `triads` `(N, 3, 3)` nodal
    frames with rows `(t1, t2, d)`, `d` the current director."""

    x: jax.Array
    triads: jax.Array

    @property
    def directors(self):
        return self.triads[:, 2, :]


class ShellModel(eqx.Module):
    """Topology, constraints and sparsity of a shell problem (no physical values: those are
    `ShellParams`). Build with `ShellModel.build(mesh, bcs)`.

    **Fields:** `mesh`; `pattern` (5 DOFs/node, `(M, 15)` element blocks); `fixed` `(5N,)` bool;
    `prescribed` `(N, 3)` prescribed displacements at load factor 1; `triad_reference` `(N, 3)`
    the direction projected to obtain each node's `t1`; `symmetry_normal` `(N, 3)` 0/1 mask of
    the global axes normal to a symmetry plane through the node (directors are projected into
    those planes); `closed` (static):
    pressure as the potential `−pV` if True, as a follower load vector otherwise.
    """

    mesh: TriMesh
    pattern: linalg.SparsityPattern
    fixed: jax.Array
    prescribed: jax.Array
    triad_reference: jax.Array
    symmetry_normal: jax.Array
    closed: bool = eqx.field(static=True)
    element: str = eqx.field(static=True, default="mitc3")  # "mitc3" | "mitc3+" (ELEMENTS)

    @property
    def n_nodes(self) -> int:
        return self.mesh.n_nodes

    @property
    def n_dofs(self) -> int:
        return 5 * self.mesh.n_nodes

    @classmethod
    def build(cls, mesh: TriMesh, bcs=(), reference_direction=(0.0, 0.0, 1.0), closed=None,
              element="mitc3"):
        """Set up a problem on `mesh` with boundary conditions `bcs`.

        **Arguments:**
        - `mesh`: a `TriMesh` (outward normals define the director sense and pressure side).
        - `bcs`: `BoundaryCondition`s (`clamped`, `simply_supported`, `fix`, `symmetry`,
          `prescribed`).
        - `reference_direction`: `(3,)` direction whose tangent projection is each node's `t1`
          (fallback where it is normal to the surface).
        - `closed`: treat pressure as `−pV` (default: `mesh.closed`).
        - `element`: `"mitc3"` (Lee & Bathe 2004) or `"mitc3+"` (Lee, Lee & Bathe 2014: bubble
          on the director field, condensed per element, new tied shear; `_mitc3plus.py`).
        """
        if element not in _ELEMENTS:
            raise ValueError(f"unknown element {element!r}; allowed: {ELEMENTS}")
        N = mesh.n_nodes
        tri = np.asarray(mesh.triangles)
        elem_dofs = (5 * tri[:, :, None] + np.arange(5)[None, None, :]).reshape(len(tri), 15)
        pattern = linalg.sparsity_pattern(elem_dofs, 5 * N)
        fixed = np.zeros((N, 5), bool)
        presc = np.zeros((N, 3))
        ref = np.broadcast_to(np.asarray(reference_direction, float), (N, 3)).copy()
        sym_n = np.zeros((N, 3))
        sym_lists = [[] for _ in range(N)]
        for bc in bcs:
            if not isinstance(bc, BoundaryCondition):
                raise ValueError(f"bcs must be BoundaryCondition objects, got {type(bc).__name__}")
            idx = _node_indices(mesh, bc.nodes)
            tr = np.asarray(bc.translations, bool)
            fixed[np.ix_(idx, np.flatnonzero(tr))] = True
            presc[np.ix_(idx, np.flatnonzero(tr))] = np.asarray(bc.value)[tr]
            if bc.rotations == "all":
                fixed[idx, 3:] = True
            else:
                fixed[np.ix_(idx, 3 + np.flatnonzero(np.asarray(bc.rotations, bool)))] = True
            if bc.symmetry_axis is not None:
                for i in idx:
                    sym_lists[i].append(bc.symmetry_axis)
        # Directors at symmetry nodes lie in the plane(s); align t1 with the first plane normal.
        V = np.asarray(node_normals(mesh))
        for i, axes in enumerate(sym_lists):
            if axes:
                ax0 = axes[0]
                ref[i] = np.eye(3)[ax0]
                for ax in axes:
                    sym_n[i, ax] = 1.0
        proj = V * (1.0 - sym_n)
        flat = np.linalg.norm(proj, axis=1) < 1e-6
        if np.any(flat):
            i = int(np.flatnonzero(flat)[0])
            raise ValueError(f"a symmetry plane normal is parallel to the director at node {i}: "
                             "the surface must cross its symmetry planes")
        V = _project_directors(to_device(V), to_device(sym_n))
        frames = np.asarray(frames_from_normals(V, to_device(ref)))
        for i, axes in enumerate(sym_lists):
            for ax in axes:
                c = np.cross(frames[i, 2], np.eye(3)[ax])
                nc = np.linalg.norm(c)
                if nc < 1e-8:
                    raise ValueError(f"symmetry plane normal {'xyz'[ax]} is parallel to the "
                                     f"director at node {i}: the surface must cross the plane")
                c /= nc
                k1, k2 = abs(c @ frames[i, 0]), abs(c @ frames[i, 1])
                if k2 > 1 - 1e-6:
                    fixed[i, 4] = True
                elif k1 > 1 - 1e-6:
                    fixed[i, 3] = True
                else:
                    raise ValueError(f"node {i} lies on symmetry planes {['xyz'[a] for a in axes]} "
                                     "that are not mutually orthogonal to its director; unsupported")
        return cls(
            mesh=mesh,
            pattern=pattern,
            fixed=to_device(fixed.reshape(-1)),
            prescribed=to_device(presc),
            triad_reference=to_device(ref),
            symmetry_normal=to_device(sym_n),
            closed=bool(mesh.closed if closed is None else closed),
            element=element,
        )

    def init_params(self, material, thickness, a=None, pressure=0.0, forces=None, moments=None,
                    directors=None) -> ShellParams:
        """`ShellParams` on this model's mesh.

        **Arguments:** `material` (`AbstractShellMaterial`); `thickness` scalar or `(M,)` (mm);
        `a` `(N, 3, 3)` or `(3, 3)` orientation tensor(s) (default: the isotropic `I/3`, which an
        isotropic law ignores); `pressure` (MPa); `forces`, `moments` `(N, 3)`; `directors`
        `(N, 3)` (default: area-weighted node normals, projected into symmetry planes).
        """
        if not isinstance(material, AbstractShellMaterial):
            raise ValueError(f"material must be an AbstractShellMaterial, got {type(material).__name__}")
        N, M = self.mesh.n_nodes, self.mesh.n_elements
        t = np.broadcast_to(np.asarray(thickness, float), (M,))
        if not np.all(np.isfinite(t)) or np.any(t <= 0):
            raise ValueError("thickness must be finite and > 0")
        if a is None:
            a = np.eye(3) / 3.0
        a = as_float(a)
        if a.shape != (N, 3, 3):
            a = jnp.broadcast_to(a, (N, 3, 3))
        if directors is None:
            # jnp, not NumPy: `init_params` may run inside a user's `jax.jit` (the README example)
            V = _project_directors(node_normals(self.mesh), self.symmetry_normal)
        else:
            V = jnp.asarray(directors, jnp.float64)
            V = V / jnp.linalg.norm(V, axis=1, keepdims=True)
        z = np.zeros((N, 3))
        return ShellParams(
            X=jnp.asarray(self.mesh.points, jnp.float64),
            V=jnp.asarray(V),
            thickness=to_device(t),
            a=a,
            material=material,
            pressure=as_float(pressure),
            forces=to_device(z) if forces is None else jnp.asarray(forces, jnp.float64),
            moments=to_device(z) if moments is None else jnp.asarray(moments, jnp.float64),
        )

    def initial_state(self, params: ShellParams) -> ShellState:
        """The undeformed state: `x = X`, triads from the reference directors."""
        return ShellState(x=params.X, triads=frames_from_normals(params.V, self.triad_reference))


@jax.jit
def _project_directors(V, sym_n):
    """Remove the components of the directors along the symmetry-plane normals (one-sided node
    normals at a symmetry edge would otherwise tilt out of the plane)."""
    V = V * (1.0 - sym_n)  # the normals are global axes: zero those components
    return V / jnp.linalg.norm(V, axis=1, keepdims=True)


# ---------------------------------------------------------------------------------------------
# Energy, residual, tangent (pure, jittable)


# Element option (static `ShellModel.element`): the plain energy (reference, AD), the Gram kernel
# `(q, qref, t, a, law) -> (U, g, K)`, and the prepared pair of `prepare` / `_element_prepared`.
_ELEMENTS = {
    "mitc3": dict(energy=element_strain_energy, kernel=element_energy_gradient_hessian,
                  prepare=prepare_element, prepared=element_gradient_tangent_prepared),
    "mitc3+": dict(energy=_mitc3plus.element_strain_energy_plus,
                   kernel=_mitc3plus.element_energy_gradient_hessian_plus,
                   prepare=_mitc3plus.prepare_element_plus,
                   prepared=_mitc3plus.element_gradient_tangent_prepared_plus),
}
ELEMENTS = tuple(_ELEMENTS)


def _element_inputs(model: ShellModel, state: ShellState, params: ShellParams):
    tri = model.mesh.triangles
    M = tri.shape[0]
    mat = jax.tree.map(lambda l: jnp.broadcast_to(l, (M,) + jnp.shape(l)) if jnp.ndim(l) == 0 else l,
                       params.material)
    return (state.x[tri], state.triads[tri], params.X[tri], params.V[tri], params.thickness,
            params.a[tri], mat)


def _element_moments(model, params):
    """Nodal moments shared equally among each node's triangles, `(M, 3, 3)`."""
    tri = model.mesh.triangles
    valence = jnp.zeros(model.n_nodes, params.moments.dtype).at[tri.reshape(-1)].add(1.0)
    return params.moments[tri] / valence[tri][..., None]


def _element_energy(De, x0, triads, X, V, t, a, mat, p, closed, element="mitc3"):
    """Internal energy (+ closed-surface pressure potential) of one element for increments
    `De` `(3, 5)`."""
    x = x0 + De[:, :3]
    d = rotate_director(triads, De[:, 3], De[:, 4])
    U = _ELEMENTS[element]["energy"](x, d, X, V, t, a, mat)
    if closed:
        # −p V with V = Σ x0·(x1×x2)/6 (divergence theorem, exact for flat facets).
        U = U - p * jnp.dot(x[0], jnp.cross(x[1], x[2])) / 6.0
    return U


def _moment_residual(De, triads, m):
    """`−m_j · ω_j` for each node: the virtual work of nodal moments `m` `(3, 3)` on the spin
    `ω = d × ∂d/∂(α, β)` of the director (parameterisation-independent, so equilibrium does not
    depend on the load-step size; conservative only for moments about a fixed axis)."""
    def one(ab, tr, mj):
        d = rotate_director(tr, ab[0], ab[1])
        J = jax.jacfwd(lambda q: rotate_director(tr, q[0], q[1]))(ab)  # (3, 2)
        return -mj @ jnp.cross(d[:, None], J, axis=0)

    return jax.vmap(one)(De[:, 3:], triads, m)


def _element_residual(De, x0, triads, X, V, t, a, mat, p, closed, m, element="mitc3"):
    r = jax.grad(_element_energy)(De, x0, triads, X, V, t, a, mat, p, closed, element)
    r = r.at[:, 3:].add(_moment_residual(De, triads, m))
    if not closed:
        x = x0 + De[:, :3]
        f = p * jnp.cross(x[1] - x[0], x[2] - x[0]) / 6.0  # follower pressure on a flat facet
        r = r.at[:, :3].add(-f[None, :])
    return r


def _nodal_residual(state, params, lam, delta):
    """Dead forces: `−λ f` on the translations."""
    f = lam * params.forces
    return -jnp.concatenate([f, jnp.zeros((f.shape[0], 2), f.dtype)], 1).reshape(-1)


def _split(delta, N):
    return delta.reshape(N, 5)


def _element_fast(De, x0, triads, X, V, t, a, mat, p, closed, m, tangent, element="mitc3"):
    """Element residual `(3, 5)` and tangent `(15, 15)` from the Gram-matrix derivatives of the
    strain energy (`element_energy_gradient_hessian`) and the chain rule through the director
    map (exact; equal to `jax.jacfwd` of `_element_residual`, at a fraction of the cost)."""
    ab = De[:, 3:]
    x = x0 + De[:, :3]
    d, Jd, Hd2 = director_derivatives(triads, ab[:, 0], ab[:, 1])  # (3,3), (3,3,2), (3,3,2,2)
    # Centred coordinates: the strains are translation invariant (so g and K are unchanged), and
    # the Gram matrix q qᵀ − q_ref q_refᵀ then cancels only element-sized, not mesh-sized, terms.
    q = jnp.concatenate([x - jnp.mean(x, 0), d])
    qref = jnp.concatenate([X - jnp.mean(X, 0), V])
    _, g, Kq = _ELEMENTS[element]["kernel"](q, qref, t, a, mat, tangent)
    xf = x.reshape(9)
    if closed:
        pres = lambda xx: jax.grad(lambda y: -p * jnp.dot(y[0:3], jnp.cross(y[3:6], y[6:9])) / 6.0)(xx)
    else:
        pres = lambda xx: -p * jnp.tile(jnp.cross(xx[3:6] - xx[0:3], xx[6:9] - xx[0:3]), 3) / 6.0
    mres = lambda z: _moment_residual(jnp.concatenate([De[:, :3], z], 1), triads, m)
    r_x = g[:3] + pres(xf).reshape(3, 3)
    r_d = jnp.einsum("ni,nik->nk", g[3:], Jd) + mres(ab)
    r = jnp.concatenate([r_x, r_d], 1)
    if not tangent:
        return r, None
    Kxx = Kq[:3, :, :3, :] + jax.jacfwd(pres)(xf).reshape(3, 3, 3, 3)
    Kxd = jnp.einsum("aibj,bjl->aibl", Kq[:3, :, 3:, :], Jd)
    Kdx = jnp.einsum("aik,aibj->akbj", Jd, Kq[3:, :, :3, :])
    Kdd = jnp.einsum("aik,aibj,bjl->akbl", Jd, Kq[3:, :, 3:, :], Jd)
    # curvature of the director map: Σ_i (∂U/∂d_n)_i ∂²d_ni/∂(α, β)², node-diagonal
    Hd = jnp.einsum("ni,nikl->nkl", g[3:], Hd2)
    eye3 = jnp.eye(3, dtype=x.dtype)
    Kdd = Kdd + jnp.einsum("nkl,nm->nkml", Hd, eye3) + jax.jacfwd(mres)(ab)
    top = jnp.concatenate([Kxx, Kxd], -1)  # (3, 3, 3, 5)
    bot = jnp.concatenate([Kdx, Kdd], -1)  # (3, 2, 3, 5)
    return r, jnp.concatenate([top, bot], 1).reshape(15, 15)


# Elements are processed in chunks of this many (`lax.map` over vmapped chunks): the per-element
# intermediates (strain derivatives, 6 × 5 × 15 blocks) then stay in cache instead of being
# written to and read back from memory for the whole mesh (measured: about half the tangent's
# cost at 8k elements; `benchmarks/README.md`).
_CHUNK = 128


def padded_rows(n_elements: int) -> np.ndarray:
    """Row indices `(M_pad,)` of the element arrays the kernels map over: `0 … M−1`, then the
    last element repeated up to whole chunks of `_CHUNK` (a mesh of at most one chunk is not
    padded). `jax.lax.map` would otherwise trace and compile the element a second time for the
    remainder (a separate `vmap`: twice the element code at every kernel call site), and a mesh
    with a remainder ran its tangent about twice as slowly per element (measured)."""
    M = int(n_elements)
    n = M if M <= _CHUNK else -(-M // _CHUNK) * _CHUNK
    return np.minimum(np.arange(n), M - 1)


def _map_elements(f, xs):
    """`f` mapped over the leading axis of `xs`, whose length is `len(padded_rows(·))`: one
    `vmap` for a single chunk, else `lax.map` over vmapped chunks of `_CHUNK`."""
    n = jax.tree.leaves(xs)[0].shape[0]
    if n <= _CHUNK:
        return jax.vmap(f)(xs)
    if n % _CHUNK:
        raise ValueError(f"_map_elements: {n} rows is not a whole number of chunks of {_CHUNK}")
    return jax.lax.map(f, xs, batch_size=_CHUNK)


def _per_element(tree, M, rows):
    """Leaves broadcast to `(M, ...)` (scalars) and taken at `rows`."""
    return jax.tree.map(lambda l: (jnp.broadcast_to(l, (M,) + jnp.shape(l)) if jnp.ndim(l) == 0
                                   else l)[rows], tree)


class PreparedElements(eqx.Module):
    """Per-element data of the reference configuration and the parameters, computed once per
    parameter set by `prepare` and reused by every `residual` / `residual_and_tangent` call.

    **Fields** (leading axis `M` elements, padded up to whole chunks by repeating the last
    element: `len(shell.padded_rows(M))` rows, of which the first `M` are the mesh's; the six
    integration points are 3 in-plane × 2 through the thickness):
    - `strain_map`: `(M, 6, 5, 6, 6)` symmetric Gram strain maps `Λ`: shell Voigt lamina strains
      `ε_pk = Λ_pk : (q qᵀ − Q_ref)` of the nodal vectors `q = (x0, x1, x2, d0, d1, d2)`
      (positions centred on the element), MITC3 tying included.
    - `gram_ref`: `(M, 6, 6)` reference Gram matrices `Q_ref` (mm², mm, 1).
    - `weights`: `(M, 6)` quadrature weights `⅙ det(∂X/∂(r, s, z))` (mm³).
    - `material`: the law's `prepare` data, leading axes `(M, 6)` (SVK: `(M, 6, 5, 5)`
      plane-stress matrices, MPa).
    """

    strain_map: jax.Array
    gram_ref: jax.Array
    weights: jax.Array
    material: object


def prepare(model: ShellModel, params: ShellParams) -> PreparedElements:
    """Everything the element needs that does not change within a solve: `PreparedElements`.

    A pure, differentiable function of `params` (`X`, `V`, `thickness`, `a`, `material`):
    to differentiate the residual w.r.t. the parameters, call `prepare` *inside* the
    differentiated function (a `prepared` passed in from outside is a constant to AD).
    """
    M = model.mesh.triangles.shape[0]
    rows = padded_rows(M)
    tri = model.mesh.triangles[rows]
    X, V = params.X[tri], params.V[tri]
    qref = jnp.concatenate([X - jnp.mean(X, 1, keepdims=True), V], 1)
    Lam, Qref, w, data = _map_elements(
        lambda a: _ELEMENTS[model.element]["prepare"](*a),
        (qref, _per_element(params.thickness, M, rows), params.a[tri],
         _per_element(params.material, M, rows)))
    return PreparedElements(strain_map=Lam, gram_ref=Qref, weights=w, material=data)


# `prepare` as one compiled program (its trace is cached: the implicit VJP's calls at the same
# shapes reuse the forward's); inlined under an outer trace.
prepare_jit = eqx.filter_jit(prepare)


def material_virtual_work(model: ShellModel, state: ShellState, params: ShellParams, direction,
                          prepared: PreparedElements | None = None):
    """`direction · R(Δ = 0)` as a function of the orientation `params.a` and the law
    `params.material` alone (MITC3): `Σ_e Σ_p w s_p(ε_p; law.prepare(frame_p, a_p)) · δε_p`
    with `δε` the strain variation of `direction` `(5N,)` at the converged `state` and the
    geometry (`X`, `V`, `thickness`, the prepared strain maps) held; loads and moments do not
    depend on `a` or the law. Its gradient w.r.t. `params.a` and `params.material` equals
    `jax.vjp` of `residual` w.r.t. them (tested) at a fraction of the trace and compile cost:
    the backward pass of `sensitivity.equilibrium` for orientation and material designs.
    `prepared`: `prepare(model, params)` (computed by `prepare_jit` when None; held)."""
    if model.element != "mitc3":
        raise ValueError(f"material_virtual_work: needs the MITC3 element, got {model.element!r}")
    if prepared is None:
        prepared = prepare_jit(model, jax.lax.stop_gradient(params))
    prepared = jax.lax.stop_gradient(prepared)
    N = model.n_nodes
    M = model.mesh.triangles.shape[0]
    rows = padded_rows(M)
    tri = model.mesh.triangles[rows]
    X, V = jax.lax.stop_gradient((params.X[tri], params.V[tri]))
    qref = jnp.concatenate([X - jnp.mean(X, 1, keepdims=True), V], 1)
    x, triads = jax.lax.stop_gradient((state.x[tri], state.triads[tri]))
    q0 = jnp.concatenate([x, triads[:, :, 2]], 1)
    D = _split(jax.lax.stop_gradient(direction), N)[tri]
    # padding rows repeat the last element: weight them out
    real = (jnp.arange(rows.shape[0]) < M).astype(x.dtype)

    def one(args):
        De, q0e, tr, Lam, Qref, w, qr, ae, mat, keep = args
        director = lambda d: rotate_director(tr, d[:, 3], d[:, 4])
        return keep * element_material_work(De, q0e, Lam, Qref, w, qr, ae, mat, director)

    # One vmap, not `lax.map` chunks: the per-element data here are small, and the loop's body
    # (with the law's `prepare` and its VJP) compiled 2.2 s against 1.0 s (measured).
    work = jax.vmap(lambda *a: one(a))(D, q0, triads, prepared.strain_map, prepared.gram_ref,
                                       prepared.weights, qref, params.a[tri],
                                       _per_element(params.material, M, rows), real)
    return jnp.sum(work)


def _pressure_residual_tangent(x, p, closed):
    """Pressure part of the element residual `(3, 3)` and its Jacobian `(3, 3, 3, 3)` w.r.t. the
    node positions `x` `(3, 3)`. Closed surface: the gradient of `−p x0·(x1×x2)/6`,
    `r_a = −p/6 x_{a+1} × x_{a+2}`. Open: the follower load `r_a = −p/6 (x1−x0)×(x2−x0)` on each
    node. With `∂(u×v)/∂u = −[v]×`, `∂(u×v)/∂v = [u]×`."""
    c = -p / 6.0
    nxt, prv = jnp.roll(x, -1, 0), jnp.roll(x, 1, 0)  # x_{a+1}, x_{a−1} (= x_{a+2})
    S = _skew(x)  # [x_b]×
    zero = jnp.zeros((3, 3), x.dtype)
    if closed:
        r = c * jnp.cross(nxt, prv)
        # ∂r_a/∂x_{a+1} = −c [x_{a+2}]×, ∂r_a/∂x_{a+2} = c [x_{a+1}]×
        rows = [[zero] * 3 for _ in range(3)]
        for a in range(3):
            rows[a][(a + 1) % 3] = -c * S[(a + 2) % 3]
            rows[a][(a + 2) % 3] = c * S[(a + 1) % 3]
        K = jnp.stack([jnp.stack(row, 1) for row in rows])  # (a, i, b, j)
    else:
        n = jnp.cross(x[1] - x[0], x[2] - x[0])
        r = jnp.broadcast_to(c * n, (3, 3))
        dn = _skew(prv - nxt)  # ∂n/∂x_b = [x_{b−1} − x_{b+1}]×, (b, i, j)
        K = jnp.broadcast_to(c * jnp.transpose(dn, (1, 0, 2))[None], (3, 3, 3, 3))
    return r, K


def _element_prepared(De, x0, triads, prep, mat, p, closed, m, tangent, element="mitc3"):
    """Element residual `(3, 5)` and tangent `(15, 15)` from prepared reference data
    (`element_gradient_tangent_prepared`) and the closed-form director map derivatives
    (`director_derivatives`); equal to `jax.jacfwd` of `_element_residual` (tested).

    Moments: `r_nk = −m_n·(d_n × ∂_k d_n)`, Jacobian `−m_n·(∂_l d_n × ∂_k d_n + d_n × ∂_kl d_n)`.
    """
    x = x0 + De[:, :3]
    d, Jd, Hd = director_derivatives(triads, De[:, 3], De[:, 4])  # (3,3), (3,3,2), (3,3,2,2)
    q = jnp.concatenate([x - jnp.mean(x, 0), d])
    g, K = _ELEMENTS[element]["prepared"](q, Jd, prep, mat, tangent)
    pr, Kp = _pressure_residual_tangent(x, p, closed)
    dxJ = jnp.cross(d[:, :, None], Jd, axis=1)  # (n, 3, k)
    r_d = jnp.einsum("ni,nik->nk", g[3:], Jd) - jnp.einsum("ni,nik->nk", m, dxJ)
    r = jnp.concatenate([g[:3] + pr, r_d], 1)
    if not tangent:
        return r, None
    JxJ = jnp.cross(Jd[:, :, None, :], Jd[:, :, :, None], axis=1)  # (n, 3, k, l): ∂_l d × ∂_k d
    dxH = jnp.cross(d[:, :, None, None], Hd, axis=1)
    Kdd = (jnp.einsum("ni,nikl->nkl", g[3:], Hd)  # curvature of the director map
           - jnp.einsum("ni,nikl->nkl", m, JxJ + dxH))
    eye3 = jnp.eye(3, dtype=x.dtype)
    K = K.reshape(3, 5, 3, 5)
    K = K.at[:, :3, :, :3].add(Kp)
    K = K.at[:, 3:, :, 3:].add(jnp.einsum("nkl,nm->nkml", Kdd, eye3))
    return r, K.reshape(15, 15)


def _vmapped_elements(model, state, params, lam, delta, tangent, prepared=None):
    """Element residuals `(M, 3, 5)` and tangents `(M, 15, 15)` (None unless `tangent`) of the
    JAX element over `lax.map` chunks."""
    N = model.n_nodes
    D = _split(delta, N)
    if prepared is None:
        prepared = prepare(model, params)
    M = model.mesh.triangles.shape[0]
    rows = padded_rows(M)
    tri = model.mesh.triangles[rows]
    prep = (prepared.strain_map, prepared.gram_ref, prepared.weights, prepared.material)
    p = lam * params.pressure
    me = lam * _element_moments(model, params)[rows]
    one = lambda a: _element_prepared(*a[:5], p, model.closed, a[5], tangent, model.element)
    r, K = _map_elements(one, (D[tri], state.x[tri], state.triads[tri], prep,
                               _per_element(params.material, M, rows), me))
    return r[:M], (None if K is None else K[:M])


@functools.partial(jax.custom_jvp, nondiff_argnums=(6,))
def _native_elements(model, state, params, lam, delta, prepared, tangent):
    """Element residuals `(M, 3, 5)` and (`tangent`) the assembled tangent values `(nnz,)` by
    the compiled CPU kernel (`_native`): the whole element for the laws it knows (`native_law`
    "linear", "neohookean", "laminate"), else the law's stress and tangent in JAX at the
    strains and the kinematics compiled. Its derivatives are the JAX element's (`_jax_elements`)."""
    M = model.mesh.triangles.shape[0]
    rows = padded_rows(M)
    tri = model.mesh.triangles[rows]
    De = _split(delta, model.n_nodes)[tri]
    x0, triads = state.x[tri], state.triads[tri]
    Lam, Qref, w, data = (prepared.strain_map, prepared.gram_ref, prepared.weights,
                          prepared.material)
    pe = jnp.broadcast_to(lam * params.pressure, (tri.shape[0],))
    me = lam * _element_moments(model, params)[rows]
    mat = _per_element(params.material, M, rows)
    law = getattr(params.material, "native_law", "general")
    common = (model.closed, De, x0, triads, Lam, w)
    tail = dict(scatter=model.pattern.scatter, nnz=model.pattern.nnz, elements=M, tangent=tangent)
    if law == "linear":
        r, K = _native.element_residual_tangent("linear", *common, Qref, data, me, pe, **tail)
    elif law == "neohookean":
        r, K = _native.element_residual_tangent("neohookean", *common, Qref,
                                                mat.native_constants(), me, pe,
                                                steps=mat.newton_steps, **tail)
    elif law == "laminate":
        r, K = _native.element_residual_tangent("laminate", *common, Qref,
                                                mat.native_data(data), me, pe, **tail)
    else:
        def stresses(De, x0, triads, Lam, Qref, data, mat):
            x = x0 + De[:, :3]
            d = rotate_director(triads, De[:, 3], De[:, 4])
            q = jnp.concatenate([x - jnp.mean(x, 0), d])
            return jax.vmap(mat.stress_and_tangent_prepared)(prepared_strains(q, Lam, Qref), data)

        s, C = _map_elements(lambda a: stresses(*a), (De, x0, triads, Lam, Qref, data, mat))
        r, K = _native.element_residual_tangent("general", *common, s, C, me, pe, **tail)
    return (r[:M], K) if tangent else r[:M]


def _jax_elements(model, state, params, lam, delta, prepared, tangent):
    """`_native_elements` by the JAX element (the reference, and its derivative rule)."""
    r, K = _vmapped_elements(model, state, params, lam, delta, tangent, prepared)
    return (r, linalg.assemble_matrix(model.pattern, K)) if tangent else r


@_native_elements.defjvp
def _native_elements_jvp(tangent, primals, tangents):
    _, dout = jax.jvp(lambda *a: _jax_elements(*a, tangent), primals, tangents)
    return _native_elements(*primals, tangent), dout


def _element_kernel(model, kernel, who):
    """Whether to use the compiled kernel for `kernel` ("auto", "jax", "native")."""
    if kernel not in ("auto", "jax", "native"):
        raise ValueError(f"{who}: kernel must be 'auto', 'jax' or 'native', got {kernel!r}")
    if kernel == "native":
        ok, reason = _native.native_status()
        if model.element != "mitc3" or not ok:
            raise ValueError(f"{who}: kernel='native' needs the MITC3 element and the compiled "
                             f"kernel (element {model.element!r}; {reason})")
        return True
    return kernel == "auto" and _native.use_native(model.element)


def residual(model: ShellModel, state: ShellState, params: ShellParams, lam, delta, prepared=None,
             kernel: str = "auto"):
    """`(5N,)` residual `∂Π/∂Δ` (+ non-potential pressure and moments) at increment `delta`
    `(5N,)` from `state`, load factor `lam`. Zero at equilibrium on the free DOFs (no
    constraint masking). `prepared`: `prepare(model, params)`, computed here when None (pass it
    to reuse it across calls with the same `params`). `kernel` as in `residual_and_tangent`
    (the same element arithmetic as the tangent's, so the two residuals agree bit for bit)."""
    if prepared is None:
        prepared = prepare(model, params)
    if _element_kernel(model, kernel, "residual"):
        r = _native_elements(model, state, params, lam, delta, prepared, False)
    else:
        r, _ = _vmapped_elements(model, state, params, lam, delta, False, prepared)
    R = linalg.assemble_vector(model.pattern, r.reshape(r.shape[0], 15))
    return R + _nodal_residual(state, params, lam, delta)


def residual_and_tangent(model: ShellModel, state: ShellState, params: ShellParams, lam, delta,
                         prepared=None, kernel: str = "auto"):
    """`(R (5N,), K values (nnz,))`: residual and its exact Jacobian w.r.t. `delta` in the
    model's sparsity pattern (element blocks vmapped, scattered through the pattern).
    `prepared` as in `residual`. `kernel`: `"auto"` (default) the compiled CPU kernel for MITC3
    on the CPU backend where it is available (`native_status`; the same values to round-off,
    derivatives by the JAX element), else the JAX element; `"jax"` the JAX element always;
    `"native"` the compiled kernel or an error saying why not."""
    if prepared is None:
        prepared = prepare(model, params)
    if _element_kernel(model, kernel, "residual_and_tangent"):
        r, K = _native_elements(model, state, params, lam, delta, prepared, True)
    else:
        r, K = _jax_elements(model, state, params, lam, delta, prepared, True)
    R = linalg.assemble_vector(model.pattern, r.reshape(r.shape[0], 15))
    return R + _nodal_residual(state, params, lam, delta), K


def residual_and_tangent_ad(model: ShellModel, state: ShellState, params: ShellParams, lam, delta):
    """Reference implementation of `residual_and_tangent` by plain AD (`jax.jacfwd` of
    `jax.grad` of the element energy through the kinematics): slower, used to test the fast
    path."""
    N = model.n_nodes
    D = _split(delta, N)
    x0, tr, X, V, t, a, mat = _element_inputs(model, state, params)
    p = lam * params.pressure

    def one(De, *args):
        f = lambda z: (lambda r: (r, r))(_element_residual(z.reshape(3, 5), *args, element=model.element).reshape(15))
        K, r = jax.jacfwd(f, has_aux=True)(De.reshape(15))
        return r, K

    me = lam * _element_moments(model, params)
    r, K = jax.vmap(one, in_axes=(0, 0, 0, 0, 0, 0, 0, 0, None, None, 0))(
        D[model.mesh.triangles], x0, tr, X, V, t, a, mat, p, model.closed, me)
    R = linalg.assemble_vector(model.pattern, r) + _nodal_residual(state, params, lam, delta)
    return R, linalg.assemble_matrix(model.pattern, K)


def total_energy(model: ShellModel, state: ShellState, params: ShellParams, lam, delta):
    """Total potential `Π(Δ)` (N·mm) of the increment `delta`: strain energy, dead forces,
    closed-surface pressure `−λpV`. Non-potential loads are left out: an open-surface follower
    pressure, and nodal moments except about a fixed axis (then their potential is `−λ m·θ`,
    included here; the residual uses the spin form, equal for fixed-axis rotations)."""
    N = model.n_nodes
    D = _split(delta, N)
    x0, tr, X, V, t, a, mat = _element_inputs(model, state, params)
    p = lam * params.pressure
    U = jax.vmap(functools.partial(_element_energy, element=model.element),
                 in_axes=(0, 0, 0, 0, 0, 0, 0, 0, None, None))(
        D[model.mesh.triangles], x0, tr, X, V, t, a, mat, p, model.closed)
    x = state.x + D[:, :3]
    theta = jnp.einsum("nk,nkj->nj", D[:, 3:], state.triads[:, :2, :])
    return (jnp.sum(U) - lam * jnp.sum(params.forces * (x - params.X))
            - lam * jnp.sum(params.moments * theta))


def strain_energy(model: ShellModel, state: ShellState, params: ShellParams):
    """Stored elastic energy (N·mm) of a state."""
    x0, tr, X, V, t, a, mat = _element_inputs(model, state, params)
    return jnp.sum(jax.vmap(_ELEMENTS[model.element]["energy"])(x0, tr[:, :, 2, :], X, V, t, a, mat))


def update_state(state: ShellState, delta) -> ShellState:
    """Apply a converged increment: translate nodes, rotate triads by the Rodrigues map."""
    D = delta.reshape(-1, 5)
    return ShellState(x=state.x + D[:, :3], triads=rotate_triad(state.triads, D[:, 3], D[:, 4]))


def prescribed_increment(model: ShellModel, state: ShellState, params: ShellParams, lam):
    """`(5N,)` increment that moves the fixed translations to `X + λ·prescribed` (zero on
    everything else, including fixed rotations)."""
    target = params.X + lam * model.prescribed - state.x
    D = jnp.concatenate([target, jnp.zeros((model.n_nodes, 2), target.dtype)], 1).reshape(-1)
    return jnp.where(model.fixed & (jnp.arange(model.n_dofs) % 5 < 3), D, 0.0)


@eqx.filter_jit  # one program per mesh, not one per operation (eager: ≈ 150 small programs)
def element_stresses(model: ShellModel, state: ShellState, params: ShellParams):
    """Mid-surface second Piola–Kirchhoff stress at element centroids.

    **Returns:** `(S_local (M, 3, 3), frames (M, 3, 3), S_global (M, 3, 3))` (MPa): in the
    lamina frame (rows of `frames`: e1, e2, e3 = director) and in global components
    (`Fᵀ S F`). Transverse shear from the MITC3 tied field; `S33 = 0` (plane stress).
    """
    x0, tr, X, V, t, a, mat = _element_inputs(model, state, params)
    rs = np.array([[1.0 / 3.0, 1.0 / 3.0]])

    def one(x, d, Xe, Ve, te, ae, m):
        if model.element == "mitc3+":  # with the condensed bubble and the MITC3+ tied shear
            E, F = _mitc3plus.centroid_strain_plus(x, d, Xe, Ve, te, ae, m)
            E, frame = E[None], F[None]
        else:
            E, frame, _ = mitc3_strains(x, d, Xe, Ve, te, rs, np.zeros(1))
        a_c = jnp.mean(ae, 0)
        sym = lambda Q: 0.5 * (Q + Q.T)
        S = jax.grad(lambda Q: m.energy_density(sym(Q), frame[0], a_c))(E[0])
        S = S.at[2, 2].set(0.0)
        return S, frame[0]

    S, F = jax.vmap(one)(x0, tr[:, :, 2, :], X, V, t, a, mat)
    return S, F, jnp.einsum("eai,eab,ebj->eij", F, S, F)
