"""Explicit reaction–diffusion steps per second vs mesh size: jaxmorph.turing (P1 operator,
`lax.scan` chunks) side by side with a plain NumPy implementation (5-point stencil with
`np.roll`) and py-pde (numba backend, explicit Euler), on a doubly periodic grid.

jaxmorph runs twice: the general P1 surface operator (`SurfaceOperator`, padded-row layout, one
gather per neighbour slot and step: what every mesh uses) and the same matrix as a stencil on the
grid (`grid_operator`; steps in ghost-zone blocks of fused stencil passes). The problem is
the same for all: seed kinetics, default (lateral) reading of Eq. 12,
fibres along x, so D = diag(L, W) is axis-aligned and the P1 operator with lumped mass on the
right-triangle grid *is* the 5-point stencil (checked: the final states agree). Same fixed step
(0.9 × the explicit stability limit) for all. Compile/JIT time is reported separately and not
counted in the rate. Also prints the IMEX (one KLU factorisation) step rate.

Run: `.venv/bin/python benchmarks/bench_turing.py [--sizes 64 128 256 316] [--steps 400]`.
No XLA flags are set; JAX uses all cores the process may run on (NumPy and py-pde one), so
`taskset -c 0 ...` gives the one-core comparison. The load average is printed before and after
(the machine may be shared).
"""

import argparse
import os
import warnings
import platform
import time

import jax
import jax.numpy as jnp
import numpy as np

import jaxmorph  # noqa: F401  (float64)
from jaxmorph import turing as T

KIN = T.Kinetics()


def numpy_steps(U, V, D, h, dt, steps):
    (Dux, Duy), (Dvx, Dvy) = D
    cx_u, cy_u, cx_v, cy_v = Dux / h[0] ** 2, Duy / h[1] ** 2, Dvx / h[0] ** 2, Dvy / h[1] ** 2
    k = KIN
    for _ in range(steps):
        lu = (cx_u * (np.roll(U, 1, 0) + np.roll(U, -1, 0) - 2 * U)
              + cy_u * (np.roll(U, 1, 1) + np.roll(U, -1, 1) - 2 * U))
        lv = (cx_v * (np.roll(V, 1, 0) + np.roll(V, -1, 0) - 2 * V)
              + cy_v * (np.roll(V, 1, 1) + np.roll(V, -1, 1) - 2 * V))
        F = np.clip(k.a_u * U + k.b_u * V + k.c_u, 0.0, k.F_max)
        G = np.clip(k.a_v * U + k.b_v * V + k.c_v, 0.0, k.G_max)
        U, V = U + dt * (lu + F - k.d_u * U), V + dt * (lv + G - k.d_v * V)
    return U, V


def pypde_setup(n, L, D, dt):
    import pde

    (Dux, Duy), (Dvx, Dvy) = D
    k = KIN
    grid = pde.CartesianGrid([[0, L], [0, L]], [n, n], periodic=True)
    # clip(x, 0, c) written with abs (py-pde's numba backend maps Min/Max to array reductions)
    def clip(x, c):
        p = f"(({x}) + Abs({x}))/2"
        return f"(({p}) + {c} - Abs(({p}) - {c}))/2"

    F = clip(f"{k.a_u}*u + ({k.b_u})*v + {k.c_u}", k.F_max)
    G = clip(f"{k.a_v}*u + ({k.b_v})*v + ({k.c_v})", k.G_max)
    eq = pde.PDE({"u": f"{Dux}*d2_dx2(u) + {Duy}*d2_dy2(u) + {F} - {k.d_u}*u",
                  "v": f"{Dvx}*d2_dx2(v) + {Dvy}*d2_dy2(v) + {G} - {k.d_v}*v"})
    return pde, grid, eq


