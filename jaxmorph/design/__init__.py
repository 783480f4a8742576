"""Design: orientation parameterisations, objectives, design problems as data, and the runner.

Objectives `J(state, params)`: `NodeDisplacement`, `NodeDistance`, `TargetPositions`,
`EnclosedVolume`, `TargetDisplacements` (selected components), `CentrelineTarget` (a tube's
cross-section centroids against a target curve at their reference arc lengths), `Scaled`; the
tube's shape score free of reference arc length, `tube_shape_objective` = `WeightedSum` of
`CurveDistance` (sections to the target curve), `TipPosition`, `TipTangent`, `SectionTangents`
(every section's normal against the curve's tangent), `LengthChange`
(and `TipTwist`), all mm². Target curves: `read_curve(csv, units)`, `prepare_curve` (resample by
arc length, align to the clamped base, scale to the tube length), `target_curve(objective,
length)`.

Parameterisations map nodal design variables `(N, k)` to orientation tensors `(N, 3, 3)` with a
closed-form vector–Jacobian product for the hand-written adjoint: `TensorComponents` (the
paper's six components with g1/g2 constraints), `ProjectedTensor` (the same six components
mapped to the nearest rank-one unit-trace tangent tensor: feasible by construction),
`InPlaneVector`, `DoubleAngle`, `Angle`;
`orientation(name)` picks one by name; `rank_one_defect(a)` checks a tensor field.
`HelmholtzFilter` / `helmholtz_filter(mesh, r)`: the optional PDE filter `(r²K + M) x̃ = M x`.

Problems: `DesignProblem` (validated data; `problem_from_dict`, `load_problem(toml)`,
`builtin_problem(name, quick)`, `BUILTIN_CASES`: c-shape, s-shape, c-shape-3d, ring-saddle,
twist). The objective as one pure function: `objective_function(problem)` -> `(J, setup)`
(`J(x)` jittable, `jax.grad` by implicit differentiation, vmappable with a jittable solver;
`design_setup` the pieces); `solve_compiled(problem)` the whole design loop in one
`lax.while_loop` for a jittable solver, warm starts carried in the optimiser state (a
`CompiledDesign`: vmappable over start points, or run in checkpointed compiled chunks);
`solve_batch(problems)` designs that differ in loads, targets or starts in one vmapped program
(`run_batch` writes each one's design directory; `jaxmorph design CASE --batch FILE`). Running: `DesignEvaluator(problem)` (objective + implicit gradient of the design
variables), `run_design(problem, out_dir, resume)` (MMA with progress, checkpoints, VTU/CSV/PNG/
JSON outputs and the `design.npz` the Turing stage reads; a checkpoint records
`problem_signature(problem)` and `check_checkpoint_problem` refuses to resume another problem's),
`bend_angle`, `twist_angle` (re-exported from `jaxmorph.tube`: `(x, x0, tip_ring)` -> degrees).
`shell_law(material)`: the shell law of a `[material]` table (`law = "composite"`, the SVK
fibre composite, or `"print-laminate"`, `verify.StripeLaminate`).
Guards: `estimate_size` / `check_problem_size` (memory, before building), `code_allowed`
(`JAXMORPH_ALLOW_CODE` for `objective.function` strings).
"""

from ._filter import HelmholtzFilter, helmholtz_filter
from ._curves import prepare_curve, read_curve
from ._objectives import (CentrelineTarget, CurveDistance, EnclosedVolume, LengthChange,
                          NodeDisplacement, NodeDistance, Scaled, TargetDisplacements,
                          SectionTangents, TargetPositions, TipPosition, TipTangent, TipTwist,
                          WeightedSum,
                          tube_shape_objective)
from ._orientation import (
    PARAMETERISATIONS,
    AbstractOrientation,
    Angle,
    DoubleAngle,
    InPlaneVector,
    ProjectedTensor,
    TensorComponents,
    orientation,
    rank_one_defect,
)
from ._problem import (BUILTIN_CASES, SCHEMA, BuiltProblem, DesignProblem, bending_start,
                       builtin_problem, check_field, check_problem_size, code_allowed, estimate_size,
                       geometry_nodes, load_problem, problem_from_dict,
                       read_toml, resolve_curve_file, section_targets, target_centreline,
                       target_curve)
from ._batch import run_batch, solve_batch
from ._run import (CompiledDesign, DesignEvaluator, DesignSetup, check_checkpoint_problem, design_setup,
                   shell_law, objective_function, problem_signature, run_design, solve_compiled,
                   unrolled_fibres)
from ..tube import bend_angle, twist_angle  # the one definition (jaxmorph.tube), re-exported
from ..linalg import format_gib, machine_memory  # re-exported (the memory guards live in linalg)

__all__ = ["CompiledDesign", "DesignSetup", "design_setup", "shell_law", "objective_function", "run_batch", "solve_batch", "solve_compiled", "bending_start", "EnclosedVolume", "NodeDisplacement", "NodeDistance", "TargetPositions",
           "TargetDisplacements", "CentrelineTarget", "Scaled", "CurveDistance", "TipPosition",
           "TipTangent", "SectionTangents", "LengthChange", "TipTwist", "WeightedSum", "tube_shape_objective",
           "read_curve", "prepare_curve", "target_curve", "section_targets",
           "PARAMETERISATIONS", "AbstractOrientation", "Angle", "DoubleAngle", "InPlaneVector", "ProjectedTensor",
           "TensorComponents", "orientation", "rank_one_defect", "HelmholtzFilter",
           "helmholtz_filter", "BUILTIN_CASES", "SCHEMA", "BuiltProblem", "DesignProblem",
           "builtin_problem", "load_problem", "problem_from_dict", "target_centreline",
           "DesignEvaluator", "bend_angle", "run_design", "twist_angle", "unrolled_fibres",
           "check_problem_size", "code_allowed", "estimate_size", "check_checkpoint_problem",
           "problem_signature", "check_field", "format_gib", "geometry_nodes", "machine_memory",
           "read_toml", "resolve_curve_file"]
