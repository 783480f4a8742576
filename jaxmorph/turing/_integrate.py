"""Time integration of the semi-discrete reaction–diffusion system `M ẋ = −K x + M R(x)`.

Two fixed-step schemes, each run as `lax.scan` chunks with host-side progress reports and
steady-state detection between chunks:

- `"explicit"` (forward Euler): `x⁺ = x + dt (−M⁻¹K x + R(x))`. Stable for
  `dt < dt_crit = 2 / max_s(λ_max(M⁻¹K_s) + d_s)` (the highest diffusion mode of each species,
  shifted by its linear decay); `stable_time_step` computes it. Cheapest per step; the step
  shrinks with h² and with the largest diffusivity. On a `GridOperator` (periodic grid) the
  steps run as ghost-zone blocks of fused stencil passes (`_grid_explicit_chunk`).
- `"imex"` (implicit diffusion, explicit kinetics): `(M + dt K_s) x_s⁺ = M (x_s + dt R_s(x))`,
  one factorisation of the two constant matrices for the whole run. Unconditionally stable for the
  diffusion; the kinetics limit dt to O(1). Its fixed points satisfy `K x = M R(x)` exactly, so
  the steady pattern does not depend on dt. This is the default for the lateral reading of Eq. 12,
  whose longitudinal diffusivity (l² = 1) is 800–20000× the lateral one.

IMEX linear solvers: `"klu"` (klujax sparse LU, factorised once, CPU; the `"auto"` choice on CPU
when klujax is installed), `"dense"` (Cholesky; small meshes), `"cg"` (matrix-free
Jacobi-preconditioned conjugate gradients, any backend; `"auto"` elsewhere above 3000 nodes).
"""

import functools
import time
from dataclasses import dataclass, field

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import _native
from ._dynamics import euler_step, imex_step
from ._model import Kinetics, homogeneous_state, reaction
from ._operator import GridOperator, SurfaceOperator, max_eigenvalue, to_dense_stiffness

SCHEMES = ("explicit", "imex")
INTEGRATORS = ("hand", "diffrax")
SOLVERS = ("auto", "dense", "klu", "cg")
DENSE_MAX_NODES = 3000


def initial_state(n_nodes, kinetics: Kinetics = Kinetics(), seed=0, amplitude=0.01):
    """`(2, N)` homogeneous state times `1 + amplitude · ξ`, ξ uniform in [−1, 1] from `seed`
    (reproducible: `jax.random.PRNGKey(seed)`)."""
    if not amplitude >= 0:
        raise ValueError(f"amplitude must be ≥ 0, got {amplitude!r}")
    xs = jnp.asarray(homogeneous_state(kinetics))[:, None]
    xi = jax.random.uniform(jax.random.PRNGKey(int(seed)), (2, int(n_nodes)), minval=-1.0,
                            maxval=1.0)
    return xs * (1.0 + amplitude * xi)


def critical_time_step(op: SurfaceOperator, kinetics: Kinetics = Kinetics(), iters=500):
    """Explicit-Euler stability limit `2 / max_s(λ_max(M⁻¹K_s) + d_s)` (model time units);
    λ_max by power iteration (`max_eigenvalue`)."""
    lam = max_eigenvalue(op, iters)
    return float(2.0 / max(lam[0] + kinetics.d_u, lam[1] + kinetics.d_v))


def stable_time_step(op: SurfaceOperator, kinetics: Kinetics = Kinetics(), safety=0.9):
    """`safety × critical_time_step` (default 0.9: the power-iteration λ_max is a lower bound
    that is within a fraction of a percent on the meshes tested)."""
    if not 0 < safety < 1:
        raise ValueError(f"safety must lie in (0, 1), got {safety!r}")
    return safety * critical_time_step(op, kinetics)


# ---------------------------------------------------------------------------------------------
# IMEX linear solvers for (M + dt K_s) y = b, both species at once ((2, N) arrays)


class _DenseSolve(eqx.Module):
    chol: jax.Array

    def __call__(self, op, b, x0):
        return jax.vmap(lambda c, r: jax.scipy.linalg.cho_solve((c, True), r))(self.chol, b)


