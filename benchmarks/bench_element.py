"""Cost of the MITC3 element kernel: µs per element for residual and residual + tangent assembly,
SVK composite and Neo-Hookean laws, on closed tubes; and at ~20k DOFs the ratio of one assembly
to one SuperLU numeric factorisation of the same constrained tangent.

    .venv/bin/python benchmarks/bench_element.py [--n-circ 12,24,48] [--nh-max-circ 48]
        [--repeat 5] [--ratio-n-circ 48]

Tube L = 100 mm, R = 10 mm, t = 1 mm, flat caps, base clamped, p = 10 kPa; state at a
non-trivial increment (0.05 × random, so strains and rotations are finite). Laws: `svk`
(`StVenantKirchhoff(rule_of_mixtures())` with a helical fibre field, different at every node)
and `nh` (`verify.NeoHookeanShell.of(STIFF)`). Rows:

- `residual`, `residual+tangent`: `shell.residual` / `shell.residual_and_tangent` as a caller
  without precomputation uses them (everything reference-only recomputed inside);
- `... (prepared)`: the same with `prepared = shell.prepare(model, params)` computed once and
  passed in (what the Newton solvers do; only where `shell.prepare` exists);
- `prepare`: the cost of `shell.prepare` itself (once per parameter set);
- `residual+tangent (jax)`, `(native)`: prepared, the JAX element and the compiled CPU kernel
  (`kernel=` of `shell.residual_and_tangent`; where `shell.native_status()` says it is
  available; the `(prepared)` row is the default, `"auto"`, i.e. the kernel where available).

Times are medians over `--repeat` calls after compilation: CPU time (`time.process_time`, all
threads of the process) and wall time, divided by the number of elements. The last table gives
assembly (residual + tangent, prepared where available) / factorisation (SuperLU `factor` only,
`linalg.make_solver(pattern, "superlu")`, on `apply_dirichlet` of the same tangent).
"""

import argparse
import os
import platform
import statistics
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import jaxmorph  # noqa: F401
from jaxmorph import linalg, materials, shell
from jaxmorph.mesh import closed_tube, node_frames

HAS_PREPARE = hasattr(shell, "prepare")


def _time(f, repeat):
    """Median (CPU s, wall s) of `repeat` calls of `f` (after one untimed call)."""
    jax.block_until_ready(f())
    cpu, wall = [], []
    for _ in range(repeat):
        c0, w0 = time.process_time(), time.perf_counter()
        jax.block_until_ready(f())
        cpu.append(time.process_time() - c0)
        wall.append(time.perf_counter() - w0)
    return statistics.median(cpu), statistics.median(wall)


def build(n_circ, law):
    m = closed_tube(100.0, 10.0, n_circ)
    model = shell.ShellModel.build(m, [shell.clamped("clamped")])
    if law == "svk":
        X = np.asarray(m.points)
        ang = 0.4 + 0.6 * X[:, 2] / 100.0  # helix angle varying along the tube
        fr = np.asarray(node_frames(m))
        n = np.cos(ang)[:, None] * fr[:, 0] + np.sin(ang)[:, None] * fr[:, 1]
        a = materials.fibre_orientation_tensor(jnp.asarray(n))
        mat = shell.StVenantKirchhoff(materials.rule_of_mixtures())
    else:
        from jaxmorph.verify import NeoHookeanShell

        a = None
        mat = NeoHookeanShell.of(materials.STIFF)
    params = model.init_params(mat, thickness=1.0, a=a, pressure=1e-2)
    state = model.initial_state(params)
    rng = np.random.default_rng(0)
    delta = jnp.asarray(0.05 * rng.normal(size=model.n_dofs))
    return m, model, params, state, delta


@eqx.filter_jit
def _res(model, state, params, lam, delta):
    return shell.residual(model, state, params, lam, delta)


@eqx.filter_jit
def _rt(model, state, params, lam, delta):
    return shell.residual_and_tangent(model, state, params, lam, delta)


@eqx.filter_jit
def _res_p(model, state, params, lam, delta, prepared):
    return shell.residual(model, state, params, lam, delta, prepared=prepared)


HAS_NATIVE = hasattr(shell, "native_status") and shell.native_status()[0]


@eqx.filter_jit
def _rt_p(model, state, params, lam, delta, prepared):
    return shell.residual_and_tangent(model, state, params, lam, delta, prepared=prepared)


