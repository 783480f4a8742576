"""Batched designs: problems of one shape, differing in their numbers, in one vmapped program.

`solve_batch(problems)` stacks the `solve_compiled` set-ups of problems that share a mesh,
objective kind, parameterisation, optimiser and stopping rules, and differ in loads, targets,
materials or start designs, along a leading axis: one compiled `jax.vmap` of the whole design
loop (each member its own MMA iterates, Newton solves and warm starts), its batch axis split
over the devices when there are several (`jaxmorph._sharding`, as the sweeps). `run_batch` writes each
member's design directory (the files of `run_design`, so `jaxmorph pattern` reads any of them)
and `batch.json`; the command line's `jaxmorph design CASE --batch FILE`.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp

from .. import io, optim
from .._sharding import device_mesh, gather, padded, place
from ..mesh import estimated_nodes
from ._problem import DesignProblem, check_problem_size
from ._run import DesignEvaluator, solve_compiled, write_outputs


def _parts(design):
    return eqx.partition((design.fun, design.lower, design.upper), eqx.is_array)


def _solve_one(opt, stop, static, arrays, x0):
    fun, lower, upper = eqx.combine(arrays, static)
    return optim.solve(opt, fun, x0, lower, upper, stop)


# module level: every batch of the same shape and settings reuses one compiled program
_solve_stacked = eqx.filter_jit(
    lambda opt, stop, static, arrays, x0: jax.vmap(
        lambda a, x: _solve_one(opt, stop, static, a, x))(arrays, x0))


def solve_batch(problems, solver="dense", starts=None, devices=None, shard=None):
    """Several designs in one vmapped program: problems of the same shape (mesh, objective
    kind, parameterisation, optimiser and stopping rules) that differ in their numbers — loads,
    targets, materials, start designs — each its own MMA loop with its own warm starts
    (`solve_compiled`'s, stacked along a leading axis B).

    **Arguments:** `problems` (a sequence of `DesignProblem`); `solver` a jittable backend
    name (`"dense"`, `"klu"`); `starts` optional `(B, N·k)` start designs (default each
    problem's own); `devices` (default `jax.devices()`) and `shard` (default: when there is
    more than one device): the batch axis split over the devices (`NamedSharding` on a 1-D
    mesh, padded to a multiple of the device count by repeating the last design, the padding
    dropped from the result), as `jaxmorph.sweep` does.

    **Returns:** `(run, setups)`: `run()` the batched design (an `optim.Solution` whose leaves
    have a leading axis B; compiled on the first call), and the `DesignSetup`s. A problem whose
    shape or fixed settings differ from the first one's is refused with a `ValueError` naming
    it and what differs.
    """
    problems = list(problems)
    if not problems:
        raise ValueError("solve_batch: no problems")
    built = [solve_compiled(p, solver) for p in problems]
    designs, setups = [b[0] for b in built], [b[1] for b in built]
    arrays0, static0 = _parts(designs[0])
    for i, d in enumerate(designs[1:], start=1):
        arrays, static = _parts(d)
        what = None
        if not (eqx.tree_equal(d.optimiser, designs[0].optimiser)
                and eqx.tree_equal(d.stopping, designs[0].stopping)):
            what = "optimiser or stopping rules ([optimiser])"
        elif jax.tree.structure(arrays) != jax.tree.structure(arrays0) or any(
                a.shape != b.shape or a.dtype != b.dtype
                for a, b in zip(jax.tree.leaves(arrays), jax.tree.leaves(arrays0))):
            what = (f"shape: mesh, objective kind or parameterisation ({setups[i].n_nodes} "
                    f"nodes × {setups[i].n_vars} variables against {setups[0].n_nodes} × "
                    f"{setups[0].n_vars}, or the objective's terms)")
        elif not eqx.tree_equal(static, static0):
            what = "fixed settings (boundary conditions, weights, Newton options, warm starts)"
        if what is not None:
            raise ValueError(f"solve_batch: problem {i} differs from problem 0 in its {what}; "
                             "a batch shares one compiled program (run the others separately)")
    shape = (len(problems),) + setups[0].x0.shape
    x0 = jnp.stack([su.x0 for su in setups]) if starts is None else jnp.asarray(starts, jnp.float64)
    if x0.shape != shape:
        raise ValueError(f"solve_batch: starts must have shape {shape}, got {x0.shape}")
    stacked = jax.tree.map(lambda *a: jnp.stack(a), *[_parts(d)[0] for d in designs])
    opt, stop = designs[0].optimiser, designs[0].stopping
    dm = batch_mesh(devices, shard)
    if dm is None:
        return (lambda: _solve_stacked(opt, stop, static0, stacked, x0)), setups
    B, Bp = len(problems), padded(len(problems), dm)

    def pad(a):
        return jnp.concatenate([a, jnp.repeat(a[-1:], Bp - B, axis=0)]) if Bp > B else a

    stacked_d = place(jax.tree.map(pad, stacked), dm, batched=True)
    x0_d = place(pad(x0), dm, batched=True)

    def run():
        out = _solve_stacked(opt, stop, static0, stacked_d, x0_d)
        return jax.tree.map(lambda v: jnp.asarray(gather(v)[:B]), out)

    return run, setups


def batch_mesh(devices=None, shard=None):
    """The device mesh a batch is split over, or None for one device (`shard` False, or None
    with a single device): the rule of `solve_batch` and `run_batch`."""
    dm = device_mesh(devices)
    return dm if (shard or (shard is None and dm.devices.size > 1)) else None


def default_batch_solver(problem: DesignProblem) -> str:
    """Dense LU while its factorisation is cheap (up to ≈ 2 000 DOFs, 400 nodes), else KLU:
    the jittable backends a batch can use (from the geometry, before building a mesh)."""
    return "dense" if 5.0 * estimated_nodes(problem.geometry) <= 2000 else "klu"


def run_batch(problems, out_dir, *, labels=None, solver=None, progress=sys.stderr,
              devices=None, shard=None) -> dict:
    """Run `solve_batch(problems)` and write every member's design directory
    `out_dir/<label>/` (`run_design`'s files at the member's final iterate: `design.npz`,
    `orientation.vtu`, `deformed.vtu`, `history.csv`, plots, `summary.json`) and
    `out_dir/batch.json` (per member: label, objective, iterations, bend angle; wall and CPU
    seconds of the batch, seconds per design).

    **Arguments:** `problems`; `out_dir`; `labels` (directory names, default `00`, `01`, …);
    `solver` (`"dense"`, `"klu"`; default `default_batch_solver`); `progress`
    (a text stream or None); `devices`, `shard` as in `solve_batch` (by default the batch is
    split over all devices when there are several).

    Before any computation: the output directory must be writable and every problem must fit
    in memory. No checkpoints: a batch is one compiled program (a single design checkpoints
    through `run_design` or `CompiledDesign.chunks`).
    """
    problems = list(problems)
    labels = [f"{i:02d}" for i in range(len(problems))] if labels is None else list(labels)
    if len(labels) != len(problems) or len(set(labels)) != len(labels):
        raise ValueError(f"run_batch: need {len(problems)} distinct labels, got {labels}")
    out = Path(out_dir)
    io.check_output_dir(out)
    for p in problems:
        check_problem_size(p)
    t0, c0 = time.perf_counter(), time.process_time()
    say = (lambda m: print(m, file=progress, flush=True)) if progress is not None else (lambda m: None)
    solver = default_batch_solver(problems[0]) if solver is None else solver
    run, setups = solve_batch(problems, solver, devices=devices, shard=shard)
    dm = batch_mesh(devices, shard)
    n_dev = 1 if dm is None else dm.devices.size
    say(f"[batch] {len(problems)} designs, {setups[0].n_nodes} nodes each, solver {solver}, "
        f"{n_dev} device(s): one compiled program (no per-iteration progress)")
    sols = jax.block_until_ready(run())
    seconds, cpu = time.perf_counter() - t0, time.process_time() - c0
    say(f"[batch] done in {seconds:.1f} s ({cpu:.1f} s CPU); writing {out}/<label>/")
    rows = []
    for i, (p, su, label) in enumerate(zip(problems, setups, labels)):
        sol = jax.tree.map(lambda a: a[i], sols)
        ev = DesignEvaluator(p, solver=su.solver)
        ev.warm_start = False
        f0, _ = ev.value_and_grad(su.x0)  # the batch's first evaluation (a cold solve)
        st0 = ev.last
        st = sol.state.ev.aux[0]  # the member's own equilibrium at its final iterate
        d = out / label
        d.mkdir(parents=True, exist_ok=True)
        s = write_outputs(p, ev, sol.x, st, st0, sol, float(f0), float(sol.f), d,
                          seconds / len(problems))
        s["batch"] = {"label": label, "size": len(problems), "seconds": seconds}
        io.write_json(d / "summary.json", s, default=float)
        rows.append({"label": label, "objective_initial": float(f0), "objective": float(sol.f),
                     "iterations": int(sol.iterations), "converged": bool(sol.converged),
                     **{k: s[k] for k in ("bend_angle_deg", "centreline_rms_error_mm",
                                          "saddle_amplitude_mm") if k in s}})
    summary = {"designs": rows, "size": len(problems), "solver": solver, "n_devices": n_dev,
               "seconds": seconds,
               "cpu_seconds": cpu, "seconds_per_design": seconds / len(problems)}
    io.write_json(out / "batch.json", summary, default=float)
    return summary
