"""Sparse direct solvers that run on the host (SuperLU, MKL PARDISO) behind `jax.pure_callback`.

The factorisation stays on the host between `factor` and `solve`: `factor(values)` returns a
`HostFactorisation` whose `handle` (an int64 scalar) names the host object and whose `values` are
the matrix it was made from. Because every solve takes the handle *and* the values as operands,

- a solve data-depends on its factorisation, so XLA orders it after the `factor` callback;
- the host keeps only the `keep` most recent factorisations (bounded memory inside a Newton
  `while_loop`); a solve whose factorisation was evicted (or that XLA duplicated or elided)
  refactorises from `values`, so a result is never wrong, only slower;
- `vmap` runs the callbacks once per batch member (`vmap_method="sequential"`), each with its own
  handle, and reverse-mode AD goes through `adjoint_solve` (one transpose triangular solve).

A singular matrix does not raise inside the callback (an exception there would abort a whole
jitted Newton loop); its solves return NaN, as LAPACK's dense LU does, so a caller can detect it
(`jnp.isfinite`) and cut the load step back.
"""

import collections
import functools
import itertools
import threading

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._adjoint import adjoint_solve
from ._pattern import SparsityPattern
from ._solvers import AbstractLinearSolver


class HostFactorisation(eqx.Module):
    """A factorisation kept on the host.

    **Fields:**
    - `handle`: int64 scalar naming the host factorisation (not differentiated).
    - `values`: `(nnz,)` the matrix it factorises (for refactorisation and the adjoint).
    """

    handle: jax.Array
    values: jax.Array


def _csr_arrays(pattern: SparsityPattern):
    """Host CSR (`indptr`, `indices`) of the pattern and the permutation to CSC order."""
    rows = np.asarray(pattern.rows, dtype=np.int64)
    cols = np.asarray(pattern.cols, dtype=np.int64)
    n = pattern.n
    indptr = np.zeros(n + 1, dtype=np.int32)
    np.cumsum(np.bincount(rows, minlength=n), out=indptr[1:])
    csc_perm = np.lexsort((rows, cols))  # column-major order of the nonzeros
    csc_indptr = np.zeros(n + 1, dtype=np.int32)
    np.cumsum(np.bincount(cols, minlength=n), out=csc_indptr[1:])
    return indptr, cols.astype(np.int32), csc_perm, rows[csc_perm].astype(np.int32), csc_indptr


class _HostStore:
    """The host side of one solver: its most recent factorisations, keyed by handle.

    Hashed by identity, so it can be a static argument of `jit` / `custom_vjp`.
    """

    def __init__(self, pattern: SparsityPattern, engine, keep: int):
        self.n = pattern.n
        self.engine = engine
        self.keep = keep
        self.csr = _csr_arrays(pattern)
        self._facts = collections.OrderedDict()
        self._ids = itertools.count(1)
        self._lock = threading.Lock()
        self.stats = collections.Counter()

    # host side ---------------------------------------------------------------------------
    def _make(self, values):
        with self._lock:
            recycled = None
            while len(self._facts) >= self.keep:
                _, old = self._facts.popitem(last=False)
                if recycled is not None:
                    self.engine.free(recycled)
                recycled = old
        self.stats["factor"] += 1
        try:
            return self.engine.factor(self.csr, np.asarray(values, dtype=np.float64), recycled)
        except Exception as err:  # singular or failed: solves return NaN (see module docstring)
            self.stats["failed"] += 1
            return _Failed(repr(err))

    def _factor_host(self, values):
        fact = self._make(values)
        with self._lock:
            h = next(self._ids)
            self._facts[h] = fact
        return np.int64(h)

    def _solve_host(self, handle, values, b, transpose):
        h = int(handle)
        with self._lock:
            fact = self._facts.get(h)
            if fact is not None:
                self._facts.move_to_end(h)
        if fact is None:  # evicted, duplicated or elided by XLA: refactorise (correct, slower)
            self.stats["refactor"] += 1
            fact = self._make(values)
            with self._lock:
                self._facts[h] = fact
        self.stats["solve"] += 1
        b = np.asarray(b, dtype=np.float64)
        if isinstance(fact, _Failed):
            return np.full(b.shape, np.nan)
        x = self.engine.solve(fact, b, bool(transpose))
        return np.asarray(x, dtype=np.float64).reshape(b.shape)

    def clear(self):
        """Drop every kept factorisation (frees host memory)."""
        with self._lock:
            for f in self._facts.values():
                self.engine.free(f)
            self._facts.clear()

    def __del__(self):
        try:
            self.clear()
        except Exception:  # interpreter shutdown
            pass

    # traced side -------------------------------------------------------------------------
    def factor(self, values):
        handle = jax.pure_callback(
            # the handle is not differentiable; the values' derivative flows through the kept
            # `values` field into `adjoint_solve`
            self._factor_host, jax.ShapeDtypeStruct((), jnp.int64), jax.lax.stop_gradient(values),
            vmap_method="sequential",
        )
        return HostFactorisation(handle=handle, values=values)

    def apply(self, aux, values, b, transpose):
        return jax.pure_callback(
            lambda h, v, bb: self._solve_host(h, v, bb, transpose),
            jax.ShapeDtypeStruct(b.shape, b.dtype), aux, values, b,
            vmap_method="sequential",
        )


