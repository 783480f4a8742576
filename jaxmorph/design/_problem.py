"""Design problems as data: a nested dict (or TOML file) validated into a `DesignProblem`.

A problem names the geometry, material, wall thickness, pressure, supports, objective,
orientation parameterisation (+ optional Helmholtz filter), optimiser and Newton settings.
`load_problem(path)` reads TOML (standard-library `tomllib`), `builtin_problem(name)` returns
one of `BUILTIN_CASES`, and `problem_from_dict` validates any dict: an unknown key, a wrong type
or an out-of-range value raises `ValueError` naming the field (`objective.angle_deg`, ...).

Defaults (model.md §7 leaves them open; chosen here, documented in README.md): a tube of
length 80 mm, radius 8 mm (the c-shape case: 5 mm at 60 kPa, see `BUILTIN_CASES`), wall 0.4 mm, flat end caps, the base cap clamped, inflated to 40 kPa
(the 2024 tests used 27–62 kPa); a torus of radii 40 / 8 mm for the ring. With the seed's
composite (Ef = 122, Em = 0.7 MPa, Vf = 0.5, ν = 0.49) the bend of a tube scales as
`p L / (t E2)` (axial strain of the soft side over the tube diameter, times the length): these
sizes bend by tens of degrees (measured: README.md).

Objectives (`[objective]`, `kind` =):
- `centreline`: match a target centreline, `curve` = `"arc"` (C, bending towards +x by
  `angle_deg`), `"s"` (two opposite arcs of `angle_deg` each), `"3d-c"` (a C whose bending plane
  turns from xz to yz at mid-length, `angle_deg` in total), a list of points `[[x, y, z], ...]`,
  or `curve_file = "path.csv"` (x, y, z columns; relative to the TOML file's folder; format in
  `jaxmorph.design._curves`). Point lists and files may be in any frame and `units` (`"mm"`,
  `"cm"`, `"m"`): they are resampled by arc length and aligned to the clamped base (first point
  at the base centre, initial tangent along +z), and scaled to the tube's `length` when
  `scale_to_length = true`. With `match = "curve"` (default) the score is free of reference
  arc length (`tube_shape_objective`): `weight_curve` × the sections' distance to the curve
  (`CurveDistance`) + `weight_tip` × the tip position (`TipPosition`) + `weight_tangent` × the
  tip direction against the curve's end tangent (`TipTangent`, length scale the radius) +
  `weight_length` × the change of centreline length against the curve's (`LengthChange`), all
  mm², weights default 1, and `weight_sections` (default 0) × every section's normal against
  the curve's tangent there (`SectionTangents`: bend, do not shear); `twist_deg` (default
  `"free"`: not scored) a tip twist target in degrees, scored as `weight_twist` × `TipTwist`
  (the tip's whole frame, not only its tangent). `match = "arc_length"` is the former
  `CentrelineTarget` (each section against the curve's point at its reference arc-length
  fraction).
- `twist`: rotate the tip section about the tube axis by `angle_deg`: with `match = "curve"`
  the straight axis as the curve (terms as above) plus `weight_twist` × `TipTwist` (the
  `jaxmorph.tube.twist_angle` of the tip against `angle_deg`); `match = "arc_length"`: the tip
  ring's target in-plane displacements (`TargetDisplacements`).
- `saddle`: ring → saddle, heights `uz = height · cos 2θ` on all nodes (z only).
- `displacement`: maximise the mean displacement of node set `nodes` along `direction`.
- `distance`: bring the centroids of node sets `first`, `second` to distance `target` (mm).
- `positions`: node set `nodes` to the positions `target` `(k, 3)`.
- `function`: `"module:attr"`, a factory `f(mesh) -> J(state, params)` of any JAX function of
  the deformed state (from Python, pass the callable itself). **A config file with a
  `function` string executes code**: the module is imported and the factory called. Set the
  environment variable `JAXMORPH_ALLOW_CODE=0` (or `false`/`no`/`off`) to refuse such configs
  (`code_allowed`); callables passed from Python are always accepted.

Before any work, `check_problem_size` estimates the memory of the problem from the geometry
alone (nodes, DOFs, non-zeros of the tangent and its factorisation) and refuses what will not
fit in the machine's memory.
"""

from __future__ import annotations

import copy
import dataclasses
import importlib
import math
import os
import tomllib
from pathlib import Path
from typing import Any, Callable

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .. import mesh as _mesh, tube as _tube
from ..linalg import check_memory, shell_memory
from ._curves import CURVE_POINTS, UNITS, check_points, finite_points, prepare_curve, read_curve
from ._objectives import (CentrelineTarget, NodeDisplacement, NodeDistance, Scaled,
                          TargetDisplacements, TargetPositions, tube_shape_objective)
from ._orientation import PARAMETERISATIONS

_ANY = object()

