"""The MITC3 shell element (Lee & Bathe, Comput. Struct. 82 (2004) 945–962), total Lagrangian.

Geometry of the continuum-based (degenerated) shell, natural coordinates `(r, s)` on the unit
triangle and `z ∈ [−1, 1]` through the thickness `t`, linear shape functions `h = (1−r−s, r, s)`:

    X(r, s, z) = Σ h_i X_i + z t/2 Σ h_i V_i        (reference: nodes X_i, unit directors V_i)
    x(r, s, z) = Σ h_i x_i + z t/2 Σ h_i d_i        (current: nodes x_i, directors d_i)

Covariant Green–Lagrange strains `e_ij = ½ (g_i·g_j − G_i·G_j)`, `g_i = ∂x/∂ξ_i`, are kept exact
(no small-rotation or thin-shell truncation). The transverse shear strains are replaced by the
MITC3 assumed field tied at `(½, 0)`, `(0, ½)`, `(½, ½)` (Lee & Bathe 2004, Eq. 17):

    ẽ_rz = e_rz⁽¹⁾ + c s,   ẽ_sz = e_sz⁽²⁾ − c r,   c = e_sz⁽²⁾ − e_rz⁽¹⁾ − e_sz⁽³⁾ + e_rz⁽³⁾,

which removes shear locking. The strain tensor `E = e_ij Gⁱ⊗Gʲ` is expressed in the lamina frame
(e3 along the interpolated reference director, e1 along the projected `G_r`) and handed to the
material law. Integration: 3-point Gauss in the plane × 2-point Gauss through the thickness
(as in Lee & Bathe). Every quantity of the reference configuration enters through arguments, so
the energy is differentiable in them (thickness, coordinates, orientation, material).
"""

import jax
import jax.numpy as jnp
import numpy as np

_GAUSS_RS = np.array([[1.0 / 6.0, 1.0 / 6.0], [2.0 / 3.0, 1.0 / 6.0], [1.0 / 6.0, 2.0 / 3.0]])
GAUSS_W = 1.0 / 6.0  # each of the three points; the unit triangle has area ½
_GAUSS_Z = np.array([-1.0 / np.sqrt(3.0), 1.0 / np.sqrt(3.0)])  # weights 1
_TYING_RS = np.array([[0.5, 0.0], [0.0, 0.5], [0.5, 0.5]])


def _shape(rs):
    """`(..., 3)` linear shape functions at `(..., 2)` natural coordinates."""
    r, s = rs[..., 0], rs[..., 1]
    return jnp.stack([1.0 - r - s, r, s], -1)


def _bases(P, D, t, rs, z):
    """Covariant base vectors, rows `(g_r, g_s, g_z)` `(..., 3, 3)`, at points `rs` `(..., 2)`,
    thickness coordinates `z` `(...)`, for nodal positions `P` and directors `D` `(3, 3)`."""
    h = _shape(jnp.asarray(rs, P.dtype))
    dP = jnp.stack([P[1] - P[0], P[2] - P[0]])  # ∂/∂r, ∂/∂s of Σ h_i P_i (constant)
    dD = jnp.stack([D[1] - D[0], D[2] - D[0]])
    zt = (0.5 * t * jnp.asarray(z, P.dtype))[..., None, None]
    g_rs = dP + zt * dD
    g_z = 0.5 * t * (h @ D)
    return jnp.concatenate([g_rs, g_z[..., None, :]], -2)


def _covariant_strain(x, d, X, V, t, rs, z):
    """`e_ij = ½ (g_i·g_j − G_i·G_j)` `(..., 3, 3)`."""
    g = _bases(x, d, t, rs, z)
    G = _bases(X, V, t, rs, z)
    return 0.5 * (jnp.einsum("...ik,...jk->...ij", g, g) - jnp.einsum("...ik,...jk->...ij", G, G))


def _dual_basis(G):
    """Contravariant basis `Gⁱ` (rows) of covariant rows `G_i` `(..., 3, 3)`, and `det`:
    `Gⁱ = (G_j × G_k) / [G_1, G_2, G_3]` (closed form; cheaper to compile than LU)."""
    a, b, c = G[..., 0, :], G[..., 1, :], G[..., 2, :]
    bc, ca, ab = jnp.cross(b, c), jnp.cross(c, a), jnp.cross(a, b)
    det = jnp.sum(a * bc, -1)
    return jnp.stack([bc, ca, ab], -2) / det[..., None, None], det


