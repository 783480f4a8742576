"""Orientation parameterisations: design variables at the nodes -> fibre orientation tensors.

Every parameterisation maps a design array `x` of shape `(N, k)` to nodal orientation tensors
`a` of shape `(N, 3, 3)` in global components, using the node frames `(N, 3, 3)` (rows e1, e2,
e3 = normal; `jaxmorph.mesh.node_frames`). Each provides the forward map, a closed-form
vector–Jacobian product `tensor_vjp` (the hand-written adjoint chains through it without JAX
autodiff), box bounds, and — for the paper's tensor variables — the constraint values.

| name | k | variables | constraints |
|---|---|---|---|
| `TensorComponents` | 6 | (a11, a22, a33, a12, a13, a23), projected on the tangent plane | g1 = tr a − 1 ≤ 0, g2 = a_ij² − a_ii a_jj = 0 (paper, model.md §3) |
| `ProjectedTensor` | 6 | the paper's six components, mapped to the nearest rank-one unit-trace tangent tensor (principal direction of their in-plane part) | none (met by construction) |
| `InPlaneVector` | 2 | (p, q): n = p e1 + q e2, a = n⊗n / (|n|² + ε²) | none |
| `DoubleAngle` | 2 | (c, s) ≈ (cos 2θ, sin 2θ), normalised | none |
| `Angle` | 1 | θ from e1 towards e2 (rad) | none |
"""

import abc

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

_TRIU = ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))


def _sym(m):
    return 0.5 * (m + jnp.swapaxes(m, -1, -2))


def _tangent_projector(frames):
    e1, e2 = frames[:, 0], frames[:, 1]
    return jnp.einsum("ni,nj->nij", e1, e1) + jnp.einsum("ni,nj->nij", e2, e2)


class AbstractOrientation(eqx.Module):
    """A map from nodal design variables `(N, k)` to orientation tensors `(N, 3, 3)`."""

    @property
    @abc.abstractmethod
    def n_vars(self) -> int:
        """k, variables per node."""

    @abc.abstractmethod
    def tensor(self, x, frames):
        """`a (N, 3, 3)` from `x (N, k)` and node frames `(N, 3, 3)`."""

    @abc.abstractmethod
    def tensor_vjp(self, x, frames, a_bar):
        """Closed-form `x̄ = (∂a/∂x)ᵀ ā` for a cotangent `ā (N, 3, 3)`; returns `(N, k)`."""

    @abc.abstractmethod
    def bounds(self, n_nodes):
        """`(lower, upper)`, each `(N, k)`."""

    @abc.abstractmethod
    def from_angle(self, theta, frames):
        """Design variables `(N, k)` for an in-plane fibre at angle `theta` `(N,)` (rad) from e1."""

    @eqx.filter_jit  # called eagerly by the runner's outputs: one program
    def fibre(self, x, frames):
        """Unit fibre vectors `(N, 3)`: the principal eigenvector of `a`."""
        _, v = jnp.linalg.eigh(self.tensor(x, frames))
        return v[..., -1]

    def constraints(self, x, frames):
        """Constraint values `g(x) ≤ 0` as `(N, c)` (empty for unconstrained maps)."""
        return jnp.zeros((x.shape[0], 0), x.dtype)


class TensorComponents(AbstractOrientation):
    """The paper's tensor variables: six components of `a` per node, box bounds
    `a_ij ∈ [δ_ij − 1, 1]`, `g1 = tr a − 1 ≤ 0`, `g2_ij = a_ij² − a_ii a_jj = 0` (model.md §3).

    `a` is projected on the tangent plane, `a ↦ P a P` with `P = I − n⊗n`, since the fibre lies in
    the shell. The g-constraints do not force rank one (model.md §3): use `rank_one_defect`
    to check a design.
    """

    project: bool = True

    @property
    def n_vars(self):
        return 6

    def _raw(self, x):
        a = jnp.zeros(x.shape[:1] + (3, 3), x.dtype)
        for k, (i, j) in enumerate(_TRIU):
            a = a.at[:, i, j].set(x[:, k]).at[:, j, i].set(x[:, k])
        return a

    @eqx.filter_jit  # eager calls (e.g. under an eager `jax.grad`): one program, not one per op
    def tensor(self, x, frames):
        a = self._raw(x)
        if self.project:
            P = _tangent_projector(frames)
            a = P @ a @ P
        return a

    def tensor_vjp(self, x, frames, a_bar):
        g = _sym(a_bar)
        if self.project:
            P = _tangent_projector(frames)
            g = P @ g @ P
        cols = [g[:, i, j] if i == j else 2.0 * g[:, i, j] for i, j in _TRIU]
        return jnp.stack(cols, axis=1)

    def bounds(self, n_nodes):
        lo = np.array([0.0, 0.0, 0.0, -1.0, -1.0, -1.0])
        return jnp.asarray(np.tile(lo, (n_nodes, 1))), jnp.ones((n_nodes, 6))

    def from_angle(self, theta, frames):
        n = jnp.cos(theta)[:, None] * frames[:, 0] + jnp.sin(theta)[:, None] * frames[:, 1]
        a = jnp.einsum("ni,nj->nij", n, n)
        return jnp.stack([a[:, i, j] for i, j in _TRIU], axis=1)

    def constraints(self, x, frames):
        """`(N, 4)`: g1 = tr a − 1 (≤ 0) and the three g2 = a_ij² − a_ii a_jj (= 0) of the raw
        variables."""
        a = self._raw(x)
        g1 = jnp.trace(a, axis1=1, axis2=2) - 1.0
        g2 = [a[:, i, j] ** 2 - a[:, i, i] * a[:, j, j] for i, j in ((0, 1), (0, 2), (1, 2))]
        return jnp.stack([g1] + g2, axis=1)


