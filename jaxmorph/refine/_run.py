"""`jaxmorph refine PATTERN_DIR -o OUT`: refine a Turing pattern so that the printed two-material
tube matches the design target better than the pattern taken straight from the orientation
design.

The design variables are a rotation δ (rad, one per node, optionally Helmholtz-filtered) of the
fibre field that steers the reaction–diffusion system; the objective is the design problem's
target error (the arc-length `CentrelineTarget` of the C/S/3D-C cases' target curve,
`design.section_targets`, rebuilt on the pattern mesh: its RMS is the reported `rms_mm`; the
design stage itself scores with the curve objective, `design.tube_shape_objective`) of the
two-material Neo-Hookean tube at the design's own load case: the print's **matched load**
(`verify.matched_load`, the load at which the printed pattern bends as far as the design does
at its pressure, the rule `jaxmorph verify` compares them by), or `verify.default_pressure_kpa`
of the geometry when the pattern names no design that still exists. The load is held by
pressure, or, where the matched state lies near or past the print's pressure maximum (where a
slightly changed pattern has no equilibrium at that pressure), by the matched state's cavity
volume (`control="auto"`; `sensitivity.volume_equilibrium`, the pressure solved for).
Gradients by reverse-mode autodiff through the smooth threshold, the reaction–diffusion steps
and the implicit-differentiation VJP of the shell equilibrium (`PatternForward`); MMA
(`optim.MMA`, host loop with a checkpoint per iteration, `resume`).

The improvement is reported for the *printed* (0/1) pattern: before = the pattern directory's
own phase; after = the 50 % threshold (`turing.threshold`) of the refined field, and also of
that field run on to a steady state with the refined fibres (`steady`), each inflated with the
two Neo-Hookean materials (Newton from the print's matched state, not the smooth model).
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .. import io, linalg, materials, optim, sensitivity, shell, tube
from .._interrupt import first_line, is_interrupt, is_solve_failure
from ..design import CentrelineTarget, helmholtz_filter, problem_from_dict, section_targets
from ..design import DesignProblem
from ..mesh import TriMesh, node_normals
from ..turing import (RDResult, TuringModel, gershgorin_bound, model_from_metadata,
                      simulate, steady_residual, surface_operator, threshold, write_pattern)
from ..turing import padded_layout, pattern_from_state
from ..verify import (BEND_RULE_MIN_DEG, default_pressure_kpa, matched_load, pattern_design,
                      read_pattern, two_phase)
from ._forward import PatternForward, padded_stiffness, relaxed, value_and_grad

REFINE_FILE = "refine.json"
# Under pressure control a matched load where the print's pressure–volume slope has fallen below
# this fraction of its initial value is out of reach: measured on the quick C-shape print (1 410
# nodes), matched at 7.28 kPa (V/V0 = 1.63) with the slope at about 9 % of the initial one, the
# first MMA trial's Newton solve was still cutting back after 6 minutes. `control="auto"` holds
# the cavity volume there instead.
LIMIT_POINT_SLOPE = 0.25
CONTROLS = ("auto", "pressure", "volume")
CHECKPOINT = "refine_checkpoint.npz"


def target_objective(problem: DesignProblem, mesh: TriMesh) -> CentrelineTarget:
    """The design problem's centreline target on `mesh` (e.g. the refined pattern mesh):
    centroids of the wall's node rings against the target curve at their arc lengths."""
    g, o = problem.geometry, problem.objective
    if g["kind"] != "tube" or o["kind"] != "centreline":
        raise ValueError(f"refinement needs a tube with a centreline target (cases c-shape, "
                         f"s-shape, c-shape-3d, or a custom centreline objective); got geometry "
                         f"{g['kind']!r}, objective {o['kind']!r}")
    sec = tube.sections(mesh)  # raises naming the sets when the mesh has no 'wall'
    return CentrelineTarget(sec.weights, section_targets(o, g["length"], np.asarray(sec.s)))


