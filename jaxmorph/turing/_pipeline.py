"""Design directory -> pattern directory, and the Figure S2 parameter study.

Pattern directory layout (read by the verification stage):
- `pattern.npz`: jaxmorph bundle, the pattern mesh (the design mesh, or its `refine`-times
  midpoint subdivision) with fields `U`, `V` `(N,)`, `phase` `(M,)` int32 (1 = stiff, 0 = soft),
  `stiff_fraction` `(M,)` in [0, 1], `fibre` `(N, 3)`; metadata: model parameters, the Eq. 12
  reading, threshold, time stepping, the S5 statistics and the connectivity.
- `pattern.vtu` (U, V, fibre; phase, stiff_fraction), `pattern_unrolled.png` (the pattern on the
  unrolled surface `mesh.uv`), `s5_histogram.png` (segment angle distribution), `stats.json`.
"""

import json
import time
from dataclasses import asdict, is_dataclass
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from ..io import save_bundle, save_figure, write_mesh, write_text
from ..mesh import TriMesh, open_cylinder
from ._design import helical_fibres, read_design, subdivide
from ._integrate import RDResult, simulate
from ._model import Diffusion, Kinetics, TuringModel, homogeneous_state, linear_stability
from ._operator import surface_operator
from ._pattern import connectivity, element_fraction_above, orientation_statistics, threshold


def model_metadata(model: TuringModel):
    """JSON-able description of a model (all parameters, the Eq. 12 reading, diffusivities)."""
    k, d = model.kinetics, model.diffusion
    Lu, Wu, Lv, Wv = d.coefficients()
    return {
        "kinetics": {f: float(getattr(k, f)) for f in ("a_u", "b_u", "c_u", "d_u", "a_v", "b_v",
                                                        "c_v", "d_v", "F_max", "G_max")},
        "diffusion": {"l_u": float(d.l_u), "l_v": float(d.l_v), "w_u2": float(d.w_u2),
                      "w_v2": float(d.w_v2), "w": float(d.w), "reading": d.reading,
                      "L_u": float(Lu), "W_u": float(Wu), "L_v": float(Lv), "W_v": float(Wv)},
        "length_unit_mm": float(model.length_unit),
        "eq12_reading": d.reading,
        "eq12_note": ("lateral: L = l^2, W = (w_s w)^2 (w = magnitude of lateral diffusion); "
                      "literal: L = l^2 W as printed (isotropic for l = 1)"),
    }


def model_from_metadata(meta: dict) -> TuringModel:
    """The `TuringModel` recorded by `model_metadata` (e.g. a pattern directory's
    `metadata["model"]` is `model_metadata(model)`; `meta` is the whole metadata dict)."""
    try:
        m = meta["model"]
        k, d = m["kinetics"], m["diffusion"]
        return TuringModel(
            kinetics=Kinetics(**{f: float(k[f]) for f in ("a_u", "b_u", "c_u", "d_u", "a_v", "b_v",
                                                          "c_v", "d_v", "F_max", "G_max")}),
            diffusion=Diffusion(l_u=float(d["l_u"]), l_v=float(d["l_v"]), w_u2=float(d["w_u2"]),
                                w_v2=float(d["w_v2"]), w=float(d["w"]), reading=d["reading"]),
            length_unit=float(m["length_unit_mm"]))
    except (KeyError, TypeError) as e:
        raise ValueError(f"pattern metadata lacks the Turing model ({e}); was the directory "
                         "written by 'jaxmorph pattern'?") from None


def expected_period(model: TuringModel):
    """Fastest-growing wavelength across the fibres (lateral diffusivities), in mm."""
    _, Wu, _, Wv = model.diffusion.coefficients()
    ls = linear_stability(model.kinetics, Wu, Wv)
    return ls["fastest_wavelength"] * model.length_unit


def mean_edge_length(mesh):
    x = np.asarray(mesh.points)[np.asarray(mesh.triangles)]
    return float(np.mean(np.linalg.norm(x - np.roll(x, 1, axis=1), axis=-1)))


EDGES_PER_PERIOD = 6  # mesh edges per expected stripe period that resolve a pattern

# The anisotropy magnitude l_u = l_v of the pattern stage on designs (`jaxmorph pattern DIR`,
# `[pattern] l`). Measured on the built-in designs (session 14, benchmarks/README.md "The
# pattern stage's defaults"): with l = 0.1 no mode grows on the C and the S, quick or at the
# default resolution (U decays to std 1e-7..1e-9); with 0.05 stripes form along the fibres on
# the C, the S and the twist (order parameter 0.96-0.99). The Figure S2 study keeps 0.1
# (`STUDY_BASE`), the value its panels were measured with.
PATTERN_L = 0.05


