"""Keeping a long-lived process under the kernel's limit on memory maps.

Every program XLA compiles for the CPU maps its code into the process — about 3 memory maps
per executable (measured on Linux, jax 0.12: 400 small programs, 420 → 1 672 maps) — and JAX
keeps every compiled program alive in its caches. Linux refuses new maps past
`vm.max_map_count` (65 530 by default), and LLVM then fails with "Cannot allocate memory"
however much RAM is free: one process running six pattern-candidate pipelines did (session
18); one quick c-shape pipeline adds ≈ 4 900 maps, a second one ≈ 3 100.

`relieve()`, called between independent pieces of work (the stages of `jaxmorph run`, its
pattern candidates), clears JAX's caches once the process holds more than half the limit.
The next piece recompiles what it needs (from the persistent compilation cache where it is
on); below the threshold it does nothing, so short runs keep every compiled program.
"""

from __future__ import annotations

import gc
from pathlib import Path

_MAPS = Path("/proc/self/maps")
_LIMIT = Path("/proc/sys/vm/max_map_count")


def map_count() -> int | None:
    """Memory maps this process holds now (None where `/proc` does not say: not Linux)."""
    try:
        with _MAPS.open("rb") as f:
            return sum(1 for _ in f)
    except OSError:
        return None


def map_limit() -> int | None:
    """The kernel's limit on a process's memory maps (`vm.max_map_count`), or None."""
    try:
        return int(_LIMIT.read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return None


def relieve(progress=None, fraction: float = 0.5) -> bool:
    """Clear JAX's caches (`jax.clear_caches()`, then a garbage collection) if this process
    holds more than `fraction` of the memory-map limit. **Returns** whether it did; `progress`
    (a callable taking a line) hears about it."""
    n, limit = map_count(), map_limit()
    if n is None or limit is None or n <= fraction * limit:
        return False
    import jax

    jax.clear_caches()
    gc.collect()
    if progress is not None:
        progress(f"cleared JAX's compiled-program caches: {n} memory maps of the kernel's "
                 f"{limit} (now {map_count()})")
    return True
