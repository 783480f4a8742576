"""The compiled mesh RD kernel against an earlier revision's, and by steps per sweep.

Table 1: this tree's kernel (`turing.prepare_explicit` / `explicit_steps`) and the kernel of git
revision `--against` (its `_native_rd.cc` and `_native.py`, taken with `git show`, built under
another FFI target name, with that revision's own layout), on the same operator, in one process,
calls interleaved (`--reps` rounds of `--steps` steps; best wall and CPU time of each). The old
kernel runs twice: in its own row order (what that revision's `surface_operator` stored: its
`choose_order` among its `candidate_orders`, or reverse Cuthill–McKee before it had them) and
in the order this tree chooses, so the table separates the gain of the kernel from the gain of
the order. `slots` is this tree's neighbour slots per four-row block.
Table 2: this tree's kernel at several steps per sweep (`levels`), interleaved the same way.
Meshes: `mesh.closed_tube(80, 5, n_circ, diagonals=...)`, fibres along the axis, and (rows
`alter/Kx`) the checkerboard tube of 24 around subdivided K times at its edge midpoints, as the
pattern stage forms its patterns.

    .venv/bin/python benchmarks/bench_rd_kernel.py --against e96ee39 --tubes 64 128 200
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import platform
import subprocess
import sys
import tempfile
from pathlib import Path

import jax
import jax.numpy as jnp
import equinox as eqx
import numpy as np

import jaxmorph  # noqa: F401  (float64)
from jaxmorph import mesh as M
from jaxmorph import turing as T

from bench_turing import interleaved_best  # noqa: E402  (this folder: run as a script)

KIN = T.Kinetics()
ROOT = Path(__file__).resolve().parents[1]


def load_revision(rev: str, tmp: Path):
    """The `jaxmorph.turing._native` module of git revision `rev`, its kernel built from that
    revision's source under the FFI target `jaxmorph_rd_explicit_<rev>`."""
    show = lambda path: subprocess.run(["git", "-C", str(ROOT), "show", f"{rev}:{path}"],
                                       check=True, capture_output=True, text=True).stdout
    src = tmp / f"rd_{rev}.cc"
    src.write_text(show("jaxmorph/turing/_native_rd.cc"))
    code = show("jaxmorph/turing/_native.py")
    code = (code.replace('_TARGET = "jaxmorph_rd_explicit"',
                         f'_TARGET = "jaxmorph_rd_explicit_{rev}"')
            .replace('_SOURCE = Path(__file__).with_name("_native_rd.cc")',
                     f'_SOURCE = Path({str(src)!r})')
            .replace("from .. import native", "from jaxmorph import native")
            .replace("from ._model import Kinetics", "from jaxmorph.turing._model import Kinetics"))
    path = tmp / f"native_{rev}.py"
    path.write_text(code)
    name = f"native_{rev}"
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    ok, why = mod.native_status()
    if not ok:
        raise RuntimeError(f"revision {rev}'s kernel did not build: {why}")
    return mod


