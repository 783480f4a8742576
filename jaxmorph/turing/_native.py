"""Explicit reaction–diffusion steps on a surface mesh by a compiled CPU kernel (XLA FFI).

`explicit_steps(op, kinetics, dt, x, steps)` takes `steps` forward-Euler steps of
`euler_step` in `_native_rd.cc`: the rows renumbered by the operator's bandwidth-reducing
`order` (`SurfaceOperator.order`, reverse Cuthill–McKee) and several steps per sweep over the
rows (a wavefront whose working set stays in the L2 cache), so the operator is streamed from
memory once per sweep rather than once per step (`benchmarks/README.md`, "A compiled
reaction–diffusion step"). Same values as the JAX steps to round-off (the sum over a row's
neighbour slots in the same order, the diffusion coefficients pre-scaled by −dt/m).

It is a custom call: it runs inside `jit` and `lax` loops (no derivative rule: the
differentiated reaction–diffusion steps of `jaxmorph.refine` stay in JAX). Built on first use
by `jaxmorph.native`; `native_status()` says whether it is available and why not.
"""

from __future__ import annotations

from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .. import native
from ._model import Kinetics

_SOURCE = Path(__file__).with_name("_native_rd.cc")
_TARGET = "jaxmorph_rd_explicit"
_SYMBOLS = {_TARGET: "JaxmorphRdExplicit"}
KERNELS = ("auto", "jax", "native")


def native_status() -> tuple[bool, str]:
    """`(available, reason)`: whether explicit mesh steps can use the compiled CPU kernel here
    (the library path, or why not)."""
    return native.load(_SOURCE, _SYMBOLS)


def use_kernel(kernel: str, who: str) -> bool:
    """Whether `kernel` (`"auto"`: the compiled kernel on the CPU backend where available,
    `"jax"`, `"native"`: the compiled kernel or an error) selects the compiled kernel."""
    if kernel not in KERNELS:
        raise ValueError(f"{who}: kernel must be one of {KERNELS}, got {kernel!r}")
    if kernel == "native":
        ok, reason = native_status()
        if not ok or jax.default_backend() != "cpu":
            raise ValueError(f"{who}: kernel='native' needs the compiled kernel on the CPU "
                             f"backend (backend {jax.default_backend()!r}; {reason})")
        return True
    return kernel == "auto" and native.use(
        _SOURCE, _SYMBOLS, "the compiled reaction–diffusion kernel (the JAX steps are used)")


# Steps per sweep: the most (≤ 8) whose wavefront — levels · bandwidth + chunk rows, with their
# operator data and one state row per level — fits this many bytes. Larger than the L2 (1 MiB
# per core on the measured AMD EPYC): the operator rows, which every level re-reads, are
# most of it and stay cached; measured best at 8 levels for bandwidths up to ~1 000
# (`benchmarks/README.md`, "A compiled reaction–diffusion step").
_L2_BUDGET = 4 * 1024 * 1024
_CHUNK = 256
MAX_LEVELS = 8


class BlockedSteps(eqx.Module):
    """An operator, kinetics and step prepared for the compiled kernel (`prepare`).

    **Fields** (N nodes, `Np` = N rounded up to even, J off-diagonal slots): `order` `(N,)`
    int32 blocked row → node; `col` `(Np/2, J, 2)` int32 neighbour rows of each row pair;
    `coef` `(Np/2, J, 4)` `−dt K_s[i, j]/m_i` (U, V of the pair's first row, then its second);
    `self_factor` `(Np, 2)` `1 − dt K_s[i, i]/m_i − dt d_s`; `kinetics` `(8,)`
    `(a_u, a_v, b_u, b_v, c_u, c_v, F_max, G_max)`; `dt` `()`; static `bandwidth` (largest
    |row − neighbour row|), `levels` (steps per sweep), `chunk`.
    """

    order: jax.Array
    col: jax.Array
    coef: jax.Array
    self_factor: jax.Array
    kinetics: jax.Array
    dt: jax.Array
    bandwidth: int = eqx.field(static=True)
    levels: int = eqx.field(static=True)
    chunk: int = eqx.field(static=True, default=_CHUNK)


