"""`jaxmorph run CASE [-c config.toml] [--quick] -o DIR [--resume]`: design -> pattern ->
verify with a Markdown report."""

import argparse
import json
import sys


def register(sub):
    from ..design import BUILTIN_CASES

    p = sub.add_parser(
        "run", help="the whole job: orientation design -> Turing pattern -> verification + report",
        description="CASE is a built-in case (" + ", ".join(BUILTIN_CASES) + ") or 'custom' "
        "(the design problem from -c). The TOML config (-c) has the design sections [geometry] "
        "[material] [load] [design] [objective] [optimiser] [newton] (see 'jaxmorph design "
        "--help') and [pattern] (fraction, reading, w, l, length_unit, seed, t_max, t_min, tol, "
        "scheme, dt, solver, refine) and [verify] (pressure_kpa, steps, thickness, refine, "
        "ratio, control, max_volume_ratio, compare_design, match, match_rule) and [refine] (iterations, "
        "max_angle_deg, move, method, t_relax, filter_radius, steady: the differentiable pattern "
        "refinement of 'jaxmorph refine', off unless iterations > 0; verify then inflates the "
        "refined pattern); see jaxmorph.pipeline.STAGE_SCHEMA. Unknown keys are errors.\n\n"
        "DIR receives design/, pattern/, [refine/,] verify/ (the stage directories, each with stage.json "
        "holding its config hash), figures/deformed_shapes.png, report.md and summary.json.",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("case", metavar="CASE", help="built-in case or 'custom'")
    p.add_argument("-c", "--config", help="TOML file (design sections + [pattern] + [verify])")
    p.add_argument("-o", "--output", required=True, help="run directory")
    p.add_argument("--quick", action="store_true",
                   help="coarse design mesh, 6 MMA iterations, shorter Turing run, 4 pressure "
                   "steps (under 10 minutes on 2 cores)")
    p.add_argument("--resume", action="store_true",
                   help="skip stages already finished with the same config hash (an interrupted "
                   "design continues from its checkpoint)")
    p.add_argument("--refine", type=int, metavar="N", default=None,
                   help="run the pattern refinement stage with N MMA iterations (sets "
                   "refine.iterations; default: the config's, 0 = off)")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.set_defaults(func=run)


def run(args):
    from .. import pipeline

    cfg = pipeline.load_config(args.case, args.config, quick=args.quick,
                               overrides=None if args.refine is None else
                               {"refine": {"iterations": args.refine}})
    s = pipeline.run_pipeline(cfg, args.output, resume=args.resume,
                              progress=None if args.quiet else sys.stderr)
    print(json.dumps({"output": args.output, "report": f"{args.output}/report.md",
                      "seconds": s["seconds"],
                      "stages": {k: v["skipped"] for k, v in s["stages"].items()},
                      "design": s["design"], **({"refine": s["refine"]} if "refine" in s else {}),
                      "verify": s["verify"]}, default=float))
    return 0
