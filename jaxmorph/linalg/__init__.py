"""Sparse assembly and linear solver backends.

Assembly: `sparsity_pattern(element_dofs, n)` (host, once per mesh) -> `SparsityPattern`;
`assemble_matrix`, `assemble_vector`, `apply_dirichlet`, `matvec`, `to_dense` (jittable).

Solvers (one interface, `AbstractLinearSolver`): `factor(values)`, `solve(fact, b)`,
`solve_transpose(fact, b)`, `release(fact, dependency)`. Backends: `DenseLU`, `Pardiso` (MKL,
host callback), `SuperLU` (scipy, host callback), `KLU` (klujax FFI), `Spsolve`
(`jax.experimental.sparse.linalg.spsolve`, cuSOLVER on GPU). `make_solver(pattern, "auto")` picks
by measurement. Memory guards: `shell_memory(nodes, elements)` (a solve's lower-bound
estimate), `check_memory`, `machine_memory`, `format_gib`. All sparse backends differentiate in reverse mode with one transpose triangular
solve of the kept factors (`adjoint_solve`).
"""

from ._adjoint import adjoint_solve
from ._host import HostFactorisation, Pardiso, SuperLU, pardiso_available
from ._klu import KLU, KLUFactorisation, Spsolve, SpsolveFactorisation
from ._memory import check_memory, format_gib, machine_memory, shell_memory
from ._pattern import (
    SparsityPattern,
    apply_dirichlet,
    assemble_matrix,
    assemble_vector,
    matvec,
    sparsity_pattern,
    to_dense,
)
from ._select import BACKENDS, DENSE_MAX_DOFS, available_backends, make_solver
from ._solvers import AbstractLinearSolver, DenseLU

__all__ = [
    "SparsityPattern", "apply_dirichlet", "assemble_matrix", "assemble_vector", "matvec",
    "sparsity_pattern", "to_dense", "AbstractLinearSolver", "DenseLU", "SuperLU", "Pardiso",
    "KLU", "Spsolve", "HostFactorisation", "KLUFactorisation", "SpsolveFactorisation",
    "adjoint_solve", "make_solver", "available_backends", "pardiso_available", "BACKENDS",
    "DENSE_MAX_DOFS", "shell_memory", "check_memory", "machine_memory", "format_gib",
]