class _CGSolve(eqx.Module):
    dt: jax.Array
    rtol: float = eqx.field(static=True, default=1e-10)
    max_iter: int = eqx.field(static=True, default=2000)

    def __call__(self, op, b, x0):
        A = lambda y: op.mass * y + self.dt * op.apply(y)
        diag = op.mass + self.dt * op.diagonal()
        bnorm = jnp.linalg.norm(b, axis=-1)

        def cond(s):
            _, r, _, _, k = s
            return (k < self.max_iter) & jnp.any(jnp.linalg.norm(r, axis=-1) > self.rtol * bnorm)

        def body(s):
            y, r, p, rz, k = s
            Ap = A(p)
            alpha = rz / jnp.sum(p * Ap, axis=-1)
            y = y + alpha[:, None] * p
            r = r - alpha[:, None] * Ap
            z = r / diag
            rz_new = jnp.sum(r * z, axis=-1)
            p = z + (rz_new / rz)[:, None] * p
            return y, r, p, rz_new, k + 1

        r0 = b - A(x0)
        z0 = r0 / diag
        y, *_ = jax.lax.while_loop(cond, body, (x0, r0, z0, jnp.sum(r0 * z0, axis=-1), 0))
        return y


class _KLUSolve(eqx.Module):
    numeric: object
    symbolic: object

    def __call__(self, op, b, x0):
        import klujax

        return klujax.solve_with_numeric(self.numeric, b, self.symbolic)


class _KLUPattern(eqx.Module):
    """The sparsity of `M + dt K_s` (both species) in klujax's row-sorted COO, analysed once;
    `factor(dt)` (jittable) gives the `_KLUSolve` for any `dt`."""

    rows: jax.Array
    cols: jax.Array
    stiff: jax.Array  # (2, nnz) K_s entries
    mass: jax.Array  # (nnz,) M entries (0 off the diagonal)
    symbolic: object

    @classmethod
    def of(cls, op: SurfaceOperator):
        import klujax  # lazy: importing it pins JAX to the CPU (engineering notes)

        n = op.n_nodes
        nbr = np.asarray(op.nbr)  # (K, N)
        width = nbr.shape[0]
        # Padding slots repeat the row's own node with coefficient 0: keep the first self entry.
        is_self = nbr == np.arange(n)[None, :]
        keep = ~is_self | (np.arange(width)[:, None] == np.argmax(is_self, axis=0)[None, :])
        keep = keep.reshape(-1)
        r = np.tile(np.arange(n), width)[keep]
        c = nbr.reshape(-1)[keep]
        stiff = np.asarray(op.stiff).reshape(2, -1)[:, keep]
        mass = np.where(r == c, np.asarray(op.mass)[r], 0.0)
        order = np.lexsort((c, r))  # row-major order (klujax's conversion expects sorted COO)
        r_j = jnp.asarray(r[order], dtype=jnp.int32)
        c_j = jnp.asarray(c[order], dtype=jnp.int32)
        return cls(r_j, c_j, jnp.asarray(stiff[:, order]), jnp.asarray(mass[order]),
                   klujax.analyze(r_j, c_j, n))

    def factor(self, dt) -> _KLUSolve:
        import klujax

        values = self.mass[None, :] + dt * self.stiff
        return _KLUSolve(klujax.factor(self.rows, self.cols, values, self.symbolic),
                         self.symbolic)


class _DenseFactory(eqx.Module):
    mass: jax.Array
    stiff: jax.Array  # (2, N, N)

    def factor(self, dt) -> _DenseSolve:
        n = self.mass.shape[0]
        A = jnp.eye(n)[None] * self.mass[None, :, None] + dt * self.stiff
        return _DenseSolve(jnp.linalg.cholesky(A))


class _CGFactory(eqx.Module):
    def factor(self, dt) -> _CGSolve:
        return _CGSolve(jnp.asarray(dt, dtype=jnp.float64))


def imex_factory(op: SurfaceOperator, kind="auto"):
    """`(factory, kind)`: `factory.factor(dt)` (jittable) returns the solver of
    `(M + dt K_s) y = b` for both species, called as `solve(op, b, guess)`.

    `kind`: `"klu"` (klujax sparse LU, pattern analysed here once, numeric factorisation per
    `dt`), `"dense"` (Cholesky), `"cg"` (Jacobi-preconditioned conjugate gradients,
    matrix-free) or `"auto"` (klu on CPU when klujax is installed, else dense up to
    `DENSE_MAX_NODES` nodes, else cg). A `GridOperator` has no assembled matrix: always cg."""
    n = op.n_nodes
    if kind not in SOLVERS:
        raise ValueError(f"solver must be one of {SOLVERS}, got {kind!r}")
    if not isinstance(op, SurfaceOperator) and kind != "cg":
        kind = "cg"  # a GridOperator has no assembled matrix to factorise
    if kind == "auto":
        if jax.default_backend() == "cpu" and _have_klujax():
            kind = "klu"
        else:
            kind = "dense" if n <= DENSE_MAX_NODES else "cg"
    if kind == "dense":
        return _DenseFactory(op.mass, to_dense_stiffness(op)), kind
    if kind == "cg":
        return _CGFactory(), kind
    if not _have_klujax():
        raise ValueError("solver 'klu' needs klujax (pip install jaxmorph[sparse])")
    return _KLUPattern.of(op), kind


