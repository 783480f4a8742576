"""Host (NumPy) data onto the device without compiling anything.

In jax 0.12 `jnp.asarray(numpy_array)` compiles a small `stage` program for every new shape and
dtype (8–30 ms each), and the host-side constructors — meshes and their sets, sparsity
patterns, sections, objective weights — meet a new shape at nearly every call: tens of compiles
at the start of a run (`benchmarks/README.md`, "The quick design, cold and cached").
`jax.device_put` of a NumPy array transfers it without a program; the result is the same
uncommitted array.
"""

import jax
import numpy as np


def to_device(x, dtype=None) -> jax.Array:
    """`np.asarray(x, dtype)` placed on the default device (uncommitted), with no compilation.
    For concrete host data only (not tracers)."""
    return jax.device_put(np.asarray(x, dtype=dtype))


def traced(*xs) -> bool:
    """Whether any leaf of `xs` is a tracer (inside `jit`, `grad`, `vmap`, …)."""
    return any(isinstance(x, jax.core.Tracer) for x in jax.tree.leaves(xs))


def as_float(x) -> jax.Array:
    """`jnp.asarray(x, float)` that compiles nothing for host data (Python or NumPy numbers,
    concrete arrays); tracers go through `jnp.asarray`."""
    if traced(x):
        aval = jax.typeof(x)
        if aval.dtype == np.float64 and not aval.weak_type:
            return x  # jnp.asarray would still run (and, eagerly, compile) a conversion
        return jax.numpy.asarray(x, dtype=float)
    return to_device(x, float)
