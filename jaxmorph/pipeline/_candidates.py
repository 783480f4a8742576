"""The run's pattern stage with several candidates: N Turing patterns of one design (seeds
`seed … seed + N − 1`), each printed (`verify.verify_pattern` at the run's `[verify]`
settings, matched against the design), the one whose print lies closest to the design kept.

Why: a Turing pattern is one random realisation, and its print's distance from the design
varies with it as much as with anything the run chooses (benchmarks/README.md, "The print's
spread over pattern seeds": the quick C's print at equal bend 2.6 / 4.9 / 3.3 % of L for seeds
0 / 1 / 2 of one design, the difference almost all out-of-plane tip deflection). The ranking
is the verify stage's own measure — the surface RMS between print and design at the matched
load (`summary["matched"]["rms_mm"]`) — with prints that never reach the matched load, or whose
verification failed, after all those that do.
"""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

from .. import _jit_memory

CANDIDATES_FILE = "candidates.json"


def _score(summary: dict | None) -> tuple:
    """Sort key of one candidate's verification: reached matches first, then least RMS."""
    m = (summary or {}).get("matched") or {}
    rms = m.get("rms_mm")
    if rms is None or not math.isfinite(rms):
        return (2, math.inf)
    return (0 if m.get("reached") else 1, float(rms))


def choose_pattern(design_dir, out_dir, n: int, seed: int, make_pattern, verify_pattern,
                   progress=None) -> dict:
    """Form `n` ≥ 2 patterns of `design_dir` (seeds `seed … seed + n − 1`) under
    `out_dir/candidates/seed_<s>/pattern`, print each into `…/verify`, and copy the best one's
    pattern files into `out_dir` (so `out_dir` is a pattern directory like any other).

    `make_pattern(design_dir, out, seed)` and `verify_pattern(pattern_dir, out)` run one
    candidate each (the caller binds the run's settings); a candidate whose verification raises
    is kept in the table with its error and ranked last. **Returns** (and writes to
    `out_dir/candidates.json`): `{"chosen_seed", "candidates": [{"seed", "rms_mm",
    "rms_over_length", "load_kPa", "reached", "closest_rms_mm", "error", "chosen"}, …]}`.
    Raises `RuntimeError` when no candidate could be verified."""
    from .. import io

    if int(n) != n or n < 2:
        raise ValueError(f"choose_pattern needs n ≥ 2 candidates, got {n!r}")
    out = Path(out_dir)
    rows, summaries = [], {}
    for s in range(int(seed), int(seed) + int(n)):
        base = out / "candidates" / f"seed_{s}"
        _jit_memory.relieve(progress)  # each candidate compiles its own print's programs
        make_pattern(design_dir, base / "pattern", s)
        try:
            summaries[s] = verify_pattern(base / "pattern", base / "verify")
            err = None
        except (RuntimeError, ValueError, ArithmeticError) as e:  # a failed print, not a bug
            summaries[s], err = None, f"{type(e).__name__}: {e}"
        m = (summaries[s] or {}).get("matched") or {}
        rows.append({"seed": s, "rms_mm": m.get("rms_mm"),
                     "rms_over_length": m.get("rms_over_length"), "load_kPa": m.get("load_kPa"),
                     "reached": m.get("reached"),
                     "closest_rms_mm": (m.get("closest_shape") or {}).get("rms_mm"),
                     "error": err})
        if progress is not None:
            r = rows[-1]
            if r["error"]:
                text = r["error"]
            elif r["rms_mm"] is None:
                text = "no matched load"
            else:
                text = (f"print RMS {r['rms_mm']:.3g} mm at {r['load_kPa']:.3g} kPa"
                        + ("" if r["reached"] else " (match not reached)"))
            progress(f"candidate seed {s}: {text}")
    best = min(summaries, key=lambda s: (_score(summaries[s]), s))
    if _score(summaries[best])[0] == 2:
        raise RuntimeError(f"none of the {n} pattern candidates (seeds {seed}–{seed + n - 1}) "
                           "could be compared with the design at a matched load: "
                           + "; ".join(f"seed {r['seed']}: {r['error'] or 'no match'}"
                                       for r in rows))
    for r in rows:
        r["chosen"] = r["seed"] == best
    src = out / "candidates" / f"seed_{best}" / "pattern"
    # stats.json last: the stage's summary file (pipeline.STAGE_FILES)
    for f in sorted((p for p in src.iterdir() if p.is_file()),
                    key=lambda p: (p.name == "stats.json", p.name)):
        shutil.copy2(f, out / f.name)
    table = {"chosen_seed": best, "candidates": rows}
    io.write_text(out / CANDIDATES_FILE, json.dumps(table, indent=2))
    return table
