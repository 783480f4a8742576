"""The whole job in one call: orientation design → Turing pattern → verification.

`load_config(case, path, quick)` / `config_from_dict(case, d, quick)` -> `RunConfig`: one TOML
with the design sections (`jaxmorph.design.SCHEMA`: geometry, material, load, design,
objective, optimiser, newton) over the built-in `case`, plus `[pattern]`, `[verify]` and the
optional `[refine]` (`jaxmorph.refine`, off unless `iterations > 0`) (`STAGE_SCHEMA`; defaults = the `jaxmorph pattern` / `jaxmorph verify` defaults, `QUICK` with
`quick`). Unknown sections/fields and bad values raise `ValueError` naming the field.

`run_pipeline(config, out_dir, resume, progress)` writes `design/`, `pattern/`, [`refine/`,]
`verify/`
(each the stage's own directory plus `stage.json` with its config hash), `figures/
deformed_shapes.png`, `report.md` (relative links to the figures) and `summary.json`; with
`resume`, stages whose summary file exists with the same hash are skipped.
"""

from ._config import (PRINT_MIN_EDGE, QUICK, STAGE_SCHEMA, RunConfig, config_from_dict, load_config,
                      pattern_model, print_refine_levels)
from ._report import FIGURES, REFINE_FIGURES, overlay_figure, shapes_figure, write_report
from ._run import STAGE_FILES, STAGES, design_resumable, run_pipeline, stage_finished

__all__ = ["PRINT_MIN_EDGE", "print_refine_levels", "pattern_model", "QUICK", "STAGE_SCHEMA", "RunConfig", "config_from_dict", "load_config", "FIGURES",
           "REFINE_FIGURES",
           "shapes_figure", "overlay_figure", "write_report", "STAGE_FILES", "STAGES", "run_pipeline",
           "stage_finished", "design_resumable"]
