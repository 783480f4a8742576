"""`jaxmorph design CASE [-c config.toml] [--quick] -o DIR [--resume]`: orientation design."""

import argparse
import json
import sys
from pathlib import Path


def register(sub):
    from ..design import BUILTIN_CASES

    p = sub.add_parser(
        "design", help="optimise a fibre orientation field so that the inflated shape hits a target",
        description="Nonlinear MITC3 shell + implicit-differentiation gradient + MMA. CASE is a built-in case ("
        + ", ".join(BUILTIN_CASES) + ") or 'custom' (everything from -c). A TOML config "
        "(-c) overrides the case field by field, sections [geometry] [material] [load] [design] "
        "[objective] [optimiser] [newton]; see jaxmorph.design.SCHEMA.\n\n"
        "DIR receives design.npz (input of 'jaxmorph pattern'), orientation.vtu, deformed.vtu, "
        "history.csv, history.png, fibres_unrolled.png, summary.json and checkpoint.npz.",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("case", metavar="CASE", help="built-in case or 'custom'")
    p.add_argument("-c", "--config", help="TOML file overriding the case")
    p.add_argument("-o", "--output", required=True, help="output directory")
    p.add_argument("--quick", action="store_true",
                   help="coarse mesh and 6 iterations (a few minutes on 2 cores)")
    p.add_argument("--resume", action="store_true",
                   help="continue from DIR/checkpoint.npz (bit for bit); refused when the "
                   "checkpoint was written for a different problem (any field, e.g. the "
                   "pressure) or jaxmorph version, naming the differing fields")
    p.add_argument("--force", action="store_true",
                   help="with --resume: continue a checkpoint of a different problem anyway "
                   "(its array shapes must still match)")
    p.add_argument("--max-iter", type=int, help="override optimiser.max_iter")
    p.add_argument("--pressure", type=float, help="override load.pressure_kpa (kPa)")
    p.add_argument("--parameterisation", choices=("tensor", "vector", "double-angle", "angle"),
                   help="override design.parameterisation")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.set_defaults(func=run)


def run(args):
    from .. import design
    from ..design import read_toml, resolve_curve_file

    if args.force and not args.resume:
        raise ValueError("--force only applies with --resume")
    over = resolve_curve_file(read_toml(args.config), Path(args.config).parent) if args.config else {}
    for sec, key, val in (("optimiser", "max_iter", args.max_iter),
                          ("load", "pressure_kpa", args.pressure),
                          ("design", "parameterisation", args.parameterisation)):
        if val is not None:
            over.setdefault(sec, {})[key] = val
    if args.case == "custom":
        if not args.config:
            raise ValueError("CASE 'custom' needs a config file (-c) with an [objective] table")
        problem = design.problem_from_dict(over)
        if args.quick:
            raise ValueError("--quick applies to the built-in cases only")
    else:
        problem = design.builtin_problem(args.case, quick=args.quick, overrides=over)
    s = design.run_design(problem, args.output, resume=args.resume, force=args.force,
                          progress=None if args.quiet else sys.stderr)
    keys = ("case", "objective_initial", "objective", "reduction", "iterations", "seconds",
            "bend_angle_deg", "twist_angle_deg", "centreline_rms_error_mm", "tip_tangent_error_deg",
            "saddle_amplitude_mm")
    print(json.dumps({"output": args.output, **{k: s[k] for k in keys if k in s}}))
    return 0