def pypde_stepper(pde, grid, eq, U, V, dt):
    """Compiled py-pde stepper (numba, explicit Euler, fixed dt); reused across calls."""
    state = pde.FieldCollection([pde.ScalarField(grid, U), pde.ScalarField(grid, V)])
    solver = pde.ExplicitSolver(eq, backend="numba", adaptive=False)
    step = solver.make_stepper(state, dt=dt)
    return state, step


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[64, 128, 256, 316])
    ap.add_argument("--steps", type=int, default=400, help="timed steps per run")
    ap.add_argument("--no-pypde", action="store_true")
    ap.add_argument("--tubes", type=int, nargs="*", default=[64, 128, 200],
                    help="n_circ of the capped tubes (80 x 5 mm) of the second table (none: skip)")
    ap.add_argument("--subdivided", type=int, nargs="*", default=[2, 3],
                    help="midpoint subdivisions of a checkerboard tube (the pattern stage's "
                         "meshes) for the row-order table (none: skip)")
    ap.add_argument("--diagonals", nargs="+", default=["uniform", "alternate"],
                    choices=["uniform", "alternate"], help="wall quad cuts of the tubes")
    args = ap.parse_args()
    warnings.filterwarnings("ignore")  # py-pde deprecation chatter
    model = T.TuringModel(length_unit=1.0)
    Lu, Wu, Lv, Wv = model.diffusion.coefficients()
    D = ((Lu, Wu), (Lv, Wv))
    print(f"# machine: {platform.machine()}, {os.cpu_count()} cores "
          f"({len(os.sched_getaffinity(0))} usable), {platform.processor() or ''}"
          f" JAX {jax.__version__} on {jax.default_backend()}; "
          f"XLA_FLAGS={os.environ.get('XLA_FLAGS', '(unset)')}")
    print("# load average at start: " + " ".join(f"{v:.2f}" for v in os.getloadavg()))
    try:
        import pde

        print(f"# py-pde {pde.__version__}")
    except ImportError:
        args.no_pypde = True
    print(f"# steps/s (explicit Euler, 2 species, clamped kinetics), {args.steps} timed steps, "
          f"best of 3, wall and CPU (process time); jax mesh = general P1 operator in JAX "
          f"(gather), native mesh = the same steps by the compiled kernel (temporal blocking; layout s = its "
          f"host-side layout, once per operator and step, not in the rate), "
          f"jax grid = the same matrix as a stencil; imex mesh = IMEX steps/s with one KLU "
          f"factorisation (dt = 1); max|dx| = largest difference of any implementation's final "
          f"U, V from NumPy's")
    hdr = (f"{'grid':>9} {'nodes':>7} {'jax mesh':>9} {'native':>8} {'jax grid':>9} "
           f"{'numpy':>7} {'py-pde':>7} {'| cpu:':>6} {'jax mesh':>9} {'native':>8} {'py-pde':>7} "
           f"{'nat/pde':>7} {'nat/jax':>7} {'grid/pde':>8} {'pde jit s':>9} {'layout s':>8} "
           f"{'max|dx|':>9} {'imex mesh':>9}")
    print(hdr)

    def best_of(fn, reps=3):
        wall = cpu = np.inf
        for _ in range(reps):
            t0, c0 = time.perf_counter(), time.process_time()
            out = fn()
            wall = min(wall, time.perf_counter() - t0)
            cpu = min(cpu, time.process_time() - c0)
        return out, wall, cpu

    for n in args.sizes:
        L = n * 0.01  # h = 0.01 model units (resolves the 0.38 period with 38 nodes)
        g = T.periodic_grid(n, n, L, L)
        op = T.surface_operator(g, jnp.tile(jnp.array([1.0, 0.0, 0.0]), (g.n_nodes, 1)), model)
        dt = T.stable_time_step(op, KIN)
        x0 = T.initial_state(g.n_nodes, KIN, seed=1, amplitude=0.05)
        steps = args.steps
        # The compiled steps alone, like py-pde's reused stepper: one jitted call of `steps`
        # steps per repetition (first calls compile; the kernel's host-side layout is built
        # once per operator and step, timed apart).
        scan = lambda o: jax.jit(lambda x: jax.lax.scan(
            lambda y, _: (T.euler_step(y, o, KIN, dt), None), x, None, length=steps)[0])
        f_jax = scan(op)
        f_jax(x0).block_until_ready()
        u_jax, w_jax, c_jax = best_of(lambda: f_jax(x0).block_until_ready())
        finals = [u_jax]
        w_nat = c_nat = prep_s = np.nan
        if T.native_status()[0]:
            t0 = time.perf_counter()
            blocked = T.prepare_explicit(op, KIN, dt)
            prep_s = time.perf_counter() - t0
            f_nat = jax.jit(lambda x, b: T.explicit_steps(b, x, steps)[0])
            f_nat(x0, blocked).block_until_ready()
            u_nat, w_nat, c_nat = best_of(lambda: f_nat(x0, blocked).block_until_ready())
            finals.append(u_nat)
        go = T.grid_operator(op, g)  # same matrix, applied as a stencil
        run_grid = lambda: T.simulate(go, KIN, x0, scheme="explicit", dt=dt, t_max=steps * dt,
                                      tol=0.0, chunk=steps)
        run_grid()
        rg, w_grid, c_grid = best_of(run_grid)
        finals.append(jnp.stack([jnp.asarray(rg.U), jnp.asarray(rg.V)]))
        # NumPy
        x0n = np.asarray(x0)
        U0, V0 = x0n[0].reshape(n, n), x0n[1].reshape(n, n)
        ns = max(20, steps // 4)
        t0 = time.perf_counter()
        Un, Vn = numpy_steps(U0, V0, D, (L / n, L / n), dt, ns)
        np_rate = ns / (time.perf_counter() - t0)
        Uref, Vref = (numpy_steps(U0, V0, D, (L / n, L / n), dt, steps) if ns != steps
                      else (Un, Vn))
        # every implementation's final U and V against NumPy's
        err = max(max(float(np.abs(np.asarray(u[0]).reshape(n, n) - Uref).max()),
                      float(np.abs(np.asarray(u[1]).reshape(n, n) - Vref).max())) for u in finals)
        # py-pde
        w_pde = c_pde = pde_jit = np.nan
        if not args.no_pypde:
            pde, grid, eq = pypde_setup(n, L, D, dt)
            t0 = time.perf_counter()
            state, step = pypde_stepper(pde, grid, eq, U0, V0, dt)
            step(state, 0.0, 2 * dt)  # first call compiles
            pde_jit = time.perf_counter() - t0

            def pde_run():
                state[0].data[...] = U0  # same compiled stepper, fresh initial state
                state[1].data[...] = V0
                step(state, 0.0, (steps - 0.5) * dt)  # stepper runs while t < t_end

            _, w_pde, c_pde = best_of(pde_run)
            err = max(err, float(np.abs(state[0].data - Uref).max()),
                      float(np.abs(state[1].data - Vref).max()))
        # IMEX with one KLU factorisation, dt = 1
        T.simulate(op, KIN, x0, scheme="imex", dt=1.0, t_max=20.0, tol=0.0, chunk=20)
        t0 = time.perf_counter()
        T.simulate(op, KIN, x0, scheme="imex", dt=1.0, t_max=200.0, tol=0.0, chunk=200)
        imex_rate = 200 / (time.perf_counter() - t0)
        rate = lambda t: steps / t
        print(f"{n:>4}x{n:<4} {g.n_nodes:>7} {rate(w_jax):>9.0f} {rate(w_nat):>8.0f} "
              f"{rate(w_grid):>9.0f} {np_rate:>7.0f} {rate(w_pde):>7.0f} {'|':>6} "
              f"{rate(c_jax):>9.0f} {rate(c_nat):>8.0f} {rate(c_pde):>7.0f} "
              f"{c_pde / c_nat:>7.2f} {c_jax / c_nat:>7.2f} {c_pde / c_grid:>8.2f} "
              f"{pde_jit:>9.2f} {prep_s:>8.2f} {err:>9.1e} {imex_rate:>9.0f}", flush=True)
    if args.tubes:
        tube_table(args, model, D, best_of)
    if args.subdivided:
        subdivided_table(args, model)
    print("# load average at end: " + " ".join(f"{v:.2f}" for v in os.getloadavg()))


def interleaved_best(runs, reps):
    """`{name: (best wall s, best CPU s)}` of the callables `runs`, called in turn `reps`
    times."""
    best = {k: (np.inf, np.inf) for k in runs}
    for _ in range(reps):
        for k, fn in runs.items():
            t0, c0 = time.perf_counter(), time.process_time()
            fn()
            w, c = time.perf_counter() - t0, time.process_time() - c0
            best[k] = (min(best[k][0], w), min(best[k][1], c))
    return best


def subdivided_table(args, model):
    """The compiled kernel on what the pattern stage really runs on: a design tube
    (`closed_tube(80, 5, 24, diagonals="alternate")`, the quick c-shape's kind) subdivided at
    its edge midpoints (`turing.subdivide`, new nodes appended), in the row order that
    `surface_operator` chose and in reverse Cuthill–McKee, interleaved."""
    from jaxmorph import mesh as M
    from jaxmorph.turing import _native as N

    if not T.native_status()[0]:
        return
    print("\n# subdivided checkerboard tube (80 x 5 mm, 24 around): the chosen row order vs "
          "reverse Cuthill-McKee; ns per row and step, best of 7 interleaved, CPU")
    print(f"{'levels':>6} {'nodes':>7} {'chosen: band':>13} {'contig':>6} {'ns':>6} "
          f"{'rcm: band':>10} {'contig':>6} {'ns':>6} {'rcm/chosen':>10}")
    base = M.closed_tube(80.0, 5.0, 24, diagonals="alternate")
    for level in args.subdivided:
        m, fib = base, np.tile([0.0, 0.0, 1.0], (base.n_nodes, 1))
        for _ in range(level):
            m, fib = T.subdivide(m, fib)
        op = T.surface_operator(m, jnp.asarray(fib), model)
        dt = T.stable_time_step(op, KIN)
        x0 = T.initial_state(m.n_nodes, KIN, seed=1, amplitude=0.05)
        layouts = {"chosen": T.prepare_explicit(op, KIN, dt),
                   "rcm": T.prepare_explicit(op, KIN, dt, order=N.bandwidth_order(op.nbr))}
        steps = args.steps
        f = jax.jit(lambda x, b: T.explicit_steps(b, x, steps)[0])
        for b in layouts.values():
            f(x0, b).block_until_ready()
        t = interleaved_best({k: (lambda b=b: f(x0, b).block_until_ready())
                              for k, b in layouts.items()}, reps=7)
        ns = {k: 1e9 * t[k][1] / steps / m.n_nodes for k in layouts}
        c, r = layouts["chosen"], layouts["rcm"]
        print(f"{level:>6} {m.n_nodes:>7} {c.bandwidth:>13} {c.contiguous_fraction:>6.3f} "
              f"{ns['chosen']:>6.2f} {r.bandwidth:>10} {r.contiguous_fraction:>6.3f} "
              f"{ns['rcm']:>6.2f} {ns['rcm'] / ns['chosen']:>10.2f}", flush=True)


def tube_table(args, model, D, best_of):
    """The same steps on what every design uses: a capped tube (`mesh.closed_tube(80, 5,
    n_circ, diagonals=…)`, fibres along the axis; quads cut all one way, or checkerboard as
    the c-shape case), the JAX mesh path and the compiled kernel, beside py-pde on a doubly
    periodic n × n grid of about the same node count (py-pde has no surface meshes; its
    5-point stencil is cheaper per node than the tube's 6–8 neighbour P1 rows). `contig` is
    the fraction of the kernel's four-row blocks read without gathers; `band` its row order's
    bandwidth."""
    from jaxmorph import mesh as M

    print("\n# capped tubes (80 x 5 mm, fibres along the axis) vs py-pde on a periodic grid of "
          "about the same node count; steps/s, best of 5 interleaved, CPU = process time")
    print(f"{'cuts':>9} {'n_circ':>6} {'nodes':>7} {'band':>5} {'levels':>6} {'contig':>6} "
          f"{'jax mesh':>9} {'native':>8} "
          f"{'pde grid':>8} {'py-pde':>7} {'| cpu:':>6} {'jax mesh':>9} {'native':>8} {'py-pde':>7} "
          f"{'nat/pde':>7} {'nat/jax':>7} {'max|dx| nat-jax':>15}")
    steps = args.steps
    for diagonals, nc in [(d, nc) for d in args.diagonals for nc in args.tubes]:
        m = M.closed_tube(80.0, 5.0, nc, diagonals=diagonals)
        op = T.surface_operator(m, jnp.tile(jnp.array([0.0, 0.0, 1.0]), (m.n_nodes, 1)), model)
        dt = T.stable_time_step(op, KIN)
        x0 = T.initial_state(m.n_nodes, KIN, seed=1, amplitude=0.05)
        f_jax = jax.jit(lambda x: jax.lax.scan(
            lambda y, _: (T.euler_step(y, op, KIN, dt), None), x, None, length=steps)[0])
        u_jax = f_jax(x0).block_until_ready()
        runs = {"jax": lambda: f_jax(x0).block_until_ready()}
        band = levels = 0
        contig = err = np.nan
        if T.native_status()[0]:
            blocked = T.prepare_explicit(op, KIN, dt)
            band, levels = blocked.bandwidth, blocked.levels
            contig = blocked.contiguous_fraction
            f_nat = jax.jit(lambda x, b: T.explicit_steps(b, x, steps)[0])
            u_nat = f_nat(x0, blocked).block_until_ready()
            runs["native"] = lambda: f_nat(x0, blocked).block_until_ready()
            err = float(jnp.abs(u_nat - u_jax).max())
        n = int(round(np.sqrt(m.n_nodes)))
        if not args.no_pypde:
            L = n * 0.01
            gx0 = np.asarray(T.initial_state(n * n, KIN, seed=1, amplitude=0.05))
            U0, V0 = gx0[0].reshape(n, n), gx0[1].reshape(n, n)
            pdt = T.stable_time_step(T.surface_operator(
                T.periodic_grid(n, n, L, L), jnp.tile(jnp.array([1.0, 0.0, 0.0]), (n * n, 1)),
                model), KIN)
            pde, grid, eq = pypde_setup(n, L, D, pdt)
            state, step = pypde_stepper(pde, grid, eq, U0, V0, pdt)
            step(state, 0.0, 2 * pdt)

            def pde_run():
                state[0].data[...] = U0
                state[1].data[...] = V0
                step(state, 0.0, (steps - 0.5) * pdt)

            runs["py-pde"] = pde_run
        # Interleaved (jax, native, py-pde, jax, …): the box's speed drifts within minutes,
        # so each ratio compares runs taken side by side.
        t = interleaved_best(runs, reps=5)
        (w_jax, c_jax), (w_nat, c_nat), (w_pde, c_pde) = (
            t.get(k, (np.nan, np.nan)) for k in ("jax", "native", "py-pde"))
        rate = lambda t: steps / t
        print(f"{diagonals:>9} {nc:>6} {m.n_nodes:>7} {band:>5} {levels:>6} {contig:>6.3f} "
              f"{rate(w_jax):>9.0f} {rate(w_nat):>8.0f} "
              f"{f'{n}x{n}':>8} {rate(w_pde):>7.0f} {'|':>6} {rate(c_jax):>9.0f} "
              f"{rate(c_nat):>8.0f} {rate(c_pde):>7.0f} {c_pde / c_nat:>7.2f} "
              f"{c_jax / c_nat:>7.2f} {err:>15.1e}", flush=True)


if __name__ == "__main__":
    main()