def problem_of_pattern(meta: dict) -> DesignProblem:
    """The design problem behind a pattern directory (its design directory's `summary.json`)."""
    d = (meta.get("design") or {}).get("directory")
    path = Path(d) / "summary.json" if d else None
    if path is None or not path.is_file():
        raise ValueError("cannot find the design problem of this pattern (its design directory's "
                         f"summary.json: {path}); pass the case with --case or a --problem TOML")
    return problem_from_dict(json.loads(path.read_text())["problem"])


def build_forward(mesh: TriMesh, U, V, fibre, model: TuringModel, objective, *,
                  pressure=2e-3, thickness=1.0, stiff=materials.STIFF, soft=materials.SOFT,
                  t_relax=500.0, filter_radius=2.0, fraction=0.5, solver=None,
                  options=sensitivity.NewtonOptions(n_steps=4), volume_ratio=None
                  ) -> PatternForward:
    """Assemble a `PatternForward` for a pattern on `mesh` (mm).

    **Arguments:** `U`, `V` `(N,)` the steady pattern; `fibre` `(N, 3)` the design's fibres;
    `model` its `TuringModel`; `objective` `J(state, params)`; `pressure` (MPa) and `thickness`
    (mm) of the verification; `stiff`, `soft` materials; `t_relax` model time of the
    reaction–diffusion steps per evaluation; `filter_radius` (mm, 0 = none) of the Helmholtz
    filter on the rotation field; `fraction` stiff area; `solver` for the shell tangent (default
    `linalg.make_solver`); `options` Newton settings; `volume_ratio` (None: pressure control;
    else the cavity volume `V/V₀` > 1 the tube is inflated to, `pressure` then unused).
    """
    for name, v in (("pressure", pressure), ("thickness", thickness), ("t_relax", t_relax)):
        if not (np.isfinite(v) and v > 0):
            raise ValueError(f"{name} must be finite and > 0, got {v!r}")
    if not (np.isfinite(filter_radius) and filter_radius >= 0):
        raise ValueError(f"filter_radius must be ≥ 0 (mm), got {filter_radius!r}")
    if not 0 < fraction < 1:
        raise ValueError(f"fraction must lie in (0, 1), got {fraction!r}")
    if volume_ratio is not None and not (np.isfinite(volume_ratio) and volume_ratio > 1):
        raise ValueError(f"volume_ratio must be finite and > 1 (V/V0 of the inflated cavity), "
                         f"got {volume_ratio!r}")
    n = mesh.n_nodes
    f0 = np.asarray(fibre, float)
    if f0.shape != (n, 3) or not np.all(np.isfinite(f0)) or np.any(np.linalg.norm(f0, axis=1) == 0):
        raise ValueError(f"fibre must be finite non-zero vectors of shape ({n}, 3), got {f0.shape}")
    nrm = np.asarray(node_normals(mesh))
    f0 = f0 - np.sum(f0 * nrm, axis=1, keepdims=True) * nrm  # tangent, unit
    f0 /= np.linalg.norm(f0, axis=1, keepdims=True)
    op = surface_operator(mesh, f0, model)
    _, pos, _ = padded_layout(np.asarray(mesh.triangles), n)
    k = model.kinetics
    corners = jnp.asarray(mesh.element_points()) / model.length_unit
    Lu, Wu, Lv, Wv = model.diffusion.coefficients()
    # A step stable for every fibre rotation: the Gershgorin bound of the isotropic operator
    # with the longitudinal diffusivities bounds λ_max of every rotated one (see _forward).
    iso = padded_stiffness(corners, jnp.broadcast_to(jnp.eye(3), (n, 3, 3)), op.triangles,
                           jnp.asarray([Lu, Lu, Lv, Lv], jnp.float64), jnp.asarray(pos),
                           op.nbr.shape)
    bound = float(np.max(gershgorin_bound(eqx.tree_at(lambda o: o.stiff, op, iso))))
    dt = 0.9 * 2.0 / (bound + max(float(k.d_u), float(k.d_v)))
    smodel = shell.ShellModel.build(mesh, tube.boundary_conditions(mesh))
    params = smodel.init_params(two_phase(np.zeros(mesh.n_elements, int), stiff, soft),
                                thickness=thickness, pressure=pressure)
    solver = linalg.make_solver(smodel.pattern) if solver is None else solver
    filt = helmholtz_filter(mesh, float(filter_radius)).matrix if filter_radius > 0 else None
    x0 = jnp.stack([jnp.asarray(U, jnp.float64), jnp.asarray(V, jnp.float64)])
    if x0.shape != (2, n):
        raise ValueError(f"U and V must have shape ({n},), got {np.shape(U)}, {np.shape(V)}")
    return PatternForward(
        op=op, pos=jnp.asarray(pos), corners=corners,
        coefficients=jnp.asarray(model.diffusion.coefficients(), jnp.float64), kinetics=k,
        normals=jnp.asarray(nrm), fibre0=jnp.asarray(f0), x0=x0, dt=jnp.asarray(dt),
        filter_matrix=filt, params=params, shell_model=smodel, solver=solver, options=options,
        objective=objective, stiff=stiff, soft=soft,
        n_steps=int(np.ceil(t_relax / dt)), fraction=float(fraction),
        volume_ratio=None if volume_ratio is None else jnp.asarray(float(volume_ratio)))