class ProjectedTensor(AbstractOrientation):
    """The paper's tensor variables with a projection instead of the g1/g2 constraints: the six
    components `ã` (box bounds as `TensorComponents`) are mapped to the nearest rank-one,
    unit-trace tensor in the tangent plane — `n⊗n` with `n` the principal direction of the
    in-plane part `B = [eᵢ·ã·eⱼ]` (nearest in the Frobenius norm: `‖B − n⊗n‖² = ‖B‖² − 2 n·B n
    + 1`). In double-angle form: `c = e1·ã·e1 − e2·ã·e2`, `s = 2 e1·ã·e2`, and `a` is
    `DoubleAngle`'s tensor of `(c, s)` (regularised by `ε` where `B` is isotropic, `c = s = 0`),
    so every iterate is a feasible rank-one fibre field (to `O(ε²/r²)`), which the constrained
    `TensorComponents` under MMA never reaches (issue 14). The trace and normal components of
    `ã` do not enter `a`: their gradient is zero and they stay at their start."""

    eps: float = 1e-3

    @property
    def n_vars(self):
        return 6

    def _double_angle(self, x, frames):
        a = TensorComponents(project=False)._raw(x)
        e1, e2 = frames[:, 0], frames[:, 1]
        q = lambda u, v: jnp.einsum("ni,nij,nj->n", u, a, v)  # noqa: E731
        return jnp.stack([q(e1, e1) - q(e2, e2), 2.0 * q(e1, e2)], axis=1)

    @eqx.filter_jit  # eager calls (e.g. under an eager `jax.grad`): one program, not one per op
    def tensor(self, x, frames):
        return DoubleAngle(self.eps).tensor(self._double_angle(x, frames), frames)

    def tensor_vjp(self, x, frames, a_bar):
        cs_bar = DoubleAngle(self.eps).tensor_vjp(self._double_angle(x, frames), frames, a_bar)
        e1, e2 = frames[:, 0], frames[:, 1]
        o = lambda u, v: jnp.einsum("ni,nj->nij", u, v)  # noqa: E731
        g = (cs_bar[:, 0, None, None] * (o(e1, e1) - o(e2, e2))
             + cs_bar[:, 1, None, None] * (o(e1, e2) + o(e2, e1)))  # symmetric
        return jnp.stack([g[:, i, j] if i == j else 2.0 * g[:, i, j] for i, j in _TRIU], axis=1)

    def bounds(self, n_nodes):
        return TensorComponents().bounds(n_nodes)

    def from_angle(self, theta, frames):
        return TensorComponents().from_angle(theta, frames)


class InPlaneVector(AbstractOrientation):
    """Constraint-free: `n = p e1 + q e2`, `a = n⊗n / (|n|² + ε²)`; rank one and unit trace for
    `|n| ≫ ε`, and it shrinks smoothly to the matrix-only tensor `a = 0` at `n = 0`."""

    eps: float = 1e-3
    bound: float = 1.0

    @property
    def n_vars(self):
        return 2

    def _n(self, x, frames):
        return x[:, :1] * frames[:, 0] + x[:, 1:2] * frames[:, 1]

    @eqx.filter_jit  # eager calls (e.g. under an eager `jax.grad`): one program, not one per op
    def tensor(self, x, frames):
        n = self._n(x, frames)
        s = jnp.sum(n * n, axis=1) + self.eps**2
        return jnp.einsum("ni,nj->nij", n, n) / s[:, None, None]

    def tensor_vjp(self, x, frames, a_bar):
        n = self._n(x, frames)
        s = jnp.sum(n * n, axis=1) + self.eps**2
        g = _sym(a_bar)
        gn = jnp.einsum("nij,nj->ni", g, n)
        ngn = jnp.sum(n * gn, axis=1)
        n_bar = 2.0 * gn / s[:, None] - 2.0 * (ngn / s**2)[:, None] * n
        return jnp.stack([jnp.sum(n_bar * frames[:, 0], 1), jnp.sum(n_bar * frames[:, 1], 1)], 1)

    def bounds(self, n_nodes):
        b = self.bound * jnp.ones((n_nodes, 2))
        return -b, b

    def from_angle(self, theta, frames):
        return self.bound * jnp.stack([jnp.cos(theta), jnp.sin(theta)], axis=1)


