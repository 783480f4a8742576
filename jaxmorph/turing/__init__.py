"""Turing patterns on surface meshes (stage 2 of the pipeline; seed S4, S5, Figure S2).

Orientation field -> anisotropic reaction–diffusion -> steady stripe pattern -> two materials.
Mesh lengths in mm; the model works in model units of `TuringModel.length_unit` mm (default
10 mm, the default tube's radius: stripe period ≈ 4–5 mm).

**Model** (`_model`): `Kinetics` (clamped linear kinetics, seed values, clamps F_max = 0.23,
G_max = 0.50), `Diffusion` (l_u, l_v, w_u², w_v², w and the Eq. 12 `reading`: `"lateral"`
default, `"literal"` as printed), `TuringModel`; `reaction`, `jacobian`, `homogeneous_state`,
`growth_rate`, `linear_stability`, `tangent_orientation`, `diffusion_tensor`.

**Discretisation** (`_operator`, `_integrate`): `surface_operator(mesh, fibres, model)` ->
`SurfaceOperator` (lumped-mass P1 on any triangle surface, open or closed); `periodic_grid`,
`grid_operator` (the same matrix as a stencil); `max_eigenvalue`, `gershgorin_bound`,
`critical_time_step`, `stable_time_step`; `initial_state` (seeded noise);
`assemble_stiffness` (per-element anisotropic P1 stiffness), `padded_layout` (the padded-row
scatter map); `simulate(op, kinetics, scheme="imex"|"explicit", integrator="hand"|"diffrax", ...)` ->
`RDResult` (hand: lax.scan chunks, progress, steady-state detection, IMEX solvers klu / dense /
cg; diffrax: `diffrax.Euler` at the same fixed step or `diffrax.KenCarp4` with adaptive steps
and a steady-state event, `_diffrax`); `imex_factory` (the `(M + dt K)` solvers).

**Compiled explicit steps** (`_native`, CPU): `simulate(..., scheme="explicit",
kernel="auto")` runs the mesh steps in a C++ custom call with temporal blocking (several steps
per sweep over bandwidth-ordered rows: `SurfaceOperator.order`); `native_status()` (available,
why not), `prepare_explicit(op, kinetics, dt)` -> `BlockedSteps`, `explicit_steps(blocked, x,
steps)` -> `(x_new, x_prev)`, usable inside `jit` and `lax` loops (no derivative rule).

**Dynamics** (`_dynamics`, pure and jittable; the one definition every integrator and `refine`
uses): `vector_field(t, x, (op, kinetics))` (diffrax's signature), `reaction_rate`,
`diffusion_rate`, `steady_residual` (max |ẋ|), `euler_step`, `imex_step`.

**Pattern → materials, S5** (`_pattern`): `threshold` -> `Thresholded` (level, per-element
stiff fraction and phase hitting the target area), `isolines`, `segment_angles`,
`orientation_statistics`, `alignment_score` (differentiable ⟨cos 2δ⟩), `connectivity`.

**Files and studies** (`_design`, `_pipeline`): `helical_fibres`, `write_design`,
`read_design`, `subdivide`; `run_pattern`, `write_pattern`, `make_pattern` (design directory
-> pattern directory), `study_cases`, `study` (Figure S2), `panel_measures` (its per-panel
numbers: homogeneous state, period, alignment, connectivity incl. spanning share),
`model_metadata` and its inverse `model_from_metadata`,
`expected_period`.
"""

from ._design import DESIGN_FILE, helical_fibres, read_design, subdivide, write_design
from ._dynamics import (diffusion_rate, euler_step, imex_step, reaction_rate, steady_residual,
                        vector_field)
from ._native import BlockedSteps, explicit_steps, native_status
from ._native import prepare as prepare_explicit
from ._integrate import (INTEGRATORS, RDResult, critical_time_step, imex_factory, initial_state,
                         simulate, stable_time_step)
from ._model import (
    READINGS,
    Diffusion,
    Kinetics,
    TuringModel,
    diffusion_tensor,
    growth_rate,
    homogeneous_state,
    jacobian,
    linear_stability,
    reaction,
    tangent_orientation,
)
from ._operator import (
    GridOperator,
    PeriodicGrid,
    SurfaceOperator,
    assemble_stiffness,
    element_geometry,
    gershgorin_bound,
    grid_operator,
    max_eigenvalue,
    padded_layout,
    periodic_grid,
    surface_operator,
    to_dense_stiffness,
)
from ._pattern import (
    Thresholded,
    alignment_score,
    connectivity,
    element_fibres,
    element_fraction_above,
    isolines,
    level_for_fraction,
    orientation_statistics,
    segment_angles,
    threshold,
)
from ._pipeline import (
    EDGES_PER_PERIOD,
    IMEX_DT,
    PATTERN_L,
    STUDY_BASE,
    check_refine_size,
    check_run_options,
    expected_period,
    make_pattern,
    mean_edge_length,
    model_from_metadata,
    model_metadata,
    panel_measures,
    pattern_from_state,
    refine_levels,
    run_pattern,
    study,
    study_cases,
    write_pattern,
)

__all__ = [
    "DESIGN_FILE", "helical_fibres", "read_design", "subdivide", "write_design",
    "diffusion_rate", "euler_step", "imex_step", "reaction_rate", "steady_residual",
    "vector_field", "INTEGRATORS", "RDResult", "critical_time_step", "imex_factory",
    "initial_state", "simulate", "stable_time_step",
    "BlockedSteps", "explicit_steps", "native_status", "prepare_explicit",
    "READINGS", "Diffusion", "Kinetics", "TuringModel", "diffusion_tensor", "growth_rate",
    "homogeneous_state", "jacobian", "linear_stability", "reaction", "tangent_orientation",
    "GridOperator", "PeriodicGrid", "SurfaceOperator", "element_geometry", "gershgorin_bound",
    "grid_operator", "max_eigenvalue", "periodic_grid", "surface_operator",
    "to_dense_stiffness", "Thresholded", "alignment_score", "connectivity", "element_fibres",
    "element_fraction_above", "isolines", "orientation_statistics", "segment_angles",
    "threshold", "EDGES_PER_PERIOD", "IMEX_DT", "PATTERN_L", "STUDY_BASE", "check_refine_size",
    "check_run_options",
    "expected_period", "make_pattern",
    "model_from_metadata", "model_metadata",
    "panel_measures", "refine_levels", "run_pattern", "study", "study_cases", "write_pattern",
    "assemble_stiffness", "padded_layout", "level_for_fraction", "mean_edge_length",
    "pattern_from_state",
]