def prepare(op, kinetics: Kinetics, dt: float, levels: int = 0) -> BlockedSteps:
    """`BlockedSteps` for `explicit_steps`, on the host (NumPy), once per operator and step.

    **Arguments:** `op` a concrete `SurfaceOperator` (its `order`, else the mesh's order);
    `kinetics` concrete `Kinetics`; `dt` the step (model time, > 0); `levels` steps per sweep
    (0: the largest ≤ 8 whose wavefront fits `_L2_BUDGET`; every choice gives the same bits).
    """
    if not float(dt) > 0:
        raise ValueError(f"prepare: dt must be > 0, got {dt!r}")
    if not 0 <= int(levels) <= MAX_LEVELS:
        raise ValueError(f"prepare: levels must be 0 (auto) … {MAX_LEVELS}, got {levels!r}")
    dt = float(dt)
    nbr = np.asarray(op.nbr, np.int64)
    stiff = np.asarray(op.stiff, np.float64)
    mass = np.asarray(op.mass, np.float64)
    K, N = nbr.shape
    order = np.arange(N) if op.order is None else np.asarray(op.order, np.int64)
    inv = np.empty(N, np.int64)
    inv[order] = np.arange(N)
    is_self = nbr == np.arange(N)[None, :]
    diag = np.where(is_self[None], stiff, 0.0).sum(1)  # (2, N)
    J = max(1, int((~is_self).sum(0).max()))
    first = np.argsort(is_self, axis=0, kind="stable")[:J]  # off-diagonal slots first
    take = lambda a: np.take_along_axis(a, first, axis=0)
    off = ~take(is_self)  # (J, N)
    cols = np.where(off, take(nbr), np.arange(N)[None, :])  # padding: the row itself
    vals = np.where(off[None], np.stack([take(stiff[0]), take(stiff[1])]), 0.0)  # (2, J, N)
    d = np.array([float(kinetics.d_u), float(kinetics.d_v)])
    Np = N + (N & 1)
    col_b = np.tile(np.arange(Np)[:, None], (1, J))  # blocked rows; padding row: itself
    coef_b = np.zeros((Np, J, 2))
    self_b = np.zeros((Np, 2))
    col_b[inv] = inv[cols].T
    coef_b[inv] = np.transpose(-dt * vals / mass, (2, 1, 0))
    self_b[inv] = (1.0 - dt * diag / mass - dt * d[:, None]).T
    bandwidth = int(np.abs(col_b - np.arange(Np)[:, None]).max())
    if levels == 0:
        levels = 1
        for t in range(MAX_LEVELS, 0, -1):
            rows = min(Np, t * bandwidth + _CHUNK)
            if rows * (J * 20 + 16 + 16 * (t + 1)) <= _L2_BUDGET or rows == Np and t == MAX_LEVELS:
                levels = t
                break
    k = kinetics
    kin = np.array([k.a_u, k.a_v, k.b_u, k.b_v, k.c_u, k.c_v, k.F_max, k.G_max], np.float64)
    pairs = lambda a: np.swapaxes(a.reshape((Np // 2, 2) + a.shape[1:]), 1, 2)
    return BlockedSteps(order=jnp.asarray(order, jnp.int32),
                        col=jnp.asarray(pairs(col_b), jnp.int32),
                        coef=jnp.asarray(pairs(coef_b).reshape(Np // 2, J, 4)),
                        self_factor=jnp.asarray(self_b), kinetics=jnp.asarray(kin),
                        dt=jnp.asarray(dt, jnp.float64), bandwidth=bandwidth, levels=int(levels))


def explicit_steps(blocked: BlockedSteps, x, steps: int):
    """`(x_new, x_prev)`, both `(2, N)`: the state after `steps` (static, ≥ 1) forward-Euler
    steps from `x` `(2, N)` (`_dynamics.euler_step` with the operator, kinetics and `dt` that
    `blocked` was prepared from), and after `steps − 1`."""
    steps = int(steps)
    if steps < 1:
        raise ValueError(f"explicit_steps: need steps ≥ 1, got {steps}")
    ok, reason = native_status()
    if not ok:
        raise RuntimeError(f"jaxmorph: the compiled reaction–diffusion kernel is unavailable: "
                           f"{reason}")
    N = blocked.order.shape[0]
    x = jnp.asarray(x, jnp.float64)
    if x.shape != (2, N):
        raise ValueError(f"explicit_steps: x must have shape (2, {N}), got {x.shape}")
    shape = jax.ShapeDtypeStruct((2, N), jnp.float64)
    call = jax.ffi.ffi_call(_TARGET, (shape, shape), vmap_method="sequential")
    return call(x, blocked.order, blocked.col, blocked.coef, blocked.self_factor,
                blocked.kinetics, blocked.dt, steps=np.int64(steps),
                levels=np.int64(blocked.levels), bandwidth=np.int64(blocked.bandwidth),
                chunk=np.int64(blocked.chunk))


def bandwidth_order(nbr) -> np.ndarray:
    """Reverse Cuthill–McKee order `(N,)` int32 of the padded-row graph `nbr` `(K, N)` (host
    arrays): the permutation that the kernel's wavefront needs to keep its rows in cache."""
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import reverse_cuthill_mckee

    nbr = np.asarray(nbr)
    K, N = nbr.shape
    rows = np.repeat(np.arange(N), K)
    g = csr_matrix((np.ones(K * N, np.int8), (rows, nbr.T.ravel())), shape=(N, N))
    return np.asarray(reverse_cuthill_mckee(g + g.T, symmetric_mode=True), np.int32)