class _Failed:
    def __init__(self, why):
        self.why = why


def _check_b(n, b):
    if b.ndim not in (1, 2) or b.shape[0] != n:
        raise ValueError(f"right-hand side must have shape ({n},) or ({n}, r), got {b.shape}")
    if not jnp.issubdtype(b.dtype, jnp.floating):
        raise ValueError(f"right-hand side must be floating point, got {b.dtype}")


class _HostSolver(AbstractLinearSolver):
    pattern: SparsityPattern
    store: _HostStore = eqx.field(static=True)

    def factor(self, values):
        values = jnp.asarray(values)
        if values.shape != (self.pattern.nnz,):
            raise ValueError(f"values must have shape (nnz,) = ({self.pattern.nnz},), got "
                             f"{values.shape}")
        return self.store.factor(values.astype(jnp.float64))

    def _solve(self, fact, b, transpose):
        _check_b(self.pattern.n, b)
        b = b.astype(jnp.float64)
        return adjoint_solve(self.store.apply, transpose, fact.handle, self.pattern.rows,
                             self.pattern.cols, fact.values, b)

    def solve(self, factorisation, b):
        return self._solve(factorisation, b, False)

    def solve_transpose(self, factorisation, b):
        return self._solve(factorisation, b, True)

    @property
    def stats(self) -> dict:
        """Host counters: factorisations, solves, refactorisations of evicted handles, failures."""
        return dict(self.store.stats)


# SuperLU ---------------------------------------------------------------------------------

class _SuperLUEngine:
    def __init__(self, permc_spec, diag_pivot_thresh, symmetric_mode):
        self.permc_spec = permc_spec
        self.options = dict(SymmetricMode=symmetric_mode)
        self.diag_pivot_thresh = diag_pivot_thresh

    def factor(self, csr, values, recycled):
        import scipy.sparse as sp
        import scipy.sparse.linalg as spla

        _, _, csc_perm, csc_indices, csc_indptr = csr
        n = csc_indptr.shape[0] - 1
        A = sp.csc_matrix((values[csc_perm], csc_indices, csc_indptr), shape=(n, n))
        return spla.splu(A, permc_spec=self.permc_spec, diag_pivot_thresh=self.diag_pivot_thresh,
                         options=self.options)

    def solve(self, lu, b, transpose):
        return lu.solve(b, trans="T" if transpose else "N")

    def free(self, lu):
        pass


