"""The design loop on the host vs in one `lax.while_loop` (issue 15 item 2).

The quick C-shape (`jaxmorph design c-shape --quick`'s problem), its MMA iterations:
- host: `optim.run_host` over the evaluator's callback (the CLI's loop: warm starts, the default
  solver policy);
- lax: `design.solve_compiled` (every Newton solve, gradient and MMA step in one compiled
  `lax.while_loop`; cold solves; a jittable solver: dense LU, KLU through klujax).
First call (compile included) and a second call, wall and CPU; the final objective and the
iterations. Run: `python benchmarks/bench_design_loop.py [max_iter [solver ...]]`.
"""

import platform
import sys
import time

import jax

from jaxmorph import design, optim


def clock():
    return time.perf_counter(), time.process_time()


def since(t):
    w, c = clock()
    return w - t[0], c - t[1]


def main(max_iter=60):
    print(f"machine: {platform.machine()}, jax {jax.__version__}; quick c-shape, {max_iter} MMA iterations")
    p = design.builtin_problem("c-shape", quick=True, overrides={"optimiser": {"max_iter": max_iter}})
    print("| loop | solver | call | wall s | CPU s | J | iterations |")
    print("|---|---|---|---|---|---|---|")
    ev = design.DesignEvaluator(p)
    opt = design._run.make_optimiser(p, False)
    stop = design._run.make_stopping(p)
    for call in ("first", "second"):
        ev.reset_warm_start()
        t = clock()
        sol = optim.run_host(opt, ev.fun, ev.x0, ev.lower, ev.upper, stop)
        w, c = since(t)
        print(f"| host | {type(ev.solver).__name__} | {call} | {w:.1f} | {c:.1f} | {float(sol.f):.4g} | "
              f"{int(sol.iterations)} |", flush=True)
    for solver in (sys.argv[2:] or ["dense", "klu"]):
        solve, su = design.solve_compiled(p, solver=solver)
        f = jax.jit(solve)
        for call in ("first", "second"):
            t = clock()
            try:
                sol = jax.block_until_ready(f(su.x0))
            except Exception as e:  # noqa: BLE001 - a failed equilibrium is a result here
                msg = [ln for ln in str(e).splitlines() if "Newton" in ln][:1] or [type(e).__name__]
                print(f"| lax | {solver} | {call} | failed: {msg[0].strip()[:120]} | | | |", flush=True)
                break
            w, c = since(t)
            print(f"| lax | {solver} | {call} | {w:.1f} | {c:.1f} | {float(sol.f):.4g} | "
                  f"{int(sol.iterations)} |", flush=True)


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 60)