def tube_case(nc, diagonals, subdivide=0):
    """A tube `closed_tube(80, 5, nc, diagonals)`, midpoint-subdivided `subdivide` times
    (the pattern stage's meshes), fibres along the axis: `(mesh, operator, dt, x0)`."""
    m = M.closed_tube(80.0, 5.0, nc, diagonals=diagonals)
    fib = np.tile([0.0, 0.0, 1.0], (m.n_nodes, 1))
    for _ in range(subdivide):
        m, fib = T.subdivide(m, fib)
    op = T.surface_operator(m, jnp.asarray(fib), T.TuringModel(length_unit=1.0))
    dt = T.stable_time_step(op, KIN)
    return m, op, dt, T.initial_state(m.n_nodes, KIN, seed=1, amplitude=0.05)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--against", default="e96ee39", help="git revision of the other kernel")
    ap.add_argument("--tubes", type=int, nargs="+", default=[64, 128, 200])
    ap.add_argument("--diagonals", nargs="+", default=["uniform", "alternate"])
    ap.add_argument("--subdivided", type=int, nargs="*", default=[2, 3],
                    help="midpoint subdivisions of a checkerboard tube of 24 around (the quick "
                         "c-shape's pattern meshes) for more rows of table 1 (none: skip)")
    ap.add_argument("--levels", type=int, nargs="*", default=[4, 8, 12, 16],
                    help="steps per sweep of table 2 (at the largest tube; none: skip)")
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--reps", type=int, default=7)
    args = ap.parse_args()
    steps = args.steps
    print(f"# machine: {platform.machine()}, {os.cpu_count()} cores, JAX {jax.__version__} on "
          f"{jax.default_backend()}; load average at start "
          + " ".join(f"{v:.2f}" for v in os.getloadavg()))
    print(f"# ns per row and step (best of {args.reps} interleaved calls of {steps} steps), "
          "wall and CPU (process time)")
    with tempfile.TemporaryDirectory() as tmp:
        old = load_revision(args.against, Path(tmp))
        print(f"\n# this tree vs {args.against}")
        print(f"{'cuts':>9} {'n_circ':>6} {'nodes':>7} {'band':>5} {'old band':>8} {'contig':>6} "
              f"{'wall new':>8} {'wall old':>8} {'cpu new':>8} {'cpu old':>8} {'old/new':>7} "
              f"{'old, new order':>14} {'ratio':>6} {'max|dx|':>8}")
        rows = [(d, nc, 0) for d in args.diagonals for nc in args.tubes]
        rows += [("alternate", 24, k) for k in args.subdivided]
        for diagonals, nc, sub in rows:
                m, op, dt, x0 = tube_case(nc, diagonals, sub)
                nbr = np.asarray(op.nbr)
                if hasattr(old, "choose_order"):
                    uv = getattr(m, "uv", None)
                    own = old.choose_order(nbr, old.candidate_orders(
                        nbr, None if uv is None else np.asarray(uv)))
                else:
                    own = old.bandwidth_order(nbr)
                rcm = eqx.tree_at(lambda o: o.order, op, jnp.asarray(own, jnp.int32))
                bn, bo, bs = (T.prepare_explicit(op, KIN, dt), old.prepare(rcm, KIN, dt),
                              old.prepare(op, KIN, dt))
                fn = jax.jit(lambda x, b: T.explicit_steps(b, x, steps)[0])
                fo = jax.jit(lambda x, b: old.explicit_steps(b, x, steps)[0])
                err = float(jnp.abs(fn(x0, bn) - fo(x0, bo)).max())
                fo(x0, bs).block_until_ready()
                t = interleaved_best({"new": lambda: fn(x0, bn).block_until_ready(),
                                 "old": lambda: fo(x0, bo).block_until_ready(),
                                 "same": lambda: fo(x0, bs).block_until_ready()}, args.reps)
                ns = {k: tuple(1e9 * v / steps / m.n_nodes for v in t[k]) for k in t}
                cuts = diagonals if sub == 0 else f"{diagonals[:5]}/{sub}x"
                print(f"{cuts:>9} {nc:>6} {m.n_nodes:>7} {bn.bandwidth:>5} {bo.bandwidth:>8} "
                      f"{bn.contiguous_fraction:>6.3f} {ns['new'][0]:>8.2f} {ns['old'][0]:>8.2f} "
                      f"{ns['new'][1]:>8.2f} {ns['old'][1]:>8.2f} "
                      f"{ns['old'][1] / ns['new'][1]:>7.2f} {ns['same'][1]:>14.2f} "
                      f"{ns['same'][1] / ns['new'][1]:>6.2f} {err:>8.1e}", flush=True)
    if args.levels:
        nc = max(args.tubes)
        print(f"\n# steps per sweep, this tree, tube {nc} around; CPU ns per row and step")
        print(f"{'cuts':>9} " + " ".join(f"{f'levels {lv}':>10}" for lv in args.levels))
        for diagonals in args.diagonals:
            m, op, dt, x0 = tube_case(nc, diagonals)
            layouts = {lv: T.prepare_explicit(op, KIN, dt, levels=lv) for lv in args.levels}
            f = jax.jit(lambda x, b: T.explicit_steps(b, x, steps)[0])
            for b in layouts.values():
                f(x0, b).block_until_ready()
            t = interleaved_best({lv: (lambda b=b: f(x0, b).block_until_ready())
                             for lv, b in layouts.items()}, args.reps)
            print(f"{diagonals:>9} " + " ".join(
                f"{1e9 * t[lv][1] / steps / m.n_nodes:>10.2f}" for lv in args.levels), flush=True)
    print("# load average at end: " + " ".join(f"{v:.2f}" for v in os.getloadavg()))


if __name__ == "__main__":
    main()
