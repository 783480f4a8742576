"""Compiled CPU kernels (XLA FFI custom calls): built on first use, loaded, registered.

Two kernels use it: the MITC3 element residual and tangent (`jaxmorph.shell`,
`shell.native_status()`) and the explicit reaction–diffusion steps on a surface mesh
(`jaxmorph.turing`, `turing.native_status()`). Each is one C++ source shipped with the
package and compiled with the system C++ compiler (`$CXX`, else `g++`, `c++`, `clang++`;
`-O3 -march=native`) against jaxlib's FFI headers into `$JAXMORPH_NATIVE_DIR`, else
`$XDG_CACHE_HOME/jaxmorph/native`, else `~/.cache/jaxmorph/native`: one file per source,
compiler, jaxlib and CPU (a few seconds, once per machine). `JAXMORPH_NATIVE=off` disables them
all; without a compiler each is skipped with one warning and its JAX version is used. The JAX
versions stay the reference, the GPU path and the derivative rules.

- `load(source, targets)`: `(ok, reason)` for one source, `targets` `{FFI target name: exported
  handler symbol}` registered for the CPU platform (cached per source).
- `use(source, targets, what)`: whether to use that kernel now (CPU backend and `load` ok;
  a failed build warns once, naming `what`).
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

ENV = "JAXMORPH_NATIVE"
DIR_ENV = "JAXMORPH_NATIVE_DIR"
_OFF = ("0", "off", "none", "false", "no")
_FLAGS = ("-O3", "-march=native", "-std=c++17", "-shared", "-fPIC", "-w")


def directory() -> Path:
    """Where the compiled libraries are kept (see the module notes)."""
    from .compilation_cache import cache_home

    env = os.environ.get(DIR_ENV)
    return Path(env).expanduser() if env else cache_home() / "native"


def _compiler() -> str | None:
    for c in (os.environ.get("CXX"), "g++", "c++", "clang++"):
        if c and shutil.which(c):
            return shutil.which(c)
    return None


def _cpu_signature() -> str:
    """The CPU's feature flags (the libraries are built with `-march=native`)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("flags"):
                return line
    except OSError:
        pass
    return platform.processor() + platform.machine()


def _build(source: Path) -> tuple[Path | None, str]:
    """The compiled library of `source` (built if missing), or None and why not."""
    cxx = _compiler()
    if cxx is None:
        return None, "no C++ compiler found ($CXX, g++, c++, clang++)"
    try:
        version = subprocess.run([cxx, "--version"], capture_output=True, text=True,
                                 timeout=30).stdout.splitlines()[0]
    except (OSError, subprocess.SubprocessError, IndexError) as e:
        return None, f"the C++ compiler {cxx} does not run: {e}"
    import jaxlib

    key = hashlib.sha256("\n".join([source.read_text(), cxx, version, " ".join(_FLAGS),
                                    jaxlib.__version__, _cpu_signature()]).encode()).hexdigest()[:16]
    where = directory()
    lib = where / f"{source.stem.lstrip('_')}_{key}.so"
    if lib.exists():
        return lib, ""
    try:
        where.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(suffix=".so", dir=where)
        os.close(fd)
        out = subprocess.run([cxx, *_FLAGS, f"-I{jax.ffi.include_dir()}", str(source), "-o", tmp],
                             capture_output=True, text=True, timeout=300)
        if out.returncode != 0:
            os.unlink(tmp)
            return None, f"compiling {source.name} failed: {out.stderr.strip()[-500:]}"
        os.replace(tmp, lib)  # atomic: concurrent first uses (test workers) are safe
    except (OSError, subprocess.SubprocessError) as e:
        return None, f"cannot build {source.name} in {where} ({e}); set {DIR_ENV}"
    return lib, ""


@functools.lru_cache(maxsize=None)
def _load(source: Path, targets: tuple[tuple[str, str], ...]) -> tuple[bool, str]:
    if os.environ.get(ENV, "on").strip().lower() in _OFF:
        return False, f"disabled by {ENV}={os.environ[ENV]}"
    lib, why = _build(source)
    if lib is None:
        return False, why
    try:
        handle = ctypes.cdll.LoadLibrary(str(lib))
        for name, symbol in targets:
            jax.ffi.register_ffi_target(name, jax.ffi.pycapsule(getattr(handle, symbol)),
                                        platform="cpu")
    except (OSError, AttributeError) as e:
        return False, f"cannot load {lib}: {e}"
    return True, f"compiled kernel {lib}"


def load(source: Path, targets: dict[str, str]) -> tuple[bool, str]:
    """Build (once per machine), load and register the kernel of `source`: `(ok, reason)`,
    `reason` the library's path or why it is unavailable. Cached per source."""
    return _load(Path(source), tuple(sorted(targets.items())))


_warned: set[Path] = set()


def use(source: Path, targets: dict[str, str], what: str) -> bool:
    """Whether the kernel of `source` runs now: the CPU backend and `load` ok. A failed build
    warns once per source (`what` names the kernel and its fallback)."""
    if jax.default_backend() != "cpu":
        return False
    ok, reason = load(source, targets)
    if not ok and source not in _warned and not reason.startswith("disabled"):
        _warned.add(Path(source))
        warnings.warn(f"jaxmorph: {what} is unavailable ({reason})", RuntimeWarning,
                      stacklevel=3)
    return ok
