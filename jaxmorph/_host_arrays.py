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
