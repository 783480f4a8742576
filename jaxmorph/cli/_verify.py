"""`jaxmorph verify DIR -o OUT`: inflate the two-material pattern (Neo-Hookean, seed S7) and
compare it with the orientation design (bend angle vs pressure, S8; shapes)."""

import json


def register(sub):
    p = sub.add_parser(
        "verify", help="inflate the two-material Turing pattern and compare with the design",
        description="DIR is a pattern directory (pattern.npz from 'jaxmorph pattern'). The stiff "
        "(phase 1) and soft (phase 0) elements get the seed S7 Neo-Hookean materials (or the "
        "pair stiff, stiff/RATIO with --ratio); the tube (clamped base) is inflated to "
        "--pressure kPa. OUT receives bend_angle.csv and bend_angle.png (S8 bend angle: "
        "rotation of the tip section), shapes.pvd + shape_XXXX.vtu (deformed shapes), "
        "design_XXXX.vtu (the orientation design's SVK composite at the same pressures), "
        "summary.json (with the shape difference at the final common pressure).")
    p.add_argument("pattern", metavar="DIR", help="pattern directory")
    p.add_argument("-o", "--output", required=True, help="output directory")
    p.add_argument("--pressure", type=float, default=None,
                   help="final pressure, kPa (default from the geometry: mu_soft t / R, the soft "
                   "phase's thin-wall inflation-limit scale; 2.4 kPa for the S7 tube, R = 10 mm, "
                   "1 mm wall, whose pressure maximum is about 2.5 kPa); with --control volume "
                   "and a design to match, only the first step's size: the print is followed "
                   "until it bends as far as the design, at any pressure")
    p.add_argument("--steps", type=int, default=8, help="pressure steps (default 8)")
    p.add_argument("--thickness", type=float, default=1.0, help="wall thickness, mm (default 1)")
    p.add_argument("--refine", type=int, default=0,
                   help="midpoint subdivisions of the pattern mesh (default 0)")
    p.add_argument("--ratio", type=float, default=None,
                   help="stiff/soft modulus ratio (S10); default: the S7 presets (≈ 60)")
    p.add_argument("--control", choices=("pressure", "volume"), default="pressure",
                   help="inflation control (volume passes pressure maxima, and hands over to "
                        "arc length where the volume itself turns back; default pressure)")
    p.add_argument("--max-volume", type=float, default=3.0,
                   help="volume control stops at this cavity volume ratio V/V0 (default 3)")
    p.add_argument("--no-design", action="store_true",
                   help="skip the orientation-design comparison")
    p.add_argument("--design", default=None, metavar="DESIGN_DIR",
                   help="design directory to match (default: the one the pattern was made from)")
    p.add_argument("--no-match", action="store_true",
                   help="skip the comparison with the design's own shape at the matched load "
                        "(the print's load of equal S8 bend angle; matched.vtu, summary 'matched')")
    p.add_argument("--match-rule", choices=("auto", "bend", "shape"), default="auto",
                   help="the matched load: the print's first state of the design's S8 bend "
                        "angle (bend) or its state closest to the design's shape (shape, least "
                        "RMS: for designs whose tip does not turn, e.g. the S); auto (default): "
                        "bend unless the design's tip turns less than 5 degrees")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.set_defaults(func=run)


def run(args):
    from .. import verify

    prog = None if args.quiet else (lambda r: print(f"  {r}" if isinstance(r, str) else
                                                    f"  λ = {r.load_factor:.4f} "
                                                    f"{'ok' if r.converged else 'cut'} "
                                                    f"({r.iterations} it, {r.time:.1f} s)"))
    summary = verify.verify_pattern(args.pattern, args.output, pressure_kpa=args.pressure,
                                    steps=args.steps, thickness=args.thickness, refine=args.refine,
                                    ratio=args.ratio, control=args.control,
                                    max_volume_ratio=args.max_volume,
                                    compare_design=not args.no_design, progress=prog,
                                    design_dir=args.design, match=not args.no_match,
                                    match_rule=args.match_rule)
    print(json.dumps(summary, indent=2))
    return 0