@eqx.filter_jit
def _rt_kernel(model, state, params, lam, delta, prepared, kernel):
    return shell.residual_and_tangent(model, state, params, lam, delta, prepared=prepared,
                                      kernel=kernel)


@eqx.filter_jit
def _prepare(model, params):
    return shell.prepare(model, params)


@eqx.filter_jit
def _dirichlet(model, K):
    return linalg.apply_dirichlet(model.pattern, K, model.fixed)


@eqx.filter_jit
def _factor(solver, K):
    return solver.factor(K)


def element_rows(n_circ, law, repeat):
    m, model, params, state, delta = build(n_circ, law)
    lam = jnp.asarray(0.5)
    n_el = m.n_elements
    rows = [("residual", _time(lambda: _res(model, state, params, lam, delta), repeat)),
            ("residual+tangent", _time(lambda: _rt(model, state, params, lam, delta), repeat))]
    if HAS_PREPARE:
        pe = jax.block_until_ready(_prepare(model, params))
        rows += [("prepare", _time(lambda: _prepare(model, params), repeat)),
                 ("residual (prepared)",
                  _time(lambda: _res_p(model, state, params, lam, delta, pe), repeat)),
                 ("residual+tangent (prepared)",
                  _time(lambda: _rt_p(model, state, params, lam, delta, pe), repeat))]
    if HAS_NATIVE:
        rows += [(f"residual+tangent ({k})",
                  _time(lambda: _rt_kernel(model, state, params, lam, delta, pe, k), repeat))
                 for k in ("jax", "native")]
    return m, model, [(name, 1e6 * c / n_el, 1e6 * w / n_el) for name, (c, w) in rows]


def ratio(n_circ, repeat):
    m, model, params, state, delta = build(n_circ, "svk")
    lam = jnp.asarray(0.5)
    if HAS_PREPARE:
        pe = jax.block_until_ready(_prepare(model, params))
        asm = lambda: _rt_p(model, state, params, lam, delta, pe)
    else:
        asm = lambda: _rt(model, state, params, lam, delta)
    c_asm, w_asm = _time(asm, repeat)
    _, K = asm()
    Kd = jax.block_until_ready(_dirichlet(model, K))
    solver = linalg.make_solver(model.pattern, "superlu")
    c_f, w_f = _time(lambda: _factor(solver, Kd), repeat)
    return model.n_dofs, (c_asm, w_asm), (c_f, w_f)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n-circ", default="12,24,48")
    ap.add_argument("--nh-max-circ", type=int, default=48)
    ap.add_argument("--laws", default="svk,nh")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--ratio-n-circ", type=int, default=48, help="0: skip the ratio table")
    args = ap.parse_args()
    print(f"# machine: {platform.machine()} {os.cpu_count()} cores, {platform.processor() or '?'}, "
          f"Python {platform.python_version()}, jax {jax.__version__} ({jax.default_backend()}); "
          f"shell.prepare {'available' if HAS_PREPARE else 'absent'}")
    print(f"\n{'law':<4} {'n_circ':>6} {'elements':>8}  {'kernel':<28} {'CPU µs/el':>10} "
          f"{'wall µs/el':>10}")
    for law in args.laws.split(","):
        for n in (int(v) for v in args.n_circ.split(",")):
            if law == "nh" and n > args.nh_max_circ:
                continue
            m, _, rows = element_rows(n, law, args.repeat)
            for name, c, w in rows:
                print(f"{law:<4} {n:>6} {m.n_elements:>8}  {name:<28} {c:>10.2f} {w:>10.2f}",
                      flush=True)
    if args.ratio_n_circ:
        n_dofs, (ca, wa), (cf, wf) = ratio(args.ratio_n_circ, args.repeat)
        print(f"\nassembly / SuperLU factorisation, n_circ {args.ratio_n_circ} ({n_dofs} DOFs), "
              f"SVK{' (prepared)' if HAS_PREPARE else ''}:")
        print(f"  assembly R,K: CPU {ca:.4f} s, wall {wa:.4f} s")
        print(f"  SuperLU factor: CPU {cf:.4f} s, wall {wf:.4f} s")
        print(f"  ratio: CPU {ca / cf:.3f}, wall {wa / wf:.3f}")


if __name__ == "__main__":
    main()