class SuperLU(_HostSolver):
    """SuperLU (scipy.sparse.linalg.splu) on the host through `jax.pure_callback`.

    The default column ordering is `MMD_AT_PLUS_A` (minimum degree on AᵀA+… of the symmetric
    structure): for FE matrices it roughly halves the factorisation time of scipy's default
    COLAMD (engineering-notes.md). The last `keep` factorisations stay on the host, so
    `solve_transpose` (an adjoint) costs only triangular solves. CPU only.

    **Arguments:** `pattern`; `permc_spec` (`"MMD_AT_PLUS_A"`, `"MMD_ATA"`, `"COLAMD"`,
    `"NATURAL"`); `diag_pivot_thresh` in [0, 1] (0.1 favours diagonal pivots, which keeps the
    symmetric ordering effective on FE tangents); `symmetric_mode`; `keep` ≥ 1.
    """

    def __init__(self, pattern: SparsityPattern, permc_spec: str = "MMD_AT_PLUS_A",
                 diag_pivot_thresh: float = 0.1, symmetric_mode: bool = True, keep: int = 4):
        allowed = ("MMD_AT_PLUS_A", "MMD_ATA", "COLAMD", "NATURAL")
        if permc_spec not in allowed:
            raise ValueError(f"permc_spec must be one of {allowed}, got {permc_spec!r}")
        if not 0.0 <= diag_pivot_thresh <= 1.0:
            raise ValueError(f"diag_pivot_thresh must lie in [0, 1], got {diag_pivot_thresh}")
        if int(keep) < 1:
            raise ValueError(f"keep must be >= 1, got {keep}")
        self.pattern = pattern
        self.store = _HostStore(pattern, _SuperLUEngine(permc_spec, diag_pivot_thresh,
                                                        symmetric_mode), int(keep))


# PARDISO ---------------------------------------------------------------------------------

@functools.cache
def _name_mkl_library() -> None:
    """Point pypardiso at MKL's runtime library before its first solver is made.

    pypardiso looks for `mkl_rt` with a recursive glob over `sys.prefix` on every construction
    unless `PYPARDISO_MKL_RT` names it (0.3–0.4 s each: a third of the README example's cached
    run), and constructs one as it is imported (`pypardiso.scipy_aliases`): call this first.
    The `mkl` wheel puts it in `sys.prefix/lib` (or the user base's): look there, not below; if
    it is elsewhere pypardiso's own search still runs, once (`_PardisoEngine._new` then names
    what it found).
    """
    import glob
    import os
    import site
    import sys

    if "PYPARDISO_MKL_RT" in os.environ:
        return
    for root in (sys.prefix, site.USER_BASE):
        found = sorted(glob.glob(f"{root}/lib/*mkl_rt*"), key=len)
        if found:
            os.environ["PYPARDISO_MKL_RT"] = found[0]
            return


@functools.cache
def pardiso_available() -> bool:
    """Whether MKL PARDISO can be loaded (through the `pypardiso` package; probed once)."""
    try:
        _name_mkl_library()  # before the import: pypardiso makes a solver as it is imported
        import pypardiso

        pypardiso.PyPardisoSolver()
    except Exception:
        return False
    return True


