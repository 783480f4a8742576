"""`jaxmorph mesh KIND ... -o FILE`: generate a mesh and write it (VTU, XDMF, ... by extension)."""

import json

import numpy as np

from .. import mesh as _mesh
from ..io import mesh_format, write_mesh

# bytes per node of generating and writing a surface mesh (points, uv, two triangles of int64,
# set masks and meshio's copies): the guard refuses what cannot fit before anything is allocated
_BYTES_PER_NODE = 400.0


def _add_output(p):
    p.add_argument("-o", "--output", required=True,
                   help="output file; the format follows the extension (.vtu, .xdmf, ...)")


def register(sub):
    p = sub.add_parser("mesh", help="generate a surface mesh",
                       description="Generate a triangle surface mesh (lengths in mm) with its "
                       "named node and element sets, and write it with meshio.")
    kinds = p.add_subparsers(dest="kind", metavar="KIND", required=True)

    t = kinds.add_parser("tube", help="closed tube with end caps (the paper's actuator)")
    t.add_argument("--length", type=float, default=100.0, help="wall length, mm (default 100)")
    t.add_argument("--radius", type=float, default=10.0, help="radius, mm (default 10)")
    t.add_argument("--n-circ", type=int, default=32, help="nodes around (default 32)")
    t.add_argument("--n-axial", type=int, default=None, help="element rows along (default: square)")
    t.add_argument("--caps", choices=("flat", "hemisphere"), default="flat")
    _add_output(t)
    t.set_defaults(func=lambda a: _write(a, lambda: _mesh.closed_tube(
        a.length, a.radius, a.n_circ, a.n_axial, a.caps), {
            "kind": "tube", "length": a.length, "radius": a.radius, "n_circ": a.n_circ,
            "n_axial": a.n_axial, "caps": a.caps}))

    r = kinds.add_parser("ring", help="ring tube (torus)")
    r.add_argument("--major-radius", type=float, default=40.0)
    r.add_argument("--minor-radius", type=float, default=8.0)
    r.add_argument("--n-major", type=int, default=64)
    r.add_argument("--n-minor", type=int, default=16)
    _add_output(r)
    r.set_defaults(func=lambda a: _write(a, lambda: _mesh.ring_tube(
        a.major_radius, a.minor_radius, a.n_major, a.n_minor),
        {"kind": "ring", "n_major": a.n_major, "n_minor": a.n_minor}))

    h = kinds.add_parser("hemisphere", help="hemispherical dome")
    h.add_argument("--radius", type=float, default=10.0)
    h.add_argument("--n-circ", type=int, default=32)
    h.add_argument("--hole-deg", type=float, default=None, help="polar hole half-angle, degrees")
    _add_output(h)
    h.set_defaults(func=lambda a: _write(a, lambda: _mesh.hemisphere(
        a.radius, a.n_circ, hole_angle=None if a.hole_deg is None else np.radians(a.hole_deg)),
        {"nodes": float(a.n_circ) ** 2 / 4}))

    s = kinds.add_parser("sheet", help="flat sheet, or the sealed two-layer sheet with --sealed")
    s.add_argument("--width", type=float, default=100.0)
    s.add_argument("--height", type=float, default=20.0)
    s.add_argument("--nx", type=int, default=50)
    s.add_argument("--ny", type=int, default=10)
    s.add_argument("--sealed", action="store_true", help="two layers sealed along the boundary")
    s.add_argument("--gap", type=float, default=1.0, help="initial bulge of the sealed pouch, mm")
    _add_output(s)
    s.set_defaults(func=lambda a: _write(a, lambda: (
        _mesh.sealed_sheet(a.width, a.height, a.nx, a.ny, a.gap) if a.sealed
        else _mesh.flat_sheet(a.width, a.height, a.nx, a.ny)),
        {"nodes": 2.0 * (a.nx + 1) * (a.ny + 1)}))


def check_mesh_size(geometry: dict, memory=None) -> float:
    """Refuse a mesh whose estimated size (`mesh.estimated_nodes` for tubes and rings, or
    `geometry["nodes"]`) will not fit in `memory` (default: the machine's), before generating.
    Returns the node estimate."""
    from ..mesh import estimated_nodes
    from ..linalg import check_memory

    nodes = geometry["nodes"] if "nodes" in geometry else estimated_nodes(geometry)
    check_memory(nodes * _BYTES_PER_NODE, f"mesh too large: about {nodes:.3g} nodes to generate "
                 "and write", "use fewer nodes (--n-circ, --n-axial, ...)", memory)
    return nodes


def _write(args, build, geometry):
    """Check the output's extension and the size, then generate (`build()`) and write."""
    mesh_format(args.output)
    check_mesh_size(geometry)
    m = build()
    path = write_mesh(args.output, m)
    report = _mesh.quality_report(m.points, m.triangles)
    info = {"file": str(path), "nodes": m.n_nodes, "triangles": m.n_elements, "closed": m.closed,
            "node_sets": sorted(m.node_sets), "element_sets": sorted(m.element_sets),
            "min_angle_deg": round(report["min_angle_deg"], 2)}
    if m.closed:
        info["enclosed_volume_mm3"] = round(float(_mesh.enclosed_volume(m)), 3)
    print(json.dumps(info))
    return 0