def printed_error(fwd: PatternForward, phase, tip_ring, guess=None):
    """Inflate the 0/1 `phase (M,)` under `fwd`'s control (Newton from `guess`, a warm start as
    `PatternForward.equilibrium` takes, e.g. the print's matched state; else from scratch):
    `({J, rms_mm, bend_deg, pressure_kPa}, state)`."""
    p = eqx.tree_at(lambda q: q.material, fwd.params, two_phase(np.asarray(phase), fwd.stiff,
                                                                fwd.soft))
    st, warm = fwd.equilibrium(p, guess)
    pressure = p.pressure if fwd.volume_ratio is None else warm[1]
    J = float(fwd.objective(st, p))
    return {"J": J, "rms_mm": float(np.sqrt(2.0 * J)),
            "bend_deg": float(tube.bend_angle(st.x, p.X, tip_ring)),
            "pressure_kPa": 1e3 * float(pressure)}, st


class _Evaluations:
    """Host side of the objective: `(J, dJ/dz)` warm started from the current iterate's state,
    and a record of every evaluation (the best one is kept: MMA is not monotone).

    Under MMA every evaluation is the next iterate, so each starts from the previous one. Under
    GCMMA (`anchored`) the evaluations of one outer iteration are trials: each starts from the
    last accepted iterate's state (`accept`, the optimiser's per-iteration callback), never
    from another trial's, whose equilibrium may be another one than the iterate's (as in the
    design runner, `DesignEvaluator.value`)."""

    def __init__(self, fwd: PatternForward, progress, guess=None, anchored=False):
        self.fwd, self.guess, self.progress = fwd, guess, progress
        self.anchored = bool(anchored)
        self.records, self.best = [], None
        self._last = None  # (z bytes, state) of the last evaluation
        self.t0 = time.perf_counter()

    def accept(self, opt_state):
        """After an outer iteration: the accepted point's state is the next warm start."""
        if self._last is not None and self._last[0] == np.asarray(opt_state.x).tobytes():
            self.guess = self._last[1]
        return False

    def __call__(self, z):
        z = np.asarray(z, np.float64)
        f, g, state = value_and_grad(self.fwd, jnp.asarray(z), self.guess)
        self._last = (z.tobytes(), state)
        if not self.anchored or not self.records:  # (the first: the start point, an iterate)
            self.guess = state
        f = float(f)
        self.records.append((f, time.perf_counter() - self.t0))
        if self.best is None or f < self.best[0]:
            self.best = (f, np.array(z))
        if self.progress is not None:
            print(f"[refine] eval {len(self.records):3d}  J {f:10.4f}  (RMS "
                  f"{np.sqrt(2 * f):.3f} mm)  {self.records[-1][1]:7.1f} s",
                  file=self.progress, flush=True)
        return np.asarray(f, np.float64), np.asarray(g, np.float64)

    def objective(self, z):
        shapes = (jax.ShapeDtypeStruct((), jnp.float64), jax.ShapeDtypeStruct(z.shape, jnp.float64))
        return jax.pure_callback(self, shapes, z)