class _PardisoEngine:
    """MKL PARDISO with one `pt` handle per kept factorisation.

    A symmetric matrix (checked on the host at each `factor`, `symmetric="auto"`: the tangent of
    a closed surface under the −pV pressure potential is an energy Hessian, so symmetric) is
    factorised as real symmetric indefinite (mtype −2, Bunch–Kaufman LDLᵀ of the upper triangle),
    otherwise as real nonsymmetric (mtype 11). On the 2e4-DOF shell tangent of bench_shell.py
    mtype −2 halved both the factorisation (0.13 s vs 0.24 s) and the solve (0.011 s vs 0.034 s).
    A recycled slot of the same type keeps its symbolic analysis (phase 11: METIS ordering) and
    redoes only the numeric factorisation (phase 22): the pattern never changes. Scaling and
    weighted matching (iparm 11, 13) are off because they are computed from the values at analysis
    time and would then be stale; FE tangents are structurally symmetric with a strong diagonal,
    where PARDISO's documentation recommends them off anyway.
    """

    def __init__(self, csr, reuse_analysis: bool, symmetric):
        self.reuse_analysis = reuse_analysis
        self.symmetric = symmetric
        indptr, indices, csc_perm = csr[0], csr[1], csr[2]
        n = indptr.shape[0] - 1
        rows = np.repeat(np.arange(n), np.diff(indptr))
        cols = indices.astype(np.int64)
        self._full = (np.ascontiguousarray(indptr, np.int32) + 1,
                      np.ascontiguousarray(indices, np.int32) + 1, None)
        self._csr = csr
        # Aᵀ in CSR order is values[csc_perm] when the pattern is structurally symmetric.
        self._tperm = csc_perm if (np.array_equal(rows[csc_perm], cols)
                                   and np.array_equal(cols[csc_perm], rows)) else None
        if self._tperm is None and symmetric is True:
            raise ValueError("symmetric=True needs a structurally symmetric pattern")
        upper = cols >= rows
        uptr = np.zeros(n + 1, np.int32)
        np.cumsum(np.bincount(rows[upper], minlength=n), out=uptr[1:])
        self._upper = (uptr + 1, np.ascontiguousarray(cols[upper], np.int32) + 1, upper)

    def _is_symmetric(self, values):
        if self.symmetric is not None and self.symmetric != "auto":
            return bool(self.symmetric)
        if self._tperm is None:
            return False
        scale = np.abs(values).max()
        return bool(np.abs(values - values[self._tperm]).max() <= 1e-12 * scale)

    @staticmethod
    def _new(mtype):
        import os

        _name_mkl_library()  # before the import: pypardiso makes a solver as it is imported
        import pypardiso

        s = pypardiso.PyPardisoSolver(mtype=mtype)
        # Where `_name_mkl_library` did not find it, name what pypardiso's own (recursive, 0.4 s)
        # search found, once, for the rest of the process.
        name = getattr(s.libmkl, "_name", None)
        if name and os.path.isabs(name) and "PYPARDISO_MKL_RT" not in os.environ:
            os.environ["PYPARDISO_MKL_RT"] = name
        ip = s.iparm
        ip[:] = 0
        ip[0] = 1     # iparm(1): user-supplied iparm
        ip[1] = 2     # iparm(2): nested dissection (METIS) ordering
        ip[7] = 0     # iparm(8) = 0: two refinement steps only if pivots were perturbed
        ip[9] = 13 if mtype == 11 else 8  # iparm(10): pivot perturbation 1e-13 / 1e-8 (defaults)
        ip[10] = 0    # iparm(11): no scaling
        ip[12] = 0    # iparm(13): no weighted matching
        ip[17] = -1   # iparm(18): report nnz(L+U)
        return s

    @staticmethod
    def _call(s, mtype, phase, arrays, values, b):
        # Direct MKL call with the pattern's 1-based CSR arrays made once (pypardiso's own
        # `_call_pardiso` rebuilds them, two nnz-sized copies, on every call).
        import ctypes

        ia, ja, mask = arrays
        n = ia.shape[0] - 1
        values = np.ascontiguousarray(values if mask is None else values[mask], dtype=np.float64)
        b = np.asfortranarray(b, dtype=np.float64)
        x = np.zeros_like(b)
        err = ctypes.c_int32(0)
        i32 = ctypes.POINTER(ctypes.c_int32)
        f64 = ctypes.POINTER(ctypes.c_double)
        s._mkl_pardiso(
            s.pt.ctypes.data_as(ctypes.POINTER(s._pt_type[0])), ctypes.byref(ctypes.c_int32(1)),
            ctypes.byref(ctypes.c_int32(1)), ctypes.byref(ctypes.c_int32(mtype)),
            ctypes.byref(ctypes.c_int32(phase)), ctypes.byref(ctypes.c_int32(n)),
            values.ctypes.data_as(f64), ia.ctypes.data_as(i32), ja.ctypes.data_as(i32),
            s.perm.ctypes.data_as(i32),
            ctypes.byref(ctypes.c_int32(1 if b.ndim == 1 else b.shape[1])),
            s.iparm.ctypes.data_as(i32), ctypes.byref(ctypes.c_int32(0)),
            b.ctypes.data_as(f64), x.ctypes.data_as(f64), ctypes.byref(err))
        if err.value != 0:
            raise RuntimeError(f"PARDISO (mtype {mtype}) phase {phase} failed with error "
                               f"{err.value}")
        return np.ascontiguousarray(x)

    def factor(self, csr, values, recycled):
        mtype = -2 if self._is_symmetric(values) else 11
        arrays = self._upper if mtype == -2 else self._full
        if recycled is not None and self.reuse_analysis and recycled[1] == mtype:
            s, phase = recycled[0], 22
        else:
            if recycled is not None:
                self.free(recycled)
            s, phase = self._new(mtype), 12
        s.iparm[11] = 0
        n = arrays[0].shape[0] - 1
        packed = np.ascontiguousarray(values if arrays[2] is None else values[arrays[2]])
        arrays = arrays[:2] + (None,)
        self._call(s, mtype, phase, arrays, packed, np.zeros((n, 1), order="F"))  # no solve
        # PARDISO reads the matrix again in the solve phase (refinement): keep what it was given
        return (s, mtype, values.copy(), packed, int(s.iparm[13]))  # iparm(14): perturbed

    def solve(self, fact, b, transpose):
        import scipy.sparse as sp

        s, mtype, values, packed, perturbed = fact
        arrays = (self._upper if mtype == -2 else self._full)[:2] + (None,)
        s.iparm[11] = 2 if (transpose and mtype == 11) else 0  # iparm(12)=2: Aᵀx = b, A's LU
        x = self._call(s, mtype, 33, arrays, packed, b)
        if perturbed:
            # PARDISO replaces tiny pivots by eps·‖A‖ instead of failing, so a singular matrix
            # would return garbage silently; accept the result only if iterative refinement
            # brought the residual down (it does for nonsingular matrices).
            indptr, indices = self._csr[0], self._csr[1]
            n = indptr.shape[0] - 1
            A = sp.csr_matrix((values, indices, indptr), shape=(n, n))
            A = A.T if transpose else A
            r = np.abs(A @ x - b).max()
            scale = np.abs(A).max() * np.abs(x).max() + np.abs(b).max()
            if not r <= 1e-8 * scale:
                return np.full(b.shape, np.nan)
        return x

    def free(self, fact):
        try:
            fact[0].set_matrix_type(fact[1])
            fact[0].free_memory(everything=True)
        except Exception:
            pass


