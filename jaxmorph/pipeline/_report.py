"""The run's Markdown report and its two 3-D figures (the deformed shapes; the target, design
and print overlaid)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .. import io

FIGURES = {  # report section -> file, relative to the run directory
    "Fibre field (orientation design, unrolled surface)": "design/fibres_unrolled.png",
    "Design convergence (MMA history)": "design/history.png",
    "Turing pattern (unrolled surface)": "pattern/pattern_unrolled.png",
    "S5 segment-angle histogram": "pattern/s5_histogram.png",
    "Deformed shapes (two-material pattern vs orientation design)": "figures/deformed_shapes.png",
    "Bend angle vs pressure (S8)": "verify/bend_angle.png",
    "Bend angle vs load / matched load (design at its load case, print)": "verify/bend_normalised.png",
    "Target, design and print (3-D overlay; the print at the matched load)":
        "figures/target_design_print.png",
}
REFINE_FIGURES = {  # only when the refine stage ran
    "Refined pattern (before / after, unrolled surface)": "refine/before_after.png",
    "Refinement history (centreline RMS error)": "refine/history.png",
}


def _last(d: Path, prefix: str):
    files = sorted(d.glob(f"{prefix}_*.vtu"))
    return files[-1] if files else None


def shapes_figure(run_dir) -> Path | None:
    """`figures/deformed_shapes.png`: the final inflated two-material pattern (coloured by
    phase: stiff dark, soft light), when verified against it the orientation design at the
    same pressure (coloured by its distance to the pattern's shape, mm), and the design
    stage's own deformed shape at its load (coloured by displacement), 3-D views with equal
    axes. Returns the path, or None when the verify directory has no shapes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import meshio

    run_dir = Path(run_dir)
    v = run_dir / "verify"
    shape = _last(v, "shape")
    if shape is None:
        return None
    des = _last(v, "design")
    panels = [(shape, "two-material pattern (Neo-Hookean)")]
    if des is not None:
        panels.append((des, "orientation design (its own law), same pressure"))
    own = run_dir / "design" / "deformed.vtu"
    if own.is_file():  # the design stage's own load case (its pressure and wall)
        panels.append((own, "orientation design at the design load"))
    fig = plt.figure(figsize=(5.5 * len(panels), 5.5))
    allx = []
    for k, (path, title) in enumerate(panels):
        m = meshio.read(path)
        x, tri = m.points, m.cells_dict["triangle"]
        allx.append(x)
        ax = fig.add_subplot(1, len(panels), k + 1, projection="3d")
        if "phase" in m.cell_data_dict:
            c = np.asarray(m.cell_data_dict["phase"]["triangle"], float)
            colours = plt.cm.viridis_r(0.15 + 0.7 * c)
            label = "phase (dark: stiff)"
        elif "distance_to_pattern" not in m.point_data:
            u = np.linalg.norm(np.asarray(m.point_data["displacement"]), axis=1)[tri].mean(1)
            colours = plt.cm.cividis(u / max(float(u.max()), 1e-12))
            label = f"displacement, max {float(u.max()):.2f} mm"
        else:
            dist = np.asarray(m.point_data["distance_to_pattern"])
            c = dist[tri].mean(1)
            colours = plt.cm.magma(c / max(float(c.max()), 1e-12))
            label = f"distance to pattern, max {float(c.max()):.2f} mm"
        poly = ax.plot_trisurf(x[:, 0], x[:, 1], x[:, 2], triangles=tri, linewidth=0.1,
                               edgecolor=(0, 0, 0, 0.15))
        poly.set_facecolors(colours)
        ax.set_title(f"{title}\n{label}", fontsize=9)
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
        ax.set_zlabel("z (mm)")
        ax.view_init(elev=10, azim=-90)  # looking along +y: the xz bending plane of C/S
    return _save_3d(fig, allx, run_dir / "figures" / "deformed_shapes.png", top=0.88)


def _save_3d(fig, points, out, top):
    """Equal axes over all `points` (a list of `(n, 3)`) on every 3-D axes of `fig`, then save
    it as `out` (its folder made) and close it."""
    import matplotlib.pyplot as plt

    lo = np.min([a.min(0) for a in points], 0)
    hi = np.max([a.max(0) for a in points], 0)
    mid, half = (lo + hi) / 2, (hi - lo).max() / 2
    for ax in fig.axes:
        ax.set_xlim(mid[0] - half, mid[0] + half)
        ax.set_ylim(mid[1] - half, mid[1] + half)
        ax.set_zlim(mid[2] - half, mid[2] + half)
    fig.subplots_adjust(left=0.0, right=0.97, bottom=0.02, top=top, wspace=0.05)
    out.parent.mkdir(exist_ok=True)
    io.save_figure(fig, out, dpi=110)
    plt.close(fig)
    return out


def overlay_figure(run_dir, problem) -> Path | None:
    """`figures/target_design_print.png`: the target, the design and the print in one 3-D
    frame — the target centreline (black line, for centreline and twist objectives), the
    design's deformed surface at its own load case (blue, `design/deformed.vtu`) and the
    print's shape at the matched load (orange, `verify/matched.vtu`, when the verification
    matched it), viewed along +y (the xz bending plane of the C and S) and along +x (the 3-D
    C's second plane). Returns the path, or None without a design shape."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import meshio

    run_dir = Path(run_dir)
    own = run_dir / "design" / "deformed.vtu"
    if not own.is_file():
        return None
    surfaces = [(meshio.read(own), "design (own load case)", (0.2, 0.4, 0.85, 0.35))]
    matched = run_dir / "verify" / "matched.vtu"
    if matched.is_file():
        surfaces.append((meshio.read(matched), "print (matched load)", (0.95, 0.5, 0.1, 0.45)))
    curve = None
    o, g = problem.objective, problem.geometry
    if g["kind"] == "tube" and o["kind"] in ("centreline", "twist"):
        from ..design import target_curve

        curve = np.asarray(target_curve(o, float(g["length"])))
    pts = [m.points for m, _, _ in surfaces] + ([curve] if curve is not None else [])
    fig = plt.figure(figsize=(11, 5.5))
    for k, (elev, azim, view) in enumerate(((0, -90, "along +y (xz plane)"),
                                            (0, 0, "along +x (yz plane)"))):
        ax = fig.add_subplot(1, 2, k + 1, projection="3d")
        ax.set_proj_type("ortho")
        for m, label, colour in surfaces:
            tri = m.cells_dict["triangle"]
            ax.plot_trisurf(m.points[:, 0], m.points[:, 1], m.points[:, 2], triangles=tri,
                            color=colour[:3], alpha=colour[3], linewidth=0.0, shade=True)
            ax.plot([], [], color=colour[:3], lw=6, alpha=0.6, label=label)
        if curve is not None:
            ax.plot(curve[:, 0], curve[:, 1], curve[:, 2], "k-", lw=2.5, label="target centreline")
        ax.view_init(elev=elev, azim=azim)
        ax.set_zlabel("z (mm)")
        if k == 0:  # the depth axis of each view carries no labels
            ax.set_xlabel("x (mm)")
            ax.set_yticklabels([])
        else:
            ax.set_ylabel("y (mm)")
            ax.set_xticklabels([])
        ax.set_title(f"view {view}", fontsize=9)
        if k == 0:
            ax.legend(loc="upper left", fontsize=8)
    return _save_3d(fig, pts, run_dir / "figures" / "target_design_print.png", top=0.92)


def _fmt(v):
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def write_report(run_dir, summary: dict) -> Path:
    """`report.md`: configuration, per-stage numbers and times, figures (relative links)."""
    run_dir = Path(run_dir)
    cfg = summary["config"]
    lines = [f"# jaxmorph run: {summary['case']}{' (quick)' if summary['quick'] else ''}", "",
             cfg["design"].get("description", "") or "", "",
             "Stages: orientation design (`design/`) → Turing pattern (`pattern/`) → "
             + ("differentiable pattern refinement (`refine/`) → " if "refine" in summary else "")
             + "two-material verification (`verify/`). Units: mm, kPa, degrees.", "",
             "| stage | config hash | skipped (resume) | seconds |", "|---|---|---|---|"]
    for st, s in summary["stages"].items():
        lines.append(f"| {st} | `{s['hash']}` | {'yes' if s['skipped'] else 'no'} | "
                     f"{_fmt(s['seconds'])} |")
    for sec, title in (("design", "Orientation design"), ("pattern", "Turing pattern (S5)"),
                       ("refine", "Pattern refinement (printed pattern's centreline error)"),
                       ("verify", "Verification (two-material inflation, S8)"),
                       ("matched", "Print vs design at the matched load (rule: first row)"),
                       ("closest_shape", "The print's state closest to the design's shape "
                                         "(same path)"),
                       ("bend_peak", "The print's largest bend (a limit point when passed)")):
        if sec not in summary:
            continue
        lines += ["", f"## {title}", "", "| quantity | value |", "|---|---|"]
        for k, v in summary[sec].items():
            lines.append(f"| {k} | {_fmt(v)} |")
    if summary.get("pattern_candidates"):
        lines += ["", "## Pattern candidates (one design, several seeds; the closest print kept)",
                  "", "| seed | print RMS at the matched load (mm) | RMS / L | load (kPa) | "
                  "reached | closest shape RMS (mm) | chosen |", "|---|---|---|---|---|---|---|"]
        for c in summary["pattern_candidates"]:
            cells = [c["seed"]] + [c["error"] if c["error"] and k == "rms_mm" else c[k] for k in
                                   ("rms_mm", "rms_over_length", "load_kPa", "reached",
                                    "closest_rms_mm")] + ["**yes**" if c["chosen"] else ""]
            lines.append("| " + " | ".join(_fmt(v) for v in cells) + " |")
    lines += ["", "## Figures", ""]
    for title, rel in {**FIGURES, **REFINE_FIGURES}.items():
        if (run_dir / rel).is_file():
            lines += [f"### {title}", "", f"![{title}]({rel})", ""]
    lines += ["## Configuration", "", "```json", json.dumps(cfg, indent=2, default=str), "```",
              "", f"Total {summary.get('seconds', 0):.1f} s on {summary['machine']}.", ""]
    path = run_dir / "report.md"
    io.write_text(path, "\n".join(lines))
    return path
