"""Linear solver backends behind one interface.

A solver is built once for a sparsity pattern (host-side analysis, e.g. a fill-reducing ordering,
happens there) and is then used inside `jit`:

    solver = DenseLU(pattern)                 # or another backend
    fact = solver.factor(values)              # numeric factorisation, a pytree
    x = solver.solve(fact, b)                 # A x = b
    y = solver.solve_transpose(fact, c)       # Aᵀ y = c, reusing the factors (adjoints)

`factor` keeps everything needed for later solves, so an adjoint solve costs only triangular
solves.
"""

import abc

import equinox as eqx
import jax.scipy.linalg as jsl

from ._pattern import SparsityPattern, to_dense


class AbstractLinearSolver(eqx.Module):
    """A direct solver for matrices with a fixed `SparsityPattern`.

    Subclasses implement `factor(values) -> factorisation`, `solve(factorisation, b) -> x` and
    `solve_transpose(factorisation, b) -> x`, all traceable under `jit`. `b` is `(n,)` or `(n, r)`.
    """

    pattern: eqx.AbstractVar[SparsityPattern]

    @abc.abstractmethod
    def factor(self, values): ...

    @abc.abstractmethod
    def solve(self, factorisation, b): ...

    @abc.abstractmethod
    def solve_transpose(self, factorisation, b): ...

    def release(self, factorisation, dependency=None):
        """Free a factorisation's native memory once `dependency` (the results of every solve
        with it) is computed. A no-op for backends whose memory JAX or the host store manages;
        required for `KLU` inside `jit`, where each `factor` allocates native memory. Call it
        when a Newton loop replaces its factorisation."""
        return None


class DenseLU(AbstractLinearSolver):
    """Dense LU with partial pivoting (LAPACK getrf on CPU). For systems up to a few thousand DOFs
    and as the reference the sparse backends are tested against."""

    pattern: SparsityPattern

    def factor(self, values):
        return jsl.lu_factor(to_dense(self.pattern, values))

    def solve(self, factorisation, b):
        return jsl.lu_solve(factorisation, b, trans=0)

    def solve_transpose(self, factorisation, b):
        return jsl.lu_solve(factorisation, b, trans=1)