class DoubleAngle(AbstractOrientation):
    """Constraint-free, free of the 180° ambiguity: `(c, s) ≈ (cos 2θ, sin 2θ)`,
    `a = ½ (e1⊗e1 + e2⊗e2 + (c M1 + s M2) / r)` with `M1 = e1⊗e1 − e2⊗e2`,
    `M2 = e1⊗e2 + e2⊗e1`, `r = sqrt(c² + s² + ε²)`: rank one and unit trace for `r ≫ ε`."""

    eps: float = 1e-3

    @property
    def n_vars(self):
        return 2

    @eqx.filter_jit  # eager calls (e.g. under an eager `jax.grad`): one program, not one per op
    def tensor(self, x, frames):
        e1, e2 = frames[:, 0], frames[:, 1]
        o = lambda u, v: jnp.einsum("ni,nj->nij", u, v)
        r = jnp.sqrt(jnp.sum(x * x, axis=1) + self.eps**2)
        w = x / r[:, None]
        return 0.5 * (o(e1, e1) + o(e2, e2) + w[:, 0, None, None] * (o(e1, e1) - o(e2, e2))
                      + w[:, 1, None, None] * (o(e1, e2) + o(e2, e1)))

    def tensor_vjp(self, x, frames, a_bar):
        e1, e2 = frames[:, 0], frames[:, 1]
        g = _sym(a_bar)
        q = lambda u, v: jnp.einsum("ni,nij,nj->n", u, g, v)
        gw = 0.5 * jnp.stack([q(e1, e1) - q(e2, e2), 2.0 * q(e1, e2)], axis=1)
        r = jnp.sqrt(jnp.sum(x * x, axis=1) + self.eps**2)
        return gw / r[:, None] - x * (jnp.sum(x * gw, axis=1) / r**3)[:, None]

    def bounds(self, n_nodes):
        return -jnp.ones((n_nodes, 2)), jnp.ones((n_nodes, 2))

    def from_angle(self, theta, frames):
        return jnp.stack([jnp.cos(2 * theta), jnp.sin(2 * theta)], axis=1)


class Angle(AbstractOrientation):
    """One angle per node: `n = cos θ e1 + sin θ e2`, `a = n⊗n`. Bounds `[−π, π]`."""

    @property
    def n_vars(self):
        return 1

    @eqx.filter_jit  # eager calls (e.g. under an eager `jax.grad`): one program, not one per op
    def tensor(self, x, frames):
        n = jnp.cos(x[:, :1]) * frames[:, 0] + jnp.sin(x[:, :1]) * frames[:, 1]
        return jnp.einsum("ni,nj->nij", n, n)

    def tensor_vjp(self, x, frames, a_bar):
        c, s = jnp.cos(x[:, :1]), jnp.sin(x[:, :1])
        n = c * frames[:, 0] + s * frames[:, 1]
        dn = -s * frames[:, 0] + c * frames[:, 1]
        n_bar = 2.0 * jnp.einsum("nij,nj->ni", _sym(a_bar), n)
        return jnp.sum(n_bar * dn, axis=1, keepdims=True)

    def bounds(self, n_nodes):
        return -jnp.pi * jnp.ones((n_nodes, 1)), jnp.pi * jnp.ones((n_nodes, 1))

    def from_angle(self, theta, frames):
        return jnp.asarray(theta)[:, None]


PARAMETERISATIONS = {
    "tensor": TensorComponents,
    "tensor-projected": ProjectedTensor,
    "vector": InPlaneVector,
    "double-angle": DoubleAngle,
    "angle": Angle,
}


def orientation(name: str, **kwargs) -> AbstractOrientation:
    """A parameterisation by name: one of `tensor`, `tensor-projected`, `vector`,
    `double-angle`, `angle`."""
    if name not in PARAMETERISATIONS:
        raise ValueError(f"unknown orientation parameterisation {name!r}; "
                         f"choose one of {sorted(PARAMETERISATIONS)}")
    return PARAMETERISATIONS[name](**kwargs)


@jax.jit
def rank_one_defect(a):
    """`(N,)` the second-largest over the largest eigenvalue of `a`: 0 for a rank-one tensor.

    The paper's g1/g2 constraints admit tensors that are not rank one (model.md §3), so a design
    from `TensorComponents` must be checked with this before it is called a fibre field.
    """
    w = jnp.linalg.eigvalsh(_sym(a))
    return w[:, 1] / jnp.maximum(w[:, 2], 1e-300)
