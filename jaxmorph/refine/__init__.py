"""End-to-end differentiable pattern refinement (beyond the paper; stage 4 of the pipeline).

The paper takes the Turing pattern straight from the orientation design. Here the printed
two-material structure's own target error is differentiated w.r.t. the pattern's input — a
rotation field δ of the fibres that steer the reaction–diffusion system — through the
reaction–diffusion steps, a smooth threshold and the Neo-Hookean shell equilibrium, and
minimised with MMA:

    summary = refine.refine_pattern("out/demo/pattern", "out/demo/refined")

- `PatternForward` (`build_forward`): the pure forward map `z (N,) → J`; `loss(z)`,
  `relax(z)`, `phase(z)`, `fibres(z)`, `operator(z)`; `value_and_grad(fwd, z, guess)`.
- `smooth_phase`, `area_level` (differentiable 50 %-area level), `mixed_law` (per-element
  Neo-Hookean mixture).
- `refine_pattern` (`jaxmorph refine`): MMA with checkpoints, and the printed (0/1) pattern's
  target error before and after (`printed_error`), written as a new pattern directory that
  `jaxmorph verify` and `jaxmorph export` read.
- `verification_load(mesh, phase, meta)`: the load refinement works at, by default the print's
  matched load (`verify.matched_load`: where it bends as far as the design at its own load),
  held by its pressure or, near or past the print's pressure maximum, by its cavity volume
  (`CONTROLS`; `build_forward(..., volume_ratio=)`).
- `target_objective(problem, mesh)`: the design's centreline target on the pattern mesh;
  `problem_of_pattern(meta)` (the Turing model of a pattern: `turing.model_from_metadata`).
"""

from ._forward import PatternForward, loss, value_and_grad
from ._run import (CHECKPOINT, CONTROLS, LIMIT_POINT_SLOPE, build_forward, printed_error,
                   problem_of_pattern, refine_pattern, target_objective, verification_load)
from ._smooth import area_level, mixed_law, smooth_phase

__all__ = ["CHECKPOINT", "CONTROLS", "LIMIT_POINT_SLOPE", "PatternForward", "loss", "value_and_grad",
           "build_forward", "printed_error", "problem_of_pattern", "refine_pattern", "target_objective",
           "verification_load", "area_level", "mixed_law", "smooth_phase"]
