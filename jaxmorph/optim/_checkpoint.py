"""Checkpoints of pytrees of arrays: `.npz` (no pickle) + structure signature + checksum.

A checkpoint stores each leaf as `leaf_00000, leaf_00001, ...`, a JSON signature (the tree
structure, and each leaf's key path, shape and dtype), user metadata (JSON), and a SHA-256 over
the signature and the leaves' raw bytes. `load_pytree(path, like)` checks the checksum (a
truncated or altered file fails) and that the signature equals `like`'s (a checkpoint of another
problem, method or size fails), naming the first mismatch. Values are restored bit for bit, so a
resumed optimisation reproduces the uninterrupted one exactly.

Files are written to a temporary name and renamed, so a crash while saving leaves the previous
checkpoint intact.
"""

from __future__ import annotations

import hashlib
import json
import zipfile
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ..io import atomic_path

_FORMAT = "jaxmorph-pytree-checkpoint/1"


class CheckpointError(ValueError):
    """A checkpoint that cannot be used: unreadable, corrupted, or of a different structure."""


def tree_signature(tree) -> dict:
    """Structure signature of a pytree: treedef string and per-leaf key path, shape, dtype.

    Works on arrays and on `jax.ShapeDtypeStruct` leaves (e.g. from `jax.eval_shape`), so a
    template needs no computation.
    """
    path_leaves, treedef = jax.tree_util.tree_flatten_with_path(tree)
    return {
        "format": _FORMAT,
        "treedef": str(treedef),
        "leaves": [
            [jax.tree_util.keystr(p), list(np.shape(l)), str(np.dtype(l.dtype))]
            for p, l in path_leaves
        ],
    }


def _digest(sig_json: str, arrays) -> str:
    h = hashlib.sha256(sig_json.encode())
    for a in arrays:
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def save_pytree(path, tree, metadata: dict | None = None) -> Path:
    """Save a pytree of arrays to `path` (`.npz`, written atomically).

    **Arguments:** `path`; `tree`: pytree whose leaves are arrays (JAX or NumPy); `metadata`:
    JSON-serialisable dict stored alongside (e.g. iteration, method name).

    **Returns:** the path written.
    """
    path = Path(path)
    leaves = jax.tree.leaves(tree)
    arrays = []
    for i, l in enumerate(leaves):
        if not hasattr(l, "dtype"):
            raise CheckpointError(f"save_pytree: leaf {i} is a {type(l).__name__}, not an array")
        arrays.append(np.asarray(l))
    sig_json = json.dumps(tree_signature(tree), sort_keys=True)
    try:
        meta_json = json.dumps(metadata or {}, sort_keys=True)
    except TypeError as e:
        raise CheckpointError(f"save_pytree: metadata must be JSON-serialisable ({e})") from None
    payload = {f"leaf_{i:05d}": a for i, a in enumerate(arrays)}
    payload["__signature__"] = np.asarray(sig_json)
    payload["__metadata__"] = np.asarray(meta_json)
    payload["__checksum__"] = np.asarray(_digest(sig_json, arrays))
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:  # temp file + fsync + os.replace
        np.savez(fh, **payload)
    return path


def _read(path):
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} does not exist")
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except (zipfile.BadZipFile, ValueError, OSError, EOFError, KeyError) as e:
        raise CheckpointError(f"checkpoint {path} is corrupted or not a checkpoint ({e})") from None
    for key in ("__signature__", "__metadata__", "__checksum__"):
        if key not in data:
            raise CheckpointError(f"checkpoint {path} is not a jaxmorph checkpoint (no {key})")
    sig_json = str(data["__signature__"])
    sig = _parse_signature(path, sig_json)
    n = len(sig["leaves"])
    try:
        arrays = [data[f"leaf_{i:05d}"] for i in range(n)]
    except KeyError as e:
        raise CheckpointError(f"checkpoint {path} is missing leaf {e}") from None
    if _digest(sig_json, arrays) != str(data["__checksum__"]):
        raise CheckpointError(f"checkpoint {path} is corrupted: checksum mismatch")
    try:
        meta = json.loads(str(data["__metadata__"]))
    except json.JSONDecodeError as e:
        raise CheckpointError(f"checkpoint {path}: metadata is not valid JSON ({e})") from None
    if not isinstance(meta, dict):
        raise CheckpointError(f"checkpoint {path}: metadata must be a JSON object, "
                              f"got {type(meta).__name__}")
    return sig, meta, arrays


