"""The design loop on the host vs in one `lax.while_loop` (issue 15 item 2).

The quick C-shape (`jaxmorph design c-shape --quick`'s problem), its MMA iterations:
- host: `optim.run_host` over the evaluator's callback (the CLI's loop: warm starts, the default
  solver policy);
- lax: `design.solve_compiled` (every Newton solve, gradient and MMA step in one compiled
  `lax.while_loop`; warm starts carried in the optimiser state, or cold solves; a jittable
  solver: dense LU, KLU through klujax);
- batch: four start designs (the quick start and three perturbed ones) in one
  `jax.vmap(solve)` program against the same four one after another (compiled `solve`).
First call (compile included) and a second call, wall and CPU; the final objective and the
iterations; seconds per MMA iteration of the second call.
Run: `python benchmarks/bench_design_loop.py [max_iter [solver ...]]`.
"""

import platform
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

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
    print("(host: per iteration in the second call; the lax rows the same)")
    lax = {}
    for solver in (sys.argv[2:] or ["dense", "klu"]):
        for warm in (True, False):
            solve, su = design.solve_compiled(p, solver=solver, warm_start=warm)
            f = jax.jit(solve)
            name = f"lax ({'warm' if warm else 'cold'})"
            for call in ("first", "second"):
                t = clock()
                try:
                    sol = jax.block_until_ready(f(su.x0))
                except Exception as e:  # noqa: BLE001 - a failed equilibrium is a result here
                    msg = [ln for ln in str(e).splitlines() if "Newton" in ln][:1] or [type(e).__name__]
                    print(f"| {name} | {solver} | {call} | failed: {msg[0].strip()[:120]} | | | |",
                          flush=True)
                    break
                w, c = since(t)
                print(f"| {name} | {solver} | {call} | {w:.1f} | {c:.1f} | {float(sol.f):.4g} | "
                      f"{int(sol.iterations)} ({w / max(int(sol.iterations), 1):.3f} s/it) |", flush=True)
                if warm and call == "second":
                    lax[solver] = (solve, su, f)
    # batch throughput: four designs in one vmapped program vs one after another
    print()
    print("| batch of 4 | solver | call | wall s | CPU s | wall s / design | J (4 designs) |")
    print("|---|---|---|---|---|---|---|")
    for solver, (solve, su, f) in lax.items():
        rng = np.random.default_rng(0)
        starts = jnp.stack([su.x0] + [
            jnp.clip(su.x0 + 0.2 * jnp.asarray(rng.uniform(-1, 1, su.x0.shape)), su.lower, su.upper)
            for _ in range(3)])
        t = clock()
        try:
            seq = [jax.block_until_ready(f(x)) for x in starts]
        except Exception as e:  # noqa: BLE001
            print(f"| one by one | {solver} | second | failed: {str(e).splitlines()[0][:100]} | | | |")
            continue
        w, c = since(t)
        js = " / ".join(f"{float(s.f):.4g}" for s in seq)
        print(f"| one by one | {solver} | second | {w:.1f} | {c:.1f} | {w / 4:.2f} | {js} |", flush=True)
        fb = jax.jit(jax.vmap(solve))
        for call in ("first", "second"):
            t = clock()
            try:
                sols = jax.block_until_ready(fb(starts))
            except Exception as e:  # noqa: BLE001
                print(f"| vmap | {solver} | {call} | failed: {str(e).splitlines()[0][:100]} | | | |")
                break
            w, c = since(t)
            js = " / ".join(f"{float(v):.4g}" for v in sols.f)
            print(f"| vmap | {solver} | {call} | {w:.1f} | {c:.1f} | {w / 4:.2f} | {js} |", flush=True)


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 60)