def _lamina_frames(X, V, rs):
    """Rows `(e1, e2, e3)` `(..., 3, 3)`: e3 the interpolated reference director, e1 the
    tangent-projected `G_r`."""
    h = _shape(jnp.asarray(rs, X.dtype))
    e3 = h @ V
    e3 = e3 / jnp.linalg.norm(e3, axis=-1, keepdims=True)
    Gr = X[1] - X[0]
    e1 = Gr - jnp.sum(Gr * e3, -1, keepdims=True) * e3
    e1 = e1 / jnp.linalg.norm(e1, axis=-1, keepdims=True)
    e2 = jnp.cross(e3, e1)
    return jnp.stack([e1, e2, e3], -2)


def mitc3_strains(x, d, X, V, t, rs, z):
    """Green–Lagrange strain in the lamina frame at points `(rs, z)` with the MITC3 tied shear.

    **Arguments:** `x`, `d` current nodal positions and directors `(3, 3)` [node, xyz] (mm, unit);
    `X`, `V` reference ones; `t` thickness (mm); `rs` `(P, 2)`, `z` `(P,)`.

    **Returns:** `(E, frame, detJ)`: `E` `(P, 3, 3)` lamina strain (`E[2, 2]` set to 0,
    undetermined), `frame` `(P, 3, 3)`, `detJ` `(P,)` reference volume Jacobian
    `det(∂X/∂(r, s, z))` (mm³).
    """
    rs = jnp.asarray(rs, X.dtype)
    z = jnp.asarray(z, X.dtype)
    e = _covariant_strain(x, d, X, V, t, rs, z)
    # Tying points at the same thickness coordinate as each evaluation point.
    tie = _TYING_RS.astype(np.float64)
    e_t = jax.vmap(lambda zz: _covariant_strain(x, d, X, V, t, tie, jnp.full(3, zz)))(z)  # (P, 3, 3, 3)
    erz1, esz2 = e_t[:, 0, 0, 2], e_t[:, 1, 1, 2]
    erz3, esz3 = e_t[:, 2, 0, 2], e_t[:, 2, 1, 2]
    c = esz2 - erz1 - esz3 + erz3
    erz = erz1 + c * rs[:, 1]
    esz = esz2 - c * rs[:, 0]
    zero = jnp.zeros_like(erz)
    e = jnp.stack(
        [
            jnp.stack([e[:, 0, 0], e[:, 0, 1], erz], -1),
            jnp.stack([e[:, 1, 0], e[:, 1, 1], esz], -1),
            jnp.stack([erz, esz, zero], -1),
        ],
        -2,
    )
    G = _bases(X, V, t, rs, z)  # rows G_r, G_s, G_z
    Gc, detJ = _dual_basis(G)  # rows: contravariant Gⁱ
    frame = _lamina_frames(X, V, rs)
    T = jnp.einsum("pak,pik->pai", frame, Gc)  # T_ai = e_a · Gⁱ
    E = jnp.einsum("pai,pij,pbj->pab", T, e, T)
    return E, frame, detJ


# The element's quadrature: 3 in-plane × 2 through-thickness points.
QP_RS = np.repeat(_GAUSS_RS, 2, axis=0)
QP_Z = np.tile(_GAUSS_Z, 3)
QP_H = np.repeat(np.array([[2.0 / 3.0, 1.0 / 6.0, 1.0 / 6.0], [1.0 / 6.0, 2.0 / 3.0, 1.0 / 6.0],
                            [1.0 / 6.0, 1.0 / 6.0, 2.0 / 3.0]]), 2, axis=0)


def element_strain_energy(x, d, X, V, t, a, material):
    """Strain energy (N·mm) of one MITC3 element.

    **Arguments:** `x`, `d`, `X`, `V` `(3, 3)` as in `mitc3_strains`; `t` thickness (mm); `a`
    `(3, 3, 3)` nodal orientation tensors (interpolated linearly to the integration points);
    `material` an `AbstractShellMaterial` (this element's values).
    """
    E, frame, detJ = mitc3_strains(x, d, X, V, t, QP_RS, QP_Z)
    a_q = jnp.einsum("qi,ijk->qjk", jnp.asarray(QP_H, X.dtype), a)
    W = jax.vmap(material.energy_density)(E, frame, a_q)
    return GAUSS_W * jnp.sum(W * detJ)


