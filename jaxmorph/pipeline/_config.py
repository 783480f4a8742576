"""One TOML config for the whole run: the design sections (`jaxmorph.design.SCHEMA`) plus
`[pattern]`, `[verify]` and the optional `[refine]`, validated with errors that name the field."""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
from pathlib import Path

from .. import design as _design
from ..design import check_field, read_toml, resolve_curve_file
from ..turing import PATTERN_L

_ANY_NONE = object()

# section -> key -> (types, default, allowed or None). Defaults are the stage CLIs' defaults
# (`jaxmorph pattern`, `jaxmorph verify`), so that `run` = the three commands in a row, except
# two (benchmarks/README.md "The pattern stage's defaults", "The run's pattern resolution"):
# `[pattern] refine = "print"` (`print_refine_levels`: the CLI's auto, ≥ 6 edges per stripe
# period, but no finer than print edges of `PRINT_MIN_EDGE` × the wall thickness: on the
# default-resolution C auto takes 3 levels, a 25 346-node print of 0.37 mm edges on which the
# 1 mm wall's shell solve does not converge even at 1.6 % of the load, so 2; the quick C keeps
# its 3 — at 2, under-resolved, its stripes did not form on every design), and
# `[verify] control = "volume"` (through the print's pressure maximum, to the matched load; by
# pressure the print stops at the geometry's default 4.7 kPa, bent 24° against the design's 60°).
PRINT_MIN_EDGE = 0.45  # print edge / wall thickness: 0.37 failed, 0.49 and 0.73 solved (session 14)


def print_refine_levels(mesh, model, thickness: float, min_edge: float = PRINT_MIN_EDGE) -> int:
    """The run's pattern subdivision level: `turing.refine_levels(mesh, model)` (≥ 6 edges per
    expected stripe period), lowered until the print's mean edge (the design mesh's, halved
    per level) is at least `min_edge × thickness` (mm), and never below 0."""
    from ..turing import mean_edge_length, refine_levels

    level, edge = refine_levels(mesh, model), mean_edge_length(mesh)
    while level > 0 and edge / 2.0**level < min_edge * float(thickness):
        level -= 1
    return level


def pattern_model(pattern: dict):
    """The `turing.TuringModel` of a run's `[pattern]` section (`RunConfig.pattern`: its `l`
    (l_u = l_v), `w`, `reading` and `length_unit`)."""
    from .. import turing

    return turing.TuringModel(
        diffusion=turing.Diffusion(l_u=pattern["l"], l_v=pattern["l"], w=pattern["w"],
                                   reading=pattern["reading"]),
        length_unit=pattern["length_unit"])


STAGE_SCHEMA: dict[str, dict[str, tuple]] = {
    "pattern": {
        "fraction": ((int, float), 0.5, "open_fraction"),
        "reading": (str, "lateral", ("lateral", "literal")),
        "w": ((int, float), 0.05, "positive"),
        "l": ((int, float), PATTERN_L, "positive"),
        "length_unit": ((int, float), 10.0, "positive"),
        "seed": (int, 0, "n>=0"),
        "t_max": ((int, float), 5000.0, "positive"),
        "t_min": ((int, float), 1000.0, "nonnegative"),
        "tol": ((int, float), 1e-5, "positive"),
        "scheme": (str, "imex", ("imex", "explicit")),
        "dt": ((int, float), None, "positive"),
        "solver": (str, "auto", ("auto", "klu", "dense", "cg")),
        "integrator": (str, "hand", ("hand", "diffrax")),
        # "auto": turing.refine_levels (the CLI's); "print": print_refine_levels (the run's)
        "refine": ((int, str), "print", "run_levels"),
        # patterns formed (seeds seed … seed + candidates − 1), each printed with [verify]'s
        # settings; the one whose print lies closest to the design is kept (`_candidates`)
        "candidates": (int, 1, "n>=1"),
    },
    "verify": {
        "pressure_kpa": ((int, float), None, "positive"),  # None: verify.default_pressure_kpa
        "steps": (int, 8, "n>=1"),
        "thickness": ((int, float), 1.0, "positive"),
        "refine": (int, 0, "n>=0"),
        "ratio": ((int, float), None, "positive"),
        "control": (str, "volume", ("pressure", "volume")),
        "max_volume_ratio": ((int, float), 3.0, "positive"),
        "compare_design": (bool, True, None),
        "match": (bool, True, None),
        "match_rule": (str, "auto", ("auto", "bend", "shape")),
    },
    # Beyond the paper (jaxmorph.refine): off unless iterations > 0; the verification then
    # inflates the refined pattern. The refinement works at `pressure_kpa` (None: the print's
    # matched load, `refine.verification_load`) with [verify]'s thickness and ratio, held by
    # `control` (auto: the pressure, or the cavity volume near/past the pressure maximum).
    "refine": {
        "iterations": (int, 0, "n>=0"),
        "pressure_kpa": ((int, float), None, "positive"),
        "max_angle_deg": ((int, float), 45.0, "positive"),
        "move": ((int, float), 0.1, "positive"),
        "method": (str, "mma", ("mma", "gcmma")),
        "control": (str, "auto", ("auto", "pressure", "volume")),
        "t_relax": ((int, float), 500.0, "positive"),
        "filter_radius": ((int, float), 2.0, "nonnegative"),
        "steady": (bool, True, None),
    },
}