def refine_levels(mesh, model: TuringModel, edges_per_period: int = EDGES_PER_PERIOD) -> int:
    """The fewest midpoint subdivisions of `mesh` (each halves its mean edge) that give at
    least `edges_per_period` edges per `expected_period(model)`: `make_pattern(refine="auto")`."""
    edge, period = mean_edge_length(mesh), expected_period(model)
    need = 0
    while edge / 2.0**need > period / edges_per_period:
        need += 1
    return need


IMEX_DT = 2.0  # model time; the explicit kinetics need dt·|λ(J)| ≪ 1 (|λ| ≤ 0.1 here)


def check_run_options(fraction=0.5, t_max=5000.0, t_min=1000.0, tol=1e-5, dt=None, **_):
    """Validate the options of a pattern run before any work (reading, refining, the
    reaction–diffusion run): `fraction` in (0, 1), `t_max` > 0, `0 <= t_min`, `tol` > 0, `dt`
    None or > 0 (all finite). Raises `ValueError` naming the option and what is allowed."""
    import math

    def num(name, v):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ValueError(f"{name} must be a finite number, got {v!r}")
        return float(v)

    if not 0.0 < num("fraction", fraction) < 1.0:
        raise ValueError(f"fraction (the stiff area fraction) must lie in (0, 1), got {fraction!r}")
    if not num("t_max", t_max) > 0:
        raise ValueError(f"t_max must be > 0, got {t_max!r}")
    if not num("t_min", t_min) >= 0:
        raise ValueError(f"t_min must be >= 0, got {t_min!r}")
    if not num("tol", tol) > 0:
        raise ValueError(f"tol must be > 0, got {tol!r}")
    if dt is not None and not num("dt", dt) > 0:
        raise ValueError(f"dt must be > 0, got {dt!r}")


# bytes per node / per triangle of a reaction–diffusion run (two sparse P1 operators and their
# factorisation with ~10x fill, U, V and work vectors): a lower bound used to refuse refine levels
# that cannot fit before anything is subdivided
_RD_BYTES_PER_NODE, _RD_BYTES_PER_TRIANGLE = 2000.0, 500.0


def check_refine_size(n_nodes: int, n_triangles: int, refine: int, memory: int | None = None):
    """Refuse `refine` midpoint subdivisions whose estimated memory (each level: 4x triangles,
    ~4x nodes) exceeds `memory` (default: this machine's physical memory), before subdividing.
    Returns the estimate dict (`nodes`, `triangles`, `bytes`)."""
    from ..linalg import check_memory

    f = 4.0 ** int(refine)
    est = {"nodes": n_nodes * f, "triangles": n_triangles * f}
    est["bytes"] = est["nodes"] * _RD_BYTES_PER_NODE + est["triangles"] * _RD_BYTES_PER_TRIANGLE
    check_memory(est["bytes"],
                 f"refine {refine}: {n_nodes} nodes refined {refine} times gives about "
                 f"{est['nodes']:.3g} nodes and {est['triangles']:.3g} triangles for the "
                 "reaction–diffusion run", "use a smaller refine", memory)
    return est