# ---------------------------------------------------------------------------------------------
# Fast residual and tangent through the Gram matrix of the nodal vectors.
#
# Every base vector is a linear combination of the six nodal vectors q = (x0, x1, x2, d0, d1, d2):
# g_i = Σ_a P_ia q_a with coefficients P(r, s, z; t) (rows g_r, g_s, g_z). Hence the covariant
# strains e = ½ P (Q − Q_ref) Pᵀ, the MITC3 tied shear and the lamina strains are all *linear* in
# the Gram matrix Q = q qᵀ (6 × 6). With ε_p = Λ_p : (Q − Q_ref) at integration point p:
#   ∂U/∂q = (G + Gᵀ) q,                 G = Σ_p w_p Λ_pᵀ s_p,   s_p = ∂W/∂ε_p,
#   ∂²U/∂q∂q = (G + Gᵀ) ⊗ I₃ + Σ_p w_p B_pᵀ C_p B_p,   B_p = ∂ε_p/∂q,   C_p = ∂²W/∂ε_p²,
# exact for any material law (the geometric term is exact because ε is quadratic in q). This is
# the same energy as `element_strain_energy` (tested against it) at a fraction of the cost of
# second-order AD through the kinematics.


def _coefficients(t, rs, z):
    """`P` `(..., 3, 6)`: rows (g_r, g_s, g_z) as combinations of (x0, x1, x2, d0, d1, d2)."""
    rs = jnp.asarray(rs, t.dtype)
    z = jnp.asarray(z, t.dtype)
    h = _shape(rs)
    c = (0.5 * t * z)[..., None]
    one = jnp.ones_like(c)
    zero = jnp.zeros_like(c)
    Pr = jnp.concatenate([-one, one, zero, -c, c, zero], -1)
    Ps = jnp.concatenate([-one, zero, one, -c, zero, c], -1)
    Pz = jnp.concatenate([jnp.zeros_like(h), 0.5 * t * h], -1)
    return jnp.stack([Pr, Ps, Pz], -2)


def _gram_strain_map(X, V, t):
    """The linear map `Λ` `(6, 5, 6, 6)` from `Q − Q_ref` to the shell Voigt lamina strains
    `(E11, E22, 2E12, 2E13, 2E23)` at the six integration points (MITC3 tying included), with the
    lamina frames `(6, 3, 3)` and weights `w_p = ⅙ detJ_p` `(6,)`."""
    rs, z = jnp.asarray(QP_RS, X.dtype), jnp.asarray(QP_Z, X.dtype)
    P = _coefficients(t, rs, z)  # (6, 3, 6)
    tie = jnp.asarray(_TYING_RS, X.dtype)
    Pt = _coefficients(t, jnp.broadcast_to(tie[None], (6, 3, 2)), jnp.broadcast_to(z[:, None], (6, 3)))
    G = _bases(X, V, t, rs, z)
    Gc, detJ = _dual_basis(G)
    frame = _lamina_frames(X, V, rs)
    T = jnp.einsum("pak,pik->pai", frame, Gc)

    # ∂e_ij/∂Q_ab = ½ P_ia P_jb (outer products, no AD): in-plane components at the points,
    # transverse shear at the tying points (combined into the MITC3 field).
    half = lambda u, v: 0.5 * u[..., :, None] * v[..., None, :]
    Lrr, Lss, Lrs = half(P[:, 0], P[:, 0]), half(P[:, 1], P[:, 1]), half(P[:, 0], P[:, 1])
    erz1, esz2 = half(Pt[:, 0, 0], Pt[:, 0, 2]), half(Pt[:, 1, 1], Pt[:, 1, 2])
    erz3, esz3 = half(Pt[:, 2, 0], Pt[:, 2, 2]), half(Pt[:, 2, 1], Pt[:, 2, 2])
    c = esz2 - erz1 - esz3 + erz3
    erz = erz1 + c * rs[:, 1, None, None]
    esz = esz2 - c * rs[:, 0, None, None]
    # lamina components E_cd = Σ_ij T_ci T_dj ẽ_ij (ẽ symmetric, ẽ_zz = 0), shell Voigt order
    ci = np.array([0, 1, 0, 0, 1])
    di = np.array([0, 1, 1, 2, 2])
    fac = jnp.asarray([1.0, 1.0, 2.0, 2.0, 2.0], X.dtype)
    Tc, Td = T[:, ci, :], T[:, di, :]  # (p, k, i)
    coef = lambda i, j: (fac * Tc[:, :, i] * Td[:, :, j])[..., None, None]  # (p, k, 1, 1)
    sym = lambda i, j: coef(i, j) + coef(j, i)
    Lam = (coef(0, 0) * Lrr[:, None] + coef(1, 1) * Lss[:, None] + sym(0, 1) * Lrs[:, None]
           + sym(0, 2) * erz[:, None] + sym(1, 2) * esz[:, None])
    return Lam, frame, GAUSS_W * detJ


