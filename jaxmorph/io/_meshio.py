"""Mesh files through meshio (VTU, XDMF, and whatever else meshio writes by extension).

Named node and element sets travel as 0/1 point and cell data called `nodeset:<name>` and
`elemset:<name>`, and `uv` as point data `uv`, so a mesh written by jaxmorph reads back whole.
"""

from pathlib import Path

import numpy as np

from ..mesh import TriMesh
from ._atomic import atomic_path

_NODESET, _ELEMSET = "nodeset:", "elemset:"


def _as_columns(name, a, n, kind):
    a = np.asarray(a)
    if a.shape[:1] != (n,):
        raise ValueError(f"{kind} data {name!r} has leading dimension {a.shape[:1]}, expected {n}")
    return a.reshape(n, -1) if a.ndim > 2 else a


def mesh_format(path) -> str:
    """The meshio format name for `path`'s extension (the longest known one, so `.vtu`,
    `.xdmf`, `.msh`, ...); raises `ValueError` naming the extension and the known ones."""
    import meshio  # imported on use: 50 ms of `import jaxmorph` otherwise

    path = Path(path)
    suffixes = [s.lower() for s in path.suffixes]
    for i in range(len(suffixes)):
        ext = "".join(suffixes[i:])
        if ext in meshio.extension_to_filetypes:
            return meshio.extension_to_filetypes[ext][0]
    known = ", ".join(sorted(meshio.extension_to_filetypes))
    got = f"extension {path.suffix!r}" if path.suffix else "no extension"
    raise ValueError(f"{path}: {got} is not a mesh format meshio writes; use .vtu or .xdmf "
                     f"(known: {known})")


def write_mesh(path, mesh: TriMesh, point_data=None, cell_data=None, points=None):
    """Write `mesh` (optionally with other node coordinates `points`, e.g. deformed) and data,
    atomically (`atomic_path`); the format follows the extension (`mesh_format`).

    **Arguments:** `point_data`: name -> `(N, ...)` array; `cell_data`: name -> `(M, ...)` array.
    Arrays with more than two dimensions (e.g. `(N, 3, 3)` tensors) are flattened per entry.
    """
    path = Path(path)
    fmt = mesh_format(path)
    n, m = mesh.n_nodes, mesh.n_elements
    pd = {k: _as_columns(k, v, n, "point") for k, v in (point_data or {}).items()}
    cd = {k: [_as_columns(k, v, m, "cell")] for k, v in (cell_data or {}).items()}
    for name, idx in mesh.node_sets.items():
        mask = np.zeros(n, dtype=np.int32)
        mask[np.asarray(idx)] = 1
        pd[_NODESET + name] = mask
    for name, idx in mesh.element_sets.items():
        mask = np.zeros(m, dtype=np.int32)
        mask[np.asarray(idx)] = 1
        cd[_ELEMSET + name] = [mask]
    if mesh.uv is not None:
        pd["uv"] = np.asarray(mesh.uv)
    import meshio

    x = np.asarray(mesh.points if points is None else points)
    out = meshio.Mesh(x, [("triangle", np.asarray(mesh.triangles))], point_data=pd, cell_data=cd)
    # XDMF: inline XML data, so no HDF5 library is needed to write or read it.
    kwargs = {"data_format": "XML"} if fmt == "xdmf" else {}
    with atomic_path(path) as tmp:
        out.write(tmp, file_format=fmt, **kwargs)
    return path


def read_mesh(path, check=True):
    """Read a triangle mesh written by `write_mesh` (or any meshio file with triangles).

    **Returns:** `(mesh, point_data, cell_data)`, the data without the set and `uv` entries.
    """
    import meshio

    m = meshio.read(Path(path))
    blocks = [c for c in m.cells if c.type == "triangle"]
    if not blocks:
        raise ValueError(f"{path}: no triangle cells (found {[c.type for c in m.cells]})")
    if len(blocks) != len(m.cells):
        raise ValueError(f"{path}: only triangle meshes are supported, found "
                         f"{sorted({c.type for c in m.cells})}")
    tris = np.concatenate([c.data for c in blocks])
    pd, cd, node_sets, element_sets, uv = {}, {}, {}, {}, None
    for k, v in m.point_data.items():
        if k.startswith(_NODESET):
            node_sets[k[len(_NODESET):]] = np.flatnonzero(np.asarray(v).ravel())
        elif k == "uv":
            uv = np.asarray(v)
        else:
            pd[k] = np.asarray(v)
    for k, v in m.cell_data.items():
        v = np.concatenate([np.asarray(b) for b in v])
        if k.startswith(_ELEMSET):
            element_sets[k[len(_ELEMSET):]] = np.flatnonzero(v.ravel())
        else:
            cd[k] = v
    mesh = TriMesh.from_arrays(np.asarray(m.points, dtype=float), tris, node_sets, element_sets,
                               uv, check=check)
    return mesh, pd, cd