def run_pattern(mesh: TriMesh, fibre, model: TuringModel = TuringModel(), *, fraction=0.5, seed=0,
                amplitude=0.01, t_max=5000.0, t_min=1000.0, tol=1e-5, scheme="imex", dt=None,
                solver="auto", progress=None, chunk=200, integrator="hand"):
    """Mesh + fibre field -> steady pattern, thresholded phases and S5 statistics (no files).

    `dt` defaults to `IMEX_DT` = 2 for the IMEX scheme (the steady state does not depend on
    it) and to the stability limit for the explicit one. `integrator`: `"hand"` (default) or
    `"diffrax"` (`simulate`). `t_min` (default 1000 model time units, ≈ 18 e-folds of the fastest linear mode): no
    steady-state stop before it, because the initial noise first decays (a small, shrinking
    rate) before the Turing modes have grown.

    **Returns:** dict with `mesh`, `fibre`, `op`, `result` (`RDResult`), `thresholded`,
    `stats` (S5, JSON-able), `angles_deg`, `lengths_mm`, `connectivity`.
    """
    check_run_options(fraction=fraction, t_max=t_max, t_min=t_min, tol=tol, dt=dt)
    op = surface_operator(mesh, fibre, model)
    if dt is None and scheme == "imex":
        dt = IMEX_DT
    res = simulate(op, model.kinetics, scheme=scheme, dt=dt, t_max=t_max, t_min=t_min, tol=tol,
                   seed=seed,
                   amplitude=amplitude, solver=solver, progress=progress, chunk=chunk,
                   integrator=integrator)
    if res.diverged:
        raise ValueError(f"the reaction–diffusion run diverged at t = {res.t} (dt = {res.dt}); "
                         f"use scheme='imex' or a smaller dt")
    u_star = homogeneous_state(model.kinetics)[0]
    if float(np.std(res.U)) < 1e-3 * u_star:
        Lu, Wu, Lv, Wv = model.diffusion.coefficients()
        raise ValueError(
            f"no Turing pattern formed by t = {res.t:g}: U stayed homogeneous (std "
            f"{float(np.std(res.U)):.2e}). With longitudinal/lateral diffusion ratios "
            f"{Lu / Wu:.0f} (U) and {Lv / Wv:.0f} (V) only stripes exactly along the fibres can "
            f"grow, and the boundaries or the field's curvature can forbid them; lower l_u, l_v "
            f"(now {float(model.diffusion.l_u):g}, {float(model.diffusion.l_v):g}; e.g. "
            f"{float(model.diffusion.l_u) / 2:g}), refine a mesh with fewer than "
            f"{EDGES_PER_PERIOD} edges per stripe period, or raise t_max")
    return pattern_from_state(mesh, fibre, op, res, model, fraction)


def pattern_from_state(mesh: TriMesh, fibre, op, res: RDResult, model: TuringModel,
                       fraction=0.5):
    """Threshold a reaction–diffusion state (`res.U`) and compute its S5 statistics and
    connectivity: the `run_pattern` dict (`write_pattern` writes it), for any state — the
    steady one of `run_pattern`, or e.g. a refined one (`jaxmorph.refine`)."""
    th = threshold(res.U, op, fraction)
    st = orientation_statistics(mesh, op, res.U, th.level, length_unit=model.length_unit)
    angles, lengths = st.pop("angles_deg"), st.pop("lengths_mm")
    conn = connectivity(op.triangles, th.phase, op.areas)
    st.update({"threshold_level": float(th.level), "target_fraction": fraction,
               "stiff_area_fraction": float(th.area_fraction),
               "phase_area_fraction": float(th.phase_area_fraction),
               "connectivity": conn, "expected_period_mm": expected_period(model),
               "mean_edge_mm": mean_edge_length(mesh)})
    return {"mesh": mesh, "fibre": np.asarray(fibre), "op": op, "result": res, "thresholded": th,
            "stats": st, "angles_deg": angles, "lengths_mm": lengths, "connectivity": conn}


def _plot_unrolled(path, mesh, values, title, cmap="Greys", cell=True):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.tri import Triangulation

    uv = np.asarray(mesh.uv) if mesh.uv is not None else np.asarray(mesh.points)[:, :2]
    tri = np.asarray(mesh.triangles)
    span = np.ptp(uv, axis=0)
    e = uv[tri]
    mask = np.any(np.ptp(e, axis=1) > 0.5 * np.maximum(span, 1e-300), axis=1)  # across a seam
    t = Triangulation(uv[:, 0], uv[:, 1], tri, mask=mask)
    fig, ax = plt.subplots(figsize=(10, max(2.5, 10 * span[1] / max(span[0], 1e-9))))
    if cell:
        ax.tripcolor(t, facecolors=np.asarray(values, float), cmap=cmap, vmin=0, vmax=1)
    else:
        pc = ax.tripcolor(t, np.asarray(values, float), cmap=cmap, shading="gouraud")
        fig.colorbar(pc, ax=ax)
    ax.set_aspect("equal")
    ax.set_xlabel("u (mm)")
    ax.set_ylabel("v (mm)")
    ax.set_title(title)
    fig.tight_layout()
    save_figure(fig, path, dpi=150)
    plt.close(fig)


def _plot_histogram(path, stats, title):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    edges = np.asarray(stats["bin_edges_deg"])
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.bar(edges[:-1], stats["histogram"], width=np.diff(edges), align="edge", edgecolor="k")
    ax.set_xlabel("angle between iso-line segment and fibre (deg)")
    ax.set_ylabel("length-weighted density (1/deg)")
    ax.set_title(f"{title}\nmean {stats['mean_angle_deg']:.1f}°, "
                 f"{100 * stats['fraction_within_15deg']:.0f}% within 15°, "
                 f"<cos 2δ> = {stats['order_parameter']:.3f}")
    ax.set_xlim(0, 90)
    fig.tight_layout()
    save_figure(fig, path, dpi=150)
    plt.close(fig)


