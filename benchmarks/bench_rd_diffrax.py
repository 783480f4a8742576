"""Reaction–diffusion: the hand-written steppers against diffrax, one run, one table.

    python benchmarks/bench_rd_diffrax.py [--n-circ 24 48] [--explicit-steps 2000]

Closed tube 80 × 5 mm (`mesh.closed_tube`), helical fibres at 45°, `TuringModel` with
`l_u = l_v = 0.1` (the pattern stage's default), the same seeded noise for every run:

- to a steady state (`tol` 1e-5, `t_min` 1000, `t_max` 5000): hand IMEX Euler (dt 2, klujax
  factorised once) against diffrax KenCarp4 (adaptive, steady-state event, CG stage solves);
- per step at the explicit stability bound: hand forward Euler (`lax.scan`) against
  `diffrax.Euler` (constant step), the same number of steps.

Each configuration runs twice; the table shows the second (compiled) run's wall and CPU time
(`time.process_time`, all threads) and the first run's extra time (compilation).
"""

import argparse
import time

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)

from jaxmorph import mesh, turing as T  # noqa: E402


def timed(fn):
    w0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - w0, time.process_time() - c0


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n-circ", type=int, nargs="+", default=[24, 48])
    ap.add_argument("--explicit-steps", type=int, default=2000)
    args = ap.parse_args()
    model = T.TuringModel(diffusion=T.Diffusion(l_u=0.1, l_v=0.1))
    kin = model.kinetics
    rows = []
    for n_circ in args.n_circ:
        m = mesh.closed_tube(80.0, 5.0, n_circ=n_circ)
        op = T.surface_operator(m, T.helical_fibres(m, np.pi / 4), model)
        x0 = T.initial_state(op.n_nodes, kin, seed=0)
        dt = T.stable_time_step(op, kin)
        n = args.explicit_steps
        configs = {
            "steady: hand IMEX Euler (klu)": dict(scheme="imex", dt=2.0, integrator="hand"),
            "steady: diffrax KenCarp4 (cg)": dict(scheme="imex", dt=2.0, integrator="diffrax"),
        }
        results = {}
        for name, kw in configs.items():
            run = lambda: T.simulate(op, kin, x0, t_max=5000.0, t_min=1000.0, tol=1e-5, **kw)  # noqa: E731
            _, w1, c1 = timed(run)
            r, w2, c2 = timed(run)
            results[name] = r
            rows.append((op.n_nodes, name, f"t = {r.t:.0f}, {r.steps} steps"
                         + (f" (+{r.rejected} rejected)" if r.rejected else ""),
                         r.converged, w2, c2, w1 - w2))
        a, b = results.values()
        diff = float(np.max(np.abs(a.U - b.U)))
        for name, integ in (("per step: hand Euler", "hand"), ("per step: diffrax Euler", "diffrax")):
            run = lambda: T.simulate(op, kin, x0, scheme="explicit", dt=dt, t_max=n * dt,  # noqa: E731
                                     chunk=n, tol=0.0, integrator=integ)
            _, w1, c1 = timed(run)
            r, w2, c2 = timed(run)
            results[name] = r
            rows.append((op.n_nodes, name, f"dt = {dt:.3g}, {r.steps} steps", "-", w2, c2, w1 - w2))
        e = float(np.max(np.abs(results["per step: hand Euler"].U
                                - results["per step: diffrax Euler"].U)))
        print(f"n_circ {n_circ}: {op.n_nodes} nodes; steady patterns max|ΔU| {diff:.2e} "
              f"(U range {np.ptp(a.U):.2f}); explicit Euler hand vs diffrax max|ΔU| {e:.1e}",
              flush=True)
    print()
    print("| nodes | run | steps | converged | wall s | CPU s | compile s (wall) |")
    print("|---|---|---|---|---|---|---|")
    for nodes, name, steps, conv, w, c, comp in rows:
        print(f"| {nodes} | {name} | {steps} | {conv} | {w:.2f} | {c:.2f} | {comp:.1f} |")


if __name__ == "__main__":
    main()
