"""Sparse assembly from a precomputed sparsity pattern.

The pattern is computed once per mesh on the host (NumPy); assembly inside `jit` is then a single
scatter-add of the element matrices into the nonzero values, with no sorting per iteration.
Matrices are stored as COO `(rows, cols)` in row-major (CSR) order plus a `values` vector.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._host_arrays import to_device


class SparsityPattern(eqx.Module):
    """Nonzero structure of an `n × n` matrix assembled from element blocks.

    **Fields:**
    - `rows`, `cols`: `(nnz,)` int, row-major sorted, unique.
    - `scatter`: `(M, k, k)` int, position in `values` of each element-matrix entry.
    - `diag`: `(n,)` int, position in `values` of each diagonal entry.
    - `element_dofs`: `(M, k)` int, the global DOFs of each element block.
    - `n`: the matrix size (static).
    """

    rows: jax.Array
    cols: jax.Array
    scatter: jax.Array
    diag: jax.Array
    element_dofs: jax.Array
    n: int = eqx.field(static=True)

    @property
    def nnz(self) -> int:
        return self.rows.shape[0]


def sparsity_pattern(element_dofs, n) -> SparsityPattern:
    """Build the pattern of a matrix assembled from `(M, k)` element DOF blocks (host side).

    Every diagonal entry is included, even for DOFs no element touches, so Dirichlet rows can
    always be replaced by identity rows.
    """
    ed = np.asarray(element_dofs, dtype=np.int64)
    if ed.ndim != 2:
        raise ValueError(f"element_dofs must have shape (M, k), got {ed.shape}")
    if ed.size and (ed.min() < 0 or ed.max() >= n):
        raise ValueError(f"element_dofs must lie in [0, {n}), got range [{ed.min()}, {ed.max()}]")
    M, k = ed.shape
    r = np.broadcast_to(ed[:, :, None], (M, k, k)).reshape(-1)
    c = np.broadcast_to(ed[:, None, :], (M, k, k)).reshape(-1)
    d = np.arange(n, dtype=np.int64)
    keys = np.concatenate([r * n + c, d * n + d])
    uniq, inv = np.unique(keys, return_inverse=True)
    inv = inv.reshape(-1)
    return SparsityPattern(
        rows=to_device(uniq // n, np.int32),
        cols=to_device(uniq % n, np.int32),
        scatter=to_device(inv[: M * k * k].reshape(M, k, k), np.int32),
        diag=to_device(inv[M * k * k:], np.int32),
        element_dofs=to_device(ed, np.int32),
        n=int(n),
    )


def assemble_matrix(pattern: SparsityPattern, element_matrices) -> jax.Array:
    """`(nnz,)` values of `Σ_e Pₑᵀ Kₑ Pₑ` from `(M, k, k)` element matrices."""
    return jnp.zeros(pattern.nnz, element_matrices.dtype).at[pattern.scatter].add(element_matrices)


def assemble_vector(pattern: SparsityPattern, element_vectors) -> jax.Array:
    """`(n,)` vector `Σ_e Pₑᵀ fₑ` from `(M, k)` element vectors."""
    return jnp.zeros(pattern.n, element_vectors.dtype).at[pattern.element_dofs].add(element_vectors)


def apply_dirichlet(pattern: SparsityPattern, values, fixed) -> jax.Array:
    """Replace the rows and columns of the `fixed` DOFs (`(n,)` bool) by identity rows.

    The result stays in the same pattern, is nonsingular on the fixed DOFs and keeps symmetry.
    Pair it with a right-hand side that is zero (or the prescribed increment) on those DOFs.
    """
    fixed = jnp.asarray(fixed, bool)
    hit = fixed[pattern.rows] | fixed[pattern.cols]
    values = jnp.where(hit, 0.0, values)
    return values.at[pattern.diag].add(jnp.where(fixed, 1.0, 0.0))


def matvec(pattern: SparsityPattern, values, x) -> jax.Array:
    """`A @ x` for `(n,)` or `(n, r)` `x`."""
    contrib = values.reshape((-1,) + (1,) * (x.ndim - 1)) * x[pattern.cols]
    return jnp.zeros((pattern.n,) + x.shape[1:], contrib.dtype).at[pattern.rows].add(contrib)


def to_dense(pattern: SparsityPattern, values) -> jax.Array:
    """The `(n, n)` dense matrix (for small systems and tests)."""
    return jnp.zeros((pattern.n, pattern.n), values.dtype).at[pattern.rows, pattern.cols].add(values)