def _jsonable(x):
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if is_dataclass(x):
        return _jsonable(asdict(x))
    if isinstance(x, (np.generic,)):
        return x.item()
    return x


def write_pattern(out_dir, run, model: TuringModel, extra_metadata=None, point_fields=None):
    """Write a pattern directory from a `run_pattern` result (`point_fields`: extra nodal
    arrays `(N, ...)` for `pattern.npz` and `pattern.vtu`). Returns the stats dict."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    mesh, res, th, st = run["mesh"], run["result"], run["thresholded"], run["stats"]
    phase = np.asarray(th.phase, dtype=np.int32)
    sf = np.asarray(th.stiff_fraction)
    meta = _jsonable({"kind": "pattern", "model": model_metadata(model),
                      "threshold": {"level": float(th.level), "target_fraction": th.target},
                      "time_stepping": res.summary(), "steps": res.steps, "s5": st,
                      **(extra_metadata or {})})
    extra = {k: np.asarray(v) for k, v in (point_fields or {}).items()}
    save_bundle(out / "pattern.npz", mesh, {"U": res.U, "V": res.V, "phase": phase,
                                            "stiff_fraction": sf, "fibre": run["fibre"],
                                            **extra}, meta)
    write_mesh(out / "pattern.vtu", mesh, point_data={"U": res.U, "V": res.V,
                                                       "fibre": run["fibre"], **extra},
               cell_data={"phase": phase, "stiff_fraction": sf})
    _plot_unrolled(out / "pattern_unrolled.png", mesh, phase,
                   f"stiff phase (black), {100 * th.target:.0f}% area, period "
                   f"{st['stripe_period_mm']:.2f} mm", cmap="Greys")
    _plot_histogram(out / "s5_histogram.png", st, "S5: iso-line vs orientation")
    write_text(out / "stats.json", json.dumps(meta, indent=2))
    return meta


def make_pattern(design_dir, out_dir, model: TuringModel = TuringModel(), refine=0, **kw):
    """`jaxmorph pattern DIR -o OUT`: read a design directory, run, write a pattern directory.

    `refine` midpoint subdivisions of the design mesh first (each divides the edge length by 2)
    when the design mesh is too coarse for the stripe period (≥ 6–8 edges per period are needed;
    `stats.json` reports both), or `"auto"`: the fewest that give `EDGES_PER_PERIOD` edges per
    expected period (`refine_levels`; the level used is in the metadata, `design.refine`).
    Other keywords go to `run_pattern`. Returns the metadata dict.
    """
    if refine != "auto" and (isinstance(refine, bool) or not isinstance(refine, (int, float))
                             or int(refine) != refine or refine < 0):
        raise ValueError(f"refine must be an integer ≥ 0 or 'auto', got {refine!r}")
    check_run_options(**kw)  # before the (long) run, not after it
    from ..io import check_output_dir

    check_output_dir(out_dir)
    t0 = time.perf_counter()
    mesh, fibre, design_meta = read_design(design_dir)
    if refine == "auto":
        refine = refine_levels(mesh, model)
    check_refine_size(mesh.n_nodes, mesh.n_elements, int(refine))
    for _ in range(int(refine)):
        mesh, fibre = subdivide(mesh, fibre)
    run = run_pattern(mesh, fibre, model, **kw)
    # absolute: `jaxmorph verify` finds the design to match from any working directory
    extra = {"design": {"directory": str(Path(design_dir).resolve()), "metadata": design_meta,
                        "refine": int(refine)}, "nodes": mesh.n_nodes,
             "triangles": mesh.n_elements}
    meta = write_pattern(out_dir, run, model, extra)
    meta["seconds"] = round(time.perf_counter() - t0, 2)
    write_text(Path(out_dir) / "stats.json", json.dumps(meta, indent=2))
    return meta


# ---------------------------------------------------------------------------------------------
# Figure S2 study


def study_cases(base: TuringModel = TuringModel()):
    """The four panels of Figure S2: (a) original; (b) smaller w (finer); (c) larger w
    (coarser); (d) smaller b_u (less connected stiff phase). w × 0.7 and × 1.4; b_u − 0.02.

    Decreasing b_u moves the homogeneous state towards the lower clamp of F (seed: U* = 3.8,
    F* = 0.114 = 0.50 F_max; b_u = −0.10: U* = 3.03, F* = 0.091 = 0.40 F_max), so the stiff
    (high-U) phase becomes the minority of the kinetics and breaks into dashes and spots —
    where the diffusion lets it: see `study` and benchmarks/README.md, "Figure S2 panel (d)".
    """
    d, k = base.diffusion, base.kinetics
    import equinox as eqx

    return {
        "a_original": base,
        "b_smaller_w": eqx.tree_at(lambda m: m.diffusion.w, base, 0.7 * d.w),
        "c_larger_w": eqx.tree_at(lambda m: m.diffusion.w, base, 1.4 * d.w),
        "d_smaller_b_u": eqx.tree_at(lambda m: m.kinetics.b_u, base, k.b_u - 0.02),
    }


STUDY_BASE = TuringModel(diffusion=Diffusion(l_u=0.1, l_v=0.1))


def panel_measures(run, model: TuringModel, ends):
    """Figure S2 numbers of one `run_pattern` result: the homogeneous state and where F* sits
    between its clamps, stripe period and alignment, and the connectivity of both phases of
    the printed (thresholded) pattern, with the share of each phase that spans between the
    node sets `ends` (the two end rings of the tube), also at the kinetics' natural level
    U = U* (the stiff area there shows the minority/majority shift that b_u causes);
    `F_at_max_share`, `F_at_zero_share`: area shares (lumped mass) where the production F sits
    on its upper / lower clamp.

    **Returns:** JSON-able dict (lengths in mm).
    """
    k = model.kinetics
    u_s, v_s = homogeneous_state(k)
    f_s = k.a_u * u_s + k.b_u * v_s + k.c_u
    st, op, U = run["stats"], run["op"], jnp.asarray(run["result"].U)
    conn = connectivity(op.triangles, run["thresholded"].phase, op.areas, ends=ends)
    sf = np.asarray(element_fraction_above(U[op.triangles], u_s))
    a = np.asarray(op.areas)
    nat = connectivity(op.triangles, sf > 0.5, op.areas, ends=ends)
    F = k.a_u * run["result"].U + k.b_u * run["result"].V + k.c_u  # unclamped production
    m = np.asarray(op.mass)
    return {"w": float(model.diffusion.w), "b_u": float(k.b_u), "U_star": u_s, "V_star": v_s,
            "F_star": float(f_s), "F_star_over_F_max": float(f_s / k.F_max),
            "period_mm": st["stripe_period_mm"], "expected_period_mm": st["expected_period_mm"],
            "order_parameter": st["order_parameter"],
            "stiff_components": conn["stiff"]["components"],
            "stiff_largest_share": conn["stiff"]["largest_share"],
            "stiff_spanning_share": conn["stiff"]["spanning_share"],
            "soft_components": conn["soft"]["components"],
            "soft_largest_share": conn["soft"]["largest_share"],
            "soft_spanning_share": conn["soft"]["spanning_share"],
            "F_at_max_share": float(np.sum(m[F >= k.F_max]) / np.sum(m)),
            "F_at_zero_share": float(np.sum(m[F <= 0.0]) / np.sum(m)),
            "natural_stiff_fraction": float(np.sum(a * sf) / np.sum(a)),
            "natural_stiff_spanning_share": nat["stiff"]["spanning_share"],
            "natural_soft_spanning_share": nat["soft"]["spanning_share"]}


def study(out_dir, quick=False, angle_deg=30.0, seed=0, progress=None, t_max=5000.0,
          base: TuringModel = STUDY_BASE, panels=None, length=None, n_circ=None):
    """Run the Figure S2 study on a tube section (open cylinder of the default radius 10 mm,
    length 40 mm, or 20 mm with `quick`) with a helical fibre field at `angle_deg` from the axis.

    `base` is the panel (a) model. Default `STUDY_BASE`: the seed parameters with the lateral
    reading of Eq. 12 and `l_u = l_v = 0.1` (with the seed's `l = 1` the helical stripes do not
    form on a bounded tube section: see `run_pattern`). Panels (a)–(c) work with it; panel (d)
    does not: U diffuses 200× faster along the fibres than across them, V 8×, so along the
    fibres D_v/D_u = 1, below the Turing ratio (9.3 at b_u = −0.08, 12.6 at −0.10): no mode
    can modulate a stripe along its length, and the stripes stay unbroken for every b_u that
    still makes a pattern. Eq. 12 as printed with `l_u = l_v = 8` (`Diffusion(l_u=8, l_v=8,
    reading="literal")`: the same anisotropy for U and V, so D_v/D_u = 25 in every direction)
    breaks the stiff phase in (d), at the cost of defects in (a) (⟨cos 2δ⟩ 0.78–0.999).

    Connectivity measure (per panel, in `study.json` and the plot titles): the share of each
    phase's area in components that span the tube from one end ring to the other
    (`connectivity(..., ends=)`), on the printed pattern (threshold at 50 % stiff area); the
    component count, the largest component's share, and the same spanning shares at the natural
    level U = U* are reported too. `panels`: names from `study_cases` to run (default all);
    `length` (mm), `n_circ`: override the tube section (a test-size mesh).

    Writes one pattern directory per panel under `out_dir`, `study.png` (the unrolled
    patterns) and `study.json` (period, alignment, connectivity per panel). Returns the table.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cases = study_cases(base)
    names = list(cases) if panels is None else list(panels)
    unknown = [n for n in names if n not in cases]
    if unknown or not names:
        raise ValueError(f"panels must be a non-empty selection of {list(cases)}, got {names}")
    length0, n_circ0 = (20.0, 128) if quick else (40.0, 192)
    length = length0 if length is None else length
    n_circ = n_circ0 if n_circ is None else n_circ
    mesh = open_cylinder(length=length, radius=10.0, n_circ=n_circ)
    fibre = helical_fibres(mesh, np.radians(angle_deg))
    ends = (np.asarray(mesh.node_sets["bottom"]), np.asarray(mesh.node_sets["top"]))
    rows, runs = {}, {}
    for name in names:
        model = cases[name]
        t0 = time.perf_counter()
        run = run_pattern(mesh, fibre, model, seed=seed, progress=progress, t_max=t_max)
        row = panel_measures(run, model, ends)
        for ph in ("stiff", "soft"):  # the pattern directory's stats carry the spanning share
            run["connectivity"][ph]["spanning_share"] = row[f"{ph}_spanning_share"]
        write_pattern(out / name, run, model, {"study_panel": name})
        row.update({"t": run["result"].t, "converged": run["result"].converged,
                    "seconds": round(time.perf_counter() - t0, 2)})
        rows[name] = row
        runs[name] = run
    _plot_study(out / "study.png", runs, rows)
    table = {"base_model": model_metadata(base),
             "mesh": {"kind": "open_cylinder", "length_mm": length, "radius_mm": 10.0,
                      "n_circ": n_circ, "nodes": mesh.n_nodes, "fibre_angle_deg": angle_deg},
             "threshold": "50 % stiff area (printed pattern); natural_* at U = U*",
             "connectivity_measure": "spanning_share: area share of the phase in components "
                                     "touching both end rings of the tube",
             "panels": rows}
    write_text(out / "study.json", json.dumps(_jsonable(table), indent=2))
    return table