def _parse_signature(path, sig_json: str) -> dict:
    """The signature dict, checked for the fields `load_pytree` reads (a hand-edited or foreign
    file gives a `CheckpointError` naming the field, never a `KeyError`)."""
    try:
        sig = json.loads(sig_json)
    except json.JSONDecodeError as e:
        raise CheckpointError(f"checkpoint {path}: signature is not valid JSON ({e})") from None
    if not isinstance(sig, dict):
        raise CheckpointError(f"checkpoint {path}: signature must be a JSON object, "
                              f"got {type(sig).__name__}")
    missing = [k for k in ("format", "treedef", "leaves") if k not in sig]
    if missing:
        raise CheckpointError(f"checkpoint {path}: signature lacks {', '.join(missing)} "
                              f"(not a {_FORMAT} file, or damaged)")
    leaves = sig["leaves"]
    if not isinstance(leaves, list) or not all(
            isinstance(l, list) and len(l) == 3 and isinstance(l[0], str)
            and isinstance(l[1], list) and isinstance(l[2], str) for l in leaves):
        raise CheckpointError(f"checkpoint {path}: signature field 'leaves' must be a list of "
                              "[key path, shape, dtype] entries")
    if not isinstance(sig["treedef"], str):
        raise CheckpointError(f"checkpoint {path}: signature field 'treedef' must be a string")
    return sig


def saved_leaf_shape(path, key_path: str):
    """The saved shape (a list) of the leaf at `key_path` (as in `tree_signature`, e.g.
    `".history.f"`), or None when the checkpoint has no such leaf. Verifies the checksum."""
    sig = _read(path)[0]
    for leaf in sig.get("leaves", []):
        if leaf[0] == key_path:
            return list(leaf[1])
    return None


def load_metadata(path) -> dict:
    """The metadata dict of a checkpoint (verifies the checksum)."""
    return _read(path)[1]


def load_pytree(path, like):
    """Load a checkpoint saved by `save_pytree`, verifying it against the template `like`.

    **Arguments:** `path`; `like`: a pytree with the expected structure, shapes and dtypes
    (arrays or `jax.ShapeDtypeStruct`, e.g. `jax.eval_shape(opt.init, ...)`).

    **Returns:** `(tree, metadata)`; the tree has `like`'s structure and JAX array leaves equal
    bit for bit to those saved.

    **Raises:** `CheckpointError` (a `ValueError`) if the file is missing, unreadable,
    corrupted (checksum) or its structure/shapes/dtypes differ from `like`'s.
    """
    sig, meta, arrays = _read(path)
    want = tree_signature(like)
    if sig.get("format") != _FORMAT:
        raise CheckpointError(f"checkpoint {path} has format {sig.get('format')!r}, "
                              f"expected {_FORMAT!r}")
    if len(sig["leaves"]) != len(want["leaves"]):
        raise CheckpointError(
            f"checkpoint {path} does not match: it has {len(sig['leaves'])} arrays, the expected "
            f"state has {len(want['leaves'])} (different method or structure)"
        )
    for got, exp in zip(sig["leaves"], want["leaves"]):
        if got != exp:
            raise CheckpointError(
                f"checkpoint {path} does not match at {exp[0] or 'root'}: saved shape {got[1]} "
                f"dtype {got[2]} (path {got[0]!r}), expected shape {exp[1]} dtype {exp[2]}"
            )
    if sig["treedef"] != want["treedef"]:
        raise CheckpointError(f"checkpoint {path} does not match: tree structure differs "
                              f"(saved {sig['treedef'][:200]}, expected {want['treedef'][:200]})")
    treedef = jax.tree.structure(like)
    return jax.tree.unflatten(treedef, [jnp.asarray(a) for a in arrays]), meta
