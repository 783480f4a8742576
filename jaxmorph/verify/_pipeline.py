"""`jaxmorph verify DIR -o OUT`: inflate the two-material pattern and compare with the design.

From a pattern directory (`pattern.npz`: the design mesh, nodal `U`, element `phase` (1 = stiff),
`fibre`; written by `jaxmorph pattern`):

1. optionally refine the mesh (`refine` midpoint subdivisions, `turing.subdivide`): the nodal
   `U` is interpolated linearly to the new nodes and each child triangle takes the phase of its
   mean `U` against the pattern's threshold level, so refinement sharpens the stripe edges
   instead of copying the parent's phase;
2. assign the two Neo-Hookean materials per element (`two_phase`: seed S7 presets, or the S10
   study's pair `stiff`, `stiff / ratio`);
3. inflate by pressure control (Newton with cutbacks) or volume control (`inflate_volume`,
   passes pressure maxima) to the requested pressure and record the S8 bend angle per step;
4. the orientation design at the same pressures (in the design stage's law: the anisotropic SVK
   composite or the print laminate; `a = n⊗n` from the pattern's `fibre` field, on the same
   mesh) and the shape difference (RMS / max node distance, bend-angle difference);
5. the print against the design's own deformed shape at the **matched load**: the print's load
   of equal S8 bend angle (`_match`; volume control stops once the print bends that far), with
   the pointwise RMS / max distance of the two surfaces there (`summary["matched"]`,
   `matched.vtu`) and both bend curves against load / matched load (`bend_normalised.png`).

Outputs: `bend_angle.csv` (pressure, bend angle, cavity volume ratio V/V₀, design bend angle,
shape difference), `bend_angle.png`, `shapes.pvd` + `shape_XXXX.vtu` (deformed pattern
shapes with the phase and displacement), `design_XXXX.vtu`, `summary.json`.
"""

from __future__ import annotations

import dataclasses

import json
import time
from pathlib import Path
from typing import NamedTuple
from xml.sax.saxutils import quoteattr

import jax.numpy as jnp
import numpy as np

from .. import materials, shell, tube
from ..linalg import check_memory, shell_memory
from ..io import atomic_path, check_output_dir, load_bundle, save_figure, write_mesh, write_text
from ..mesh import TriMesh, triangle_areas, unique_edges
from ._control import inflate_volume
from ._match import design_on_print
from ..shell import StripeLaminate, two_phase

PATTERN_FILE = "pattern.npz"


def read_pattern(directory):
    """`(mesh, U (N,), phase (M,), fibre (N, 3), metadata)` of a pattern directory; `ValueError`
    naming the file and field when something is missing or malformed."""
    d = Path(directory)
    path = d / PATTERN_FILE
    if not d.is_dir() or not path.exists():
        raise ValueError(f"{d}: not a pattern directory (expected {PATTERN_FILE}, written by "
                         "'jaxmorph pattern')")
    b = load_bundle(path)
    need = {"U": (b.mesh.n_nodes,), "phase": (b.mesh.n_elements,), "fibre": (b.mesh.n_nodes, 3)}
    for k, shape in need.items():
        if k not in b.fields:
            raise ValueError(f"{path}: missing field {k!r} (found {sorted(b.fields)})")
        if np.shape(b.fields[k]) != shape:
            raise ValueError(f"{path}: field {k!r} must have shape {shape}, got "
                             f"{np.shape(b.fields[k])}")
    phase = np.asarray(b.fields["phase"]).astype(np.int64)
    if not np.all(np.isin(phase, (0, 1))):
        raise ValueError(f"{path}: field 'phase' must be 0 (soft) / 1 (stiff)")
    return b.mesh, np.asarray(b.fields["U"], float), phase, np.asarray(b.fields["fibre"], float), b.metadata


def refine_pattern(mesh: TriMesh, U, phase, fibre, level):
    """One midpoint subdivision of the pattern: `(mesh, U, phase, fibre)` on the finer mesh.
    Children take phase 1 where their mean interpolated `U` exceeds `level`; `level=None` copies
    the parent's phase."""
    from ..turing import subdivide

    tri = np.asarray(mesh.triangles, np.int64)
    edges, _, _ = unique_edges(tri)
    m2, f2 = subdivide(mesh, fibre)
    U2 = np.concatenate([U, 0.5 * (U[edges[:, 0]] + U[edges[:, 1]])])
    if level is None:
        ph2 = np.repeat(phase, 4)
    else:
        ph2 = (U2[np.asarray(m2.triangles)].mean(1) > level).astype(np.int64)
    return m2, U2, ph2, np.asarray(f2)


def _fibre_tensors(fibre):
    f = fibre / np.linalg.norm(fibre, axis=1, keepdims=True)
    return jnp.asarray(np.einsum("ni,nj->nij", f, f))


