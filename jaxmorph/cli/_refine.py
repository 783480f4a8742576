"""`jaxmorph refine DIR -o OUT`: end-to-end differentiable refinement of a Turing pattern
(beyond the paper): the printed two-material tube's target error, differentiated through the
Neo-Hookean inflation, a smooth threshold and the reaction–diffusion steps, minimised over a
rotation of the fibre field that steers the pattern."""

import json
import sys


def register(sub):
    p = sub.add_parser(
        "refine", help="refine a Turing pattern so the printed tube matches the target better",
        description="DIR is a pattern directory (from 'jaxmorph pattern'). The design variables "
        "are a rotation (one angle per node, Helmholtz-filtered, bounded by --max-angle) of the "
        "fibre field steering the reaction–diffusion system; each evaluation runs --t-relax "
        "model time of explicit reaction–diffusion steps from the pattern's steady state, "
        "thresholds smoothly at 50 %% stiff area, inflates the two Neo-Hookean materials to "
        "--pressure kPa (default: the print's matched load, where it bends as far as the design "
        "at its own load case) and measures the design's centreline target error; its gradient comes "
        "from reverse-mode autodiff through all of it. MMA runs --iterations iterations with a "
        "checkpoint per iteration (--resume continues). The target comes from the design "
        "directory recorded in the pattern (or --case/--problem). OUT is a pattern directory "
        "(pattern.npz/.vtu with the refined phase, U, V, fibres and rotation_deg, "
        "pattern_unrolled.png, s5_histogram.png, stats.json; readable by 'jaxmorph verify' and "
        "'jaxmorph export') plus refine.json (the printed 0/1 pattern's centreline RMS error and "
        "bend angle before and after, and after running the refined field to a steady state), "
        "history.csv, history.png and before_after.png (the printed phase before/after).",
        epilog="example: jaxmorph refine out/demo/pattern -o out/demo/refined --iterations 15")
    p.add_argument("pattern", metavar="DIR", help="pattern directory")
    p.add_argument("-o", "--output", required=True, help="output directory (a pattern directory)")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--case", help="built-in design case giving the target (default: the "
                     "pattern's design directory)")
    src.add_argument("--problem", metavar="TOML", help="design problem TOML giving the target")
    p.add_argument("--quick", action="store_true", help="with --case: the case's quick geometry")
    p.add_argument("--iterations", type=int, default=15, help="MMA iterations (default 15)")
    p.add_argument("--max-angle", type=float, default=45.0,
                   help="bound on the fibre rotation, degrees (default 45)")
    p.add_argument("--method", choices=("mma", "gcmma"), default="mma",
                   help="optimiser (default mma; gcmma: monotone, more evaluations per iteration)")
    p.add_argument("--move", type=float, default=0.1,
                   help="MMA move limit, fraction of the bound range (default 0.1)")
    p.add_argument("--t-relax", type=float, default=500.0,
                   help="reaction–diffusion model time per evaluation (default 500)")
    p.add_argument("--filter-radius", type=float, default=2.0,
                   help="Helmholtz filter radius of the rotation field, mm (default 2; 0 = none)")
    p.add_argument("--pressure", type=float, default=None,
                   help="pressure, kPa (default: the print's matched load, found by volume "
                   "control as in 'jaxmorph verify'; mu_soft t / R of the geometry when the "
                   "pattern's design directory no longer exists)")
    p.add_argument("--control", choices=("auto", "pressure", "volume"), default="auto",
                   help="how the matched load is held (default auto: its pressure, or its "
                   "cavity volume where it lies near or past the print's pressure maximum)")
    p.add_argument("--thickness", type=float, default=1.0, help="wall thickness, mm (default 1)")
    p.add_argument("--ratio", type=float, default=None,
                   help="stiff/soft modulus ratio (default: the S7 presets, ≈ 60)")
    p.add_argument("--no-steady", action="store_true",
                   help="skip running the refined field on to a steady state")
    p.add_argument("--resume", action="store_true", help="continue from OUT's checkpoint")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.set_defaults(func=run)


def run(args):
    from .. import design, refine

    problem = None
    if args.case:
        problem = design.builtin_problem(args.case, quick=args.quick)
    elif args.problem:
        problem = design.load_problem(args.problem)
    elif args.quick:
        raise ValueError("--quick applies with --case only")
    s = refine.refine_pattern(args.pattern, args.output, problem=problem,
                              pressure_kpa=args.pressure, thickness=args.thickness,
                              ratio=args.ratio, iterations=args.iterations,
                              max_angle_deg=args.max_angle, move=args.move, method=args.method,
                              t_relax=args.t_relax, filter_radius=args.filter_radius,
                              steady=not args.no_steady, control=args.control,
                              resume=args.resume,
                              progress=None if args.quiet else sys.stderr)
    keys = ("case", "pressure_kPa", "pressure_source", "control", "volume_ratio", "iterations",
            "evaluations", "before", "after", "after_steady", "improvement_rms", "seconds")
    print(json.dumps({"output": args.output, **{k: s[k] for k in keys if k in s}}, indent=2))
    return 0
