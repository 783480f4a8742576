"""Recognising errors that JAX wrapped in another one: a Ctrl-C, a failed equilibrium.

A `KeyboardInterrupt` raised inside a `jax.pure_callback` (the optimiser's evaluations) reaches
the caller wrapped: a runtime error, or (jax 0.12, measured with a real SIGINT) a ValueError
"INTERNAL: CpuCallback error calling callback: Traceback ... KeyboardInterrupt". The wrapped
traceback's text also quotes source lines, some of which may mention `KeyboardInterrupt`; only
an exception line (at the start of a line, as Python prints it) counts. A failed equilibrium
(an Equinox run-time error of a Newton solve) arrives the same way.
"""

import re

_EXCEPTION_LINE = re.compile(r"^KeyboardInterrupt\b", re.MULTILINE)


def is_interrupt(e: BaseException) -> bool:
    """Whether `e` is, or wraps, a `KeyboardInterrupt`."""
    if isinstance(e, KeyboardInterrupt):
        return True
    text = str(e)
    wrapped = type(e).__name__.endswith("RuntimeError") or "CpuCallback error" in text
    return wrapped and (text.strip() == "KeyboardInterrupt"
                        or bool(_EXCEPTION_LINE.search(text))
                        or text.rstrip().endswith(": KeyboardInterrupt"))


# Equinox's run-time errors raised in a compiled program open with this line, the message after
_JIT_STACK_NOTE = "Above is the stack outside of JIT"
SOLVE_ERRORS = ("EquinoxRuntimeError", "JaxRuntimeError", "XlaRuntimeError", "ConvergenceError")


def is_solve_failure(e: BaseException) -> bool:
    """A failed equilibrium: one of `SOLVE_ERRORS`, raised directly or, from an evaluation
    inside an optimiser's `jax.pure_callback`, wrapped in jax's "CpuCallback error" (a
    ValueError in jax 0.12 whose text holds the original traceback)."""
    if type(e).__name__ in SOLVE_ERRORS:
        return True
    text = str(e)
    return "CpuCallback error" in text and any(f"{n}:" in text for n in SOLVE_ERRORS)


def first_line(e: BaseException) -> str:
    """The message of an error in one line: for a runtime error carrying a traceback text (as
    Equinox's do), its `...Error: message` line, else the first line."""
    lines = [ln.strip() for ln in str(e).splitlines() if ln.strip()]
    for ln in lines:
        hit = re.match(r"^[\w.]*Error: (.+)$", ln)
        if hit and not hit.group(1).startswith(_JIT_STACK_NOTE):
            return hit.group(1)
    return lines[0] if lines else type(e).__name__