class InflationStopped(ValueError):
    """Pressure control could not reach the requested pressure. `partial` is what
    `inflate_pattern` returns for the converged part of the path, `(pressures, states, bend,
    model, params)` (no states when the first step failed)."""

    def __init__(self, message, partial):
        super().__init__(message)
        self.partial = partial


def inflate_pattern(mesh, phase, pressures, *, thickness=1.0, stiff=materials.STIFF,
                    soft=materials.SOFT, control="pressure", max_volume_ratio=3.0, progress=None,
                    until_bend_deg=None, until=None):
    """Inflate the two-material tube. **Returns** `(pressures (MPa), states, bend (deg))` for the
    converged steps (pressure control stops at the last converged step if a pressure maximum is
    met, raising `InflationStopped` with that part of the path; volume control follows the
    path past it until the largest requested pressure — or, with `until_bend_deg`, the first
    state bent at least that far, at any pressure (the requested pressures then only size the
    first step: a print whose pressure maximum lies below the design's bend is followed through
    it; likewise with `until`, a `ShellState -> bool` asked once per converged state in order,
    e.g. `ShapeStop`) — or the cavity volume `max_volume_ratio · V₀`, whichever comes first). Where a volume
    step fails to converge (a fold of the volume) the path goes on by arc length from the last
    converged state (`_follow_arclength`: until the same ends, or the bend falls
    `BEND_DROP_DEG` below its largest value, or an arc-length step fails); the states so far
    are returned, not lost."""
    model = shell.ShellModel.build(mesh, tube.boundary_conditions(mesh))
    law = two_phase(phase, stiff, soft)
    tip = tube.tip_ring(mesh)
    pressures = np.asarray(pressures, float)
    pmax = float(pressures.max())
    params = model.init_params(law, thickness=thickness, pressure=pmax)
    X = params.X
    if control == "pressure":
        # three halvings per step, not ten: past a pressure maximum every halving is a
        # failed 30-iteration attempt (minutes on a print), and the path there is kept anyway
        res = shell.solve(model, params, load_factors=pressures / pmax, keep_states=True,
                          progress=progress, throw=False, max_cutbacks=3)
        states, lams = res.states, res.load_factors
        ps = [pmax * l for l in lams]
        if not res.converged:
            reason = str(res.reason).splitlines()[0] if str(res.reason).strip() else "no convergence"
            where = (f"after {1e3 * ps[-1]:.4g} kPa" if states else
                     f"at the first step ({1e3 * pressures[0]:.4g} kPa)")
            bend = [float(tube.bend_angle(s.x, X, tip)) for s in states]
            raise InflationStopped(
                f"pressure control stopped {where} of {1e3 * pmax:.4g} kPa ({reason}); a pressure "
                "maximum? use control='volume' (--control volume)",
                (np.asarray(ps), states, np.asarray(bend), model, params))
    elif control == "volume":
        # Volume steps sized from a first pressure-controlled step (the initial compliance).
        small = shell.solve(model, params, load_factors=[pressures[0] / pmax])
        from ._control import cavity_volume

        V0 = float(cavity_volume(mesh.triangles, X))
        v1 = float(cavity_volume(mesh.triangles, small.state.x)) / V0
        ps, states = [float(pressures[0])], [small.state]
        state, dv = small.state, v1 - 1.0
        vr = v1
        bent = lambda st: float(tube.bend_angle(st.x, X, tip))  # noqa: E731
        open_ended = until_bend_deg is not None or until is not None
        while ((open_ended or ps[-1] < pmax) and vr + dv <= max_volume_ratio
               and len(ps) < 200):
            if until_bend_deg is not None and bent(state) >= until_bend_deg:
                break
            if until is not None and until(state):
                break
            vr = vr + dv
            try:
                # one halving of at most 12 iterations, not eight of 25: a step that fails
                # near a fold of the volume is handed to arc length below, and failing
                # attempts are the expensive part (converged volume steps take 3–6)
                path = inflate_volume(model, params, [vr], state=state, pressure=ps[-1],
                                      max_cutbacks=VOLUME_CUTBACKS, max_iter=VOLUME_ITERATIONS)
            except Exception as e:  # noqa: BLE001 - keep the converged part of the path
                # a cut-back step may have converged part of the way: keep that state too
                part = getattr(e, "last_state", None)
                t_part = getattr(e, "last_load_factor", None)
                if part is not None and t_part is not None and t_part > vr - dv + 1e-9:
                    states.append(part[0])
                    ps.append(float(part[1]))
                if progress is not None:
                    progress(f"volume control stopped at V/V0 = {vr:.4f} (kept the path to "
                             f"{t_part if t_part is not None else vr - dv:.4f}): "
                             f"{str(e).splitlines()[0]}; following the path by arc length")
                # the volume turns back here (a fold in V) or the path is too curved: go on by
                # arc length from the last converged state, in the direction it came from
                _follow_arclength(model, params, states, ps, bent, until_bend_deg, pmax,
                                  max_volume_ratio, progress, stop=until)
                break
            state = path.states[-1]
            ps.append(path.pressures[-1])
            states.append(state)
            if progress is not None:
                progress(f"V/V0 = {vr:.4f}  p = {1e3 * ps[-1]:.3f} kPa")
            # Grow the step while the path is smooth (pressure increments small).
            if len(ps) > 2 and abs(ps[-1] - ps[-2]) < 0.5 * pmax / len(pressures):
                dv *= 1.5
    else:
        raise ValueError(f"control must be 'pressure' or 'volume', got {control!r}")
    bend = [float(tube.bend_angle(s.x, X, tip)) for s in states]
    return np.asarray(ps), states, np.asarray(bend), model, params


