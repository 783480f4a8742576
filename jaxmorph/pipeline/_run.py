"""design -> pattern -> verify into one directory, with `--resume` and a Markdown report."""

from __future__ import annotations

import json
import platform
import shutil
import sys
import time
from pathlib import Path

from .. import _jit_memory
from ._candidates import CANDIDATES_FILE, choose_pattern
from ._config import RunConfig, pattern_model, print_refine_levels

# the file whose presence marks a finished stage (each stage writes it last)
STAGE_FILES = {"design": "summary.json", "pattern": "stats.json", "refine": "refine.json",
               "verify": "summary.json"}
STAGES = ("design", "pattern", "verify")  # the default run; `RunConfig.stages` adds "refine"


def _say(progress, text):
    if progress is not None:
        print(text, file=progress, flush=True)


def stage_finished(out_dir, stage: str, digest: str) -> bool:
    """True when `out_dir/stage` holds its summary file and a `stage.json` of the same config
    hash marked finished."""
    d = Path(out_dir) / stage
    mark = d / "stage.json"
    if not ((d / STAGE_FILES[stage]).is_file() and mark.is_file()):
        return False
    try:
        m = json.loads(mark.read_text())
    except json.JSONDecodeError:
        return False
    return m.get("hash") == digest and bool(m.get("finished"))


def _mark(out_dir, stage, digest, finished, cfg, seconds=None):
    from .. import io

    d = Path(out_dir) / stage
    io.write_json(d / "stage.json", {"stage": stage, "hash": digest, "finished": finished,
                                     "seconds": seconds, "config": cfg}, default=str)


def _stage_hash(mark: Path):
    """The config hash a stage directory's `stage.json` records (None if absent/unreadable)."""
    try:
        return json.loads(mark.read_text()).get("hash")
    except (OSError, ValueError, AttributeError):
        return None


def design_resumable(stage_dir, digest: str, problem, progress=None) -> bool:
    """Whether an interrupted design stage in `stage_dir` may continue from its checkpoint: its
    `stage.json` has the config hash `digest`, `checkpoint.npz` exists, and the checkpoint's
    problem signature is `problem`'s (same fields, same jaxmorph version). A checkpoint of
    another problem is reported on `progress` and the stage starts again (False)."""
    from .. import design, optim

    d = Path(stage_dir)
    if not ((d / "stage.json").is_file() and _stage_hash(d / "stage.json") == digest
            and (d / "checkpoint.npz").is_file()):
        return False
    try:
        design.check_checkpoint_problem(d / "checkpoint.npz", problem)
    except optim.CheckpointError as e:
        _say(progress, f"[run] design: not resuming ({e}); starting the stage again")
        return False
    return True