def refine_pattern(pattern_dir, out_dir, *, problem: DesignProblem | None = None,
                   pressure_kpa=None, thickness=1.0, ratio=None, iterations=15,
                   max_angle_deg=45.0, move=0.1, t_relax=500.0, filter_radius=2.0, steady=True,
                   method="mma", control="auto", resume=False, progress=sys.stderr) -> dict:
    """Refine a pattern directory; write the refined pattern directory `out_dir`.

    **Arguments:** `pattern_dir` (from `jaxmorph pattern`); `problem` the design problem
    (default: read from the pattern's design directory); `pressure_kpa` (default None: as
    `jaxmorph verify`, `verify.default_pressure_kpa` of the geometry), `thickness` (mm),
    `ratio` (stiff/soft modulus ratio, None = the S7 presets) of the verification; `iterations`
    MMA iterations; `max_angle_deg` bound on |δ|; `move` MMA move limit (fraction of the
    bound range); `t_relax` model time of reaction–diffusion per evaluation; `filter_radius`
    (mm); `steady` also run the refined field to a steady state and report its printed error;
    `method` `"mma"` or `"gcmma"` (conservative inner loop: monotone, more evaluations);
    `control` how the load is held (`CONTROLS`: `"pressure"`; `"volume"`, the matched state's
    cavity volume, pressure solved for; `"auto"`, volume where the matched state lies near or
    past the print's pressure maximum — `verification_load`); `resume` continue from
    `out_dir/refine_checkpoint.npz`.

    **Writes** a pattern directory (`turing.write_pattern`: `pattern.npz`/`.vtu` with U, V,
    phase, the refined `fibre` and `rotation_deg`, `pattern_unrolled.png`, `s5_histogram.png`,
    `stats.json` with `refined`; readable by `jaxmorph verify` and `jaxmorph export`), plus
    `before_after.png` (printed phase before/after), `history.csv`, `history.png`,
    `refine.json`. **Returns** the summary dict.
    """
    t_start = time.perf_counter()
    io.check_output_dir(out_dir)  # before any work
    if int(iterations) != iterations or iterations < 1:
        raise ValueError(f"iterations must be an integer ≥ 1, got {iterations!r}")
    if not 0 < max_angle_deg <= 90:
        raise ValueError(f"max_angle_deg must lie in (0, 90], got {max_angle_deg!r}")
    if not 0 < move <= 1:
        raise ValueError(f"move must lie in (0, 1], got {move!r}")
    if method not in ("mma", "gcmma"):
        raise ValueError(f"method must be 'mma' or 'gcmma', got {method!r}")
    _check_control(control)
    if control == "volume" and pressure_kpa is not None:
        raise ValueError("control='volume' holds the matched state's cavity volume: it needs "
                         "the matched load, not a given pressure (drop --pressure, or use "
                         "control='pressure')")
    mesh, U, phase0, fibre, meta = read_pattern(pattern_dir)
    V = np.asarray(_read_V(pattern_dir, mesh.n_nodes))
    problem = problem_of_pattern(meta) if problem is None else problem
    objective = target_objective(problem, mesh)
    model = model_from_metadata(meta)
    stiff, soft = materials.STIFF, materials.SOFT
    if ratio is not None:
        if not (np.isfinite(ratio) and ratio > 0):
            raise ValueError(f"ratio must be > 0, got {ratio!r}")
        soft = stiff.scaled(1.0 / float(ratio))
    fraction = float((meta.get("threshold") or {}).get("target_fraction", 0.5))
    if pressure_kpa is not None and not (np.isfinite(pressure_kpa) and pressure_kpa > 0):
        raise ValueError(f"pressure_kpa must be > 0, got {pressure_kpa!r}")
    out = Path(out_dir)
    say = (lambda s: print(f"[refine] {s}", file=progress, flush=True)) if progress else (lambda s: None)
    load = verification_load(mesh, phase0, meta, thickness=thickness, stiff=stiff, soft=soft,
                             pressure_kpa=pressure_kpa, control=control, progress=say)
    pressure_kpa = load["pressure_kPa"]
    fwd = build_forward(mesh, U, V, fibre, model, objective, pressure=pressure_kpa * 1e-3,
                        thickness=thickness, stiff=stiff, soft=soft, t_relax=t_relax,
                        filter_radius=filter_radius, fraction=fraction,
                        volume_ratio=load["volume_ratio"] if load["control"] == "volume" else None)
    tip = tube.tip_ring(mesh)
    out.mkdir(parents=True, exist_ok=True)

    guess = load.get("guess")  # the print's matched state: solves stay on its branch
    before, _ = printed_error(fwd, phase0, tip, guess)
    say(f"printed pattern before: J {before['J']:.4f}, centreline RMS {before['rms_mm']:.3f} mm, "
        f"bend {before['bend_deg']:.2f}°  ({fwd.n_steps} RD steps per evaluation)")
    ev = _Evaluations(fwd, progress, guess, anchored=method == "gcmma")
    lim = np.radians(max_angle_deg)
    try:
        sol = optim.minimize(ev.objective, jnp.zeros(mesh.n_nodes), -lim, lim, jac=True,
                             method=method, max_iter=int(iterations), loop="host",
                             callback=ev.accept if ev.anchored else None,
                             checkpoint=out / CHECKPOINT, checkpoint_every=1, resume=resume,
                             options={"move": float(move)})
    except Exception as e:
        if is_interrupt(e) or not is_solve_failure(e):
            raise
        held = (f"at V/V0 = {load['volume_ratio']:.4g}" if load["control"] == "volume" else
                f"at {pressure_kpa:.4g} kPa")
        if not ev.records:  # the unchanged pattern: no design step to blame
            raise RefineSolveError(
                f"the smooth two-material model of the unchanged pattern has no equilibrium "
                f"{held} on the print's branch ({first_line(e)}): the matched state lies too "
                "close to a limit of the print's path (its pressure maximum or a fold of its "
                "volume) for the smooth model; refine at a lower load (--pressure)") from None
        raise RefineSolveError(
            f"the shell equilibrium of refinement evaluation {len(ev.records) + 1} (the smooth "
            f"two-material model, {held}) did not converge ({first_line(e)}); "
            f"{len(ev.records)} evaluations done, the checkpoint is {out / CHECKPOINT} "
            "(--resume continues from it); try a smaller --move, or a lower load (--pressure)"
        ) from None
    z = jnp.asarray(ev.best[1] if ev.best is not None else sol.x)  # MMA is not monotone
    x = relaxed(fwd, z)
    fib = np.asarray(fwd.fibres(z))
    op = surface_operator(mesh, fib, model)  # the refined field's operator, as the pattern stage
    res = RDResult(U=np.asarray(x[0]), V=np.asarray(x[1]), t=float(t_relax),
                   steps=fwd.n_steps, dt=float(fwd.dt), scheme="explicit", solver=None,
                   residual=float(steady_residual(op, model.kinetics, x)), converged=False, diverged=False)
    run = pattern_from_state(mesh, fib, op, res, model, fraction)
    after, _ = printed_error(fwd, np.asarray(run["thresholded"].phase), tip, guess)
    say(f"printed pattern after:  J {after['J']:.4f}, centreline RMS {after['rms_mm']:.3f} mm, "
        f"bend {after['bend_deg']:.2f}°")
    summary = {"pattern": str(pattern_dir), "case": problem.name, "nodes": mesh.n_nodes,
               "triangles": mesh.n_elements, "pressure_kPa": float(pressure_kpa),
               "pressure_source": load["source"], "matched": load.get("matched"),
               "control": load["control"], "volume_ratio": load.get("volume_ratio"),
               "thickness_mm": float(thickness), "modulus_ratio": float(stiff.C10 / soft.C10),
               "method": method, "iterations": int(sol.iterations),
               "evaluations": len(ev.records),
               "max_angle_deg": float(max_angle_deg), "move": float(move),
               "t_relax": float(t_relax), "rd_steps_per_evaluation": fwd.n_steps,
               "rd_dt": float(fwd.dt), "filter_radius_mm": float(filter_radius),
               "smooth_J_initial": ev.records[0][0] if ev.records else None,
               "smooth_J_best": ev.best[0] if ev.best else None,
               "before": before, "after": after,
               "improvement_rms": 1.0 - after["rms_mm"] / before["rms_mm"],
               "rotation_deg_max": float(np.degrees(np.max(np.abs(fwd.rotation(z))))),
               "rotation_deg_rms": float(np.degrees(np.sqrt(np.mean(fwd.rotation(z) ** 2))))}
    if steady:
        steady_res = simulate(op, model.kinetics, x, t_max=5000.0, t_min=0.0, tol=1e-5)
        th_s = threshold(steady_res.U, op, fraction)
        st_err, _ = printed_error(fwd, np.asarray(th_s.phase), tip, guess)
        summary["after_steady"] = {**st_err, "t": steady_res.t,
                                   "converged": steady_res.converged,
                                   "residual": steady_res.residual}
        say(f"refined field run to steady state (t = {steady_res.t:g}): centreline RMS "
            f"{st_err['rms_mm']:.3f} mm, bend {st_err['bend_deg']:.2f}°")
    _write(out, run, model, meta, np.asarray(fwd.rotation(z)), phase0, ev.records, summary)
    summary["seconds"] = round(time.perf_counter() - t_start, 2)
    io.write_text(out / REFINE_FILE, json.dumps(summary, indent=2))
    return summary