def element_energy_gradient_hessian(q, qref, t, a, material, tangent=True, energy=False):
    """Strain energy of one element and its exact first and second derivatives w.r.t. the
    nodal vectors `q = (x0, x1, x2, d0, d1, d2)` `(6, 3)`.

    **Returns:** `(U, g (6, 3), K (6, 3, 6, 3))`; `U` is None unless `energy`, `K` None unless
    `tangent`. Same energy as `element_strain_energy(q[:3], q[3:], qref[:3], qref[3:], t, a,
    material)`.
    """
    from ._materials import shell_voigt_to_lamina

    X, V = qref[:3], qref[3:]
    Lam, frame, w = _gram_strain_map(X, V, t)
    dQ = q @ q.T - qref @ qref.T
    eps = jnp.einsum("pkab,ab->pk", Lam, dQ)
    a_q = jnp.einsum("qi,ijk->qjk", jnp.asarray(QP_H, X.dtype), a)
    s, C = jax.vmap(material.stress_and_tangent)(eps, frame, a_q)  # (6, 5), (6, 5, 5)
    U = None
    if energy:
        W = jax.vmap(lambda e, F, aa: material.energy_density(shell_voigt_to_lamina(e), F, aa))(
            eps, frame, a_q)
        U = jnp.sum(w * W)
    G = jnp.einsum("p,pk,pkab->ab", w, s, Lam)
    Gs = G + G.T
    g = Gs @ q
    if not tangent:
        return U, g, None
    B = jnp.einsum("pkab,bi->pkai", Lam + jnp.swapaxes(Lam, -1, -2), q)  # (6, 5, 6, 3)
    K = jnp.einsum("p,pkai,pkl,plbj->aibj", w, B, C, B)
    K = K + jnp.einsum("ab,ij->aibj", Gs, jnp.eye(3, dtype=q.dtype))
    return U, g, K


# ---------------------------------------------------------------------------------------------
# Prepared form: everything that depends only on the reference configuration and the parameters
# (strain maps, reference Gram matrix, weights, the law's per-point data such as the SVK
# plane-stress matrix) computed once per parameter set, so a Newton iteration only contracts
# them with the current nodal vectors.


def prepare_element(qref, t, a, material):
    """Reference-only data of one element for `element_gradient_tangent_prepared`.

    **Arguments:** `qref` `(6, 3)` reference nodal vectors `(X0, X1, X2, V0, V1, V2)` (positions
    centred on the element, mm; unit directors); `t` thickness (mm); `a` `(3, 3, 3)` nodal
    orientation tensors; `material` this element's `AbstractShellMaterial`.

    **Returns:** `(strain_map (6, 5, 6, 6), gram_ref (6, 6), weights (6,), material_data)`: the
    symmetrised Gram strain map `Λ` (`ε_pk = Λ_pk : (q qᵀ − Q_ref)`), `Q_ref = q_ref q_refᵀ`,
    the quadrature weights `w_p = ⅙ detJ_p` (mm³), and `material.prepare` at the six points
    (leading axis 6). Differentiable in every argument.
    """
    X, V = qref[:3], qref[3:]
    Lam, frame, w = _gram_strain_map(X, V, t)
    Lam = 0.5 * (Lam + jnp.swapaxes(Lam, -1, -2))  # acts on symmetric q qᵀ − Q_ref only
    a_q = jnp.einsum("qi,ijk->qjk", jnp.asarray(QP_H, X.dtype), a)
    data = jax.vmap(material.prepare)(frame, a_q)
    return Lam, qref @ qref.T, w, data


def prepared_strains(q, strain_map, gram_ref):
    """Shell Voigt lamina strains `(6, 5)` at the six points, `ε_pk = Λ_pk : (q qᵀ − Q_ref)`,
    of nodal vectors `q` `(6, 3)` (positions centred as the prepared reference)."""
    return (strain_map.reshape(30, 36) @ (q @ q.T - gram_ref).reshape(36)).reshape(6, 5)