# Volume steps: halvings and Newton iterations before the path is handed to arc length.
VOLUME_CUTBACKS, VOLUME_ITERATIONS = 1, 12

class ShapeStop:
    """`ShellState -> bool` for `inflate_pattern(until=...)` under the shape rule: True once
    the print has moved away from the design's shape `design_x` `(P, 3)` (its surface at the
    print's nodes, `_match.design_on_print`) — RMS distance at least `1 + SHAPE_RISE` times
    the least so far and at least two states past it. `rms` the distances seen, in order."""

    def __init__(self, design_x):
        self.design_x = np.asarray(design_x, float)
        self.rms = []

    def __call__(self, state) -> bool:
        r = float(np.sqrt(((np.asarray(state.x) - self.design_x) ** 2).sum(1).mean()))
        self.rms.append(r)
        j = int(np.argmin(self.rms))
        return len(self.rms) - 1 - j >= 2 and r >= (1.0 + SHAPE_RISE) * self.rms[j]


# A design whose tip turns less than this (deg) has no load defined by its tip angle (an S's tip
# is parallel to its base): match_rule "auto" takes the shape rule, "bend" adds a note.
BEND_RULE_MIN_DEG = 5.0
MATCH_RULES = ("auto", "bend", "shape")

# The shape rule follows the print until its distance to the design has grown this much
# (relative) past the least one.
SHAPE_RISE = 0.1

# Past a limit point the print's bend angle can fall again (a soft patch bulging while the
# rest of the tube unloads): the arc-length path stops once it lies this far (deg) below the
# largest bend so far — beyond that maximum the print does not bend further on its path.
BEND_DROP_DEG = 1.0


def _follow_arclength(model, params, states, ps, bent, until_bend_deg, pmax, max_volume_ratio,
                      progress, max_steps=60, stop=None):
    """Continue the path of `states` / `ps` (lists, appended to) by arc length
    (`inflate_arclength`) until the print bends `until_bend_deg` or `stop(state)` (without
    either, the pressure returns to `pmax`), its bend angle falls `BEND_DROP_DEG` below the largest so far, the volume
    reaches `max_volume_ratio · V₀`, `max_steps` increments or a failed increment."""
    from ._control import inflate_arclength

    if len(states) < 2:
        return
    dx = np.asarray(states[-1].x) - np.asarray(states[-2].x)
    direction = np.concatenate([dx, np.zeros((len(dx), 2))], 1).reshape(-1)
    # a quarter of the last volume step: near the fold the path turns sharply (a full one
    # jumped back to V/V0 1.93 from 2.04 on the quick C print at ratio 20); the increments
    # grow back up to the volume step's size on easy steps
    step = 0.25 * float(np.linalg.norm(dx))
    if not step > 0:
        return
    peak = [max(bent(s) for s in states)]

    def until(st):
        b = bent(st)
        peak[0] = max(peak[0], b)
        if until_bend_deg is not None and b >= until_bend_deg:
            return True
        if stop is not None and stop(st):
            return True
        return b < peak[0] - BEND_DROP_DEG

    def report(k, v, p, its):  # V/V0 from inflate_arclength's own volume of the state
        if progress is not None:
            progress(f"arc length {k}: V/V0 = {v:.4f}  p = {1e3 * p:.3f} kPa  ({its} iterations)")
        open_ended = until_bend_deg is not None or stop is not None
        return v >= max_volume_ratio or (not open_ended and k > 1 and p >= pmax)

    path = inflate_arclength(model, params, states[-1], ps[-1], direction, step,
                             max_steps=max_steps, until=until, progress=report, throw=False)
    if path.message and progress is not None:
        progress(f"arc length stopped: {path.message}")
    states.extend(path.states)
    ps.extend(float(p) for p in path.pressures)


