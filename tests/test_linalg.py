"""Sparse assembly and every linear solver backend against dense NumPy/LAPACK references."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmorph import linalg as la
from jaxmorph.mesh import flat_sheet

SPARSE = [b for b in ("pardiso", "superlu", "klu", "spsolve") if b in la.available_backends()]
ALL = ["dense"] + SPARSE
HOST = [b for b in ("pardiso", "superlu") if b in SPARSE]


def _fe_problem(seed=0, nonsymmetric=0.3):
    """A 6-DOF-per-node shell-like pattern on a 4×3 triangulated sheet, with random element
    blocks (SPD plus a nonsymmetric part, like a follower-pressure tangent) and clamped DOFs."""
    mesh = flat_sheet(1.0, 1.0, 3, 2)
    tri = np.asarray(mesh.triangles)
    n = mesh.points.shape[0] * 6
    ed = (tri[:, :, None] * 6 + np.arange(6)).reshape(len(tri), 18)
    pattern = la.sparsity_pattern(ed, n)
    rng = np.random.default_rng(seed)
    G = rng.normal(size=(len(tri), 18, 18))
    Ke = G @ G.transpose(0, 2, 1) + nonsymmetric * rng.normal(size=G.shape)
    fixed = np.zeros(n, bool)
    fixed[np.asarray(mesh.node_sets["x0"])[:, None] * 6 + np.arange(6)] = True
    return pattern, ed, Ke, fixed


@pytest.fixture(scope="module")
def problem():
    pattern, ed, Ke, fixed = _fe_problem()
    values = la.apply_dirichlet(pattern, la.assemble_matrix(pattern, jnp.asarray(Ke)),
                                jnp.asarray(fixed))
    return pattern, ed, Ke, fixed, values


@pytest.fixture(scope="module")
def solvers(problem):
    return {name: la.make_solver(problem[0], name) for name in ALL}


@eqx.filter_jit
def _solve_both(solver, values, b):
    fact = solver.factor(values)
    x = solver.solve(fact, b)
    y = solver.solve_transpose(fact, b)
    solver.release(fact, (x, y))
    return x, y


def test_assembly_matches_dense_scatter(problem):
    pattern, ed, Ke, fixed, _ = problem
    n = pattern.n
    K = np.zeros((n, n))
    for e in range(len(ed)):  # independent reference: the textbook loop
        K[np.ix_(ed[e], ed[e])] += Ke[e]
    vals = la.assemble_matrix(pattern, jnp.asarray(Ke))
    np.testing.assert_allclose(la.to_dense(pattern, vals), K, rtol=1e-13, atol=1e-12)
    x = np.random.default_rng(1).normal(size=(n, 2))
    np.testing.assert_allclose(la.matvec(pattern, vals, jnp.asarray(x)), K @ x, rtol=1e-12,
                               atol=1e-11)
    fe = np.random.default_rng(2).normal(size=ed.shape)
    f = np.zeros(n)
    np.add.at(f, ed, fe)
    np.testing.assert_allclose(la.assemble_vector(pattern, jnp.asarray(fe)), f, atol=1e-12)


@pytest.mark.parametrize("backend", ALL)
@pytest.mark.parametrize("nrhs", [None, 3])
def test_solve_and_transpose_match_dense(problem, solvers, backend, nrhs):
    pattern, _, _, _, values = problem
    A = np.asarray(la.to_dense(pattern, values))
    assert np.abs(A - A.T).max() > 0.1  # the test matrix really is nonsymmetric
    shape = (pattern.n,) if nrhs is None else (pattern.n, nrhs)
    b = np.random.default_rng(3).normal(size=shape)
    x, y = _solve_both(solvers[backend], values, jnp.asarray(b))
    assert x.shape == b.shape and x.dtype == jnp.float64
    np.testing.assert_allclose(x, np.linalg.solve(A, b), rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(y, np.linalg.solve(A.T, b), rtol=1e-9, atol=1e-10)


@pytest.mark.parametrize("backend", ALL)
def test_dirichlet_rows_give_prescribed_values(problem, solvers, backend):
    pattern, _, Ke, fixed, values = problem
    K = np.asarray(la.to_dense(pattern, la.assemble_matrix(pattern, jnp.asarray(Ke))))
    f = np.random.default_rng(4).normal(size=pattern.n)
    f[fixed] = 0.0
    x, _ = _solve_both(solvers[backend], values, jnp.asarray(f))
    free = ~fixed
    np.testing.assert_array_equal(np.asarray(x)[fixed], 0.0)
    ref = np.linalg.solve(K[np.ix_(free, free)], f[free])  # the reduced system
    np.testing.assert_allclose(np.asarray(x)[free], ref, rtol=1e-9, atol=1e-10)


@pytest.mark.parametrize("backend", SPARSE)
def test_two_live_factorisations_of_one_pattern(problem, backend):
    """Refactoring with new values must not change what an earlier factorisation solves."""
    pattern, ed, _, fixed, v1 = problem
    _, _, Ke2, _ = _fe_problem(seed=7)
    v2 = la.apply_dirichlet(pattern, la.assemble_matrix(pattern, jnp.asarray(Ke2)),
                            jnp.asarray(fixed))
    solver = la.make_solver(pattern, backend)

    @eqx.filter_jit
    def run(s, v1, v2, b):
        f1 = s.factor(v1)
        f2 = s.factor(v2)
        x2 = s.solve(f2, b)
        x1 = s.solve(f1, b + 0.0 * x2)  # ordered after the second factorisation
        y1 = s.solve_transpose(f1, b + 0.0 * x2)
        s.release(f1, (x1, y1))
        s.release(f2, x2)
        return x1, x2, y1

    b = jnp.asarray(np.random.default_rng(5).normal(size=pattern.n))
    x1, x2, y1 = run(solver, v1, v2, b)
    A1, A2 = (np.asarray(la.to_dense(pattern, v)) for v in (v1, v2))
    np.testing.assert_allclose(x1, np.linalg.solve(A1, b), rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(x2, np.linalg.solve(A2, b), rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(y1, np.linalg.solve(A1.T, b), rtol=1e-9, atol=1e-10)


@pytest.mark.parametrize("backend", HOST)
def test_evicted_factorisation_refactorises(problem, backend):
    pattern, _, _, _, v1 = problem
    solver = la.make_solver(pattern, backend, keep=1)
    v2 = v1 * 2.0
    f1, f2 = solver.factor(v1), solver.factor(v2)  # keep=1: f1's host factors are dropped
    b = jnp.ones(pattern.n)
    x1 = solver.solve(f1, b)
    A1 = np.asarray(la.to_dense(pattern, v1))
    np.testing.assert_allclose(x1, np.linalg.solve(A1, b), rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(solver.solve(f2, b), 0.5 * np.asarray(x1), rtol=1e-9, atol=1e-10)
    assert solver.stats["refactor"] >= 1


@pytest.mark.parametrize("backend", ALL)
def test_reverse_mode_matches_dense_and_reuses_factors(problem, backend):
    pattern, _, _, _, values = problem
    solver = la.make_solver(pattern, backend)
    b = jnp.asarray(np.random.default_rng(6).normal(size=pattern.n))
    w = jnp.asarray(np.random.default_rng(8).normal(size=pattern.n))

    def loss(s, v, b):
        f = s.factor(v)
        return jnp.dot(w, s.solve(f, b)) + jnp.sum(s.solve_transpose(f, b) ** 2)

    def ref(v, b):
        A = la.to_dense(pattern, v)
        return jnp.dot(w, jnp.linalg.solve(A, b)) + jnp.sum(jnp.linalg.solve(A.T, b) ** 2)

    before = dict(getattr(solver, "stats", {}))
    gv, gb = eqx.filter_jit(jax.grad(loss, argnums=(1, 2)))(solver, values, b)
    rv, rb = jax.grad(ref, argnums=(0, 1))(values, b)
    np.testing.assert_allclose(gv, rv, rtol=1e-8, atol=1e-10 * float(jnp.abs(rv).max()))
    np.testing.assert_allclose(gb, rb, rtol=1e-8, atol=1e-12)
    if backend in HOST:  # one factorisation serves the forward and both adjoint solves
        after = solver.stats
        assert after["factor"] - before.get("factor", 0) == 1
        assert after.get("refactor", 0) == before.get("refactor", 0)


@pytest.mark.parametrize("backend", ["dense"] + HOST)
def test_vmap_over_matrices(problem, backend):
    pattern, _, _, _, values = problem
    solver = la.make_solver(pattern, backend)
    scales = jnp.asarray([1.0, 2.0, 4.0])
    vs = values[None, :] * scales[:, None] + jnp.zeros((3, 1)).at[1, 0].set(0.5)
    b = jnp.ones(pattern.n)

    @eqx.filter_jit
    def run(s, vs, b):
        return jax.vmap(lambda v: s.solve(s.factor(v), b))(vs)

    xs = run(solver, vs, b)
    for i in range(3):
        A = np.asarray(la.to_dense(pattern, vs[i]))
        np.testing.assert_allclose(xs[i], np.linalg.solve(A, b), rtol=1e-9, atol=1e-10)


@pytest.mark.parametrize("backend", SPARSE)
def test_newton_loop_inside_while_loop(problem, backend):
    """Factor once per iteration inside `lax.while_loop` (how the shell's Newton solver uses it):
    solves (K + diag(x²)) x = f and checks the residual; host memory stays bounded."""
    pattern, _, Ke, fixed, _ = problem
    K = la.assemble_matrix(pattern, jnp.asarray(Ke))
    f = jnp.asarray(np.where(fixed, 0.0, 1.0))
    free = jnp.asarray(~fixed)
    solver = la.make_solver(pattern, backend)

    def residual(x):
        return jnp.where(free, la.matvec(pattern, K, x) + x**3 - f, x)

    @eqx.filter_jit
    def newton(s, K, x0):
        def body(c):
            x, it, _ = c
            vals = K.at[pattern.diag].add(3.0 * x**2)
            vals = la.apply_dirichlet(pattern, vals, ~free)
            fact = s.factor(vals)
            dx = s.solve(fact, -residual(x))
            s.release(fact, dx)
            return x + dx, it + 1, jnp.linalg.norm(dx)

        return jax.lax.while_loop(lambda c: (c[2] > 1e-12) & (c[1] < 30), body,
                                  (x0, 0, jnp.asarray(1.0)))

    x, it, _ = newton(solver, K, jnp.zeros(pattern.n))
    assert int(it) < 15
    assert float(jnp.abs(residual(x)).max()) < 1e-10
    if backend in HOST:
        assert len(solver.store._facts) <= solver.store.keep


@pytest.mark.parametrize("backend", HOST)
def test_singular_matrix_gives_nan(problem, backend):
    pattern, *_ = problem
    solver = la.make_solver(pattern, backend)
    x = jax.jit(lambda v: solver.solve(solver.factor(v), jnp.ones(pattern.n)))(
        jnp.zeros(pattern.nnz))
    assert bool(jnp.all(jnp.isnan(x)))


@pytest.mark.skipif("klu" not in SPARSE, reason="klujax not installed")
def test_klu_release_frees_native_memory(problem):
    import klujax_cpp

    pattern, *_, values = problem
    solver = la.make_solver(pattern, "klu")
    b = jnp.ones(pattern.n)
    _solve_both(solver, values, b)  # compile
    live0, made0 = klujax_cpp._numeric_allocation_counts()  # (live, ever allocated)
    for _ in range(3):
        jax.block_until_ready(_solve_both(solver, values, b))
    live, made = klujax_cpp._numeric_allocation_counts()
    assert made - made0 == 3 and live == live0
    with pytest.raises(ValueError, match="dependency"):
        solver.release(solver.factor(values))


def test_auto_choice_follows_measured_rule(problem):
    pattern, *_ = problem
    assert isinstance(la.make_solver(pattern), la.DenseLU)  # 60 DOFs: dense
    n = 6 * (la.DENSE_MAX_DOFS // 6 + 1)  # the first size above the threshold
    big = la.sparsity_pattern(np.arange(n).reshape(-1, 6), n)
    expected = la.Pardiso if "pardiso" in SPARSE else la.SuperLU
    assert isinstance(la.make_solver(big), expected)


def test_clear_errors(problem, solvers):
    pattern, *_, values = problem
    with pytest.raises(ValueError, match="unknown linear solver backend 'mumps'.*allowed"):
        la.make_solver(pattern, "mumps")
    with pytest.raises(ValueError, match="must be a SparsityPattern"):
        la.make_solver(np.eye(3))
    with pytest.raises(ValueError, match="permc_spec must be one of"):
        la.make_solver(pattern, "superlu", permc_spec="METIS")
    with pytest.raises(ValueError, match="takes no options"):
        la.make_solver(pattern, "dense", keep=2)
    for name in SPARSE:
        s = solvers[name]
        with pytest.raises(ValueError, match=r"values must have shape \(nnz,\)"):
            s.factor(values[:-1])
        fact = s.factor(values)
        with pytest.raises(ValueError, match="right-hand side must have shape"):
            s.solve(fact, jnp.ones(pattern.n + 1))
        with pytest.raises(ValueError, match="floating point"):
            s.solve_transpose(fact, jnp.ones(pattern.n, jnp.int32))
        s.release(fact, s.solve(fact, jnp.ones(pattern.n)))


@pytest.mark.skipif("pardiso" not in SPARSE, reason="pypardiso (MKL) not installed")
@pytest.mark.parametrize("shift", [0.0, 30.0])
def test_pardiso_symmetric_ldlt_path(shift):
    """Symmetric tangents (closed-surface pressure potential) take PARDISO's LDLᵀ (mtype −2),
    indefinite ones too (a shift moves eigenvalues below zero); results match dense LU."""
    pattern, _, Ke, fixed = _fe_problem(seed=3, nonsymmetric=0.0)
    vals = la.assemble_matrix(pattern, jnp.asarray(Ke)).at[pattern.diag].add(-shift)
    vals = la.apply_dirichlet(pattern, vals, jnp.asarray(fixed))
    A = np.asarray(la.to_dense(pattern, vals))
    ev = np.linalg.eigvalsh(A)
    assert (ev.min() < 0 < ev.max()) == (shift > 0)
    solver = la.make_solver(pattern, "pardiso")
    b = np.random.default_rng(9).normal(size=(pattern.n, 2))
    x, y = _solve_both(solver, vals, jnp.asarray(b))
    np.testing.assert_allclose(x, np.linalg.solve(A, b), rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(y, np.linalg.solve(A.T, b), rtol=1e-9, atol=1e-10)
    assert {f[1] for f in solver.store._facts.values()} == {-2}
    nonsym = la.make_solver(pattern, "pardiso", symmetric=False)
    _solve_both(nonsym, vals, jnp.asarray(b))
    assert {f[1] for f in nonsym.store._facts.values()} == {11}
    with pytest.raises(ValueError, match="symmetric must be"):
        la.make_solver(pattern, "pardiso", symmetric="yes")


def test_mkl_is_named_for_pypardiso_without_its_recursive_search(monkeypatch):
    """pypardiso globs `sys.prefix` recursively for MKL on every solver it makes unless
    `PYPARDISO_MKL_RT` names the library; `_name_mkl_library` finds it where the `mkl` wheel
    puts it and names it before the first solver."""
    from jaxmorph.linalg import _host

    if not _host.pardiso_available():
        pytest.skip("no MKL PARDISO here")
    monkeypatch.delenv("PYPARDISO_MKL_RT", raising=False)
    _host._name_mkl_library.cache_clear()
    try:
        _host._name_mkl_library()
        import os

        path = os.environ.get("PYPARDISO_MKL_RT")
        assert path and os.path.isfile(path) and "mkl_rt" in os.path.basename(path)
    finally:
        _host._name_mkl_library.cache_clear()


def test_pypardiso_is_imported_after_mkl_is_named():
    """pypardiso makes a solver as it is imported (`pypardiso.scipy_aliases`), so MKL must be
    named before the import: in a fresh process without `PYPARDISO_MKL_RT`, probing PARDISO
    runs no recursive glob (0.2–0.4 s of the README example's cached run)."""
    import subprocess
    import sys

    from jaxmorph.linalg import _host

    if not _host.pardiso_available():
        pytest.skip("no MKL PARDISO here")
    code = (
        "import glob, os\n"
        "os.environ.pop('PYPARDISO_MKL_RT', None)\n"
        "calls = []\n"
        "real = glob.glob\n"
        "def spy(*a, **k):\n"
        "    calls.append(k.get('recursive', False))\n"
        "    return real(*a, **k)\n"
        "glob.glob = spy\n"
        "from jaxmorph.linalg import _host\n"
        "assert _host.pardiso_available()\n"
        "print('recursive', sum(calls))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "recursive 0" in out.stdout, out.stdout