# section -> key -> (types, default, check or None). `_ANY` default: required.
SCHEMA: dict[str, dict[str, tuple]] = {
    "geometry": {
        "kind": (str, "tube", ("tube", "ring")),
        "length": ((int, float), 80.0, "positive"),
        "radius": ((int, float), 8.0, "positive"),
        "n_circ": (int, 12, "n>=6"),
        "n_axial": ((int, type(None)), None, "n>=1"),
        "caps": (str, "flat", ("flat", "hemisphere")),
        "diagonals": (str, "uniform", ("uniform", "alternate")),
        "major_radius": ((int, float), 40.0, "positive"),
        "minor_radius": ((int, float), 8.0, "positive"),
        "n_major": (int, 24, "n>=6"),
        "n_minor": (int, 10, "n>=6"),
    },
    "material": {
        "Ef": ((int, float), 122.0, "positive"),
        "Em": ((int, float), 0.7, "positive"),
        "Vf": ((int, float), 0.5, "fraction"),
        "nu": ((int, float), 0.49, "poisson"),
        # "composite": the fibre composite above (SVK); "print-laminate": the printed stripes
        # (verify.StripeLaminate: the S7 stiff phase and the S7 soft one, or one `ratio` times
        # softer, at stiff area `fraction`), for designs in the print's own law
        "law": (str, "composite", ("composite", "print-laminate")),
        "ratio": ((int, float, type(None)), None, "positive"),
        "fraction": ((int, float), 0.5, "fraction"),
    },
    "load": {
        "pressure_kpa": ((int, float), 40.0, "positive"),
        "thickness": ((int, float), 0.4, "positive"),
    },
    "design": {
        "parameterisation": (str, "vector", tuple(PARAMETERISATIONS)),
        "filter_radius": ((int, float), 0.0, "nonnegative"),
        "initial_angle_deg": ((int, float), 0.0, "finite"),
        "initial": (str, "uniform", ("uniform", "bending", "bending-mirror")),
        "gradient": (str, "autodiff", ("autodiff", "adjoint")),
    },
    "objective": {
        "kind": (str, _ANY, ("centreline", "twist", "saddle", "displacement", "distance",
                             "positions", "function")),
        "curve": ((str, list), "arc", None),
        "angle_deg": ((int, float), 90.0, "finite"),
        "height": ((int, float), 5.0, "finite"),
        "nodes": ((str, list), "tip_center", None),
        "direction": (list, [1.0, 0.0, 0.0], None),
        "first": ((str, list), "line_0", None),
        "second": ((str, list), "line_180", None),
        "target": ((int, float, list), 0.0, None),
        "function": (object, "", None),
        "scale": ((int, float), 1.0, "positive"),
        "curve_file": (str, "", None),
        "units": (str, "mm", ("mm", "cm", "m")),
        "scale_to_length": (bool, False, None),
        "match": (str, "curve", ("curve", "arc_length")),
        "weight_curve": ((int, float), 1.0, "nonnegative"),
        "weight_tip": ((int, float), 1.0, "nonnegative"),
        "weight_tangent": ((int, float), 1.0, "nonnegative"),
        "weight_length": ((int, float), 1.0, "nonnegative"),
        "weight_twist": ((int, float), 1.0, "nonnegative"),
        # the centreline kind's tip twist target (deg) or "free" (not scored)
        "twist_deg": ((int, float, str), "free", None),
        "weight_sections": ((int, float), 0.0, "nonnegative"),
    },
    "optimiser": {
        "method": (str, "mma", ("mma", "gcmma", "adam", "lbfgs", "sgd")),
        "max_iter": (int, 30, "n>=0"),
        "move": ((int, float), 0.2, "fraction"),
        # MMA / GCMMA asymptote clamp (fraction of the variable range); 0: the method's
        # default (`design._run.ASYMIN`)
        "asymin": ((int, float), 0.0, "fraction_or_zero"),
        "ftol": ((int, float), 1e-4, "nonnegative"),
        # the absolute part of the objective-change test (the objective's units; mm² for the
        # shape objectives): |J_k - J_{k-1}| <= ftol |J_{k-1}| + fatol (`optim.Stopping`)
        "fatol": ((int, float), 0.0, "nonnegative"),
        "learning_rate": ((int, float), 0.05, "positive"),
        "checkpoint_every": (int, 2, "n>=0"),
    },
    "newton": {
        "n_steps": (int, 4, "n>=1"),
        "rtol": ((int, float), 1e-8, "positive"),
        "max_iter": (int, 25, "n>=1"),
        "warm_start": (bool, True, None),
        # cap on one Newton iteration's nodal rotation increment, rad (`shell.ShellProblem`;
        # inf: full steps). Measured on the quick C's MMA iterates (benchmarks/README.md, "The
        # design loop"): full steps overshoot by 10-1000x in residual and needed 2 917 Newton
        # iterations for 39 designs, 0.5 rad 1 661 (0.25: 1 650, 1.0: 3 086); warm started
        # 1 909 -> 689.
        "max_rotation": ((int, float), 0.5, "positive_or_inf"),
    },
}
_TOP = ("name", "description")


_RULES = {  # check name -> (predicate, text for the error)
    "positive": (lambda v: np.isfinite(v) and v > 0, "> 0"),
    "nonnegative": (lambda v: np.isfinite(v) and v >= 0, ">= 0"),
    "finite": (lambda v: np.isfinite(v), "finite"),
    "fraction": (lambda v: 0 < v <= 1, "in (0, 1]"),
    "positive_or_inf": (lambda v: v > 0 and not np.isnan(v), "> 0 (inf: no cap)"),
    "fraction_or_zero": (lambda v: 0 <= v < 1, "in [0, 1) (0: the method's default)"),
    "open_fraction": (lambda v: 0 < v < 1, "in (0, 1)"),
    "poisson": (lambda v: -1 < v < 0.5, "in (-1, 0.5)"),
    "n>=6": (lambda v: v >= 6, ">= 6"),
    "n>=1": (lambda v: v >= 1, ">= 1"),
    "n>=0": (lambda v: v >= 0, ">= 0"),
    "levels": (lambda v: v == "auto" or (not isinstance(v, str) and v >= 0), ">= 0 or 'auto'"),
    "run_levels": (lambda v: v in ("auto", "print") or (not isinstance(v, str) and v >= 0),
                   ">= 0, 'auto' or 'print'"),
}


