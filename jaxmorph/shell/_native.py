"""A compiled CPU kernel for the MITC3 residual and tangent (XLA FFI custom call).

The JAX element (`_element_prepared` over `lax.map` chunks) is the reference and stays the
path for GPUs, for MITC3+, for differentiation and wherever this kernel is unavailable. On CPU
`residual` and `residual_and_tangent` hand the per-element work, and the scatter of the element
tangents into the sparse values, to `_native_mitc3.cc`: the same arithmetic, one C++ loop over
elements with fixed-size stack arrays (XLA's batched small products spent most of their time
writing and re-reading per-element intermediates, and its scatter with traced indices ~4 µs per
element; `benchmarks/README.md`, "A compiled element kernel").
It is an XLA custom call, so it runs inside `jit`, `lax.while_loop` and `vmap` (batched
designs) with no host round-trip.

Material laws (`AbstractShellMaterial.native_law`): St. Venant–Kirchhoff (`"linear"`: its
prepared data is its constant tangent) and the Neo-Hookean print law (`"neohookean"`) run
entirely in C++; any other law (`"general"`) keeps its stress and tangent in JAX, evaluated at
the strains, and the kernel does the element's kinematics. Derivatives of the kernel's outputs
(`jax.jvp`, `jax.grad` through `residual_and_tangent`) are the JAX element's (a `custom_jvp`
in `_model.py`).

The library is compiled on first use with the system C++ compiler (`$CXX`, else `g++`/`c++`)
against jaxlib's FFI headers into `$JAXMORPH_NATIVE_DIR`, else
`$XDG_CACHE_HOME/jaxmorph/native`, else `~/.cache/jaxmorph/native` (one file per source,
compiler, jaxlib and CPU; ~4 s once). `JAXMORPH_NATIVE=off` disables the kernel; without a
compiler it is skipped with one warning and the JAX element is used. `native_status()` says
which and why.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import os
import platform
import shutil
import subprocess
import tempfile
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

_SOURCE = Path(__file__).with_name("_native_mitc3.cc")
_OFF = ("0", "off", "none", "false", "no")
ENV = "JAXMORPH_NATIVE"
DIR_ENV = "JAXMORPH_NATIVE_DIR"
_TARGETS = {"linear": "jaxmorph_mitc3_linear", "neohookean": "jaxmorph_mitc3_neohookean",
            "general": "jaxmorph_mitc3_general"}
_SYMBOLS = {"linear": "JaxmorphMitc3Linear", "neohookean": "JaxmorphMitc3NeoHookean",
            "general": "JaxmorphMitc3General"}


def _directory() -> Path:
    from ..compilation_cache import cache_home

    env = os.environ.get(DIR_ENV)
    return Path(env).expanduser() if env else cache_home() / "native"


def _compiler() -> str | None:
    for c in (os.environ.get("CXX"), "g++", "c++", "clang++"):
        if c and shutil.which(c):
            return shutil.which(c)
    return None


def _cpu_signature() -> str:
    """The CPU's feature flags (the library is built with `-march=native`)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("flags"):
                return line
    except OSError:
        pass
    return platform.processor() + platform.machine()


@functools.lru_cache(maxsize=None)
def _load() -> tuple[bool, str]:
    """Build (once per machine), load and register the kernel: `(ok, reason)`."""
    if os.environ.get(ENV, "on").strip().lower() in _OFF:
        return False, f"disabled by {ENV}={os.environ[ENV]}"
    cxx = _compiler()
    if cxx is None:
        return False, "no C++ compiler found ($CXX, g++, c++, clang++)"
    include = jax.ffi.include_dir()
    flags = ["-O3", "-march=native", "-std=c++17", "-shared", "-fPIC", "-w"]
    try:
        version = subprocess.run([cxx, "--version"], capture_output=True, text=True,
                                 timeout=30).stdout.splitlines()[0]
    except (OSError, subprocess.SubprocessError, IndexError) as e:
        return False, f"the C++ compiler {cxx} does not run: {e}"
    import jaxlib

    key = hashlib.sha256("\n".join([_SOURCE.read_text(), cxx, version, " ".join(flags),
                                    jaxlib.__version__, _cpu_signature()]).encode()).hexdigest()[:16]
    directory = _directory()
    lib = directory / f"jaxmorph_mitc3_{key}.so"
    if not lib.exists():
        try:
            directory.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(suffix=".so", dir=directory)
            os.close(fd)
            out = subprocess.run([cxx, *flags, f"-I{include}", str(_SOURCE), "-o", tmp],
                                 capture_output=True, text=True, timeout=300)
            if out.returncode != 0:
                os.unlink(tmp)
                return False, f"compiling {_SOURCE.name} failed: {out.stderr.strip()[-500:]}"
            os.replace(tmp, lib)  # atomic: concurrent first uses (test workers) are safe
        except (OSError, subprocess.SubprocessError) as e:
            return False, f"cannot build the kernel in {directory} ({e}); set {DIR_ENV}"
    try:
        handle = ctypes.cdll.LoadLibrary(str(lib))
        for kind, name in _TARGETS.items():
            jax.ffi.register_ffi_target(name, jax.ffi.pycapsule(getattr(handle, _SYMBOLS[kind])),
                                        platform="cpu")
    except (OSError, AttributeError) as e:
        return False, f"cannot load {lib}: {e}"
    return True, f"compiled kernel {lib}"


