"""Test configuration: float64 on and strict dtype promotion, checked before any test runs."""

import os

# The suite is compile-bound (tiny meshes: XLA compiles for seconds what runs in milliseconds),
# so tests compile with LLVM at -O0: the same HLO-level programs and float64 semantics (no fast
# math at any level), less compile time (test_refine.py 178 -> 110 s), slower execution that tiny
# meshes do not notice.
# Users, the CLI and benchmarks compile normally. `JAXMORPH_TEST_OPT=1` keeps full optimisation.
if os.environ.get("JAXMORPH_TEST_OPT", "0") != "1" and \
        "xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") +
                               " --xla_backend_optimization_level=0").strip()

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


# The heaviest files first, longest first (seconds per file summed over its tests in a full
# run, 2026-12-17: sensitivity 186, refine 179, design 132, mitc3plus 114, run 101,
# mitc3plus_validation 93, element 86, shell_validation 83, verify 75, bad_input 72, notebooks
# 68, sweep 54, shell 54, newton 49, turing_model 48, turing_pattern 46). `make test` runs
# `--dist loadfile --no-loadscope-reorder`, so the two workers take whole files in this order,
# each the next one when it is free (longest processing time first: the files that start last
# are short ones, and the workers end together). xdist's default order (most tests first) put
# e.g. the 39 quick tests of test_bad_input before the 7 of test_refine. Files not named keep
# their collection order, after these.
HEAVY_FILES = ["test_sensitivity.py", "test_refine.py", "test_design.py", "test_mitc3plus.py",
               "test_run.py", "test_mitc3plus_validation.py", "test_element.py",
               "test_shell_validation.py", "test_verify.py", "test_bad_input.py",
               "test_notebooks.py", "test_sweep.py", "test_shell.py", "test_newton.py",
               "test_turing_model.py", "test_turing_pattern.py"]


def pytest_addoption(parser):
    parser.addoption(
        "--part", default=None, metavar="K/N",
        help="run only part K of N (1-based) of the test files: the files in the order below, "
             "dealt out in turn. `make test` runs the suite as two parts in two pytest runs: "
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
    rank = {name: i for i, name in enumerate(HEAVY_FILES)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: order in a file kept
    part = _part(config)
    if part is not None:
        k, n = part
        files = list(dict.fromkeys(item.path.name for item in items))  # in run order
        mine = set(files[k - 1::n])
        keep = [item for item in items if item.path.name in mine]
        config.hook.pytest_deselected(items=[item for item in items if item.path.name not in mine])
        items[:] = keep