def check_field(field, value, types, check):
    """Validate one config value: its type (`bool` only where `types` names it), then `check`
    (None, a tuple of allowed values, or a rule name of `_RULES`). Raises a `ValueError` naming
    `field`; returns `value`."""
    tt = types if isinstance(types, tuple) else (types,)
    if (isinstance(value, bool) and bool not in tt) or not isinstance(value, tt):
        names = "/".join(t.__name__ if t is not type(None) else "none" for t in tt)
        raise ValueError(f"{field}: expected {names}, got {type(value).__name__} {value!r}")
    if check is None or value is None:
        return value
    if isinstance(check, tuple):
        if value not in check:
            raise ValueError(f"{field}: {value!r} is not one of {', '.join(map(repr, check))}")
        return value
    ok, text = _RULES[check]
    if not ok(value if isinstance(value, str) else float(value)):
        raise ValueError(f"{field}: must be {text}, got {value!r}")
    return value


@dataclasses.dataclass(frozen=True)
class DesignProblem:
    """A validated design problem: `name`, `description` and one dict per `SCHEMA` section
    (`geometry`, `material`, `load`, `design`, `objective`, `optimiser`, `newton`), all fields
    filled with defaults. Build the mesh, supports and objective with `build`."""

    name: str
    description: str
    geometry: dict
    material: dict
    load: dict
    design: dict
    objective: dict
    optimiser: dict
    newton: dict

    def to_dict(self) -> dict:
        """A plain, TOML/JSON-able dict (a callable objective function is shown by name)."""
        d = {k: copy.deepcopy(getattr(self, k)) for k in ("name", "description", *SCHEMA)}
        f = d["objective"].get("function")
        if callable(f):
            d["objective"]["function"] = getattr(f, "__qualname__", repr(f))
        return d

    def build(self) -> "BuiltProblem":
        """Mesh, boundary conditions, node frames, objective and measures of this problem."""
        return _build(self)


def problem_from_dict(d: dict, base: dict | None = None) -> DesignProblem:
    """Validate a nested dict (sections as in `SCHEMA`) into a `DesignProblem`; values missing
    from `d` come from `base` (e.g. a built-in case) and then from the defaults."""
    if not isinstance(d, dict):
        raise ValueError(f"a design problem must be a table/dict, got {type(d).__name__}")
    base = base or {}
    unknown = sorted(set(d) - set(SCHEMA) - set(_TOP))
    if unknown:
        raise ValueError(f"unknown section(s) {unknown}; allowed: {sorted(SCHEMA) + list(_TOP)}")
    out = {}
    for sec, spec in SCHEMA.items():
        given = d.get(sec, {})
        if not isinstance(given, dict):
            raise ValueError(f"{sec}: must be a table, got {type(given).__name__}")
        bad = sorted(set(given) - set(spec))
        if bad:
            raise ValueError(f"{sec}: unknown field(s) {bad}; allowed: {sorted(spec)}")
        merged = {**base.get(sec, {}), **given}
        vals = {}
        for key, (types, default, check) in spec.items():
            if key in merged:
                vals[key] = check_field(f"{sec}.{key}", merged[key], types, check)
            elif default is _ANY:
                raise ValueError(f"{sec}.{key}: required field is missing")
            else:
                vals[key] = copy.deepcopy(default)
        out[sec] = vals
    for key in _TOP:
        v = d.get(key, base.get(key, "custom" if key == "name" else ""))
        out[key] = check_field(key, v, str, None)
    p = DesignProblem(**out)
    _cross_checks(p)
    return p


