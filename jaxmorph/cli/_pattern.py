"""`jaxmorph pattern DIR -o OUT` (design directory -> pattern directory) and
`jaxmorph pattern study -o OUT` (the Figure S2 parameter study)."""

import argparse
import json
import sys


def register(sub):
    p = sub.add_parser(
        "pattern", help="Turing pattern from an orientation design (or the Figure S2 study)",
        description="Two forms:\n"
        "  jaxmorph pattern DIR -o OUT   DIR is a design directory (design.npz: a jaxmorph bundle "
        "with a\n                                'fibre' (N,3) or 'a' (N,3,3) field); OUT receives "
        "pattern.npz,\n                                pattern.vtu, pattern_unrolled.png, "
        "s5_histogram.png, stats.json\n"
        "  jaxmorph pattern study -o OUT Figure S2: original / smaller w / larger w / smaller b_u "
        "on a tube\n                                section with a helical field; OUT receives one "
        "pattern directory\n                                per panel, study.png and study.json\n\n"
        "Model: seed S4 parameters except l_u = l_v = --l (default 0.05, the study 0.1; seed 1);\n"
        "Eq. 12 read as "
        "L = l^2, W = (w_s w)^2 ('lateral', default) or as printed, L = l^2 W ('literal').\n"
        "One model length unit = --length-unit mm (default 10: stripe period ≈ 4-5 mm). The study\n"
        "uses the same model options as panel (a) and reports per panel the stripe period, the\n"
        "alignment and the connectivity of the 50 %-area pattern: components and the share of\n"
        "each phase spanning the tube from one end ring to the other. Panel (d) (smaller b_u:\n"
        "stiff phase breaks up, soft phase joins) shows with equal anisotropy of U and V,\n"
        "'--reading literal --l 8', not with the default (stripes stay unbroken; see\n"
        "benchmarks/README.md, 'Figure S2 panel (d)').",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("target", metavar="DIR|study",
                   help="a design directory, or the word 'study' for the Figure S2 study")
    p.add_argument("-o", "--output", required=True, help="output directory")
    p.add_argument("--fraction", type=float, default=0.5, help="stiff area fraction (default 0.5)")
    p.add_argument("--reading", choices=("lateral", "literal"), default="lateral",
                   help="reading of Eq. 12 (default lateral; literal is isotropic for l = 1)")
    p.add_argument("--w", type=float, default=0.05, help="lateral diffusion magnitude w (0.05)")
    p.add_argument("--l", type=float, default=None,
                   help="anisotropy magnitude l_u = l_v (default 0.05 for a design, 0.1 for the "
                   "study: with 0.1 no pattern forms on the built-in C and S designs, quick or "
                   "default; the seed's 1 makes the longitudinal diffusion 800-20000x the "
                   "lateral one under the lateral reading, and then stripes only form where the "
                   "fibres fit the surface's boundaries)")
    p.add_argument("--length-unit", type=float, default=10.0,
                   help="mm per model length unit (default 10: period ≈ 4 mm)")
    p.add_argument("--seed", type=int, default=0, help="seed of the initial noise (default 0)")
    p.add_argument("--t-max", type=float, default=5000.0, help="model time limit (default 5000)")
    p.add_argument("--tol", type=float, default=1e-5, help="steady when max|dx/dt| < tol (1e-5)")
    p.add_argument("--scheme", choices=("imex", "explicit"), default="imex")
    p.add_argument("--dt", type=float, default=None,
                   help="time step (default: 2 for imex, 0.9 x the stability limit for explicit)")
    p.add_argument("--solver", choices=("auto", "klu", "dense", "cg"), default="auto",
                   help="IMEX linear solver (default auto: klu on CPU; cg with diffrax)")
    p.add_argument("--integrator", choices=("hand", "diffrax"), default="hand",
                   help="hand (default: fixed-step IMEX / forward Euler, the faster) or diffrax "
                   "(KenCarp4 with adaptive steps and a steady-state event for imex, "
                   "diffrax.Euler for explicit)")
    p.add_argument("--refine", type=_refine_arg, default="auto",
                   help="midpoint subdivisions of the design mesh before the run: an integer "
                   "(0: the pattern lives on the design mesh) or 'auto' (default: the fewest "
                   "that give ≥ 6 mesh edges per expected stripe period)")
    p.add_argument("--quick", action="store_true",
                   help="study: shorter, coarser tube section (20 mm, 128 around; default 40 mm, "
                   "192 around)")
    p.add_argument("--angle", type=float, default=30.0,
                   help="study: helical fibre angle from the axis, degrees (default 30)")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.set_defaults(func=run)


def run(args):
    from .. import turing

    progress = None if args.quiet else True
    if args.l is None:
        study_l = float(turing.STUDY_BASE.diffusion.l_u)
        args.l = study_l if args.target == "study" else turing.PATTERN_L
    model = turing.TuringModel(
        diffusion=turing.Diffusion(l_u=args.l, l_v=args.l, w=args.w, reading=args.reading),
        length_unit=args.length_unit)
    if args.target == "study":
        table = turing.study(args.output, quick=args.quick, angle_deg=args.angle, seed=args.seed,
                             progress=progress, t_max=args.t_max, base=model)
        print(json.dumps(table["panels"], indent=2))
        return 0
    turing.check_run_options(fraction=args.fraction, t_max=args.t_max, tol=args.tol, dt=args.dt)
    # "auto" resolved here: the chosen level is in the printed summary ("refine")
    args.refine, coarse = _resolution(args.target, model, args.refine)
    if coarse:
        print(f"jaxmorph pattern: warning: {coarse}", file=sys.stderr)
    meta = turing.make_pattern(args.target, args.output, model, refine=args.refine,
                               fraction=args.fraction, seed=args.seed, t_max=args.t_max,
                               tol=args.tol, scheme=args.scheme, solver=args.solver, dt=args.dt,
                               progress=progress, integrator=args.integrator)
    s5 = meta["s5"]
    print(json.dumps({"output": args.output, "refine": args.refine, "nodes": meta["nodes"],
                      "steps": meta["steps"], "converged": meta["time_stepping"]["converged"],
                      "stripe_period_mm": round(s5["stripe_period_mm"], 3),
                      "order_parameter": round(s5["order_parameter"], 4),
                      "mean_angle_deg": round(s5["mean_angle_deg"], 2),
                      "fraction_within_15deg": round(s5["fraction_within_15deg"], 4),
                      "stiff_area_fraction": round(s5["phase_area_fraction"], 4),
                      "seconds": meta["seconds"]}))
    return 0


def _refine_arg(v):
    if v == "auto":
        return v
    try:
        k = int(v)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0 or 'auto', got {v!r}") from None
    if k < 0:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0 or 'auto', got {v!r}")
    return k


def _resolution(design_dir, model, refine):
    """`(level, warning)`: the subdivision level (`refine`, or `turing.refine_levels` of the
    design's mesh for "auto") and a warning text when that level leaves fewer than
    `turing.EDGES_PER_PERIOD` edges per expected stripe period (else None). An unreadable
    design gives `(0 or refine, None)`: make_pattern reports it."""
    from .. import turing

    try:
        mesh, _, _ = turing.read_design(design_dir)
    except ValueError:
        return (0 if refine == "auto" else refine), None
    need = turing.refine_levels(mesh, model)
    level = need if refine == "auto" else refine
    if level >= need:
        return level, None
    edge, period = turing.mean_edge_length(mesh) / 2.0**level, turing.expected_period(model)
    return level, (f"mesh edges ≈ {edge:.2f} mm for a stripe period ≈ {period:.2f} mm "
                   f"(< {turing.EDGES_PER_PERIOD} edges per period); the pattern will be "
                   f"under-resolved: add --refine {need}")