def _law_name(law) -> str:
    """How the plots name a design's law."""
    return "print stripe laminate" if isinstance(law, StripeLaminate) else "SVK composite"


def design_shapes(mesh, fibre, pressures, thickness=1.0, material=None, progress=None):
    """The orientation design at `pressures` (MPa): its shell law `material` (a shell law, e.g.
    `read_design_shape(...).material`, or a `materials.TransverselyIsotropic` composite for
    SVK; default the SVK `materials.rule_of_mixtures()`, model.md §2) with `a = n⊗n` from
    `fibre`. **Returns** `(pressures, states, bend (deg))`."""
    model = shell.ShellModel.build(mesh, tube.boundary_conditions(mesh))
    pressures = np.asarray(pressures, float)
    pmax = float(pressures.max())
    material = materials.rule_of_mixtures() if material is None else material
    law = material if isinstance(material, shell.AbstractShellMaterial) else \
        shell.StVenantKirchhoff(material)
    params = model.init_params(law, thickness=thickness, a=_fibre_tensors(fibre), pressure=pmax)
    res = shell.solve(model, params, load_factors=pressures / pmax, keep_states=True,
                      progress=progress)
    tip = tube.tip_ring(mesh)
    bend = [float(tube.bend_angle(s.x, params.X, tip)) for s in res.states]
    return np.asarray(res.load_factors) * pmax, res.states, np.asarray(bend)


