"""Geometrically nonlinear MITC3 shells: element, materials, loads, boundary conditions, Newton.

The forward model of the orientation design (seed S3; model.md §1). Total Lagrangian MITC3
triangles (Lee & Bathe 2004) with exact Green–Lagrange strains, nodal directors updated by the
Rodrigues map (finite rotations, any total angle), tied transverse shear, pluggable material laws
of the lamina strain, follower pressure, and load stepping with the package's one Newton
solver (`jaxmorph.newton`; `ShellProblem` is the shell as a Newton problem).

    model = shell.ShellModel.build(mesh, [shell.clamped("clamped")])
    params = model.init_params(shell.StVenantKirchhoff(materials.rule_of_mixtures()),
                               thickness=1.0, a=a_nodes, pressure=0.02)
    result = shell.solve(model, params, n_steps=10)       # result.state.x: deformed nodes

On CPU, `residual` and `residual_and_tangent` of MITC3 run a compiled C++ kernel (an XLA FFI
custom call, built on first use with the system compiler; `native_status()` says whether and
where; `kernel="jax"` or `JAXMORPH_NATIVE=off` selects the JAX element, which stays the
reference, the GPU path and every derivative rule).

Energy, residual and tangent are pure functions of `(model, state, params, lam, delta)`:
`total_energy`, `residual`, `residual_and_tangent`; `residual(model, state*, params, λ, 0) = 0`
at a converged state, the starting point of implicit differentiation w.r.t. `params`
(`NewtonResult.factorisation` keeps the factorised tangent at the solution);
`material_virtual_work(model, state, params, λ)` is `λ · R` through the stresses alone, whose
gradient w.r.t. the orientation and the law is the residual's VJP that designs need.

The element's quadrature (`QP_RS` in-plane points, `QP_Z` / `QP_H` through the thickness,
`GAUSS_W` weights) and the Newton pieces `free_residual`, `round_off_floor` are public for the
hand-written adjoint (`jaxmorph.sensitivity`) and verify's volume control.

Volume and arc-length control of a closed shell's inflation (the pressure one more unknown):
`VolumeProblem`, `ArcLengthProblem` (`newton` problems), `cavity_volume`, `volume_gradient`.

Laws (`AbstractShellMaterial`: the lamina stress and tangent of the Green–Lagrange strain):
`StVenantKirchhoff` (the design's fibre composite), `NeoHookeanShell` (seed S7, plane stress by
a local solve of the thickness stretch; `two_phase(phase)` per element, the print), and
`StripeLaminate` (the print's two Neo-Hookean phases as a fine laminate of stripes along the
orientation, for print-aware designs). `jaxmorph.verify` re-exports the print's laws.

Units: mm, N, MPa (pressure in MPa; 1 kPa = 1e-3 MPa).
"""

from ._element import (GAUSS_W, QP_H, QP_RS, QP_Z, element_energy_gradient_hessian,
                       element_strain_energy, mitc3_strains)
from ._control import (ArcLengthProblem, VolumeProblem, cavity_volume, volume_gradient,
                       with_pressure)
from ._mitc3plus import element_energy_gradient_hessian_plus, element_strain_energy_plus
from ._materials import AbstractShellMaterial, StVenantKirchhoff, shell_strain_vector, shell_voigt_to_lamina
from ._neohookean import NeoHookeanShell, modulus_ratio_materials, two_phase
from ._laminate import StripeLaminate, stripe_rotation
from ._model import (
    DOF_NAMES,
    BoundaryCondition,
    PreparedElements,
    ShellModel,
    ShellParams,
    ShellState,
    clamped,
    element_stresses,
    fix,
    line_load,
    material_virtual_work,
    padded_rows,
    point_load,
    prepare,
    prescribed,
    prescribed_increment,
    residual,
    residual_and_tangent,
    residual_and_tangent_ad,
    simply_supported,
    strain_energy,
    surface_load,
    symmetry,
    total_energy,
    update_state,
)
from ._newton import (
    ConvergenceError,
    NewtonResult,
    ShellProblem,
    StepRecord,
    as_solver,
    free_residual,
    linear_solve,
    make_default_solver,
    rotation_step_scale,
    round_off_floor,
    solve,
)
from ._native import native_status
from ._rotations import director_derivatives, rotate_director, rotate_triad, rotation_matrix

__all__ = [
    "element_energy_gradient_hessian_plus", "element_strain_energy_plus",
    "element_energy_gradient_hessian", "element_strain_energy", "mitc3_strains", "AbstractShellMaterial", "StVenantKirchhoff",
    "shell_strain_vector", "shell_voigt_to_lamina", "DOF_NAMES", "BoundaryCondition", "PreparedElements", "ShellModel", "ShellParams",
    "ShellState", "clamped", "element_stresses", "fix", "line_load", "material_virtual_work", "padded_rows", "point_load", "prepare", "prescribed",
    "prescribed_increment", "residual", "residual_and_tangent", "residual_and_tangent_ad", "simply_supported",
    "strain_energy", "surface_load", "symmetry", "total_energy", "update_state",
    "ConvergenceError", "NewtonResult", "ShellProblem", "StepRecord", "as_solver", "linear_solve",
    "make_default_solver",
    "solve", "director_derivatives", "rotate_director", "rotate_triad", "rotation_matrix",
    "GAUSS_W", "QP_H", "QP_RS", "QP_Z", "free_residual", "round_off_floor",
    "rotation_step_scale", "VolumeProblem", "ArcLengthProblem", "cavity_volume",
    "volume_gradient", "with_pressure", "native_status", "NeoHookeanShell", "two_phase",
    "modulus_ratio_materials", "StripeLaminate", "stripe_rotation",
]
