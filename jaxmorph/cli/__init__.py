"""The `jaxmorph` command line.

Each subcommand lives in its own module with a `register(subparsers)` function that adds its
parser and sets `func`; `main` wires them together. Pressures are given in kPa at the command
line and converted to the package's MPa.

Errors: every error ends in one line `jaxmorph COMMAND: error: ...` on stderr and exit status 1
(user errors: `ValueError`, `OSError`) or 70 (anything else, an internal error), never a
traceback unless `--debug` is given. Before the command runs, its output location (`-o`) is
checked for writability and `mesh -o FILE` for a known extension. Ctrl-C (SIGINT) exits with
130 and, for `design` and `run`, names the last checkpoint and the command that resumes it.
Warnings print as `jaxmorph COMMAND: warning: ...`.
"""

import argparse
import shlex
import sys
import warnings
from pathlib import Path

from .._interrupt import is_interrupt as _is_interrupt  # a Ctrl-C that jax wrapped
from . import _demo, _design, _mesh, _pattern, _refine, _verify, _export, _sweep, _run

_COMMANDS = (_mesh, _demo, _pattern, _verify, _refine, _design, _sweep, _export, _run)


def build_parser() -> argparse.ArgumentParser:
    from .. import __version__

    parser = argparse.ArgumentParser(
        prog="jaxmorph",
        description="Differentiable design of inflatable shape-morphing structures "
        "(orientation design -> Turing pattern -> verification). Units: mm, N, MPa; "
        "pressures at the command line in kPa.",
    )
    parser.add_argument("--version", action="version", version=f"jaxmorph {__version__}")
    parser.add_argument(
        "--cache-dir", metavar="DIR", default=None,
        help="JAX persistent compilation cache (default: $JAXMORPH_CACHE_DIR, else "
        "$XDG_CACHE_HOME/jaxmorph/xla or ~/.cache/jaxmorph/xla): a second run of the same case "
        "loads its compiled solver instead of recompiling")
    parser.add_argument("--no-cache", action="store_true",
                        help="do not use the persistent compilation cache (same as "
                        "JAXMORPH_CACHE_DIR=off)")
    parser.add_argument("--debug", action="store_true",
                        help="show the full traceback of an error instead of the one-line message")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for module in _COMMANDS:
        module.register(sub)
    return parser


def _precheck(args):
    """Checks before any work: the output location is writable, a mesh file's extension known."""
    out = getattr(args, "output", None)
    if out is None:
        return
    from .. import io

    if args.command == "mesh":
        io.mesh_format(out)
        io.check_output_dir(Path(out).parent, "directory of the output file")
    else:
        io.check_output_dir(out)


def _checkpoint_of(args) -> Path | None:
    """The checkpoint an interrupted command leaves behind (None if it has none)."""
    out = getattr(args, "output", None)
    if out is None:
        return None
    if args.command == "design":
        return Path(out) / "checkpoint.npz"
    if args.command == "run":
        return Path(out) / "design" / "checkpoint.npz"
    if args.command == "refine":
        from ..refine import CHECKPOINT

        return Path(out) / CHECKPOINT
    return None


def _interrupted(args, argv) -> str:
    """The message after Ctrl-C: where the last checkpoint is and how to resume from it."""
    ck = _checkpoint_of(args)
    msg = f"jaxmorph {args.command}: interrupted"
    if ck is None:
        return msg + "; nothing to resume (run the command again)"
    if not ck.is_file():
        return msg + f" before the first checkpoint ({ck} not written yet); run the command again"
    try:
        from ..optim import load_metadata

        it = f" (iteration {load_metadata(ck)['iteration']})"
    except (ValueError, KeyError):
        it = ""
    words = list(argv if argv is not None else sys.argv[1:])
    if args.command in ("design", "run", "refine") and "--resume" not in words:
        words.append("--resume")
    return (msg + f"; the last checkpoint is {ck}{it}. Resume with: jaxmorph "
            + shlex.join(words))


def _one_line(e: BaseException) -> str:
    text = str(e).strip() or type(e).__name__
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    return lines[0] + (" (...; --debug for the full message)" if len(lines) > 1 else "")


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    name = f"jaxmorph {args.command}"

    def show(message, category, filename, lineno, file=None, line=None):
        print(f"{name}: warning: {message}", file=sys.stderr)

    old_show = warnings.showwarning
    if not args.debug:
        warnings.showwarning = show
    try:
        _precheck(args)
        if not args.no_cache:
            from .. import compilation_cache

            compilation_cache.enable(args.cache_dir)
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        if args.debug:
            raise
        print(_interrupted(args, argv), file=sys.stderr)
        return 130
    except (ValueError, OSError) as e:  # bad input: one clear line, no traceback
        if args.debug:
            raise
        if _is_interrupt(e):
            print(_interrupted(args, argv), file=sys.stderr)
            return 130
        print(f"{name}: error: {_one_line(e)}", file=sys.stderr)
        return 1
    except Exception as e:  # noqa: BLE001 - never a traceback without --debug
        if args.debug:
            raise
        if _is_interrupt(e):
            print(_interrupted(args, argv), file=sys.stderr)
            return 130
        print(f"{name}: internal error: {type(e).__name__}: {_one_line(e)} (run with --debug "
              "for the traceback)", file=sys.stderr)
        return 70
    finally:
        warnings.showwarning = old_show


if __name__ == "__main__":
    sys.exit(main())
