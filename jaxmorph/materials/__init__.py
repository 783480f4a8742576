"""Materials: transversely isotropic fibre composite (seed S2–S6) and Neo-Hookean solid (S7).

Pure, jittable functions over small equinox Modules. Moduli in MPa.

Transversely isotropic (orientation design):
- `rule_of_mixtures(Ef, Em, Vf, nu)`, `from_engineering(E1, E2, nu12, nu23, G12)`, `isotropic(E, nu)`
  -> `TransverselyIsotropic`
- `tensor_components`, `voigt_matrix` (Eq. S1–S2), `rotation_coefficients` (Eq. S6)
- `stiffness_tensor(B, a)` (Eq. S5) for batches of orientation tensors `a`;
  `stiffness_tensor_jvp`, `stiffness_tensor_jacobian`: closed-form `∂C/∂a`
- `fibre_orientation_tensor(n)`, `check_orientation_tensor(a)`
- `tensor_to_voigt`, `voigt_to_tensor`, `rotate_tensor`
- `plane_stress(C_local)`, `plane_stress_in_frame(C, frame)`: σ33 = 0 condensation;
  `plane_stress_jvp`: its closed-form derivative

Neo-Hookean (verification):
- `NeoHookean(C10, D1)`, presets `STIFF`, `SOFT` (Table 1 of S7)
- `neo_hookean_energy(material, C)`, `neo_hookean_energy_green`, `second_piola_kirchhoff`
- conversions `from_mu_K`, `from_E_nu`, `E_nu_to_mu_K`, `mu_K_to_E_nu`

Between the two: `laminate_constants(stiff, soft, fraction)`, the rule-of-mixtures constants
(`Ef`, `Em`, `Vf`, `nu`) of the two-material print, for a design made in the print's moduli.
"""

from ._laminate import laminate_constants
from ._neohookean import (
    SOFT,
    STIFF,
    E_nu_to_mu_K,
    NeoHookean,
    from_E_nu,
    from_mu_K,
    mu_K_to_E_nu,
    neo_hookean_energy,
    neo_hookean_energy_green,
    second_piola_kirchhoff,
)
from ._plane_stress import (
    SHELL_VOIGT_PAIRS,
    plane_stress,
    plane_stress_in_frame,
    plane_stress_jvp,
    shell_voigt_to_3x3,
    to_local_frame,
)
from ._transverse import (
    VOIGT_PAIRS,
    RotationCoefficients,
    TensorComponents,
    TransverselyIsotropic,
    check_orientation_tensor,
    fibre_orientation_tensor,
    from_engineering,
    isotropic,
    isotropic_part,
    rotate_tensor,
    rotation_coefficients,
    rule_of_mixtures,
    stiffness_tensor,
    stiffness_tensor_jacobian,
    stiffness_tensor_jvp,
    tensor_components,
    tensor_to_voigt,
    voigt_matrix,
    voigt_to_tensor,
)

__all__ = [
    "SOFT", "STIFF", "laminate_constants", "E_nu_to_mu_K", "NeoHookean", "from_E_nu",
    "from_mu_K", "mu_K_to_E_nu",
    "neo_hookean_energy", "neo_hookean_energy_green", "second_piola_kirchhoff",
    "SHELL_VOIGT_PAIRS", "plane_stress", "plane_stress_in_frame", "plane_stress_jvp", "shell_voigt_to_3x3",
    "to_local_frame", "VOIGT_PAIRS", "RotationCoefficients", "TensorComponents",
    "TransverselyIsotropic", "check_orientation_tensor", "fibre_orientation_tensor",
    "from_engineering", "isotropic", "isotropic_part", "rotate_tensor", "rotation_coefficients",
    "rule_of_mixtures", "stiffness_tensor", "stiffness_tensor_jacobian", "stiffness_tensor_jvp",
    "tensor_components", "tensor_to_voigt", "voigt_matrix", "voigt_to_tensor",
]