def native_status() -> tuple[bool, str]:
    """`(available, reason)`: whether `residual_and_tangent` can use the compiled CPU kernel on
    this machine (the library path, or why not)."""
    return _load()


_warned = False


def use_native(element: str) -> bool:
    """Whether the tangent of an `element` model runs through the compiled kernel now: MITC3,
    the CPU backend, the kernel available (a failed build warns once)."""
    global _warned
    if element != "mitc3" or jax.default_backend() != "cpu":
        return False
    ok, reason = _load()
    if not ok and not _warned and not reason.startswith("disabled"):
        _warned = True
        warnings.warn(f"jaxmorph: the compiled shell kernel is unavailable ({reason}); using the "
                      f"JAX element (correct, slower)", RuntimeWarning, stacklevel=3)
    return ok


def element_residual_tangent(law, closed, De, x0, tri, Lam, w, A, B, m, p, scatter, nnz,
                             elements, steps=0, tangent=True):
    """Element residuals `(Mp, 3, 5)` and the assembled tangent values `(nnz,)` of MITC3 from
    prepared data, by the compiled kernel (no derivative rule: `shell.residual` and
    `residual_and_tangent` give it one).

    **Arguments** (leading axis `Mp` element rows, padded as `PreparedElements`): `law`
    `"linear"` (`A` = `Q_ref` `(Mp, 6, 6)`, `B` = the constant plane-stress matrices
    `(Mp, 6, 5, 5)`), `"neohookean"` (`A` = `Q_ref`, `B` = `(C10, D1, √k)` `(Mp, 3)`, `steps`
    local Newton steps) or `"general"` (`A` = stresses `(Mp, 6, 5)`, `B` = tangents
    `(Mp, 6, 5, 5)` at the current strains); `closed`: pressure as a volume potential; `De`
    `(Mp, 3, 5)` increments; `x0` `(Mp, 3, 3)` positions; `tri` `(Mp, 3, 3, 3)` triads; `Lam`
    `(Mp, 6, 5, 6, 6)`, `w` `(Mp, 6)` as in `PreparedElements`; `m` `(Mp, 3, 3)` nodal
    moments; `p` `(Mp,)` pressure (MPa); `scatter` `(elements, 15, 15)` int32 the pattern's
    positions of the mesh's elements (`SparsityPattern.scatter`), `nnz` the pattern's size;
    `elements` the mesh's element count `M ≤ Mp` (rows beyond it are padding: residual zero,
    not assembled); `tangent`: False for the residuals only (the values are then `(1,)`).
    """
    ok, reason = _load()
    if not ok:
        raise RuntimeError(f"jaxmorph: the compiled shell kernel is unavailable: {reason}")
    f64 = jnp.float64
    n_values = int(nnz) if tangent else 1
    call = jax.ffi.ffi_call(_TARGETS[law], (jax.ShapeDtypeStruct(p.shape + (3, 5), f64),
                                            jax.ShapeDtypeStruct((n_values,), f64)),
                            vmap_method="broadcast_all")
    sc = jnp.asarray(scatter, jnp.int32) if tangent else jnp.zeros((1,), jnp.int32)
    return call(De, x0, tri, Lam, w, A, B, m, p, sc, closed=np.int64(bool(closed)),
                steps=np.int64(steps), rows=np.int64(p.shape[-1]), elements=np.int64(elements),
                tangent=np.int64(bool(tangent)))