class Pardiso(_HostSolver):
    """Intel MKL PARDISO (via `pypardiso`'s library loader) on the host through
    `jax.pure_callback`; supernodal, the fastest factorisation measured here for FE matrices.

    The last `keep` factorisations stay on the host; recycled slots reuse the symbolic analysis
    when `reuse_analysis`. `symmetric`: `"auto"` (default: LDLᵀ, mtype −2, when the values are
    symmetric to 1e-12 relative, checked at every `factor`, else LU, mtype 11), `True`, `False`.
    `solve_transpose` uses PARDISO's transposed solve (iparm 12 = 2) with the kept factors (or
    the same solve when symmetric). CPU only; MKL threads follow `MKL_NUM_THREADS`.
    """

    def __init__(self, pattern: SparsityPattern, keep: int = 2, reuse_analysis: bool = True,
                 symmetric="auto"):
        if symmetric not in ("auto", True, False):
            raise ValueError(f"symmetric must be 'auto', True or False, got {symmetric!r}")
        if not pardiso_available():
            raise ValueError("backend 'pardiso' is unavailable: install pypardiso (MKL) "
                             "or choose 'superlu', 'klu', 'spsolve' or 'dense'")
        if int(keep) < 1:
            raise ValueError(f"keep must be >= 1, got {keep}")
        csr = _csr_arrays(pattern)
        engine = _PardisoEngine(csr, bool(reuse_analysis), symmetric)
        self.pattern = pattern
        self.store = _HostStore(pattern, engine, int(keep))