def _plot(path, curves, title, xlabel="pressure (kPa)", scale=1e3):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 4))
    for label, (p, b, style) in curves.items():
        ax.plot(scale * np.asarray(p), b, style, label=label)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("bend angle (deg)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    save_figure(fig, path, dpi=120)
    plt.close(fig)


def _write_pvd(path, files, times):
    rows = "\n".join(f'    <DataSet timestep="{t:.8g}" group="" part="0" file={quoteattr(f)}/>'
                     for f, t in zip(files, times))
    write_text(path, '<?xml version="1.0"?>\n<VTKFile type="Collection" version="0.1">\n'
               f"  <Collection>\n{rows}\n  </Collection>\n</VTKFile>\n")


class DesignShape(NamedTuple):
    """A tube design at its own load case (`read_design_shape`): reference `X` `(N, 3)` and
    deformed `x` `(N, 3)` nodes (mm), `triangles` `(M, 3)`, its S8 `bend_deg`, `pressure_kPa`,
    `thickness_mm`, `mesh`, `fibre` `(N, 3)` and the shell law `material` it was designed
    with (`design.shell_law` of its `[material]`: the SVK composite or the print laminate)."""
    X: np.ndarray
    x: np.ndarray
    triangles: np.ndarray
    bend_deg: float
    pressure_kPa: float
    thickness_mm: float
    mesh: TriMesh
    fibre: np.ndarray
    material: shell.AbstractShellMaterial


def read_design_shape(design_dir) -> DesignShape:
    """The `DesignShape` of a design directory (`deformed.vtu`, `summary.json`, `design.npz` of
    `jaxmorph design`): the design's reference and deformed nodes at its own load case, and
    its material (the problem's `[material]`, rule of mixtures)."""
    import meshio

    d = Path(design_dir)
    for f in ("deformed.vtu", "summary.json", "design.npz"):
        if not (d / f).is_file():
            raise ValueError(f"{d}: not a design directory (no {f}; written by 'jaxmorph design')")
    s = json.loads((d / "summary.json").read_text())
    if "bend_angle_deg" not in s:
        raise ValueError(f"{d}/summary.json: no bend_angle_deg (not a tube design)")
    load, mp = s["problem"]["load"], s["problem"]["material"]
    b = load_bundle(d / "design.npz")  # the reference mesh; deformed.vtu the nodes at the load
    x = np.asarray(meshio.read(d / "deformed.vtu").points, float)
    from ..design import shell_law  # the design's law, as its run built it

    material = shell_law(mp)
    return DesignShape(np.asarray(b.mesh.points, float), x, np.asarray(b.mesh.triangles),
                       float(s["bend_angle_deg"]), float(load["pressure_kpa"]),
                       float(load["thickness"]), b.mesh, np.asarray(b.fields["fibre"], float),
                       material)


def pattern_design(meta):
    """`read_design_shape` of the design a pattern was made from (its metadata `meta`, from
    `read_pattern`), or None when it no longer exists or is not a tube design."""
    d = ((meta or {}).get("design") or {}).get("directory")
    try:
        return read_design_shape(d) if d else None
    except (OSError, ValueError):
        return None


def default_pressure_kpa(mesh, thickness, soft) -> float:
    """`verify`'s default final pressure (kPa) from the geometry: `μ_soft t / R`, the scale of
    a thin Neo-Hookean wall's inflation limit for the soft phase alone (`μ = 2 C10` of `soft`,
    `t` the wall in mm, `R = 2 V / A` the closed surface's volume-to-area radius in mm: a
    cylinder's radius less its end caps' share, a torus' minor radius). The stiff stripes raise
    the print's real pressure maximum above it: the S7 tube (R = 10 mm, 1 mm wall, ratio 60)
    gets 2.4 kPa against a maximum ≈ 2.5 kPa, the former quick print (40 × 5 mm) 4.8 kPa
    against ≈ 8.2 kPa; volume control (`control="volume"`) goes on past the maximum."""
    from ..mesh import enclosed_volume, surface_area

    area = surface_area(mesh)
    V = abs(float(enclosed_volume(mesh)))
    if not (V > 0 and float(area) > 0):
        raise ValueError("the default pressure needs a closed surface (enclosed volume > 0); "
                         "pass pressure_kpa (--pressure)")
    R = 2.0 * V / float(area)
    return float(2.0 * soft.C10) * float(thickness) / R * 1e3


def matched_load(mesh, phase, target, *, thickness=1.0, stiff=materials.STIFF,
                 soft=materials.SOFT, pressure_kpa=None, steps=8, max_volume_ratio=3.0,
                 progress=None, rule="auto"):
    """The print's **matched load** alone (the rule of `verify_pattern`'s matched comparison,
    `jaxmorph.verify._match`): the two-material tube `mesh`, `phase` `(M,)` followed by volume
    control (through pressure maxima) until it bends as far as the design `target`
    (`read_design_shape` / `pattern_design`), at any pressure (first step `pressure_kpa /
    steps`, `pressure_kpa` by default twice `default_pressure_kpa` of the geometry), at most to
    `max_volume_ratio · V₀`; past a fold of the volume by arc length, until the bend falls
    `BEND_DROP_DEG` below its largest value (`inflate_pattern`). `rule` as `verify_pattern`'s
    `match_rule` (auto: the shape rule when the design's tip turns less than
    `BEND_RULE_MIN_DEG`). **Returns** the `Match` (`load_kPa`, `reached` — if not, the
    print's largest bend is compared —, `past_pressure_maximum`, the shapes and distances, and
    the converged path `state` nearest the match)."""
    from ._match import match_design

    if pressure_kpa is None:
        pressure_kpa = 2.0 * default_pressure_kpa(mesh, thickness, soft)
    if not (np.isfinite(pressure_kpa) and pressure_kpa > 0):
        raise ValueError(f"pressure_kpa must be > 0, got {pressure_kpa!r}")
    if int(steps) != steps or steps < 1:
        raise ValueError(f"steps must be an integer ≥ 1, got {steps!r}")
    rule = _resolved_rule(rule, target[3])
    dX, dx, dtri, dbend = target[:4]
    pressures = np.arange(1, int(steps) + 1) / steps * pressure_kpa * 1e-3
    on = design_on_print(np.asarray(mesh.points), dX, dx, dtri)
    stop = ShapeStop(on) if rule == "shape" else None
    ps, states, bend, _, params = inflate_pattern(
        mesh, phase, pressures, thickness=thickness, stiff=stiff, soft=soft, control="volume",
        max_volume_ratio=max_volume_ratio, progress=progress,
        until_bend_deg=target[3] if rule == "bend" else None, until=stop)
    X = np.asarray(params.X)
    m = match_design(X, np.stack([np.asarray(s.x) for s in states]), bend, 1e3 * ps,
                     _volume_ratios(mesh, X, states), dX, dx, dtri, dbend, rule=rule,
                     design_on=on)
    return dataclasses.replace(m, state=states[m.state_index],
                               state_pressure_kPa=1e3 * float(ps[m.state_index]))


def _resolved_rule(rule, design_bend_deg):
    """`"bend"` or `"shape"` for a `match_rule` (`MATCH_RULES`; "auto": the shape rule when the
    design's tip turns less than `BEND_RULE_MIN_DEG`)."""
    if rule not in MATCH_RULES:
        raise ValueError(f"match_rule must be one of {', '.join(map(repr, MATCH_RULES))}, "
                         f"got {rule!r}")
    if rule == "auto":
        return "shape" if abs(float(design_bend_deg)) < BEND_RULE_MIN_DEG else "bend"
    return rule


def _volume_ratios(mesh, X, states):
    from ._control import cavity_volume

    V0 = float(cavity_volume(mesh.triangles, X))
    return np.array([float(cavity_volume(mesh.triangles, s.x)) / V0 for s in states])


def verify_pattern(pattern_dir, out_dir, *, pressure_kpa=None, steps=8, thickness=1.0,
                   refine=0, ratio=None, control="pressure", max_volume_ratio=3.0,
                   compare_design=True, progress=None, design_dir=None, match=True,
                   match_rule="auto"):
    """The whole `jaxmorph verify` run. Pressures in kPa here (the CLI's unit), MPa inside.

    **Arguments:** `pattern_dir`; `out_dir`; `pressure_kpa` final pressure (default `None`:
    `default_pressure_kpa` of the pattern's geometry, wall and soft phase); `steps` pressure
    steps; `thickness` wall (mm); `refine` midpoint subdivisions; `ratio` stiff/soft modulus
    ratio (S10; `None`: the S7 presets, ratio ≈ 60); `control` `"pressure"` or `"volume"`;
    `max_volume_ratio` where volume control stops; `compare_design` also inflate the
    orientation design (pressure control, to the pattern's pressures up to the largest one);
    `design_dir` the design directory (default: the one the pattern was made from, when it
    still exists) and `match`: compare the print with the design's own deformed shape at the
    print's load of equal S8 bend angle (`jaxmorph.verify._match`; volume control then goes on
    past `pressure_kpa`, through the print's pressure maximum, and stops once the print is bent
    that far): `summary["matched"]`, `matched.vtu`, and both bend
    curves against the load normalised by each one's matched load in `bend_normalised.png`;
    `match_rule` `"bend"` (that rule), `"shape"` (the print's state closest to the design's
    shape, least RMS: for designs whose tip does not turn, e.g. the S; volume control goes on
    until the distance has grown `SHAPE_RISE` past its least value, `ShapeStop`) or `"auto"`
    (default: `"bend"` unless the design's tip turns less than `BEND_RULE_MIN_DEG`).
    **Returns:** the summary dict (also written to `summary.json`).
    """
    t0 = time.perf_counter()
    if pressure_kpa is not None and not (np.isfinite(pressure_kpa) and pressure_kpa > 0):
        raise ValueError(f"pressure must be > 0 kPa, got {pressure_kpa}")
    if int(steps) < 1:
        raise ValueError(f"steps must be ≥ 1, got {steps}")
    if int(refine) != refine or refine < 0:
        raise ValueError(f"refine must be an integer ≥ 0, got {refine!r}")
    if ratio is not None and not ratio > 0:
        raise ValueError(f"ratio must be > 0, got {ratio}")
    if match_rule not in MATCH_RULES:  # before any work
        raise ValueError(f"match_rule must be one of {', '.join(map(repr, MATCH_RULES))}, "
                         f"got {match_rule!r}")
    check_output_dir(out_dir)  # before any work
    mesh, U, phase, fibre, meta = read_pattern(pattern_dir)
    level = (meta.get("threshold") or {}).get("level")
    f = 4.0 ** int(refine)  # each subdivision: 4x the triangles, ~4x the nodes
    est = shell_memory(mesh.n_nodes * f, mesh.n_elements * f)
    check_memory(est["bytes"], f"refine {refine}: the pattern's {mesh.n_nodes} nodes refined "
                 f"{refine} times give about {est['nodes']:.3g} nodes ({est['dofs']:.3g} DOFs) "
                 "for the shell solve", "use a smaller refine")
    for _ in range(int(refine)):
        mesh, U, phase, fibre = refine_pattern(mesh, U, phase, fibre, level)
    stiff, soft = materials.STIFF, materials.SOFT
    if ratio is not None:
        if not ratio > 0:
            raise ValueError(f"ratio must be > 0, got {ratio}")
        soft = stiff.scaled(1.0 / float(ratio))
    out = Path(out_dir)
    target = None
    if match:
        target = read_design_shape(design_dir) if design_dir is not None else pattern_design(meta)
    if match and target is None and progress is not None:
        progress("no tube design to match (the pattern names none that still exists): pass "
                 "design_dir (--design DIR) for the matched-load comparison")
    out.mkdir(parents=True, exist_ok=True)
    pressure_default = pressure_kpa is None
    if pressure_default:
        pressure_kpa = default_pressure_kpa(mesh, thickness, soft)
        if progress is not None:
            progress(f"final pressure {pressure_kpa:.3g} kPa (default: mu_soft t / R of this "
                     "geometry; --pressure to choose)")
    pressures = np.linspace(1.0, float(steps), int(steps)) / steps * pressure_kpa * 1e-3
    stopped = None
    if match_rule == "auto":
        match_rule = "bend" if target is None else _resolved_rule("auto", target.bend_deg)
        if match_rule == "shape" and progress is not None:
            progress(f"the design's tip turns only {target.bend_deg:.2f}° (an S?): matching the "
                     "closest shape (match_rule 'shape'), not the bend")
    until_bend, until = (None if target is None or match_rule != "bend" else target[3]), None
    # the design at the print's nodes, located once (the stop rule and the comparison use it)
    design_on = (None if target is None else
                 design_on_print(np.asarray(mesh.points), target.X, target.x, target.triangles))
    if target is not None and match_rule == "shape":
        until = ShapeStop(design_on)
    if (target is not None and match_rule == "bend" and abs(target.bend_deg) < BEND_RULE_MIN_DEG
            and progress is not None):
        progress(f"the design's tip turns only {target.bend_deg:.2f}° (an S?): the bend rule "
                 "has no load to find; match_rule='shape' (--match-rule shape or auto) compares "
                 "the closest shape")
    try:
        ps, states, bend, model, params = inflate_pattern(
            mesh, phase, pressures, thickness=thickness, stiff=stiff, soft=soft, control=control,
            max_volume_ratio=max_volume_ratio, progress=progress, until_bend_deg=until_bend,
            until=until)
    except InflationStopped as e:  # keep the converged part: written below, then the error
        if not e.partial[1]:
            raise
        stopped = e
        ps, states, bend, model, params = e.partial
    X = np.asarray(params.X)
    files = []
    for k, s in enumerate(states):
        f = f"shape_{k:04d}.vtu"
        x = np.asarray(s.x)
        write_mesh(out / f, mesh, point_data={"displacement": x - X, "U": U},
                   cell_data={"phase": phase}, points=x)
        files.append(f)
    _write_pvd(out / "shapes.pvd", files, 1e3 * ps)
    vol = _volume_ratios(mesh, X, states)
    cols = {"pressure_kPa": 1e3 * ps, "bend_angle_deg": bend, "volume_ratio": vol}
    curves = {"two-material (Neo-Hookean)": (ps, bend, "o-")}
    summary = {"pattern": str(pattern_dir), "nodes": mesh.n_nodes, "triangles": mesh.n_elements,
               "refine": int(refine), "thickness_mm": thickness, "control": control,
               "pressure_kpa": float(pressure_kpa), "pressure_default": pressure_default,
               "stiff": {"C10": float(stiff.C10), "D1": float(stiff.D1)},
               "soft": {"C10": float(soft.C10), "D1": float(soft.D1)},
               "modulus_ratio": float(stiff.C10 / soft.C10),
               "stiff_area_fraction": float(_area_fraction(mesh, phase)),
               "final_pressure_kPa": float(1e3 * ps[-1]), "final_bend_angle_deg": float(bend[-1]),
               "final_volume_ratio": float(vol[-1]), "max_pressure_kPa": float(1e3 * ps.max())}
    summary["bend_peak"] = bend_peak(X, mesh.triangles, states, bend, ps, vol)
    if compare_design:
        # Up to the pattern's pressure maximum (the design's path is monotonic in pressure), in
        # the design's own material when the design is known.
        design = target if target is not None else pattern_design(meta)
        pd, dstates, dbend = design_shapes(mesh, fibre, ps[:int(np.argmax(ps)) + 1],
                                           thickness=thickness,
                                           material=None if design is None else design.material)
        n = min(len(dstates), len(states))
        dist = [np.linalg.norm(np.asarray(states[k].x) - np.asarray(dstates[k].x), axis=1)
                for k in range(n)]
        L = float(np.ptp(X, axis=0).max())
        for k in range(n):
            write_mesh(out / f"design_{k:04d}.vtu", mesh,
                       point_data={"displacement": np.asarray(dstates[k].x) - X,
                                   "distance_to_pattern": dist[k]}, points=np.asarray(dstates[k].x))
        cols["design_bend_angle_deg"] = np.concatenate([dbend[:n], np.full(len(ps) - n, np.nan)])
        cols["shape_rms_mm"] = np.concatenate([[np.sqrt(np.mean(d ** 2)) for d in dist],
                                               np.full(len(ps) - n, np.nan)])
        cols["shape_max_mm"] = np.concatenate([[d.max() for d in dist], np.full(len(ps) - n, np.nan)])
        curves[f"orientation design ({_law_name(None if design is None else design.material)})"] = \
            (pd[:n], dbend[:n], "s--")
        summary.update({"design_final_bend_angle_deg": float(dbend[n - 1]),
                        "shape_rms_mm": float(cols["shape_rms_mm"][n - 1]),
                        "shape_max_mm": float(cols["shape_max_mm"][n - 1]),
                        "shape_rms_over_length": float(cols["shape_rms_mm"][n - 1] / L)})
    if target is not None:
        summary["matched"] = _matched(out, mesh, phase, X, states, bend, ps, vol, target,
                                      pattern_dir, match_rule, design_on)
        if match_rule == "bend" and abs(target.bend_deg) < BEND_RULE_MIN_DEG:
            summary["matched"]["note"] = (
                f"the design's tip turns only {target.bend_deg:.2f}°: the bend rule is "
                "ill-posed here; use match_rule = 'shape'")
    header = ",".join(cols)
    with atomic_path(out / "bend_angle.csv") as tmp:
        np.savetxt(tmp, np.column_stack(list(cols.values())), delimiter=",",
                   header=header, comments="", fmt="%.8g")
    _plot(out / "bend_angle.png", curves, f"S8 bend angle: {Path(pattern_dir).name}")
    if stopped is not None:
        summary["stopped"] = {"message": str(stopped), "last_converged_kPa": float(1e3 * ps[-1]),
                              "requested_kPa": float(pressure_kpa)}
    summary["seconds"] = round(time.perf_counter() - t0, 2)
    write_text(out / "summary.json", json.dumps(summary, indent=2))
    if stopped is not None:
        raise ValueError(f"{stopped}; the converged path up to {1e3 * ps[-1]:.4g} kPa "
                         f"({len(states)} states) is written in {out}") from None
    return summary


def bend_peak(X, triangles, states, bend, ps, vol) -> dict:
    """The largest bend angle on the print's path and whether the path went past it.

    **Returns** `{"bend_deg", "pressure_kPa", "volume_ratio"}` at the state of largest bend,
    `"passed"` (the path goes on beyond it and bends at least `BEND_DROP_DEG / 2` less at its
    end: a limit of the print, not of the path followed) and, when passed, where the surface
    grows most past it (element areas of the last state over the peak state's: a rigid
    unbending changes none, a bulging patch grows) — `"localised_at_mm"` (the reference
    centroid of the element that grows most), `"area_growth_max"` and `"area_growth_median"`
    (area ratio − 1: a maximum far above the median is a local mode, e.g. a soft patch bulging).
    """
    b = np.asarray(bend, float)
    k = int(np.argmax(b))
    out = {"bend_deg": float(b[k]), "pressure_kPa": float(1e3 * ps[k]),
           "volume_ratio": float(vol[k]),
           "passed": bool(k < len(b) - 1 and b[-1] < b[k] - 0.5 * BEND_DROP_DEG)}
    if out["passed"]:
        T = np.asarray(triangles)
        growth = (np.asarray(triangle_areas(jnp.asarray(states[-1].x), T))
                  / np.asarray(triangle_areas(jnp.asarray(states[k].x), T)) - 1.0)
        j = int(np.argmax(growth))
        out.update({"localised_at_mm": np.asarray(X)[T[j]].mean(0).round(3).tolist(),
                    "area_growth_max": float(growth[j]),
                    "area_growth_median": float(np.median(growth))})
    return out


def _matched(out, mesh, phase, X, states, bend, ps, vol, target, pattern_dir, rule, design_on):
    """The matched-load comparison (`_match.match_design`), its files and summary."""
    from ._match import match_design

    dX, dx, dtri, dbend, dp, dt, dmesh, dfibre, dmaterial = target
    xs = np.stack([np.asarray(s.x) for s in states])
    m = match_design(X, xs, bend, 1e3 * ps, vol, dX, dx, dtri, dbend, rule=rule,
                     design_on=design_on)
    L = float(np.ptp(dX, axis=0).max())
    write_mesh(out / "matched.vtu", mesh, points=m.x, cell_data={"phase": phase},
               point_data={"displacement": m.x - X, "distance_to_design": m.distance,
                           "design_position": m.design_x})
    # the design's own path at its load case, for the normalised bend curves
    dps, _, dbends = design_shapes(dmesh, dfibre, np.linspace(0.25, 1.0, 4) * dp * 1e-3,
                                   thickness=dt, material=dmaterial)
    fd, fp = 1e3 * np.asarray(dps) / dp, 1e3 * np.asarray(ps) / m.load_kPa
    _plot(out / "bend_normalised.png",
          {f"design ({_law_name(dmaterial)}, own load case)": (fd, dbends, "s--"),
           "print (two-material Neo-Hookean)": (fp, bend, "o-")},
          f"S8 bend vs load / matched load: {Path(pattern_dir).name}",
          xlabel="load / matched load", scale=1.0)
    s = m.summary(L)
    if rule == "bend":  # the path's state closest to the design's shape too (on the same path)
        c = match_design(X, xs, bend, 1e3 * ps, vol, dX, dx, dtri, dbend, rule="shape",
                         design_on=design_on)
        s["closest_shape"] = {k: c.summary(L)[k] for k in (
            "reached", "load_kPa", "volume_ratio", "bend_deg", "rms_mm", "max_mm",
            "rms_over_length")}
    s.update({"design_pressure_kPa": dp, "design_thickness_mm": dt, "tube_length_mm": L,
              "design_curve": {"load_fraction": fd.tolist(),
                               "bend_deg": np.asarray(dbends).tolist()}})
    return s


def _area_fraction(mesh, phase):
    a = np.asarray(triangle_areas(mesh.points, mesh.triangles))
    return a[phase == 1].sum() / a.sum()
