"""Explicit reaction–diffusion steps on a surface mesh by a compiled CPU kernel (XLA FFI).

`explicit_steps(blocked, x, steps)` takes `steps` forward-Euler steps of `euler_step` in
`_native_rd.cc`, on an operator laid out once by `prepare`: rows in blocks of four (one 8-lane
vector of (U, V)), in the row order `surface_operator` stored (`choose_order` among
`candidate_orders`: reverse Cuthill–McKee, the mesh's own, breadth-first levels, (u, v)) that
lets most blocks read each neighbour slot with one vector load at a narrow bandwidth, and
several steps per sweep over the rows (a wavefront whose working set stays in cache), so the
operator is streamed from memory once per sweep rather than once per step
(`benchmarks/README.md`, "A compiled reaction–diffusion step", "Contiguous blocks"). Same
values as the JAX steps to round-off (the same products, summed in another order).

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


# Steps per sweep: the most (≤ 16) whose working set — the operator rows of the wavefront
# (levels · bandwidth + chunk rows, which every level re-reads) and one state window per
# intermediate level (`_window`) — fits this many bytes. Larger than the L2 (1 MiB per core
# on the measured AMD EPYC): measured on 1e5-node tubes, 12–16 levels beat 8 even where the
# wavefront spills the L2 (`benchmarks/README.md`, "Contiguous blocks").
_L2_BUDGET = 4 * 1024 * 1024
_CHUNK = 256
MAX_LEVELS = 16
BLOCK = 4  # rows per block of the kernel (`kW` in `_native_rd.cc`)


class BlockedSteps(eqx.Module):
    """An operator, kinetics and step prepared for the compiled kernel (`prepare`).

    **Fields** (N nodes, `Np` = N rounded up to a multiple of 4, `Nb = Np/4` blocks of four
    consecutive rows, J neighbour slots, `Ng` blocks that gather): `order` `(N,)` int32
    blocked row → node; `base` `(Nb, J)` int32 the first row a contiguous block reads in each
    slot (its lane l reads `base + l`: one vector load per slot); `gather_col` `(Ng, J, 4)`
    int32 the row each lane reads, for the blocks whose rows do not share offsets;
    `gather_index` `(Nb,)` int32 −1 for a contiguous block, else its row in `gather_col`;
    `coef` `(Nb, J, 8)` `−dt K_s[i, j]/m_i` (U, V of the block's first row, second, …);
    `self_factor` `(Np, 2)` `1 − dt K_s[i, i]/m_i − dt d_s`; `kinetics` `(8,)`
    `(a_u, a_v, b_u, b_v, c_u, c_v, F_max, G_max)`; `dt` `()`; static `bandwidth` (largest
    |row − row read|), `levels` (steps per sweep), `chunk`.
    """

    order: jax.Array
    base: jax.Array
    gather_col: jax.Array
    gather_index: jax.Array
    coef: jax.Array
    self_factor: jax.Array
    kinetics: jax.Array
    dt: jax.Array
    bandwidth: int = eqx.field(static=True)
    levels: int = eqx.field(static=True)
    chunk: int = eqx.field(static=True, default=_CHUNK)

    @property
    def contiguous_fraction(self) -> float:
        """The fraction of blocks read without gathers (host value)."""
        return float(np.mean(np.asarray(self.gather_index) < 0))


def _blocks(nbr, vals, order):
    """The kernel's block layout of the padded rows `nbr` `(K, N)` / `vals` `(2, K, N)` (the
    off-diagonal coefficients, 0 on the diagonal slot) renumbered by `order` `(N,)`:
    `(col (Nb, J, 4), coef (Nb, J, 4, 2), contiguous (Nb,) bool, inv (N,))`.

    A block's four rows share slots where they can: the union of their neighbour offsets
    (row read − row) is taken, and if it has at most J members (J = the largest neighbour
    count) and every lane's read stays inside the rows, slot s reads rows `p0 + off_s + l`
    for lanes l = 0 … 3 (coefficient 0 where that row is not lane l's neighbour, offset 0 with
    coefficient 0 for unused slots). Otherwise each row keeps its own neighbours (padding: the
    row itself, coefficient 0).
    """
    K, N = nbr.shape
    Np = -(-N // BLOCK) * BLOCK
    Nb = Np // BLOCK
    inv = np.empty(N, np.int64)
    inv[order] = np.arange(N)
    is_self = nbr == np.arange(N)[None, :]
    J = max(1, int((~is_self).sum(0).max()))
    # Per-row neighbours, off-diagonal slots first (the row's own order), in blocked rows.
    first = np.argsort(is_self, axis=0, kind="stable")[:J]
    take = lambda a: np.take_along_axis(a, first, axis=0)
    off = ~take(is_self)  # (J, N)
    cols = np.where(off, take(nbr), np.arange(N)[None, :])
    v = np.where(off[None], np.stack([take(vals[0]), take(vals[1])]), 0.0)  # (2, J, N)
    rows = np.arange(Np)
    col_r = np.tile(rows[:, None], (1, J))  # (Np, J); padding rows: themselves
    coef_r = np.zeros((Np, J, 2))
    col_r[inv] = inv[cols].T
    coef_r[inv] = np.transpose(v, (2, 1, 0))
    # Offsets of each block's 4J reads; the union of the nonzero ones, sorted.
    offs = (col_r - rows[:, None]).reshape(Nb, BLOCK * J)
    srt = np.sort(offs, axis=1)
    new = (srt != 0) & np.concatenate([np.ones((Nb, 1), bool), srt[:, 1:] != srt[:, :-1]], 1)
    count = new.sum(1)
    p0 = BLOCK * np.arange(Nb)
    lo = np.where(count > 0, srt[:, 0], 0)
    hi = np.where(count > 0, srt[:, -1], 0)
    contiguous = (count <= J) & (p0 + lo >= 0) & (p0 + hi + BLOCK - 1 < Np)
    # Slot of each read in the union: rank of its value among the block's distinct offsets.
    rank_sorted = np.cumsum(new, axis=1) - 1  # (Nb, 4J) slot of each sorted entry
    pos = np.argsort(offs, axis=1, kind="stable")
    slot = np.empty_like(rank_sorted)
    np.put_along_axis(slot, pos, rank_sorted, axis=1)
    slot = slot.reshape(Nb, BLOCK, J)
    col = np.transpose(col_r.reshape(Nb, BLOCK, J), (0, 2, 1)).copy()  # (Nb, J, 4)
    coef = np.transpose(coef_r.reshape(Nb, BLOCK, J, 2), (0, 2, 1, 3)).copy()  # (Nb, J, 4, 2)
    c = np.flatnonzero(contiguous)
    if c.size:
        union = np.zeros((c.size, J), np.int64)  # unused slots: offset 0
        o = offs[c].reshape(c.size, BLOCK, J)
        nz = o != 0
        b_i, l_i, j_i = np.nonzero(nz)
        s_i = slot[c][nz]
        union[b_i, s_i] = o[nz]
        cc = np.zeros((c.size, J, BLOCK, 2))
        cc[b_i, s_i, l_i] = coef_r.reshape(Nb, BLOCK, J, 2)[c][b_i, l_i, j_i]
        col[c] = (p0[c, None, None] + union[:, :, None] + np.arange(BLOCK)[None, None, :])
        coef[c] = cc
    return col, coef, contiguous, inv


# The row order's cost in the model that picks it: the fraction of blocks that gather plus the
# bandwidth over this many rows. Measured at 1e5 nodes (a tube of 200 around, 8 levels): a
# gathering block costs ≈ 3.5 ns per row and step more, each row of bandwidth ≈ 0.005 ns.
_BAND_PER_GATHER = 700.0


def _bfs_levels(nbr, start):
    """Breadth-first level of every node from `start` (further components from their lowest
    unvisited node, deeper levels)."""
    K, N = nbr.shape
    level = np.full(N, -1, np.int64)
    depth = 0
    while (level < 0).any():
        s = start if level[start] < 0 else int(np.flatnonzero(level < 0)[0])
        front = np.array([s])
        level[s] = depth
        while front.size:
            depth += 1
            nxt = np.unique(nbr[:, front])
            nxt = nxt[level[nxt] < 0]
            level[nxt] = depth
            front = nxt
    return level


def level_orders(nbr) -> tuple[np.ndarray, np.ndarray]:
    """Two orders `(N,)` of the padded-row graph `nbr` `(K, N)` by breadth-first level from a
    pseudo-peripheral node (George–Liu: restart from the last level's least-connected node
    while the depth grows), each level's nodes in increasing, then in decreasing mesh index:
    a Cuthill–McKee band that keeps a structured mesh's own order inside its level sets (a
    capped tube's rings, from a pole, either way round)."""
    nbr = np.asarray(nbr, np.int64)
    K, N = nbr.shape
    degree = (nbr != np.arange(N)[None, :]).sum(0)
    start = int(np.argmin(degree))
    level = _bfs_levels(nbr, start)
    for _ in range(8):
        last = np.flatnonzero(level == level.max())
        cand = int(last[np.argmin(degree[last])])
        new = _bfs_levels(nbr, cand)
        if new.max() <= level.max():
            break
        start, level = cand, new
    idx = np.arange(N)
    return np.lexsort((idx, level)), np.lexsort((-idx, level))


