"""The print's distance from its design over pattern seeds, at stiffness ratios R (issue 14
item 4: "print-vs-design RMS at the matched load for C and S at ratios 10, 20, 60, 100").

Each row is one `jaxmorph run CASE --quick` of the design in the print's linear moduli
(`materials.laminate_constants()` of the pair verify prints at ratio R,
`verify.modulus_ratio_materials(R)`: the S7 stiff phase and one R times softer; 1 mm wall, the
design load scaled by 60.26 / R from the example configs'), with `[pattern] candidates = N`: N Turing patterns of the one design (seeds 0 … N−1), each printed and compared
with the design at the matched load; the run keeps the closest. The table lists every seed's
RMS / L, their mean and spread, the kept one's, and the ranges over the seeds of the
patterns' S5 order parameter and mean stripe–fibre angle.

    python benchmarks/study_print_candidates.py [--cases c-shape,s-shape] [--ratios 10,20,60,100]
        [--candidates 4] [--out /tmp/print_candidates]

Each row is its own `jaxmorph run` process, with `--resume`: a finished row is read back, not
recomputed. Prints a Markdown table; one row takes 2–5 minutes on a 2-core box.
"""

import argparse
import json
import resource
import subprocess
import sys
import statistics
import time
from pathlib import Path

from jaxmorph import materials, pipeline, verify

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
CONFIGS = {"c-shape": EXAMPLES / "c_print_moduli.toml", "s-shape": EXAMPLES / "s_print_moduli.toml"}
S7_RATIO = float(materials.STIFF.C10 / materials.SOFT.C10)


def config(case, ratio, candidates) -> dict:
    """The run config (a TOML-able dict of sections) of one row."""
    import tomllib

    d = tomllib.loads(CONFIGS[case].read_text())
    d["material"] = {**d["material"],
                     **materials.laminate_constants(*verify.modulus_ratio_materials(ratio))}
    d["load"]["pressure_kpa"] = d["load"]["pressure_kpa"] * S7_RATIO / ratio
    d.setdefault("pattern", {})["candidates"] = candidates
    d.setdefault("verify", {})["ratio"] = ratio
    pipeline.config_from_dict(case, d, quick=True)  # valid before any work
    return d


def _toml(d: dict) -> str:
    val = lambda v: (("true" if v else "false") if isinstance(v, bool) else  # noqa: E731
                     f'"{v}"' if isinstance(v, str) else repr(v))
    return "\n".join(f"[{sec}]\n" + "".join(f"{k} = {val(v)}\n" for k, v in t.items())
                     for sec, t in d.items())


def _stripes(out: Path, rows) -> str:
    """The candidates' S5 stripe statistics (`pattern/candidates/seed_K/pattern/stats.json`):
    the ranges of the order parameter and of the mean stripe–fibre angle over the seeds."""
    s5 = [json.loads((out / "pattern" / "candidates" / f"seed_{x['seed']}" / "pattern" /
                      "stats.json").read_text())["s5"] for x in rows]
    rng = lambda k, f: "–".join(dict.fromkeys(  # noqa: E731
        format(v, f) for v in (min(d[k] for d in s5), max(d[k] for d in s5))))
    return f"{rng('order_parameter', '.3f')}, {rng('mean_angle_deg', '.1f')}°"


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", default="c-shape,s-shape")
    ap.add_argument("--ratios", default="10,20,60,100")
    ap.add_argument("--candidates", type=int, default=4)
    ap.add_argument("--out", default="/tmp/print_candidates")
    a = ap.parse_args()
    print("| case | R | design load (kPa) | design: bend, centreline RMS | RMS / L per seed (matched "
          "load) | mean ± sd | kept: seed, RMS / L, load (kPa) | stripes: order, mean angle to "
          "the fibres | run wall / CPU s |")
    print("|---|---|---|---|---|---|---|---|---|")
    for case in a.cases.split(","):
        for r in [float(v) for v in a.ratios.split(",")]:
            cfg = config(case, r, a.candidates)
            out = Path(a.out) / f"{case}_R{r:g}"
            out.parent.mkdir(parents=True, exist_ok=True)
            toml = out.parent / f"{case}_R{r:g}.toml"
            toml.write_text(_toml(cfg))
            # one process per row: a long-lived process that compiles every row's programs
            # failed in its 6th row: "LLVM compilation error: Cannot allocate memory" with 20 GB
            # free (likely its count of memory maps, vm.max_map_count 65 530)
            w, c0 = time.perf_counter(), resource.getrusage(resource.RUSAGE_CHILDREN)
            subprocess.run([sys.executable, "-m", "jaxmorph.cli", "run", case, "--quick", "-c",
                            str(toml), "-o", str(out), "--resume", "--quiet"], check=True,
                           stdout=subprocess.DEVNULL)
            c1 = resource.getrusage(resource.RUSAGE_CHILDREN)
            w, c = time.perf_counter() - w, (c1.ru_utime + c1.ru_stime) - (c0.ru_utime + c0.ru_stime)
            s = json.loads((out / "summary.json").read_text())
            load = s["config"]["design"]["load"]["pressure_kpa"]
            rows = s["pattern_candidates"]
            per = [x["rms_over_length"] for x in rows]
            ok = [v for v in per if v is not None]
            kept = next(x for x in rows if x["chosen"])
            d, m = s["design"], s.get("matched", {})
            print(f"| {case} | {r:g} | {load:.3g} | "
                  f"{d['bend_angle_deg']:.1f}°, {d['centreline_rms_error_mm']:.2f} mm | "
                  + ", ".join("—" if v is None else f"{100 * v:.2f} %" for v in per) + " | "
                  + (f"{100 * statistics.mean(ok):.2f} ± {100 * statistics.stdev(ok):.2f} %"
                     if len(ok) > 1 else "—")
                  + f" | {kept['seed']}, {100 * m.get('rms_over_length', float('nan')):.2f} %, "
                  f"{m.get('load_kPa', float('nan')):.3g} | {_stripes(out, rows)} | "
                  f"{w:.0f} / {c:.0f} |", flush=True)
            (out / "study_row.json").write_text(json.dumps({"per_seed": per, "kept": kept}))


if __name__ == "__main__":
    main()
