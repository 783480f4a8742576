"""Verification of the printed two-material design (seed S7, S8, S10; model.md §5–6).

The thresholded Turing pattern (stiff / soft phases, no fibres any more) is modelled with two
compressible Neo-Hookean shells and inflated again; its bend angle and shape are compared with
the orientation design's.

The print's shell laws are defined with the other laws in `jaxmorph.shell` and re-exported here:

- `NeoHookeanShell`: the S7 law in the MITC3 shell, plane stress by a local (differentiable)
  solve of the thickness stretch; `two_phase(phase)` per element; `modulus_ratio_materials`.
- `StripeLaminate`: the printed stripes as one homogeneous law (a fine laminate of the two
  Neo-Hookean phases along the orientation), for print-aware designs; `stripe_rotation`.
- `inflate_volume`: volume-controlled inflation (bordered Newton, pressure as multiplier),
  passing pressure maxima; `inflate_arclength`: arc-length control (Riks), through pressure
  maxima and folds of the volume; `cavity_volume`.
- `bend_angle`, `section_normal`: the S8 bend angle from a deformed state and the tip ring
  (re-exported from `jaxmorph.tube`, the one definition every stage uses).
- `sphere_octant`, `tube_octant`, `octant_model`: symmetry-reduced analytic test problems;
  `membrane_sphere`, `membrane_tube` the incompressible thin-wall references.
- `verify_pattern` / `write_verification`: the `jaxmorph verify DIR -o OUT` pipeline;
  `default_pressure_kpa(mesh, thickness, soft)`: its default final pressure, `μ_soft t / R`;
  `matched_load(mesh, phase, design)`: the print's load of equal S8 bend angle with the design
  (`pattern_design(metadata)` / `read_design_shape(dir)` -> `DesignShape`: the design's shape
  at its load case and its material).
"""

from ._analytic import closed_tube_axial_stretch, membrane_sphere, membrane_tube
from ._control import VolumePath, cavity_volume, inflate_arclength, inflate_volume
from ..tube import bend_angle, section_normal  # the one definition (jaxmorph.tube)
from ._geometry import octant_model, sphere_octant, tube_octant
from ._match import Match
from ._pipeline import (BEND_RULE_MIN_DEG, SHAPE_RISE, DesignShape, InflationStopped,
                        ShapeStop, default_pressure_kpa, design_shapes, inflate_pattern, matched_load,
                        pattern_design, read_design_shape, read_pattern, refine_pattern,
                        verify_pattern)
# the print's laws live with the other shell laws (`jaxmorph.shell`); verify is their home API
from ..shell import (NeoHookeanShell, StripeLaminate, modulus_ratio_materials, stripe_rotation,
                     two_phase)

__all__ = ["NeoHookeanShell", "two_phase", "modulus_ratio_materials", "StripeLaminate",
           "stripe_rotation", "VolumePath",
           "cavity_volume", "inflate_volume", "inflate_arclength", "bend_angle",
           "section_normal", "sphere_octant", "tube_octant", "octant_model", "membrane_sphere",
           "membrane_tube", "closed_tube_axial_stretch", "read_pattern", "refine_pattern",
           "inflate_pattern", "default_pressure_kpa", "design_shapes", "verify_pattern", "Match",
           "matched_load", "ShapeStop", "SHAPE_RISE", "BEND_RULE_MIN_DEG", "InflationStopped", "pattern_design",
           "read_design_shape", "DesignShape"]
