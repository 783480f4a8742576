"""Test configuration: float64 on and strict dtype promotion, checked before any test runs."""

import os

# The suite is compile-bound (tiny meshes: XLA compiles for seconds what runs in milliseconds),
# so tests compile with LLVM at -O0: the same HLO-level programs and float64 semantics (no fast
# math at any level), less compile time (test_refine.py 178 -> 110 s), slower execution that tiny
# meshes do not notice.
# Likewise XLA's effort level O0 and JAX's `jax_disable_most_optimizations` (fewer HLO passes,
# no expensive LLVM passes; no fast math either): test_element.py's prepared-kernel test 36 ->
# 24 s, test_sensitivity.py 104 -> 85 s (session 12, one file each, no cache).
# Users, the CLI and benchmarks compile normally. `JAXMORPH_TEST_OPT=1` keeps full optimisation.
if os.environ.get("JAXMORPH_TEST_OPT", "0") != "1":
    if "xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") +
                                   " --xla_backend_optimization_level=0").strip()
    os.environ.setdefault("JAX_OPTIMIZATION_LEVEL", "O0")
    os.environ.setdefault("JAX_DISABLE_MOST_OPTIMIZATIONS", "1")

import jax
import jax.numpy as jnp
import pytest

# The CLI turns JAX's persistent compilation cache on; tests that call it in-process must not
# write to the user's cache (tests/test_compile.py checks the cache on a directory of its own).
os.environ.setdefault("JAXMORPH_CACHE_DIR", "off")

import jaxmorph  # noqa: F401  (enables float64)

# `make test` shares compiled programs between its workers and parts through JAX's persistent
# cache in a directory of the checkout (`JAXMORPH_TEST_CACHE`): test files in different worker
# processes compile many of the same kernels for the same small meshes. Entries are keyed by
# the program, the jax version and the flags, so a stale one is never used.
if os.environ.get("JAXMORPH_TEST_CACHE"):
    jax.config.update("jax_compilation_cache_dir", os.environ["JAXMORPH_TEST_CACHE"])
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.3)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)

jax.config.update("jax_numpy_dtype_promotion", "strict")


def pytest_configure(config):
    assert jax.config.jax_enable_x64, "jaxmorph must enable float64"
    assert jnp.zeros(1).dtype == jnp.float64


@pytest.fixture(scope="session")
def membrane_patch():
    """The membrane patch test's set-up (MITC3 and MITC3+ both take it): a 2 × 1 flat sheet with
    randomly distorted interior nodes, its boundary moved by the homogeneous deformation `F`
    (5 % stretch and shear) and its rotations fixed. Returns `(mesh, X (N, 3), interior node
    indices, F (3, 3), boundary conditions)`."""
    import numpy as np

    from jaxmorph import mesh, shell

    m0 = mesh.flat_sheet(2.0, 1.0, 4, 2)
    X = np.asarray(m0.points).copy()
    interior = np.flatnonzero((X[:, 0] > 1e-9) & (X[:, 0] < 2 - 1e-9) & (X[:, 1] > 1e-9)
                              & (X[:, 1] < 1 - 1e-9))
    rng = np.random.default_rng(3)
    X[interior, :2] += rng.uniform(-0.12, 0.12, size=(len(interior), 2))
    m = mesh.TriMesh.from_arrays(X, np.asarray(m0.triangles), m0.node_sets, m0.element_sets,
                                 X[:, :2])
    boundary = np.setdiff1d(np.arange(m.n_nodes), interior)
    F = np.array([[1.05, 0.03, 0.0], [0.02, 0.97, 0.0], [0.0, 0.0, 1.0]])
    bcs = [shell.prescribed([int(i)], tuple((F @ X[i] - X[i]).tolist())) for i in boundary]
    bcs.append(shell.fix(boundary, ("rot1", "rot2")))
    return m, X, interior, F, bcs


@pytest.fixture(scope="session")
def composite():
    from jaxmorph import materials

    return materials.rule_of_mixtures()


