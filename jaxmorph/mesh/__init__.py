"""Triangle surface meshes: the `TriMesh` pytree, generators, frames, quality checks.

Lengths in mm. Generators (all validated, outward normals, named sets, `uv` coordinates):
`closed_tube`, `open_cylinder`, `cylindrical_panel`, `hemisphere`, `ring_tube`, `flat_sheet`,
`sealed_sheet`; `estimated_nodes(geometry)` their node count without building.

Geometry: `element_geometry` (P1 tangent gradients, areas, normals), `triangle_areas`, `surface_area`, `enclosed_volume`, `element_normals`,
`node_normals`, `element_frames`, `node_frames`, `frames_from_normals`.

Topology and quality: `boundary_edges`, `unique_edges`, `edge_adjacency`, `check_mesh`
(raises `MeshError`), `min_angles`, `aspect_ratios`, `quality_report`.
"""

from ._frames import (
    element_frames,
    element_normals,
    frames_from_normals,
    node_frames,
    node_normals,
)
from ._generators import (
    closed_tube,
    cylindrical_panel,
    estimated_nodes,
    flat_sheet,
    hemisphere,
    open_cylinder,
    ring_tube,
    sealed_sheet,
)
from ._quality import aspect_ratios, check_mesh, min_angles, quality_report
from ._topology import boundary_edges, edge_adjacency, unique_edges
from ._trimesh import (
    MeshError,
    TriMesh,
    element_geometry,
    enclosed_volume,
    surface_area,
    triangle_areas,
    triangle_normals,
)

__all__ = [
    "element_frames", "element_normals", "frames_from_normals", "node_frames", "node_normals",
    "closed_tube", "cylindrical_panel", "flat_sheet", "hemisphere", "open_cylinder",
    "ring_tube", "sealed_sheet", "estimated_nodes", "aspect_ratios", "check_mesh", "min_angles", "quality_report",
    "boundary_edges", "edge_adjacency", "unique_edges", "MeshError", "TriMesh",
    "element_geometry", "enclosed_volume", "surface_area", "triangle_areas", "triangle_normals",
]
