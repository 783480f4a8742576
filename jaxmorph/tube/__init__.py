"""Tube conventions shared by every stage: the clamped base, the ordered tip ring, the wall's
cross-sections, and THE bend angle (seed S8) and twist angle of the tip section.

    t = tube.Tube.from_mesh(m)                  # m = mesh.closed_tube(...)
    bcs = tube.boundary_conditions(m)           # (shell.clamped("clamped"),)
    deg = tube.bend_angle(x, X, t.tip_ring)     # jittable, differentiable; = t.bend_angle(x, X)
    c = t.sections.centroids(x)                 # (K, 3) section centroids, mm

- `clamped_nodes`, `boundary_conditions`: the clamped base (node set `clamped`; `bottom` of an
  open cylinder).
- `tip_ring`, `base_ring`, `order_ring`: the wall's end rings in loop order (counter-clockwise
  about +z).
- `sections` -> `Sections` (`weights (K, N)`, reference arc lengths `s (K,)`, `centroids(x)`);
  `section_ring(X, sections, s)`: the ordered ring of the section nearest arc length `s`.
- `bend_angle`, `twist_angle`, `section_normal`, `angle_between`: the measures (pure JAX).
- `Tube`: all of the above for one mesh, as a pytree.

Units: mm; angles in degrees (`degrees=False`: rad).
"""

from ._tube import (Sections, Tube, angle_between, base_ring, bend_angle, boundary_conditions,
                    clamped_nodes, order_ring, section_normal, section_ring, sections, tip_ring,
                    twist_angle)

__all__ = ["Sections", "Tube", "angle_between", "base_ring", "bend_angle",
           "boundary_conditions", "clamped_nodes", "order_ring", "section_normal", "section_ring",
           "sections",
           "tip_ring", "twist_angle"]
