"""JAX's persistent compilation cache, as jaxmorph uses it.

Compiling the Newton solve and its gradient costs tens of seconds of CPU; the compiled
executables depend only on the shapes of a problem, so a second run of the same case (another
design, a resumed run, the next notebook session) can load them from disk instead. The command
line turns this on by default; in Python it is one call:

    import jaxmorph.compilation_cache
    jaxmorph.compilation_cache.enable()          # or enable("/path/to/dir")

Directory, in order: the `directory` argument, the environment variable `JAXMORPH_CACHE_DIR`,
`$XDG_CACHE_HOME/jaxmorph/xla`, `~/.cache/jaxmorph/xla`. `JAXMORPH_CACHE_DIR=off` (or `none`,
`0`, empty) disables it. Entries are keyed by the program, the jax/jaxlib versions and the
machine, so a stale entry is never used; deleting the directory is always safe. Executables
with host callbacks (the PARDISO/SuperLU backends) are cached too and re-bind their callbacks
on load.
"""

from __future__ import annotations

import os
from pathlib import Path

_OFF = ("", "0", "off", "none", "false", "no")
ENV = "JAXMORPH_CACHE_DIR"


def cache_home() -> Path:
    """jaxmorph's per-user cache root: `$XDG_CACHE_HOME/jaxmorph`, else `~/.cache/jaxmorph`
    (the compilation cache's `xla/`, the compiled shell kernel's `native/`)."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "jaxmorph"


def default_directory() -> Path | None:
    """The cache directory from the environment (see the module notes), None if disabled."""
    env = os.environ.get(ENV)
    if env is not None:
        return None if env.strip().lower() in _OFF else Path(env).expanduser()
    return cache_home() / "xla"


def enable(directory=None, min_compile_seconds: float = 0.0) -> Path | None:
    """Turn on JAX's persistent compilation cache.

    **Arguments:**
    - `directory`: where to keep compiled executables (default `default_directory()`).
    - `min_compile_seconds`: only programs that took at least this long to compile are written
      (default 0: every program; the ~190 small ones of a design's set-up, 20–40 ms each to
      compile, cost a quick C-shape design ~5 s per run when left out — measured,
      benchmarks/README.md, session 9).

    Call it before the process compiles anything: JAX opens its cache at the first compilation.

    **Returns:** the directory in use, or None when disabled (by `JAXMORPH_CACHE_DIR=off`).
    **Raises:** `OSError` naming the directory when it cannot be created or written.
    """
    import jax

    path = default_directory() if directory is None else Path(directory).expanduser()
    if path is None:
        return None
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise OSError(f"cannot create the compilation cache directory {path}: {e.strerror}; "
                      f"set {ENV} to a writable directory, or {ENV}=off") from None
    if not os.access(path, os.W_OK):
        raise OSError(f"the compilation cache directory {path} is not writable; set {ENV} to a "
                      f"writable directory, or {ENV}=off")
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", float(min_compile_seconds))
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return path