def _check_control(control):
    if control not in CONTROLS:
        raise ValueError(f"control must be one of {', '.join(map(repr, CONTROLS))}, got "
                         f"{control!r}")


class RefineSolveError(ValueError):
    """An evaluation's shell equilibrium did not converge; the message says which, at what
    load, and where the checkpoint is."""


def verification_load(mesh, phase, meta, *, thickness=1.0, stiff=materials.STIFF,
                      soft=materials.SOFT, pressure_kpa=None, control="auto",
                      progress=None) -> dict:
    """The load refinement inflates the print at, and how it is held. **Returns**
    `{"pressure_kPa", "source", "control"}` (+ `"volume_ratio"`, `"matched"`, the
    `verify.Match` summary, and `"guess"`, the warm start of `printed_error` /
    `PatternForward.equilibrium` at the print's matched state, for a matched load): `pressure_kpa` when given (source `"given"`,
    pressure control); else the print's matched load (`verify.matched_load` against
    `verify.pattern_design(meta)`, source `"matched"`), the load at which the printed `phase`
    bends as far as the design at its own load case; else (no design recorded, or it no longer
    exists) `default_pressure_kpa` of the geometry (source `"geometry"`, pressure control).

    `control` (`CONTROLS`) for a matched load: `"pressure"` holds its pressure, and refuses
    (`ValueError`: pass a pressure) a matched state past the print's pressure maximum or near it
    (path slope below `LIMIT_POINT_SLOPE` of the initial one), which pressure control cannot
    reach; `"volume"` holds its cavity volume `V/V₀`; `"auto"` holds the pressure where it can,
    the volume otherwise. A matched state past a fold of the print's volume (reached by arc
    length only) is refused under either control. `progress(str)` gets one line per decision."""
    say = progress if progress is not None else (lambda s: None)
    _check_control(control)
    if pressure_kpa is not None:
        return {"pressure_kPa": float(pressure_kpa), "source": "given", "control": "pressure"}
    target = pattern_design(meta)
    if target is None:
        p = default_pressure_kpa(mesh, thickness, soft)
        say(f"no design to match (the pattern names none that still exists): refining at "
            f"{p:.3g} kPa, mu_soft t / R of the geometry (--pressure to choose)")
        return {"pressure_kPa": p, "source": "geometry", "control": "pressure"}
    if abs(float(target[3])) < BEND_RULE_MIN_DEG:
        say(f"finding the print's state closest to the design's shape (its tip turns only "
            f"{target[3]:.2f}° at {target[4]:g} kPa: the shape rule)")
    else:
        say(f"finding the print's matched load (volume control until it bends "
            f"{target[3]:.2f}° as the design does at {target[4]:g} kPa)")
    m = matched_load(mesh, phase, target, thickness=thickness, stiff=stiff, soft=soft,
                     progress=lambda s: say(f"  {s}"))
    L = float(np.ptp(np.asarray(target[0]), axis=0).max())
    where = f"{m.load_kPa:.3g} kPa, V/V0 = {m.volume_ratio:.3f}"
    if m.past_volume_fold:
        raise ValueError(f"the print's matched state ({where}) lies past a fold of its cavity "
                         "volume (reached by arc length only): neither pressure nor volume "
                         "control reaches it; pass a pressure (--pressure) below the fold")
    flat = m.reached and m.path_stiffness_ratio < LIMIT_POINT_SLOPE
    out = {"pressure_kPa": m.load_kPa, "source": "matched", "matched": m.summary(L),
           "volume_ratio": m.volume_ratio}
    if control == "pressure" and m.past_pressure_maximum:
        what = ("comes closest to the design's shape only" if m.rule == "shape" else
                f"bends as far as the design ({m.design_bend_deg:.2f}°) only" if m.reached else
                f"never bends as far as the design ({m.design_bend_deg:.2f}°); its largest bend, "
                f"{m.bend_deg:.2f}°, lies")
        raise ValueError(f"the print {what} past its pressure maximum ({where}): pressure "
                         "control cannot reach that state; use control='volume' (--control "
                         "volume) or pass a pressure (--pressure) below the maximum")
    if control == "pressure" and flat:
        raise ValueError(
            f"the print's matched load ({where}) lies on the flat top of its pressure–volume "
            f"path (dp/dV there is {100 * m.path_stiffness_ratio:.0f} % of its initial value: a "
            "pressure maximum is near), where pressure control is ill-conditioned (a small "
            "change of the pattern has no equilibrium at that pressure); use control='volume' "
            "(--control volume) or pass a lower pressure (--pressure, [refine] pressure_kpa)")
    use_volume = control == "volume" or m.past_pressure_maximum or flat
    out["control"] = "volume" if use_volume else "pressure"
    # the converged path state nearest the match: the refinement's solves start there, on the
    # print's own branch (near a pressure maximum or a fold, a solve from the undeformed state
    # may find another equilibrium at the same volume, or none)
    out["guess"] = ((m.state, jnp.asarray(1e-3 * m.state_pressure_kPa)) if use_volume
                    else m.state)
    how = (f"holding its cavity volume V/V0 = {m.volume_ratio:.3f}" if use_volume else
           f"holding its pressure {m.load_kPa:.3g} kPa")
    if control == "auto" and use_volume:
        how += (" (past the print's pressure maximum" if m.past_pressure_maximum else
                f" (dp/dV there is {100 * m.path_stiffness_ratio:.0f} % of its initial value, "
                "a pressure maximum near") + ": pressure control could not hold it)"
    if m.reached:
        say(f"matched load {where}: print vs design RMS {m.rms_mm:.3f} mm there; refining "
            f"{how}")
    elif m.rule == "shape":
        say(f"the print came ever closer to the design's shape up to the end of its path: "
            f"refining at its last state ({where}, RMS {m.rms_mm:.3f} mm), {how}")
    else:
        say(f"the print never bends as far as the design (at most {m.bend_deg:.2f}° of "
            f"{m.design_bend_deg:.2f}°): refining at the load of its largest bend ({where}), "
            f"{how}")
    return out


