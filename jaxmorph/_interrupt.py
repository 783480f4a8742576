"""Recognising a Ctrl-C that JAX wrapped in another error.

A `KeyboardInterrupt` raised inside a `jax.pure_callback` (the optimiser's evaluations) reaches
the caller wrapped: a runtime error, or (jax 0.12, measured with a real SIGINT) a ValueError
"INTERNAL: CpuCallback error calling callback: Traceback ... KeyboardInterrupt". The wrapped
traceback's text also quotes source lines, some of which may mention `KeyboardInterrupt`; only
an exception line (at the start of a line, as Python prints it) counts.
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
