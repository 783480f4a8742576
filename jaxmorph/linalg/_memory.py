"""Memory estimates of a shell solve, checked before anything is allocated (issue 16).

A stage that is asked for a mesh too large for the machine (a `refine` level, a sweep's
`n_circ`) refuses with the estimate instead of swapping or dying in an allocation: the estimate
is a lower bound of what the solve needs — the sparse tangent (5 × 5 blocks, 7 per node row on a
triangle mesh, 12 bytes per entry with its index) with a factorisation of 10× fill, and the
15 × 15 float64 element matrices.
"""

from __future__ import annotations

import os


def machine_memory() -> int | None:
    """Physical memory of this machine in bytes (None where the OS does not say)."""
    try:
        return int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return None


def format_gib(b) -> str:
    return f"{b / 2**30:.3g} GiB"


def shell_memory(nodes: float, elements: float) -> dict:
    """Lower-bound memory of one shell solve on `nodes` nodes and `elements` triangles (floats:
    they may be astronomically large): `nodes`, `elements`, `dofs` (5 per node), `nnz` (tangent
    non-zeros), `bytes`."""
    nnz = 25.0 * 7.0 * float(nodes)
    total = nnz * 12.0 * 11.0 + float(elements) * 15 * 15 * 8.0
    return {"nodes": float(nodes), "elements": float(elements), "dofs": 5.0 * float(nodes),
            "nnz": nnz, "bytes": total}


def check_memory(need_bytes: float, what: str, advice: str, memory: int | None = None) -> None:
    """Refuse `need_bytes` beyond `memory` (default: the machine's physical memory) with one
    `ValueError`: `"{what}, an estimated … GiB (at least), but this machine has … GiB; {advice}"`."""
    mem = machine_memory() if memory is None else memory
    if mem is not None and need_bytes > mem:
        raise ValueError(f"{what}, an estimated {format_gib(need_bytes)} (at least), but this "
                         f"machine has {format_gib(mem)}; {advice}")