def run_pipeline(config: RunConfig, out_dir, resume: bool = False, progress=sys.stderr) -> dict:
    """Run the stages of `config` into `out_dir/{design,pattern,[refine,]verify}` and write
    `out_dir/report.md`, `out_dir/figures/deformed_shapes.png` and `out_dir/summary.json`.

    `resume`: skip every stage whose summary file exists with the same config hash (the hash
    of a stage includes its upstream stages'); an interrupted design stage of the same hash
    continues from its MMA checkpoint. Without `resume` every stage runs again.
    **Returns:** the run summary (also `summary.json`): per stage its hash, whether it was
    skipped, seconds, and the headline numbers.
    """
    from .. import design, io, refine, turing

    t0 = time.perf_counter()
    out = Path(out_dir)
    io.check_output_dir(out)
    design.check_problem_size(config.problem)
    out.mkdir(parents=True, exist_ok=True)
    hashes = config.stage_hashes()
    cfg = config.to_dict()
    done, seconds = {}, {}
    upstream_rerun = False
    for stage in config.stages:
        skip = resume and not upstream_rerun and stage_finished(out, stage, hashes[stage])
        done[stage] = skip
        if skip:
            _say(progress, f"[run] {stage}: finished earlier with the same config, skipped")
            seconds[stage] = json.loads((out / stage / "stage.json").read_text()).get("seconds")
            continue
        upstream_rerun = True
        # A long-lived process (a notebook running pipeline after pipeline) stays under the
        # kernel's memory-map limit: every compiled program holds maps (`_jit_memory`).
        _jit_memory.relieve(lambda text: _say(progress, f"[run] {text}"))
        _say(progress, f"[run] {stage} ...")
        ts = time.perf_counter()
        d = out / stage
        prev = d / "stage.json"
        cont = (stage == "design" and resume
                and design_resumable(d, hashes[stage], config.problem, progress))
        if prev.is_file() and not cont:
            # a stage directory this pipeline wrote before: clear it, so that no output of an
            # earlier config (e.g. shape_0007.vtu of a run with more pressure steps) survives
            shutil.rmtree(d)
        _mark(out, stage, hashes[stage], False, cfg[stage])
        if stage == "design":
            design.run_design(config.problem, d, resume=cont, progress=progress)
        elif stage == "pattern":
            p = config.pattern
            model = pattern_model(p)
            level = p["refine"]
            if level == "print":
                mesh, _, _ = turing.read_design(out / "design")
                level = print_refine_levels(mesh, model, config.verify["thickness"])
                _say(progress, f"[run] pattern: {level} subdivision level(s) (refine = \"print\")")
            make = lambda src, dst, seed: turing.make_pattern(  # noqa: E731
                src, dst, model, refine=level, fraction=p["fraction"], seed=seed,
                t_max=p["t_max"], t_min=p["t_min"], tol=p["tol"], scheme=p["scheme"],
                solver=p["solver"], dt=p["dt"], integrator=p["integrator"],
                progress=None if progress is None else True)
            if p["candidates"] == 1:
                make(out / "design", d, p["seed"])
            else:
                choose_pattern(out / "design", d, p["candidates"], p["seed"], make,
                               lambda src, dst: _verify(config, src, dst, out, None,
                                                        compare_design=False),
                               progress=None if progress is None else
                               (lambda text: _say(progress, f"[run] pattern: {text}")))
        elif stage == "refine":
            r, v = config.refine, config.verify
            refine.refine_pattern(out / "pattern", d, problem=config.problem,
                                  pressure_kpa=r["pressure_kpa"], thickness=v["thickness"],
                                  ratio=v["ratio"], iterations=r["iterations"],
                                  max_angle_deg=r["max_angle_deg"], move=r["move"],
                                  method=r["method"], control=r["control"],
                                  t_relax=r["t_relax"], filter_radius=r["filter_radius"],
                                  steady=r["steady"], progress=progress)
        else:
            prog = None if progress is None else (
                lambda r: _say(progress, f"  {r}" if isinstance(r, str) else
                               f"  λ = {r.load_factor:.4f} {'ok' if r.converged else 'cut'}"))
            source = out / ("refine" if "refine" in config.stages else "pattern")
            _verify(config, source, d, out, prog)
        seconds[stage] = round(time.perf_counter() - ts, 2)
        _mark(out, stage, hashes[stage], True, cfg[stage], seconds[stage])
    from ._report import overlay_figure, shapes_figure, write_report

    shapes_figure(out)
    overlay_figure(out, config.problem)
    summary = collect_summary(out, config, hashes, done, seconds)
    summary["seconds"] = round(time.perf_counter() - t0, 2)
    io.write_json(out / "summary.json", summary, default=float)
    io.write_json(out / "report.json", headline(config, summary), default=float)
    write_report(out, summary)
    return summary


def _verify(config, source, dest, out, progress, compare_design=None):
    """`verify.verify_pattern` of the pattern directory `source` into `dest` at the run's
    `[verify]` settings (matched against the run's design for a tube)."""
    from .. import verify

    v = config.verify
    return verify.verify_pattern(
        source, dest, pressure_kpa=v["pressure_kpa"], steps=v["steps"], thickness=v["thickness"],
        refine=v["refine"], ratio=v["ratio"], control=v["control"],
        max_volume_ratio=v["max_volume_ratio"],
        compare_design=v["compare_design"] if compare_design is None else compare_design,
        progress=progress,
        design_dir=out / "design" if config.problem.geometry["kind"] == "tube" else None,
        match=v["match"], match_rule=v["match_rule"])