# Seconds per file (its tests' durations summed, both parts of `make test`'s pytest with
# `--durations=0` and an empty test cache, session 23, idle 2-core box: relative weights). `make test`
# runs `--dist loadfile --no-loadscope-reorder`, so the two workers take whole files in the
# order below (longest first: the files that start last are short, and the workers end
# together; xdist's default order, most tests first, put e.g. the 39 quick tests of
# test_bad_input before the 7 of test_refine), and `--part K/N` deals the
# files into N parts of nearly equal total time (longest processing time first, each file to
# the part with the least so far; dealing them out in turn left part 1 with 880 s of the
# suite's 1 480). Files not named weigh `UNKNOWN_SECONDS`, after these.
FILE_SECONDS = {
    "test_design.py": 150, "test_sensitivity.py": 131, "test_native_element.py": 78,
    "test_mitc3plus.py": 65, "test_mitc3plus_validation.py": 60, "test_refine.py": 57,
    "test_laminate.py": 48, "test_run.py": 46, "test_bad_input.py": 46, "test_verify.py": 44,
    "test_element.py": 44, "test_turing_model.py": 42, "test_optim_driver.py": 35,
    "test_notebooks.py": 31, "test_mma.py": 30, "test_turing_pattern.py": 30, "test_sweep.py": 29,
    "test_shell.py": 26, "test_newton.py": 25, "test_shell_validation.py": 24,
    "test_turing_native.py": 24, "test_turing_cli.py": 22, "test_gcmma.py": 18,
    "test_compile.py": 17, "test_turing_diffrax.py": 14, "test_match.py": 11,
    "test_checkpoint.py": 10, "test_materials.py": 8, "test_verify_cli.py": 7,
    "test_shape_objectives.py": 7, "test_linalg.py": 6, "test_mesh.py": 6,
    "test_newton_check.py": 5, "test_export.py": 4, "test_io.py": 4, "test_tube.py": 4,
    "test_orientation.py": 3}
UNKNOWN_SECONDS = 5


def _seconds(name):
    return FILE_SECONDS.get(name, UNKNOWN_SECONDS)


def balanced_parts(files, n):
    """`files` (names) dealt into `n` lists of nearly equal `_seconds` (longest processing
    time first); each list longest first."""
    parts, totals = [[] for _ in range(n)], [0.0] * n
    for f in sorted(files, key=lambda f: -_seconds(f)):
        k = totals.index(min(totals))
        parts[k].append(f)
        totals[k] += _seconds(f)
    return parts


def pytest_addoption(parser):
    parser.addoption(
        "--part", default=None, metavar="K/N",
        help="run only part K of N (1-based) of the test files, dealt into N parts of nearly "
             "equal time (FILE_SECONDS). `make test` runs the suite as two parts in two pytest runs: "
             "each XLA compilation maps its code into the worker process, and one worker "
             "running half the files reached the kernel's vm.max_map_count (65530) — 'LLVM "
             "compilation error: Cannot allocate memory' — so every part starts fresh workers.")


def _part(config):
    v = config.getoption("--part")
    if v is None:
        return None
    try:
        k, n = (int(t) for t in v.split("/"))
    except ValueError:
        raise pytest.UsageError(f"--part: expected K/N (e.g. 1/2), got {v!r}") from None
    if not 1 <= k <= n:
        raise pytest.UsageError(f"--part: need 1 <= K <= N, got {v!r}")
    return k, n


def pytest_collection_modifyitems(session, config, items):
    # stable sort: the order within a file is kept
    items.sort(key=lambda item: -_seconds(item.path.name))
    part = _part(config)
    if part is not None:
        k, n = part
        files = list(dict.fromkeys(item.path.name for item in items))
        mine = set(balanced_parts(files, n)[k - 1])
        keep = [item for item in items if item.path.name in mine]
        config.hook.pytest_deselected(items=[item for item in items if item.path.name not in mine])
        items[:] = keep
