"""The two-material print seen as the design stage's fibre composite.

A printed stripe pattern of a stiff and a soft Neo-Hookean at stiff area fraction `f` is, for
stripes fine against the tube, a laminate: along the stripes the two phases stretch together
(E1 = f E_s + (1 − f) E_w), across them they carry the same stress (1/E2 = f/E_s + (1 − f)/E_w).
That is the rule of mixtures of seed S4 with the stiff phase as "fibre", the soft as "matrix"
and `Vf = f` — so the design stage can be given the print's own small-strain moduli instead of
the seed's design values (Ef = 122, Em = 0.7 MPa: stiffer, and 44× anisotropic where the S7
pair at f = 0.5 gives 15.6×).
"""

from __future__ import annotations

from ._neohookean import SOFT, STIFF, NeoHookean, mu_K_to_E_nu


def laminate_constants(stiff: NeoHookean = STIFF, soft: NeoHookean = SOFT,
                       fraction: float = 0.5) -> dict:
    """`{"Ef", "Em", "Vf", "nu"}` (MPa, MPa, -, -): the `[material]` of a design whose composite
    is the print of `stiff` and `soft` at stiff area `fraction` (small-strain `E` of each from
    `μ = 2 C10`, `K = 2 / D1`; `nu` the area-weighted mean of their Poisson's ratios, the
    composite sharing one). `rule_of_mixtures(**laminate_constants())` is that composite. The
    S7 presets give Ef = 3.734, Em = 0.06195 MPa, ν = 0.4516."""
    f = float(fraction)
    if not 0.0 < f < 1.0:
        raise ValueError(f"laminate_constants: fraction must be in (0, 1), got {fraction!r}")
    (Es, nus), (Ew, nuw) = ((mu_K_to_E_nu(2.0 * float(m.C10), 2.0 / float(m.D1)))
                            for m in (stiff, soft))
    return {"Ef": float(Es), "Em": float(Ew), "Vf": f, "nu": float(f * nus + (1.0 - f) * nuw)}