def _cross_checks(p: DesignProblem):
    o, g = p.objective, p.geometry
    if p.design["gradient"] == "adjoint" and p.material["law"] != "composite":
        raise ValueError("design.gradient: 'adjoint' (the hand-written adjoint, closed-form ∂C/∂a "
                         "of the composite) needs material.law = 'composite'; use 'autodiff' "
                         f"with material.law = {p.material['law']!r}")
    if o["kind"] in ("centreline", "twist") and g["kind"] != "tube":
        raise ValueError(f"objective.kind: {o['kind']!r} needs geometry.kind = 'tube', "
                         f"got {g['kind']!r}")
    if o["kind"] == "saddle" and g["kind"] != "ring":
        raise ValueError("objective.kind: 'saddle' needs geometry.kind = 'ring'")
    if p.design["initial"].startswith("bending") and o["kind"] != "centreline":
        raise ValueError(f"design.initial: {p.design['initial']!r} lays the fibres out along a target curve's "
                         f"bends and needs objective.kind = 'centreline', got {o['kind']!r}; use "
                         "'uniform' (design.initial_angle_deg)")
    _check_targets(o)
    if o["kind"] == "centreline":
        c = o["curve"]
        if isinstance(c, str) and c not in ("arc", "s", "3d-c"):
            raise ValueError(f"objective.curve: {c!r} is not one of 'arc', 's', '3d-c' or a list "
                             "of [x, y, z] points")
        if isinstance(c, list):
            if o["curve_file"]:
                raise ValueError("objective.curve_file: give either a point list (objective.curve)"
                                 " or a curve file, not both")
            check_points(c, "objective.curve")
        if o["curve_file"]:
            read_curve(o["curve_file"], o["units"])  # a bad file fails here, naming its line
    t = o["twist_deg"]
    if isinstance(t, str) and t != "free":
        raise ValueError(f"objective.twist_deg: a twist angle (deg) or \"free\", got {t!r}")
    if not isinstance(t, str):
        if not np.isfinite(t):
            raise ValueError(f"objective.twist_deg: must be finite, got {t!r}")
        if o["kind"] != "centreline" or o["match"] != "curve":
            raise ValueError("objective.twist_deg: only for kind = \"centreline\" with match = "
                             f"\"curve\" (got kind {o['kind']!r}, match {o['match']!r}; the twist "
                             "kind's target is angle_deg)")
    if o["kind"] in ("centreline", "twist") and o["match"] == "curve":
        names = (["curve", "tip", "tangent", "length", "sections"]
                 + (["twist"] if _twist_target(o) is not None else []))
        if not any(o[f"weight_{k}"] > 0 for k in names):
            raise ValueError(f"objective.weight_curve: the weights {', '.join(f'weight_{k}' for k in names)}"
                             " are all zero; nothing to minimise")
    if o["kind"] == "displacement":
        d = np.asarray(o["direction"], float) if all(
            isinstance(v, (int, float)) for v in o["direction"]) else None
        if d is None or d.shape != (3,) or not np.all(np.isfinite(d)) or not np.linalg.norm(d) > 0:
            raise ValueError(f"objective.direction: must be a non-zero [x, y, z], got {o['direction']!r}")
    if o["kind"] == "function":
        f = o["function"]
        if not (callable(f) or (isinstance(f, str) and f.count(":") == 1
                                and all(f.partition(":")[::2]))):
            raise ValueError("objective.function: give 'module:attr' (a factory f(mesh) -> "
                             f"J(state, params)) or, from Python, a callable; got "
                             f"{type(f).__name__} {f!r}")
        if isinstance(f, str) and not code_allowed():
            raise ValueError(f"objective.function: {f!r} would import and run code, which "
                             "JAXMORPH_ALLOW_CODE=" + os.environ.get("JAXMORPH_ALLOW_CODE", "")
                             + " forbids; unset it (or set it to 1) to allow function objectives")
    if g["kind"] == "ring" and not g["minor_radius"] < g["major_radius"]:
        raise ValueError("geometry.minor_radius: must be smaller than geometry.major_radius")
    if p.design["parameterisation"] == "tensor" and p.optimiser["method"] not in ("mma", "gcmma"):
        raise ValueError("optimiser.method: the tensor parameterisation has the g1/g2 constraints, "
                         "which only 'mma' and 'gcmma' handle")


def _check_targets(o: dict):
    """Objective targets must be finite (an `inf` distance or a NaN position is no target)."""
    t = o["target"]
    if o["kind"] == "distance":
        if isinstance(t, bool) or not isinstance(t, (int, float)) or not (math.isfinite(t) and t >= 0):
            raise ValueError(f"objective.target: a distance target must be a finite number "
                             f">= 0 (mm), got {t!r}")
    if o["kind"] == "positions":
        if not isinstance(t, list):
            raise ValueError("objective.target: 'positions' needs a list of [x, y, z] targets")
        finite_points(t, "objective.target: 'positions'", lambda i: f"position {i}")


_FALSE = ("0", "false", "no", "off")


def code_allowed() -> bool:
    """Whether a config's `objective.function = "module:attr"` may import and run code: True
    unless the environment variable `JAXMORPH_ALLOW_CODE` is `0`, `false`, `no` or `off`."""
    return os.environ.get("JAXMORPH_ALLOW_CODE", "1").strip().lower() not in _FALSE


