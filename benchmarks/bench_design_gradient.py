"""The design gradient: autodiff through the implicit equilibrium vs the hand-written adjoint.

For built-in cases (quick and default resolution), one converged equilibrium at the start
design, then each gradient program (`[design] gradient = "autodiff"` / `"adjoint"`): compile
time (first call minus a later one) and the median of repeated calls in wall and CPU time, and
the relative difference of the two gradients. Run: `python benchmarks/bench_design_gradient.py`.
"""

import platform
import time

import jax
import numpy as np

from jaxmorph import design


def timed(f, reps=7):
    out = f()
    jax.block_until_ready(out)
    walls, cpus = [], []
    for _ in range(reps):
        t, c = time.perf_counter(), time.process_time()
        jax.block_until_ready(f())
        walls.append(time.perf_counter() - t)
        cpus.append(time.process_time() - c)
    return out, float(np.median(walls)), float(np.median(cpus))


def main():
    print(f"machine: {platform.machine()}, {jax.device_count()} device(s), jax {jax.__version__}")
    print("| case | DOFs | gradient | first call s | wall ms | CPU ms | max rel. diff |")
    print("|---|---|---|---|---|---|---|")
    for name, quick in (("c-shape", True), ("c-shape", False)):
        rows = {}
        for kind in ("adjoint", "autodiff"):
            p = design.builtin_problem(name, quick=quick, overrides={"design": {"gradient": kind}})
            ev = design.DesignEvaluator(p)
            x = ev._commit(ev.x0)
            sv = ev._solved_at(x)
            args = (sv["a"], sv["xf"], sv["state"], sv["fact"], ev.params, ev.model, ev.solver,
                    ev.built.objective, ev.parameterisation, ev.built.frames)
            t0 = time.perf_counter()
            jax.block_until_ready(ev._gradient(*args))
            first = time.perf_counter() - t0
            (f, g), wall, cpu = timed(lambda: ev._gradient(*args))
            rows[kind] = (ev.model.n_dofs, first, wall, cpu, np.asarray(g))
        ref = rows["adjoint"][4]
        for kind, (n, first, wall, cpu, g) in rows.items():
            diff = np.abs(g - ref).max() / np.abs(ref).max()
            print(f"| {name}{' --quick' if quick else ''} | {n} | {kind} | {first:.1f} | "
                  f"{1e3 * wall:.1f} | {1e3 * cpu:.1f} | {diff:.1e} |", flush=True)


if __name__ == "__main__":
    main()