def _read_V(pattern_dir, n):
    from ..io import load_bundle

    b = load_bundle(Path(pattern_dir) / "pattern.npz")
    if "V" not in b.fields or np.shape(b.fields["V"]) != (n,):
        raise ValueError(f"{pattern_dir}/pattern.npz: missing the inhibitor field 'V' ({n},)")
    return b.fields["V"]


def _write(out, run, model, meta, rot, phase0, records, summary):
    """The refined pattern directory (`turing.write_pattern` of the `pattern_from_state` dict
    `run`, with the rotation field), the history and the before/after figure."""
    extra = {k: v for k, v in meta.items()
             if k not in ("kind", "model", "threshold", "time_stepping", "steps", "s5")}
    write_pattern(out, run, model, {**extra, "refined": summary},
                  point_fields={"rotation_deg": np.degrees(rot)})
    f = np.array([r[0] for r in records])
    with io.atomic_path(out / "history.csv") as tmp:
        np.savetxt(tmp, np.column_stack([np.arange(1, len(f) + 1), f,
                                         np.sqrt(2 * f), [r[1] for r in records]]),
                   delimiter=",", header="evaluation,J_smooth_mm2,rms_mm,wall_s", comments="",
                   fmt="%.8g")
    _plots(out, run["mesh"], phase0, np.asarray(run["thresholded"].phase), f, summary)