def element_material_work(De, q0, Lam, Qref, w, qref, a, material, director):
    """Virtual work `Σ_p w_p s_p · δε_p` of one element's stresses on the strain variation
    `δε = (∂ε/∂Δ) De` at `Δ = 0`, i.e. `De · r` for the element's elastic residual `r`, as a
    function of the orientation `a` `(3, 3, 3)` and the law `material` alone (the stresses from
    `material.prepare` at the lamina frames of `qref`; the strain maps `Lam`, `Qref`, weights
    `w`, the current nodal vectors and `De` `(3, 5)` held). `q0` `(6, 3)` current nodal vectors
    (centred positions, directors); `director(De)` `(3, 3)` the directors at increment `De`.

    Its gradient w.r.t. `a` and `material` is `(∂r/∂(a, material))ᵀ De`: the residual's VJP
    that orientation and material designs need, without linearising the element's kinematics.
    """
    zero = jnp.zeros_like(De)

    def strains(D):
        x = q0[:3] + D[:, :3]
        return prepared_strains(jnp.concatenate([x - jnp.mean(x, 0), director(D)]), Lam, Qref)

    eps, deps = jax.jvp(strains, (zero,), (De,))
    eps, deps = jax.lax.stop_gradient((eps, deps))
    frame = _lamina_frames(qref[:3], qref[3:], jnp.asarray(QP_RS, qref.dtype))
    a_q = jnp.einsum("qi,ijk->qjk", jnp.asarray(QP_H, qref.dtype), a)
    data = jax.vmap(material.prepare)(frame, a_q)
    s = jax.vmap(lambda e, d: material.stress_and_tangent_prepared(e, d)[0])(eps, data)
    return jnp.sum(w * jnp.sum(s * deps, -1))


def element_gradient_tangent_prepared(q, Jd, prepared, material, tangent=True):
    """Gradient of the element strain energy w.r.t. the nodal vectors and its exact Hessian in
    the element's 15 DOFs `(ux, uy, uz, α, β)` per node, from prepared reference data.

    The director columns of `B_p = ∂ε_p/∂q = 2 Λ_p q` are mapped through the director Jacobian
    before the product, so the material part is one batched `B̃ᵀ (w C) B̃` of `(30, 15)` blocks
    (not `18 × 18` followed by a chain rule); the geometric part `(2G ⊗ I₃)` is mapped block by
    block. The curvature of the director map (`Σ_i ∂U/∂d_i ∂²d_i`) is *not* included: it needs
    the second derivatives of the map, which the caller has.

    **Arguments:** `q` `(6, 3)` current nodal vectors `(x0, x1, x2, d0, d1, d2)` (positions
    centred like the prepared reference); `Jd` `(3, 3, 2)` `∂d_n/∂(α, β)_n`; `prepared` the
    tuple of `prepare_element`; `material` this element's law; `tangent`: compute `K`.

    **Returns:** `(g (6, 3), K (15, 15) or None)`, `g = ∂U/∂q` (N, N·mm), node-major DOFs.
    """
    Lam, Qref, w, data = prepared
    L = Lam.reshape(30, 36)
    eps = prepared_strains(q, Lam, Qref)
    s, C = jax.vmap(material.stress_and_tangent_prepared)(eps, data)  # (6, 5), (6, 5, 5)
    sw = (w[:, None] * s).reshape(30)
    G2 = 2.0 * (sw @ L).reshape(6, 6)  # G + Gᵀ (Λ symmetric)
    g = G2 @ q
    if not tangent:
        return g, None
    B = 2.0 * (Lam.reshape(180, 6) @ q).reshape(30, 6, 3)
    Bd = jnp.einsum("pni,nil->pnl", B[:, 3:], Jd)  # director columns -> (α, β)
    Bt = jnp.concatenate([B[:, :3], Bd], -1).reshape(6, 5, 15)
    CB = jnp.einsum("pkl,plj->pkj", w[:, None, None] * C, Bt)
    K = jnp.einsum("pki,pkj->ij", Bt, CB)
    # geometric stiffness (2G ⊗ I₃) in the 15 DOFs
    Gxx, Gxd, Gdd = G2[:3, :3], G2[:3, 3:], G2[3:, 3:]
    eye = jnp.eye(3, dtype=q.dtype)
    kxx = Gxx[:, None, :, None] * eye[None, :, None, :]  # (n, i, m, j)
    kxd = Gxd[:, None, :, None] * jnp.transpose(Jd, (1, 0, 2))[None]  # (n, i, m, l)
    kdd = Gdd[:, None, :, None] * jnp.einsum("nik,mil->nkml", Jd, Jd)
    top = jnp.concatenate([kxx, kxd], -1)
    bot = jnp.concatenate([jnp.swapaxes(jnp.swapaxes(kxd, 0, 2), 1, 3), kdd], -1)
    return g, K + jnp.concatenate([top, bot], 1).reshape(15, 15)