def headline(config, summary) -> dict:
    """`report.json`: the run's headline numbers (None where a stage does not define one):
    `target_bend_deg` (a C-shape's target), `design_bend_deg`, `design_rms_mm` (centreline to
    target), `print_bend_deg`, `print_match_load` (kPa, the print's load of equal bend),
    `print_match_reached`, `print_rms_mm` / `print_max_mm` (print vs design surfaces there),
    `print_match_rule`, `print_closest_load` / `print_closest_rms_mm` (under the bend rule: the
    path's state closest to the design's shape, `verify`'s shape rule on the same path),
    `print_peak_bend_deg` (the largest bend on the print's path) and `print_limit_passed` (the
    path was followed past it: the print does not bend further), `tube_length_mm`,
    `pattern_seed` (the printed pattern's seed: the best of `pattern_candidates`), `wall_s`."""
    o, g = config.problem.objective, config.problem.geometry
    d, m = summary.get("design", {}), summary.get("matched") or {}
    arc = o["kind"] == "centreline" and o["curve"] == "arc" and not o["curve_file"]
    return {"case": config.case, "quick": config.quick,
            "target_bend_deg": float(o["angle_deg"]) if arc else None,
            "design_bend_deg": d.get("bend_angle_deg"),
            "design_rms_mm": d.get("centreline_rms_error_mm"),
            "print_bend_deg": m.get("bend_deg"), "print_match_load": m.get("load_kPa"),
            "print_match_reached": m.get("reached"), "print_rms_mm": m.get("rms_mm"),
            "print_max_mm": m.get("max_mm"), "print_match_rule": m.get("rule"),
            "print_closest_load": (summary.get("closest_shape") or {}).get("load_kPa"),
            "print_closest_rms_mm": (summary.get("closest_shape") or {}).get("rms_mm"),
            "print_peak_bend_deg": (summary.get("bend_peak") or {}).get("bend_deg"),
            "print_limit_passed": (summary.get("bend_peak") or {}).get("passed"),
            "tube_length_mm": float(g["length"]) if g["kind"] == "tube" else None,
            "pattern_seed": next((c["seed"] for c in summary.get("pattern_candidates", ())
                                  if c["chosen"]), config.pattern["seed"]),
            "pattern_candidates": config.pattern["candidates"],
            "wall_s": summary.get("seconds")}


def collect_summary(out, config, hashes, skipped, seconds) -> dict:
    """The run summary from the three stage summary files."""
    ds = json.loads((out / "design" / "summary.json").read_text())
    ps = json.loads((out / "pattern" / "stats.json").read_text())
    vs = json.loads((out / "verify" / "summary.json").read_text())
    s5 = ps.get("s5", {})
    pick = lambda d, keys: {k: d[k] for k in keys if k in d}  # noqa: E731
    extra = {}
    cand = out / "pattern" / CANDIDATES_FILE
    if config.pattern.get("candidates", 1) > 1 and cand.is_file():
        extra["pattern_candidates"] = json.loads(cand.read_text())["candidates"]
    if "refine" in config.stages:
        rs = json.loads((out / "refine" / "refine.json").read_text())
        extra["refine"] = {
            **{f"{k}_rms_mm": rs[k]["rms_mm"] for k in ("before", "after", "after_steady")
               if k in rs},
            **{f"{k}_bend_deg": rs[k]["bend_deg"] for k in ("before", "after", "after_steady")
               if k in rs},
            **pick(rs, ("improvement_rms", "iterations", "evaluations", "rotation_deg_max"))}
    return {
        "case": config.case, "quick": config.quick,
        "stages": {st: {"hash": hashes[st], "skipped": bool(skipped[st]),
                        "seconds": seconds.get(st)} for st in config.stages},
        "design": pick(ds, ("objective_initial", "objective", "reduction", "iterations",
                            "bend_angle_deg", "initial_bend_angle_deg", "twist_angle_deg",
                            "centreline_rms_error_mm", "saddle_amplitude_mm", "nodes",
                            "elements", "rank_one_defect_max")),
        "pattern": {"nodes": ps.get("nodes"), "triangles": ps.get("triangles"),
                    "steps": ps.get("steps"),
                    "converged": (ps.get("time_stepping") or {}).get("converged"),
                    **pick(s5, ("stripe_period_mm", "order_parameter", "mean_angle_deg",
                                "fraction_within_15deg", "phase_area_fraction"))},
        "verify": pick(vs, ("final_pressure_kPa", "final_bend_angle_deg",
                            "design_final_bend_angle_deg", "shape_rms_mm", "shape_max_mm",
                            "shape_rms_over_length", "final_volume_ratio", "modulus_ratio",
                            "stiff_area_fraction", "nodes", "triangles")),
        **({"matched": {k: v for k, v in vs["matched"].items()
                        if k not in ("design_curve", "closest_shape")}}
           if vs.get("matched") else {}),
        **({"closest_shape": vs["matched"]["closest_shape"]}
           if (vs.get("matched") or {}).get("closest_shape") else {}),
        **({"bend_peak": vs["bend_peak"]} if vs.get("bend_peak") else {}),
        **extra,
        "config": config.to_dict(),
        "machine": f"{platform.machine()}, {__import__('os').cpu_count()} cores",
    }