# `--quick`: fewer pressure steps (the quick design mesh, edges ≈ 4 mm, refined twice as every
# run's: ≈ 1 mm edges for the ≈ 4 mm stripe period; "auto" would take three, 10 754 nodes, and a
# verify 10× as long). (l = 0.05, the pattern default `turing.PATTERN_L`: on the quick C-shape
# design l = 0.1 has no growing mode, U decays to std 4e-11 by t = 1200, while 0.05 gives
# stripes along the fibres, ⟨cos 2δ⟩ = 0.88, 82 % of iso-line length within 15°, period 4.5 mm.)
# The verification follows the print by volume control (through its pressure maximum) until it
# bends as far as the design (the matched load, `jaxmorph.verify._match`) at any pressure, from
# 2 kPa steps (8 kPa / 4: the pressure only sizes the first step when there is a design to match).
QUICK = {"verify": {"steps": 4, "pressure_kpa": 8.0}}


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """A validated run: `case` (built-in name or "custom"), `quick`, `problem`
    (`jaxmorph.design.DesignProblem`), `pattern` and `verify` (dicts, every field filled)."""

    case: str
    quick: bool
    problem: _design.DesignProblem
    pattern: dict
    verify: dict
    refine: dict = dataclasses.field(
        default_factory=lambda: {k: v[1] for k, v in STAGE_SCHEMA["refine"].items()})

    @property
    def stages(self) -> tuple[str, ...]:
        """The stages this config runs, in order (`refine` only with `refine.iterations > 0`)."""
        if self.refine["iterations"] > 0:
            return ("design", "pattern", "refine", "verify")
        return ("design", "pattern", "verify")

    def to_dict(self) -> dict:
        """JSON-able: the design problem's sections plus `pattern`, `verify` (and `refine`
        when it runs)."""
        d = {"case": self.case, "quick": self.quick, "design": self.problem.to_dict(),
             "pattern": copy.deepcopy(self.pattern), "verify": copy.deepcopy(self.verify)}
        if "refine" in self.stages:
            d["refine"] = copy.deepcopy(self.refine)
        return d

    def stage_hashes(self) -> dict[str, str]:
        """Hash per stage of its own settings and of every upstream stage's (changing the
        design invalidates the pattern and the verification, not the other way round)."""
        d = self.to_dict()
        parts, out = [], {}
        for stage in self.stages:
            own = d[stage]
            if stage == "pattern" and own.get("candidates", 1) > 1:
                own = {**own, "verify (chooses the candidate)": d["verify"]}
            parts.append(json.dumps(own, sort_keys=True, default=str))
            out[stage] = hashlib.sha256("\n".join(parts).encode()).hexdigest()[:16]
        return out


def config_from_dict(case: str, d: dict | None = None, quick: bool = False) -> RunConfig:
    """Validate a nested dict: design sections as in `jaxmorph.design.SCHEMA` (applied over
    the built-in `case`, or the whole problem when `case == "custom"`), plus `[pattern]` and
    `[verify]`, `[refine]` (`STAGE_SCHEMA`). Unknown sections/fields raise `ValueError` naming
    them."""
    d = copy.deepcopy(d or {})
    if not isinstance(d, dict):
        raise ValueError(f"a run config must be a table/dict, got {type(d).__name__}")
    stages = {s: d.pop(s, {}) for s in STAGE_SCHEMA}
    allowed = sorted(set(_design.SCHEMA) | set(STAGE_SCHEMA) | {"name", "description"})
    unknown = sorted(set(d) - set(allowed))
    if unknown:
        raise ValueError(f"unknown section(s) {unknown}; allowed: {allowed}")
    if case == "custom":
        if quick:
            raise ValueError("--quick applies to the built-in cases only")
        if "objective" not in d:
            raise ValueError("CASE 'custom' needs a config with an [objective] table")
        problem = _design.problem_from_dict(d)
    else:
        problem = _design.builtin_problem(case, quick=quick, overrides=d)
    vals = {}
    for sec, spec in STAGE_SCHEMA.items():
        given = stages[sec]
        if not isinstance(given, dict):
            raise ValueError(f"{sec}: must be a table, got {type(given).__name__}")
        bad = sorted(set(given) - set(spec))
        if bad:
            raise ValueError(f"{sec}: unknown field(s) {bad}; allowed: {sorted(spec)}")
        base = {k: v[1] for k, v in spec.items()}
        if quick:
            base.update(QUICK.get(sec, {}))
        for k, v in given.items():
            base[k] = check_field(f"{sec}.{k}", v, spec[k][0], spec[k][2])
        vals[sec] = base
    if vals["pattern"]["t_min"] > vals["pattern"]["t_max"]:
        raise ValueError(f"pattern.t_min ({vals['pattern']['t_min']}) must be <= pattern.t_max "
                         f"({vals['pattern']['t_max']})")
    if vals["pattern"]["candidates"] > 1 and not (vals["verify"]["match"]
                                                  and problem.geometry["kind"] == "tube"):
        raise ValueError("pattern.candidates > 1 ranks the candidates by their print's distance "
                         "from the design at the matched load: it needs a tube design and "
                         "[verify] match = true")
    return RunConfig(case=case, quick=bool(quick), problem=problem, pattern=vals["pattern"],
                     verify=vals["verify"], refine=vals["refine"])


def load_config(case: str, path=None, quick: bool = False, overrides: dict | None = None
                ) -> RunConfig:
    """`config_from_dict` of a TOML file (or of nothing: the built-in case's defaults), with
    `overrides` (sections of fields, e.g. from the command line) applied over the file."""
    d = {} if path is None else resolve_curve_file(read_toml(path), Path(path).parent)
    for sec, vals in (overrides or {}).items():
        if isinstance(d.setdefault(sec, {}), dict):  # a non-table is reported by the validator
            d[sec].update(vals)
    return config_from_dict(case, d, quick)
