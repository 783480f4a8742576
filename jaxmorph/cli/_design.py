"""`jaxmorph design CASE [-c config.toml] [--quick] -o DIR [--resume]`: orientation design."""

import argparse
import json
import re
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
    p.add_argument("--parameterisation",
                   choices=("tensor", "tensor-projected", "vector", "double-angle", "angle"),
                   help="override design.parameterisation")
    p.add_argument("--batch", metavar="FILE",
                   help="a TOML file of [[variant]] tables, each overriding the case (and -c) "
                   "like a config, with an optional label = \"name\" (its directory; default "
                   "00, 01, ...): all variants in one vmapped program (same mesh and objective "
                   "kind; loads, targets, starts differ), DIR/<label>/ each and DIR/batch.json")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.set_defaults(func=run)


_LABEL = re.compile(r"^[A-Za-z0-9._-]{1,64}$")


def batch_variants(path, base: dict):
    """`(labels, overrides)` of a `--batch` file: its `[[variant]]` tables merged over `base`
    section by section; `ValueError` naming the file and variant for a malformed one."""
    from ..design import read_toml

    d = read_toml(path)
    unknown = sorted(set(d) - {"variant"})
    vs = d.get("variant")
    if unknown or not isinstance(vs, list) or not vs or not all(isinstance(v, dict) for v in vs):
        raise ValueError(f"{path}: a batch file holds [[variant]] tables only (one per design), "
                         f"got {sorted(d) or 'nothing'}")
    labels, overrides = [], []
    for i, v in enumerate(vs):
        v = dict(v)
        label = v.pop("label", f"{i:02d}")
        if not (isinstance(label, str) and _LABEL.match(label) and label not in (".", "..")):
            raise ValueError(f"{path}: variant {i}: label must be 1-64 letters, digits, '.', "
                             f"'_' or '-' (a directory name), got {label!r}")
        if label in labels:
            raise ValueError(f"{path}: variant {i}: label {label!r} is used twice")
        merged = {sec: dict(vals) if isinstance(vals, dict) else vals for sec, vals in base.items()}
        for sec, vals in v.items():
            if isinstance(vals, dict) and isinstance(merged.get(sec), dict):
                merged[sec] = {**merged[sec], **vals}
            else:
                merged[sec] = vals
        labels.append(label)
        overrides.append(merged)
    return labels, overrides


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
        if args.quick:
            raise ValueError("--quick applies to the built-in cases only")

    def problem_of(overrides):
        if args.case == "custom":
            return design.problem_from_dict(overrides)
        return design.builtin_problem(args.case, quick=args.quick, overrides=overrides)

    if args.batch:
        if args.resume or args.force:
            raise ValueError("--batch runs one compiled program without checkpoints: no --resume")
        labels, overs = batch_variants(args.batch, over)
        problems = []
        for label, o in zip(labels, overs):
            try:
                problems.append(problem_of(o))
            except ValueError as e:
                raise ValueError(f"{args.batch}: variant {label!r}: {e}") from None
        s = design.run_batch(problems, args.output, labels=labels,
                             progress=None if args.quiet else sys.stderr)
        print(json.dumps({"output": args.output, **s}, default=float))
        return 0
    problem = problem_of(over)
    s = design.run_design(problem, args.output, resume=args.resume, force=args.force,
                          progress=None if args.quiet else sys.stderr)
    keys = ("case", "objective_initial", "objective", "reduction", "iterations", "seconds",
            "bend_angle_deg", "twist_angle_deg", "centreline_rms_error_mm", "tip_tangent_error_deg",
            "saddle_amplitude_mm")
    print(json.dumps({"output": args.output, **{k: s[k] for k in keys if k in s}}))
    return 0