def _plot_study(path, runs, rows):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.tri import Triangulation

    fig, axes = plt.subplots(1, len(runs), figsize=(3.4 * len(runs), 8), squeeze=False)
    for ax, (name, run) in zip(axes[0], runs.items()):
        mesh = run["mesh"]
        uv = np.asarray(mesh.uv)
        tri = np.asarray(mesh.triangles)
        span = np.ptp(uv, axis=0)
        mask = np.any(np.ptp(uv[tri], axis=1) > 0.5 * span, axis=1)
        t = Triangulation(uv[:, 0], uv[:, 1], tri, mask=mask)
        ax.tripcolor(t, facecolors=np.asarray(run["thresholded"].phase, float), cmap="Greys",
                     vmin=0, vmax=1)
        r = rows[name]
        ax.set_title(f"{name}\nw = {r['w']:.3g}, b_u = {r['b_u']:.3g}, F*/F_max = "
                     f"{r['F_star_over_F_max']:.2f}\nperiod {r['period_mm']:.2f} mm, "
                     f"<cos 2δ> = {r['order_parameter']:.2f}\nend-to-end spanning: stiff "
                     f"{100 * r['stiff_spanning_share']:.0f}%, soft "
                     f"{100 * r['soft_spanning_share']:.0f}%\ncomponents: stiff "
                     f"{r['stiff_components']}, soft {r['soft_components']}", fontsize=8)
        ax.set_aspect("equal")
        ax.set_xlabel("z (mm)")
    fig.tight_layout()
    save_figure(fig, path, dpi=130)
    plt.close(fig)