def _plots(out, mesh, phase0, phase, f, summary):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.tri import Triangulation

    fig, ax = plt.subplots(figsize=(5, 3.5))
    ax.plot(np.arange(1, len(f) + 1), np.sqrt(2 * f), "o-", label="smooth model")
    for key, style in (("before", "k--"), ("after", "g-")):
        ax.axhline(summary[key]["rms_mm"], ls=style[1:], color=style[0],
                   label=f"printed, {key}: {summary[key]['rms_mm']:.2f} mm")
    ax.set_xlabel("evaluation")
    ax.set_ylabel("centreline RMS error (mm)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    io.save_figure(fig, out / "history.png", dpi=120)
    plt.close(fig)
    if mesh.uv is None:
        return
    uv = np.asarray(mesh.uv)
    tri = np.asarray(mesh.triangles)
    span = np.ptp(uv, axis=0)
    mask = np.any(np.ptp(uv[tri], axis=1) > 0.5 * span, axis=1)
    t = Triangulation(uv[:, 0], uv[:, 1], tri, mask=mask)
    fig, axes = plt.subplots(2, 1, figsize=(8, 6))
    for ax, ph, title in ((axes[0], phase0, f"before: RMS {summary['before']['rms_mm']:.2f} mm"),
                          (axes[1], phase, f"refined: RMS {summary['after']['rms_mm']:.2f} mm")):
        ax.tripcolor(t, facecolors=np.asarray(ph, float), cmap="Greys", vmin=0, vmax=1)
        ax.set_title(f"stiff phase (black), {title}", fontsize=9)
        ax.set_aspect("equal")
    fig.tight_layout()
    io.save_figure(fig, out / "before_after.png", dpi=130)
    plt.close(fig)