def _imex_solver(op: SurfaceOperator, dt, kind):
    factory, kind = imex_factory(op, kind)
    return factory.factor(dt), kind


def _have_klujax():
    try:
        import importlib.util

        return importlib.util.find_spec("klujax") is not None
    except ValueError:
        return False


# ---------------------------------------------------------------------------------------------


# Explicit stepping. Measured at 316² (1e5 nodes) on one core (benchmarks/README.md, Turing):
# the grid path went from ~1000 to ~5500 steps/s and the mesh path from ~430 to ~1090.

# Steps per ghost-zone block of the grid path: one periodic halo exchange (XLA's concatenate,
# ~0.5 ms for both species at 1e5 nodes) per block instead of per step. Steps per second at
# 316² on one core: 1500 (1), 2500 (2), 4900 (4), 5300 (8), 5150 (16); 64²: 8 as good as 4.
GRID_BLOCK = 8


def _grid_block(op: GridOperator, kin, dt, U, V, h, fields):
    """`h` explicit steps of both species on the grid from `(nx, ny)` fields `U`, `V`.

    Ghost-zone blocking: pad once with an `h`-wide periodic halo, then each step updates the
    nodes whose stencil lies inside the valid region, which shrinks by one node per side per
    step; after `h` steps exactly the `(nx, ny)` grid is left. Ghost nodes repeat the arithmetic
    of the nodes they copy, so the result is that of the per-step stencil. Every step is one
    fused pass per species (shifted slices only, no copies). `fields = op.padded_fields(h)`.
    Returns the final `(U, V)` and the pair before the last step.
    """
    coef, mass = fields
    PU, PV = op.halo(U, h), op.halo(V, h)
    prev = None
    for s in range(h):
        a, b = PU.shape[0] - 2, PU.shape[1] - 2
        u, v = PU[1:1 + a, 1:1 + b], PV[1:1 + a, 1:1 + b]
        win = (Ellipsis, slice(s + 1, s + 1 + a), slice(s + 1, s + 1 + b))
        c = coef if coef.shape[-1] == 1 else coef[win]
        m = mass if mass.shape[-1] == 1 else mass[win]
        ru, rv = reaction(kin, u, v)
        prev = (u, v)
        # the step of `_explicit_chunk`: x + dt (−K x / m + R(x))
        PU = u + dt * (-op.stencil(PU, c[0]) / m + ru)
        PV = v + dt * (-op.stencil(PV, c[1]) / m + rv)
        if s < h - 1:  # one fused pass per step: keep XLA from fusing (and recomputing) steps
            PU, PV = jax.lax.optimization_barrier((PU, PV))
    return (PU, PV), prev


@jax.jit
def _grid_explicit_chunk(x, op: GridOperator, kin, dt, length_marker):
    """`_explicit_chunk` for a `GridOperator`: the state stays two `(nx, ny)` fields through the
    chunk (no `(2, N)` reshapes or stacking per step) and advances in blocks of `GRID_BLOCK`
    steps (`_grid_block`); the last block also returns the state before the last step."""
    nx, ny = op.shape
    k = min(GRID_BLOCK, nx, ny)
    q, r = divmod(length_marker.shape[0] - 1, k)  # q full blocks, then one of r + 1 steps
    fields = op.padded_fields(k)
    X = x.reshape(2, nx, ny)

    def body(c, _):
        out, _ = _grid_block(op, kin, dt, c[0], c[1], k, fields)
        return out, None

    UV, _ = jax.lax.scan(body, (X[0], X[1]), None, length=q)
    (U, V), (Up, Vp) = _grid_block(op, kin, dt, UV[0], UV[1], r + 1, op.padded_fields(r + 1))
    x_new, x_prev = jnp.stack([U, V]), jnp.stack([Up, Vp])
    return x_new.reshape(2, -1), jnp.max(jnp.abs(x_new - x_prev)) / dt


@jax.jit
def _explicit_chunk(x, op, kin, dt, length_marker):
    def step(x, _):
        return euler_step(x, op, kin, dt), None

    x_prev, _ = jax.lax.scan(step, x, None, length=length_marker.shape[0] - 1)
    x_new, _ = step(x_prev, None)
    return x_new, jnp.max(jnp.abs(x_new - x_prev)) / dt


