"""Issue 13's quick design, then and now, in one run: CPU time and objective history.

Issue 13 timed `jaxmorph design c-shape --quick` on main at a4a5430 (105 s CPU on a busier
machine). Today's `--quick` c-shape is another problem, so this script runs that revision's own
quick case (a git worktree of `--against`, imported through `PYTHONPATH`) beside the same
problem on this tree (`benchmarks/issue13_quick_c.toml`), alternating, each a fresh process:
this tree cold (`--no-cache`: every program compiled) and with the CLI's persistent cache (its
default; the first cached run fills the directory and is not counted). CPU = the child's user
+ system time (`resource.getrusage`). Then both objective histories side by side.

    .venv/bin/python benchmarks/bench_quick_design.py [--against a4a5430] [--rounds 3]

Machine of the recorded numbers: benchmarks/README.md ("The issue's quick design, reproduced").
"""

import argparse
import csv
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "benchmarks" / "issue13_quick_c.toml"
_CLI = "import sys; from jaxmorph.cli import main; sys.argv = ['jaxmorph', *sys.argv[1:]]; main()"


def timed(args, cwd, env):
    """(wall s, CPU s) of one child process; raises if it fails."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", _CLI, *args], cwd=cwd, env=env,
                         capture_output=True, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if out.returncode != 0:
        raise RuntimeError(f"{' '.join(args)} failed:\n{out.stderr[-2000:]}")
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def history(path):
    with open(path / "history.csv") as f:
        return [float(r["objective"]) for r in csv.DictReader(f)]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--against", default="a4a5430", help="the revision issue 13 measured")
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        old = tmp / "old"
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", "-q", str(old),
                        args.against], check=True)
        try:
            base_env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
            env_old = {**base_env, "PYTHONPATH": str(old), "JAXMORPH_CACHE_DIR": "off"}
            env_new = {**base_env, "PYTHONPATH": str(ROOT)}
            env_cached = {**env_new, "JAXMORPH_CACHE_DIR": str(tmp / "cache")}
            new_args = ["design", "custom", "-c", str(CONFIG)]
            timed([*new_args, "-o", str(tmp / "fill")], tmp, env_cached)  # fills the cache
            rows = []
            for r in range(args.rounds):
                t_old = timed(["design", "c-shape", "--quick", "-o", str(tmp / f"old{r}")],
                              tmp, env_old)
                t_cold = timed(["--no-cache", *new_args, "-o", str(tmp / f"cold{r}")], tmp,
                               env_new)
                t_cached = timed([*new_args, "-o", str(tmp / f"cached{r}")], tmp, env_cached)
                rows.append((r, t_old, t_cold, t_cached))
            h_old, h_new = history(tmp / "old0"), history(tmp / "cold0")
            h_cached = history(tmp / f"cached{args.rounds - 1}")
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(old)],
                           check=False)

    print(f"# issue 13's quick C: {args.against} (`design c-shape --quick`) vs this tree "
          f"({CONFIG.name}), alternating, one process each; wall / CPU s")
    print(f"{'round':>5} {args.against + ' wall':>12} {'CPU':>7} {'cold wall':>10} {'CPU':>7} "
          f"{'cached wall':>12} {'CPU':>7} {'old/cold CPU':>13} {'old/cached CPU':>15}")
    for r, (wo, co), (wc, cc), (wk, ck) in rows:
        print(f"{r:>5} {wo:>12.1f} {co:>7.1f} {wc:>10.1f} {cc:>7.1f} {wk:>12.1f} {ck:>7.1f} "
              f"{co / cc:>13.2f} {co / ck:>15.2f}")
    print("\n# objective history (J per MMA iteration)")
    print(f"{'it':>3} {args.against:>22} {'this tree':>22} {'relative difference':>20}")
    for k, (a, b) in enumerate(zip(h_old, h_new)):
        print(f"{k:>3} {a:>22.15g} {b:>22.15g} {(b - a) / a:>20.2e}")
    if len(h_old) != len(h_new) or h_new != h_cached:
        print("warning: histories of different length, or the cached run's history differs")


if __name__ == "__main__":
    main()