def _window(bandwidth):
    """Rows of an intermediate level's state window in the kernel (`W` in `_native_rd.cc`)."""
    W = 4
    while W < 2 * bandwidth + _CHUNK + 8:
        W *= 2
    return W


def _band(col):
    """Largest |row read − row| of a block layout `col` `(Nb, J, 4)`."""
    rows = BLOCK * np.arange(col.shape[0])[:, None, None] + np.arange(BLOCK)[None, None, :]
    return int(np.abs(col - rows).max())


def candidate_orders(nbr, uv=None) -> list[np.ndarray]:
    """Row orders worth trying for the kernel on the padded-row graph `nbr` `(K, N)`: reverse
    Cuthill–McKee, the mesh's own, the two breadth-first level orders (`level_orders`) and,
    given surface coordinates `uv` `(N, 2)`, lexicographic in (u, v) — a tube's rings in
    order even after midpoint subdivision has appended its new nodes."""
    nbr = np.asarray(nbr)
    out = [bandwidth_order(nbr).astype(np.int64), np.arange(nbr.shape[1]), *level_orders(nbr)]
    if uv is not None:
        uv = np.asarray(uv, np.float64)
        scale = max(float(np.ptp(uv[:, 0])), 1.0)
        out.append(np.lexsort((uv[:, 1], np.round(uv[:, 0] / scale, 9))))
    return out