@functools.partial(jax.jit, static_argnums=2)
def _native_explicit_chunk(x, blocked, steps):
    """`_explicit_chunk` by the compiled kernel (`_native.explicit_steps`)."""
    x_new, x_prev = _native.explicit_steps(blocked, x, steps)
    return x_new, jnp.max(jnp.abs(x_new - x_prev)) / blocked.dt


@jax.jit
def _imex_chunk(x, op, kin, dt, solve, length_marker):
    def step(x, _):
        return imex_step(x, op, kin, dt, solve), None

    x_prev, _ = jax.lax.scan(step, x, None, length=length_marker.shape[0] - 1)
    x_new, _ = step(x_prev, None)
    return x_new, jnp.max(jnp.abs(x_new - x_prev)) / dt


@dataclass
class RDResult:
    """Result of `simulate`: final `U`, `V` `(N,)`, time `t`, `steps`, step `dt`, `scheme`,
    `solver`, last `residual` (max |dx/dt| over nodes and species), `converged` (residual below
    `tol`), `diverged` (non-finite or exploding state), `history` [(t, residual, wall s)],
    `seconds` (wall time), `integrator` (`"hand"` or `"diffrax"`), `rejected` (diffrax's
    rejected adaptive steps; 0 otherwise)."""

    U: np.ndarray
    V: np.ndarray
    t: float
    steps: int
    dt: float
    scheme: str
    solver: str | None
    residual: float
    converged: bool
    diverged: bool
    history: list = field(default_factory=list)
    seconds: float = 0.0
    integrator: str = "hand"
    rejected: int = 0

    def summary(self):
        return {"t": self.t, "steps": self.steps, "dt": self.dt, "scheme": self.scheme,
                "integrator": self.integrator, "rejected": self.rejected,
                "solver": self.solver, "residual": self.residual, "converged": self.converged,
                "diverged": self.diverged, "seconds": round(self.seconds, 3)}


