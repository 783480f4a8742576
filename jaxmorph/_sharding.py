"""A batch axis over devices: the 1-D device mesh, batch-sharded and replicated placement, and
the gather back to the host (the sweeps' and the batched designs' one layout)."""

from __future__ import annotations

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec


def device_mesh(devices=None) -> Mesh:
    """A 1-D `jax.sharding.Mesh` (axis `"batch"`) over `devices` (default `jax.devices()`: all
    devices of all processes)."""
    devices = jax.devices() if devices is None else list(devices)
    if len(devices) == 0:
        raise ValueError("device_mesh: no devices given")
    return Mesh(np.asarray(devices), ("batch",))


def padded(n: int, mesh: Mesh) -> int:
    """The batch size `n` rounded up to a multiple of the mesh's device count."""
    return n + (-n) % mesh.devices.size


def place(tree, mesh: Mesh, batched: bool):
    """Every array leaf of `tree` on `mesh`: split along its leading (batch) axis over the
    devices (`batched`; the axis must be a multiple of the device count, see `padded`), or
    replicated on each."""
    spec = NamedSharding(mesh, PartitionSpec("batch") if batched else PartitionSpec())

    def one(v):
        v = np.asarray(v)
        return jax.make_array_from_callback(v.shape, spec, lambda idx: v[idx])

    return jax.tree.map(one, tree)


def gather(x):
    """A (possibly multi-process) sharded array as one host NumPy array."""
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        return np.asarray(multihost_utils.process_allgather(x, tiled=True))
    return np.asarray(x)