def choose_order(nbr, candidates) -> np.ndarray:
    """The order of `candidates` (permutations `(N,)`) of least modelled cost for the kernel —
    the fraction of four-row blocks that gather plus the bandwidth over `_BAND_PER_GATHER` — on
    the padded-row graph `nbr` `(K, N)` (host arrays)."""
    nbr = np.asarray(nbr, np.int64)
    zero = np.zeros((2,) + nbr.shape)
    best = None
    for order in candidates:
        col, _, contiguous, _ = _blocks(nbr, zero, np.asarray(order, np.int64))
        cost = (1.0 - contiguous.mean()) + _band(col) / _BAND_PER_GATHER
        if best is None or cost < best[0]:
            best = cost, np.asarray(order, np.int64)
    return best[1]


def _levels_for(bandwidth, J, Np):
    W = min(_window(bandwidth), Np)
    for t in range(MAX_LEVELS, 0, -1):
        rows = min(Np, t * bandwidth + _CHUNK)
        # bytes per row: J slot bases (4 B per block each), 16 B of coefficients per slot, the
        # self factor; one state window per intermediate level
        if rows * (J * 17 + 16) + (t - 1) * W * 16 <= _L2_BUDGET or rows == Np and t == MAX_LEVELS:
            return t
    return 1


def prepare(op, kinetics: Kinetics, dt: float, levels: int = 0, order=None) -> BlockedSteps:
    """`BlockedSteps` for `explicit_steps`, on the host (NumPy), once per operator and step.

    The row order is the operator's `order` (`surface_operator` chose it by `choose_order`:
    the candidate whose blocks of four rows most often read their neighbours without gathers,
    at a narrow band — a tube's rings in order; reverse Cuthill–McKee scrambles them; on a
    periodic grid the mesh's order has a band as wide as the grid), else chosen here the same
    way.

    **Arguments:** `op` a concrete `SurfaceOperator`; `kinetics` concrete `Kinetics`; `dt` the
    step (model time, > 0); `levels` steps per sweep (0: the largest ≤ 16 whose wavefront fits
    `_L2_BUDGET`; every choice gives the same bits); `order` `(N,)` a row order to use instead
    (a permutation of the nodes; None: chosen as above).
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
    is_self = nbr == np.arange(N)[None, :]
    diag = np.where(is_self[None], stiff, 0.0).sum(1)  # (2, N)
    vals = np.where(is_self[None], 0.0, -dt * stiff / mass)
    if order is not None:
        order = np.asarray(order, np.int64)
        if order.shape != (N,) or not np.array_equal(np.sort(order), np.arange(N)):
            raise ValueError(f"prepare: order must be a permutation of the {N} nodes")
    elif op.order is not None:
        order = np.asarray(op.order, np.int64)
    else:
        order = choose_order(nbr, candidate_orders(nbr))
    col, coef, contiguous, inv = _blocks(nbr, vals, order)
    bandwidth = _band(col)
    Nb, J = col.shape[:2]
    Np = Nb * BLOCK
    gather = np.flatnonzero(~contiguous)
    gather_index = np.full(Nb, -1, np.int64)
    gather_index[gather] = np.arange(gather.size)
    d = np.array([float(kinetics.d_u), float(kinetics.d_v)])
    self_b = np.zeros((Np, 2))
    self_b[inv] = (1.0 - dt * diag / mass - dt * d[:, None]).T
    if levels == 0:
        levels = _levels_for(bandwidth, J, Np)
    k = kinetics
    kin = np.array([k.a_u, k.a_v, k.b_u, k.b_v, k.c_u, k.c_v, k.F_max, k.G_max], np.float64)
    return BlockedSteps(order=jnp.asarray(order, jnp.int32),
                        base=jnp.asarray(col[:, :, 0], jnp.int32),
                        gather_col=jnp.asarray(col[gather], jnp.int32),
                        gather_index=jnp.asarray(gather_index, jnp.int32),
                        coef=jnp.asarray(coef.reshape(Nb, J, 2 * BLOCK)),
                        self_factor=jnp.asarray(self_b),
                        kinetics=jnp.asarray(kin), dt=jnp.asarray(dt, jnp.float64),
                        bandwidth=bandwidth, levels=int(levels))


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
    return call(x, blocked.order, blocked.base, blocked.gather_col, blocked.gather_index,
                blocked.coef, blocked.self_factor, blocked.kinetics, blocked.dt,
                steps=np.int64(steps),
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