def simulate(op: SurfaceOperator, kinetics: Kinetics = Kinetics(), x0=None, *, scheme="imex",
             dt=None, t_max=5000.0, chunk=200, tol=1e-5, t_min=0.0, solver="auto", seed=0,
             amplitude=0.01, progress=None, blowup=1e6, integrator="hand",
             kernel="auto") -> RDResult:
    """Integrate from `x0` `(2, N)` (default: `initial_state(seed, amplitude)`) to a steady state.

    **Arguments:**
    - `scheme`: `"imex"` (default) or `"explicit"`.
    - `dt`: step (model time). Default: `stable_time_step(op)` for explicit, 1.0 for IMEX.
    - `t_max`: stop time; `t_min`: no steady-state stop before it; `chunk`: steps per `lax.scan`
      chunk (the unit of progress reports and steady-state checks).
    - `tol`: steady when `max |dx/dt| < tol` (per model time) at the end of a chunk and not
      larger than at the end of the previous chunk.
    - `solver`: IMEX linear solver (`"auto"`, `"dense"`, `"klu"`, `"cg"`).
    - `progress`: `None`, `True` (print a line per ~5 s) or a callable `f(t, residual, wall_s)`.
    - `blowup`: |x| beyond this (or a non-finite value) marks the run as diverged and stops it.
    - `integrator`: `"hand"` (default: the fixed-step `lax.scan` steppers of this module) or
      `"diffrax"` (`diffrax.diffeqsolve`, `_diffrax`): `"explicit"` runs `diffrax.Euler` at the
      same fixed `dt`; `"imex"` runs `diffrax.KenCarp4` with adaptive steps from `dt` and a
      steady-state event (`tol`, `t_min` as here; `chunk × dt` model time per compiled call).
      The hand-written IMEX stepper is the faster to a steady state on CPU (measured:
      `benchmarks/README.md`, "diffrax"), hence the default.
    - `kernel`: explicit hand-written steps on a `SurfaceOperator`: `"auto"` (default) the
      compiled CPU kernel (`turing.native_status()`; temporal blocking, 1.1–2.1× the JAX steps,
      `benchmarks/README.md`, "A compiled reaction–diffusion step") where available, else
      JAX; `"jax"` always JAX; `"native"` the kernel or an error saying why not. The same
      states to round-off.
    """
    if scheme not in SCHEMES:
        raise ValueError(f"scheme must be one of {SCHEMES}, got {scheme!r}")
    if integrator not in INTEGRATORS:
        raise ValueError(f"integrator must be one of {INTEGRATORS}, got {integrator!r}")
    if int(chunk) != chunk or chunk < 1:
        raise ValueError(f"chunk must be an integer ≥ 1, got {chunk!r}")
    if not t_max > 0:
        raise ValueError(f"t_max must be > 0, got {t_max!r}")
    n = op.n_nodes
    x = initial_state(n, kinetics, seed, amplitude) if x0 is None else jnp.asarray(x0, jnp.float64)
    if x.shape != (2, n):
        raise ValueError(f"x0 must have shape (2, {n}), got {x.shape}")
    if dt is None:
        dt = stable_time_step(op, kinetics) if scheme == "explicit" else 1.0
    if not dt > 0:
        raise ValueError(f"dt must be > 0, got {dt!r}")
    dt = float(dt)
    if progress is True:
        last = [0.0]

        def progress(t, res, wall):  # noqa: F811
            if wall - last[0] >= 5.0:
                last[0] = wall
                print(f"  RD t = {t:9.1f}  max|dx/dt| = {res:9.3e}  ({wall:6.1f} s)", flush=True)

    if integrator == "diffrax":
        if isinstance(op, GridOperator):
            raise ValueError("integrator 'diffrax' runs on a SurfaceOperator; a GridOperator "
                             "uses the hand-written stepper (integrator='hand')")
        from ._diffrax import advancer

        advance, used_solver = advancer(op, kinetics, scheme=scheme, dt=dt, chunk=int(chunk),
                                        t_max=float(t_max), tol=float(tol),
                                        t_min=float(t_min), solver=solver)
    else:
        advance, used_solver = _hand_advancer(op, kinetics, scheme, dt, int(chunk),
                                              float(t_max), solver, kernel)
    # One host loop for both integrators: `advance(x, t)` runs one compiled chunk and returns
    # `(x, t, accepted steps, rejected steps, max|dx/dt|, ok, steady event)`.
    t0 = time.perf_counter()
    t, steps, rejected, history, res, converged, diverged = 0.0, 0, 0, [], np.inf, False, False
    prev = np.inf
    while t < t_max * (1 - 1e-12):
        x_new, t, k, rej, res, ok, event = advance(x, t)
        steps, rejected = steps + k, rejected + rej
        big = float(jnp.max(jnp.abs(x_new)))
        wall = time.perf_counter() - t0
        history.append((t, res, wall))
        x = x_new
        if not (ok and np.isfinite(big) and big < blowup and np.isfinite(res)):
            diverged = True
            break
        if callable(progress):
            progress(t, res, wall)
        # Steady: small and not growing (a pattern still emerging from small noise has a small
        # but growing rate; two consecutive chunks tell the two apart); diffrax's adaptive run
        # stops at its steady-state event instead, tested at every step.
        if event or (res < tol and res <= prev and t >= t_min):
            converged = True
            break
        prev = res
    x = np.asarray(x)
    return RDResult(U=x[0], V=x[1], t=t, steps=steps, dt=dt, scheme=scheme,
                    solver=used_solver, residual=res, converged=converged, diverged=diverged,
                    history=history, seconds=time.perf_counter() - t0, integrator=integrator,
                    rejected=rejected)


def _hand_advancer(op, kinetics, scheme, dt, chunk, t_max, solver, kernel="auto"):
    """`(advance, solver used)` for the fixed-step `lax.scan` chunks of this module (see
    `simulate`); the time is `steps · dt`, the residual the last step's `max |Δx| / dt`."""
    n_total = int(np.ceil(t_max / dt - 1e-9))
    used, solve = None, None
    if scheme == "imex":
        solve, used = _imex_solver(op, dt, solver)
    dt_j = jnp.asarray(dt, dtype=jnp.float64)
    done = [0]
    blocked = None
    if scheme == "explicit" and isinstance(op, SurfaceOperator):
        if _native.use_kernel(kernel, "simulate"):
            blocked = _native.prepare(op, kinetics, dt)
    elif kernel not in _native.KERNELS:
        raise ValueError(f"simulate: kernel must be one of {_native.KERNELS}, got {kernel!r}")

    def advance(x, t):
        k = int(min(chunk, n_total - done[0]))
        marker = jnp.zeros(k)  # its static length sets the scan length
        if scheme == "explicit" and isinstance(op, GridOperator):
            x_new, r = _grid_explicit_chunk(x, op, kinetics, dt_j, marker)
        elif blocked is not None:
            x_new, r = _native_explicit_chunk(x, blocked, k)
        elif scheme == "explicit":
            x_new, r = _explicit_chunk(x, op, kinetics, dt_j, marker)
        else:
            x_new, r = _imex_chunk(x, op, kinetics, dt_j, solve, marker)
        done[0] += k
        t_new = done[0] * dt if done[0] < n_total else max(done[0] * dt, t_max)
        return x_new, t_new, k, 0, float(r), True, False

    return advance, used