def read_toml(path) -> dict:
    """A TOML file as a dict (`tomllib`), with one-line errors naming the file for a missing,
    unreadable, non-UTF-8 (e.g. binary) or invalid file."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no such config file")
    try:
        raw = path.read_bytes()
    except OSError as e:
        raise ValueError(f"{path}: cannot read the config file: {e.strerror or e}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise ValueError(f"{path}: not a TOML text file (invalid UTF-8 at byte {e.start}); "
                         "a config must be UTF-8 TOML") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{path}: invalid TOML: {e}") from None


def resolve_curve_file(d: dict, directory) -> dict:
    """`d` with a relative `objective.curve_file` made relative to `directory` (the config
    file's folder): a config names its curve file relative to itself."""
    o = d.get("objective")
    if isinstance(o, dict) and isinstance(o.get("curve_file"), str) and o["curve_file"]:
        f = Path(o["curve_file"])
        if not f.is_absolute():
            d = {**d, "objective": {**o, "curve_file": str(Path(directory) / f)}}
    return d


def load_problem(path, base: str | None = None) -> DesignProblem:
    """Read a TOML design problem; `base` names a built-in case to start from. A relative
    `objective.curve_file` is relative to the TOML file's folder."""
    d = resolve_curve_file(read_toml(path), Path(path).parent)
    return problem_from_dict(d, BUILTIN_CASES[base] if base else None)


# ---------------------------------------------------------------------------------------------
# Built-in cases (the paper's C, S, 3D C and ring, and a twist)

# Every built-in case designs to convergence: GCMMA until the objective (mm²) changes by less
# than 1e-4 of itself plus 1e-4 mm² (a hundredth of a millimetre squared) in one iteration. The
# shape objectives fall towards zero by factors, so the relative part alone is never met (the
# C: 0.4 %/iteration at J = 0.006 mm² after 800 iterations); the iteration count is a cap, not
# the stop (benchmarks/README.md, "Every case to convergence").
CONVERGE_GCMMA = {"method": "gcmma", "max_iter": 1000, "ftol": 1e-4, "fatol": 1e-4}

BUILTIN_CASES: dict[str, dict] = {
    "c-shape": {"name": "c-shape", "description": "tube bending into a C in the xz plane (seed S5)",
                # the load case from the physics (benchmarks/README.md, "reachable bend"): a
                # two-sided layout bends a tube by about p L / (t E2) until the hoop stress
                # p r / t reaches the tube's pressure maximum (≈ 1.3 MPa), so the reachable bend
                # grows with the slenderness L / r: 34° for 80 / 8 mm at 40 kPa, ≈ 50° for
                # 80 / 5 mm at 60 kPa. The tip term weighs 10×: at weight 1 (length scale r)
                # a 20° tip error costs less than 1.5 mm of tip position. The wall's quads are
                # cut along alternating diagonals: the uniform cut is handed and bends the tube
                # out of its plane (`mesh.closed_tube`); measured 55.5° against 47.8°.
                # GCMMA: MMA ends in a two-cycle (J 9.87 <-> 11.77 at n_circ 12), GCMMA's
                # conservative steps do not: 59.4°, RMS 0.47 mm in 200 iterations
                # (benchmarks/README.md, "Issue 14 item 2"), converged: "Every case to
                # convergence".
                "geometry": {"length": 80.0, "radius": 5.0, "diagonals": "alternate"},
                "load": {"pressure_kpa": 60.0},
                "objective": {"kind": "centreline", "curve": "arc", "angle_deg": 60.0,
                              "weight_tangent": 10.0},
                "optimiser": dict(CONVERGE_GCMMA)},
    # The S and the 3-D C have the C's curvature (0.75°/mm), out of reach of the 80 × 8 mm tube
    # at 40 kPa: they use the C's tube and load case (benchmarks/README.md, "The other cases").
    # The S starts from the two-sided layout along its arcs, mirror-symmetric in each bending
    # plane (`initial = "bending-mirror"`), and scores its sections' directions
    # (`weight_sections = 100`): from the uniform start GCMMA ends in a shearing local minimum
    # (sections 7.7° / 7.5°), from the chiral bending start the sections turn 23.4° / 23.3° and
    # the tube twists 33°; mirror + sections: 27.5° / 27.1°, twist −0.3°, RMS 0.62 mm
    # (benchmarks/README.md, "A mirror-symmetric bending start").
    "s-shape": {"name": "s-shape", "description": "tube bending into an S: two opposite arcs",
                "geometry": {"length": 80.0, "radius": 5.0, "diagonals": "alternate"},
                "design": {"initial": "bending-mirror"},
                "load": {"pressure_kpa": 60.0},
                "objective": {"kind": "centreline", "curve": "s", "angle_deg": 30.0,
                              "weight_tangent": 10.0, "weight_sections": 100.0},
                "optimiser": dict(CONVERGE_GCMMA)},
    # the S's recipe too: halves 16.2°/30.3° (uniform start), 29.2°/23.0° (bending start, twist
    # 45°), 29.5°/28.0° (mirror start, sections ×100; twist 17.8°, RMS 0.69 mm)
    "c-shape-3d": {"name": "c-shape-3d",
                   "description": "3D C: the bending plane turns from xz to yz at mid-length",
                   "geometry": {"length": 80.0, "radius": 5.0, "diagonals": "alternate"},
                   "design": {"initial": "bending-mirror"},
                   "load": {"pressure_kpa": 60.0},
                   "objective": {"kind": "centreline", "curve": "3d-c", "angle_deg": 60.0,
                                 "weight_tangent": 10.0, "weight_sections": 100.0},
                   "optimiser": dict(CONVERGE_GCMMA)},
    "ring-saddle": {"name": "ring-saddle", "description": "a torus inflating into a saddle (seed S6)",
                    "geometry": {"kind": "ring"}, "objective": {"kind": "saddle", "height": 3.0},
                    "optimiser": dict(CONVERGE_GCMMA)},
    "twist": {"name": "twist", "description": "tube twisting its tip about the axis",
              "objective": {"kind": "twist", "angle_deg": 30.0},
              "optimiser": dict(CONVERGE_GCMMA)},
}

# --quick: coarse meshes, few iterations (< 3 min on 2 cores); the tests use the same sizes.
# Geometry a case names itself wins over these; `QUICK_CASE` then overrides per case.
QUICK = {"geometry": {"length": 40.0, "radius": 5.0, "n_circ": 8, "n_major": 16, "n_minor": 6,
                      "minor_radius": 5.0, "major_radius": 25.0},
         "optimiser": {"max_iter": 6}, "newton": {"n_steps": 3}}
# the demo's case: 60 MMA iterations (≈ 0.5 s each on 170 nodes). MMA, not the case's GCMMA:
# within 60 iterations MMA gets further (55.5° against GCMMA's 43.2°, measured in session 6;
# 58.3° since MMA's asymptote clamp, `design._run.ASYMIN`), GCMMA's monotone descent pays off
# only over the full case's 200.
# It starts from the two-sided bending layout (`initial = "bending"`): from the uniform start
# the bending direction is a round-off decision, and two element kernels (the JAX one, the
# compiled one) took two paths from iteration 2 — J 5.73 / 3.66, twist 49° / −23°, one of
# them a design whose pattern did not form at 2 levels; from the bending start both give
# J 6.095, 56.9°, twist 18°, the print matched at 7.38 kPa, 4.13 mm RMS (session 15,
# benchmarks/README.md "A reproducible quick C"; the mirrored start's print: 10.3 mm).
QUICK_CASE = {"c-shape": {"optimiser": {"method": "mma", "max_iter": 60},
                          "newton": {"n_steps": 4}, "design": {"initial": "bending"}}}


def builtin_problem(name: str, quick: bool = False, overrides: dict | None = None) -> DesignProblem:
    """A built-in case (`BUILTIN_CASES`: c-shape, s-shape, c-shape-3d, ring-saddle, twist),
    optionally coarse (`quick`), with `overrides` (sections as in `SCHEMA`) applied last."""
    if name not in BUILTIN_CASES:
        raise ValueError(f"unknown case {name!r}; built-in cases: {', '.join(BUILTIN_CASES)}")
    base = copy.deepcopy(BUILTIN_CASES[name])
    if quick:
        for sec, vals in QUICK.items():
            base.setdefault(sec, {})
            for k, v in vals.items():
                base[sec].setdefault(k, v) if sec == "geometry" else base[sec].update({k: v})
        for sec, vals in QUICK_CASE.get(name, {}).items():
            base.setdefault(sec, {}).update(vals)
    return problem_from_dict(overrides or {}, base)


# ---------------------------------------------------------------------------------------------
# Building: mesh, supports, frames, objective


class BuiltProblem(eqx.Module):
    """The concrete pieces of a `DesignProblem`: `mesh`, `bcs` (shell boundary conditions),
    `frames` `(N, 3, 3)` node frames of the orientation variables, `objective`
    `J(state, params)`, `sections` (a `CentrelineTarget` of the tube's cross-section centroids,
    or None), `reference` `(N, 3)` the in-plane direction of angle 0."""

    mesh: _mesh.TriMesh
    bcs: tuple = eqx.field(static=True)
    frames: Any
    objective: Callable
    sections: Any
    reference: Any


def _integrate_curve(length, bend_dir, kappa, s_eval, n=4000):
    """Centreline from the base centre along +z with curvature `kappa(s)` towards the global
    direction `bend_dir(s)` (projected normal to the tangent), sampled at `s_eval`."""
    ds = length / n
    s = np.linspace(0.0, length, n + 1)
    x = np.zeros((n + 1, 3))
    t = np.array([0.0, 0.0, 1.0])
    for i in range(n):  # host, once per problem (n small steps of a rotation)
        b = np.asarray(bend_dir(s[i] + 0.5 * ds), float)
        b = b - (b @ t) * t
        b /= np.linalg.norm(b)
        ang = kappa(s[i] + 0.5 * ds) * ds
        t_new = np.cos(ang) * t + np.sin(ang) * b
        x[i + 1] = x[i] + 0.5 * (t + t_new) * ds
        t = t_new / np.linalg.norm(t_new)
    return np.stack([np.interp(s_eval, s, x[:, j]) for j in range(3)], axis=1)


def target_centreline(curve, angle_deg, length, s_eval):
    """`(K, 3)` target centreline points at arc lengths `s_eval` (mm) of a tube of `length`."""
    phi = np.radians(angle_deg)
    L = length
    ex, ey = np.array([1.0, 0, 0]), np.array([0, 1.0, 0])
    if curve == "arc":
        return _integrate_curve(L, lambda s: ex, lambda s: phi / L, s_eval)
    if curve == "s":
        return _integrate_curve(L, lambda s: ex if s < L / 2 else -ex, lambda s: 2 * phi / L, s_eval)
    if curve == "3d-c":
        return _integrate_curve(L, lambda s: ex if s < L / 2 else ey, lambda s: phi / L, s_eval)
    pts = np.asarray(curve, float)
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    frac = np.concatenate([[0.0], np.cumsum(seg)]) / seg.sum()
    return np.stack([np.interp(s_eval / L, frac, pts[:, j]) for j in range(3)], axis=1)


def _twist_target(objective):
    """The tip twist target (rad) a curve-matching objective scores (`TipTwist`), or None: the
    twist kind's `angle_deg`, the centreline kind's `twist_deg` unless "free"."""
    o = objective
    if o["kind"] == "twist":
        return float(np.radians(o["angle_deg"]))
    t = o.get("twist_deg", "free")
    return None if isinstance(t, str) else float(np.radians(t))


def target_curve(objective: dict, length: float, n: int = CURVE_POINTS) -> np.ndarray:
    """`(n, 3)` target curve (mm) of a validated `[objective]` table in the tube's frame (base
    centre at the origin, initial tangent +z), equally spaced in arc length: the built-in
    `curve` ("arc", "s", "3d-c": of arc length `length`, mm), a point list `curve`, or the CSV
    `curve_file` (either in `units`, aligned by `prepare_curve`, scaled to `length` when
    `scale_to_length`). The twist case's curve is the straight axis."""
    o = objective
    if o["kind"] == "twist":
        return np.linspace([0.0, 0.0, 0.0], [0.0, 0.0, float(length)], n)
    if o["curve_file"]:
        pts = read_curve(o["curve_file"], o["units"])
    elif isinstance(o["curve"], list):
        pts = check_points(o["curve"], "objective.curve") * UNITS[o["units"]]
    else:
        return target_centreline(o["curve"], o["angle_deg"], length, np.linspace(0, length, n))
    return prepare_curve(pts, n, float(length) if o["scale_to_length"] else None)


def bending_start(objective: dict, length: float, points, mirror: bool = False) -> np.ndarray:
    """`(N,)` fibre angles (rad, from the axis e1 towards e2 of the tube's node frames) that
    bend a tube along its target curve: at each node, at arc length `s = clip(z, 0, L)` and angle
    `φ` about the axis, `θ = 45° (1 − cos(φ − φ₀(s)))`, with `φ₀(s)` the direction, in the
    reference cross-section, of the target's curvature at `s` (its curvature vector carried by
    the rotation that takes the curve's tangent to +z). Fibres run along the axis on the inside
    of each bend (that side lengthens least) and around it on the outside (which lengthens most):
    the two-sided layout that bends a C, and the S's mirrored pair (benchmarks/README.md, "The
    S's arcs are within reach"). Where the curve is straight, the nearest bend's direction is
    used. `points` `(N, 3)` reference node coordinates (mm).

    `mirror`: `θ = 45° (1 − cos Δ) sign(sin Δ)`, `Δ = φ − φ₀(s)` — the same fibre on the bend's
    inside and outside, but helices of opposite hand on its two flanks, so that the layout is
    its own mirror image in the bending plane (`θ(φ₀ + Δ) = −θ(φ₀ − Δ)`; the fibre at `±90°` is
    the same hoop fibre): it bends without twisting, where the plain layout's one-handed
    helices twist the tube (33° for the S at 60 kPa)."""
    X = np.asarray(points, float)
    L = float(length)
    c = target_curve(objective, L)
    t = np.gradient(c, axis=0)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    k = np.gradient(t, axis=0)  # ∝ the curvature vector (equal arc-length spacing)
    # the minimal rotation taking t to +z (Rodrigues: v = t × ez, R k = k + v × k + v × (v × k)
    # / (1 + t·ez)), applied to k; the identity where t is already +z
    v = np.cross(t, [0.0, 0.0, 1.0])
    vk = np.cross(v, k)
    kr = k + vk + np.cross(v, vk) / np.maximum(1.0 + t[:, 2:3], 1e-12)
    mag = np.hypot(kr[:, 0], kr[:, 1])
    bent = mag > 1e-6 * max(float(mag.max()), 1e-300)
    if not np.any(bent):
        raise ValueError("design.initial = 'bending': the target curve is straight (no bend to "
                         "lay the fibres out along); use 'uniform'")
    s_c = np.linspace(0.0, L, len(c))
    idx = np.flatnonzero(bent)
    nearest = idx[np.abs(s_c[:, None] - s_c[idx][None]).argmin(axis=1)]  # straight parts
    phi0_c = np.arctan2(kr[nearest, 1], kr[nearest, 0])
    s = np.clip(X[:, 2], 0.0, L)
    j = np.clip(np.rint(s / L * (len(c) - 1)).astype(int), 0, len(c) - 1)
    phi = np.arctan2(X[:, 1], X[:, 0])
    d = phi - phi0_c[j]
    theta = np.pi / 4 * (1.0 - np.cos(d))
    return theta * np.sign(np.sin(d)) if mirror else theta


def section_targets(objective: dict, length: float, s) -> np.ndarray:
    """`(K, 3)` points of the target curve of a validated `[objective]` table at the sections'
    reference arc lengths `s` `(K,)` (mm) of a tube of `length` (`match = "arc_length"`, the
    `CentrelineTarget`): built-in curves at arc length `s`, point lists and curve files
    (aligned by `target_curve`) at the arc-length fractions `s / length`."""
    o = objective
    if isinstance(o["curve"], str) and not o["curve_file"]:
        return target_centreline(o["curve"], o["angle_deg"], length, s)
    return target_centreline(target_curve(o, length), 0.0, length, s)


def _ring_supports(m):
    """Statically determinate supports of a free ring: uz = 0 at the outer equator at 45°, 135°,
    225°, 315° (the nodal lines of the saddle cos 2θ), uy = 0 at the outer nodes at 0° and 180°,
    ux = 0 at 90° and 270° (no rigid rotation about z, no translation)."""
    from ..shell import fix

    X = np.asarray(m.points)
    outer = np.asarray(m.node_sets["outer"])
    th = np.arctan2(X[outer, 1], X[outer, 0])

    def near(deg):
        d = np.abs((th - np.radians(deg) + np.pi) % (2 * np.pi) - np.pi)
        return int(outer[np.argmin(d)])

    return (fix([near(a) for a in (45, 135, 225, 315)], ("uz",)),
            fix([near(0), near(180)], ("uy",)), fix([near(90), near(270)], ("ux",)))


def _node_arg(mesh, v, field):
    if isinstance(v, str):
        if v not in mesh.node_sets:
            raise ValueError(f"{field}: unknown node set {v!r}; the mesh has {sorted(mesh.node_sets)}")
        return v
    idx = np.asarray(v)
    if idx.ndim != 1 or idx.size == 0 or not np.issubdtype(idx.dtype, np.integer) or \
            idx.min() < 0 or idx.max() >= mesh.n_nodes:
        raise ValueError(f"{field}: node indices must be a non-empty list of ints in "
                         f"[0, {mesh.n_nodes})")
    return idx


class _DistanceTarget(eqx.Module):
    distance: NodeDistance
    target: float

    def __call__(self, state, params):
        return 0.5 * (self.distance(state, params) - self.target) ** 2


# the generators' node count without building a mesh (jaxmorph.mesh owns the spacing rules)
geometry_nodes = _mesh.estimated_nodes


def estimate_size(p: DesignProblem) -> dict:
    """Memory estimate of a problem from its geometry alone (no mesh is built): `nodes`,
    `elements` (two per node), `dofs` (5 per node), `nnz` (non-zeros of the tangent), `bytes`
    (`linalg.shell_memory`: tangent and a sparse factorisation with 10× fill, plus the element
    matrices). A lower bound of what the solve needs."""
    nodes = geometry_nodes(p.geometry)
    return shell_memory(nodes, 2.0 * nodes)


def check_problem_size(p: DesignProblem, memory: int | None = None) -> dict:
    """Refuse a problem whose `estimate_size` exceeds `memory` (default: the machine's physical
    memory), before anything is allocated; the `ValueError` states the estimate (nodes, DOFs,
    non-zeros, bytes) and the geometry fields that set it. Returns the estimate."""
    est = estimate_size(p)
    g = p.geometry
    keys = (("length", "radius", "n_circ", "n_axial") if g["kind"] == "tube"
            else ("major_radius", "minor_radius", "n_major", "n_minor"))
    geo = ", ".join(f"geometry.{k} = {g[k]}" for k in keys)
    check_memory(est["bytes"],
                 f"problem too large: {geo} gives about {est['nodes']:.3g} nodes, "
                 f"{est['dofs']:.3g} DOFs and {est['nnz']:.3g} tangent non-zeros",
                 "use fewer nodes (n_circ / n_axial / n_major / n_minor) or a smaller "
                 "length-to-radius ratio", memory)
    return est


def _build(p: DesignProblem) -> BuiltProblem:
    check_problem_size(p)
    g, o = p.geometry, p.objective
    if g["kind"] == "tube":
        m = _mesh.closed_tube(g["length"], g["radius"], g["n_circ"], g["n_axial"], caps=g["caps"],
                              diagonals=g["diagonals"])
        bcs = _tube.boundary_conditions(m)
        ref = np.broadcast_to([0.0, 0.0, 1.0], (m.n_nodes, 3))
        sec = _tube.sections(m)
        W, s = np.asarray(sec.weights), np.asarray(sec.s)
        sections = CentrelineTarget(W, np.zeros((len(s), 3)))
    else:
        m = _mesh.ring_tube(g["major_radius"], g["minor_radius"], g["n_major"], g["n_minor"])
        bcs = _ring_supports(m)
        X = np.asarray(m.points)
        th = np.arctan2(X[:, 1], X[:, 0])
        ref = np.stack([-np.sin(th), np.cos(th), np.zeros_like(th)], 1)  # along the ring
        sections, s, W = None, None, None
    frames = _mesh.node_frames(m, reference=jnp.asarray(ref))
    X = np.asarray(m.points)
    kind = o["kind"]
    if kind in ("centreline", "twist") and o["match"] == "curve":
        weights = {k: o[f"weight_{k}"]
                   for k in ("curve", "tip", "tangent", "length", "twist", "sections")}
        rings = np.stack([_tube.order_ring(X, np.flatnonzero(row)) for row in W[1:]])
        obj = tube_shape_objective(
            W, _tube.tip_ring(m), X, target_curve(o, g["length"]), weights, g["radius"],
            _twist_target(o), section_rings=rings)
    elif kind == "centreline":  # match = "arc_length": sections at their reference arc lengths
        obj = CentrelineTarget(W, section_targets(o, g["length"], s))
    elif kind == "twist":
        tip = np.asarray(m.node_sets["tip_ring"])
        c, sn = np.cos(np.radians(o["angle_deg"])), np.sin(np.radians(o["angle_deg"]))
        Xt = X[tip]
        rot = np.stack([c * Xt[:, 0] - sn * Xt[:, 1], sn * Xt[:, 0] + c * Xt[:, 1], Xt[:, 2]], 1)
        obj = TargetDisplacements(m, "tip_ring", rot - Xt, components=(0, 1))
    elif kind == "saddle":
        th = np.arctan2(X[:, 1], X[:, 0])
        u = np.zeros_like(X)
        u[:, 2] = o["height"] * np.cos(2 * th)
        obj = TargetDisplacements(m, np.arange(m.n_nodes), u, components=(2,))
    elif kind == "displacement":
        obj = Scaled(NodeDisplacement(m, _node_arg(m, o["nodes"], "objective.nodes"),
                                      o["direction"]), -1.0)
    elif kind == "distance":
        obj = _DistanceTarget(NodeDistance(m, _node_arg(m, o["first"], "objective.first"),
                                           _node_arg(m, o["second"], "objective.second")),
                              float(o["target"]))
    elif kind == "positions":
        nodes = _node_arg(m, o["nodes"], "objective.nodes")
        try:
            obj = TargetPositions(m, nodes, o["target"])
        except ValueError as e:
            raise ValueError(f"objective.target: {e}") from None
    else:  # function: imports and runs code (see code_allowed)
        f = o["function"]
        if not callable(f):
            if not code_allowed():
                raise ValueError(f"objective.function: {f!r} would import and run code, which "
                                 "JAXMORPH_ALLOW_CODE forbids")
            mod, _, attr = f.partition(":")
            try:
                f = getattr(importlib.import_module(mod), attr)
            except (ImportError, AttributeError) as e:
                raise ValueError(f"objective.function: cannot import {o['function']!r}: {e}") from None
        if not callable(f):
            raise ValueError(f"objective.function: {o['function']!r} is not callable")
        try:
            obj = f(m)
        except Exception as e:  # a user factory: name it instead of a traceback
            raise ValueError(f"objective.function: the factory {o['function']!r} failed on the "
                             f"mesh: {type(e).__name__}: {e}") from None
        if not callable(obj):
            raise ValueError("objective.function: the factory must return a callable J(state, params)")
    if o["scale"] != 1.0:
        obj = Scaled(obj, float(o["scale"]))
    return BuiltProblem(m, bcs, frames, obj, sections, jnp.asarray(ref))
