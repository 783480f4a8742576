"""`jaxmorph run` (issue 9): one TOML config validated field by field, stage hashes that
invalidate downstream stages only, the end-to-end run on a tiny C-shape (files, report links,
numbers copied from the stage summaries), `--resume` skipping finished stages and rerunning a
stage whose config changed."""

import json
import re

import pytest

from jaxmorph import pipeline, verify
from jaxmorph.cli import main

# A 24 mm tube with 6 nodes around (44 nodes), 1 MMA iteration; the pattern on the mesh refined
# twice (674 nodes) under the literal reading of Eq. 12 (forms a pattern on this tiny tube,
# where the lateral reading's stripes along the fibres cannot fit); 2 pressure steps; a fibre
# modulus of its own (verify must re-run the design in the design's material, not the default).
TINY = """
[geometry]
length = 24.0
radius = 4.0
n_circ = 6
[material]
Ef = 30.0
[newton]
n_steps = 3
[optimiser]
max_iter = 1
[pattern]
reading = "literal"
refine = 2
[verify]
pressure_kpa = 1.0
steps = 2
thickness = 0.5
control = "pressure"
"""


def test_print_refine_levels_caps_the_pattern_resolution_by_the_print_wall():
    # the run's default pattern level: the CLI's auto (>= 6 edges per stripe period), lowered
    # while the print's edges would fall below PRINT_MIN_EDGE x the wall (the shell solve of
    # the 1 mm print failed at 0.37 mm edges)
    from jaxmorph import mesh, turing

    m = mesh.closed_tube(80.0, 5.0, 8)
    model = turing.TuringModel(diffusion=turing.Diffusion(l_u=0.05, l_v=0.05))
    auto, edge = turing.refine_levels(m, model), turing.mean_edge_length(m)
    assert auto >= 2
    assert pipeline.print_refine_levels(m, model, thickness=1e-3) == auto
    for t in (0.5, 1.0, 2.0, 4.0):
        level = pipeline.print_refine_levels(m, model, thickness=t)
        assert 0 <= level <= auto
        assert level == 0 or edge / 2.0**level >= pipeline.PRINT_MIN_EDGE * t
        assert level == auto or edge / 2.0**(level + 1) < pipeline.PRINT_MIN_EDGE * t
    assert pipeline.print_refine_levels(m, model, thickness=1e3) == 0


def test_config_defaults_quick_and_errors(tmp_path):
    c = pipeline.config_from_dict("c-shape")
    assert c.pattern["l"] == 0.05 and c.pattern["refine"] == "print" and c.verify["steps"] == 8
    assert c.verify["control"] == "volume"
    q = pipeline.config_from_dict("c-shape", quick=True)
    assert q.pattern["refine"] == "print" and q.pattern["l"] == 0.05 and q.verify["steps"] == 4
    assert q.problem.optimiser["max_iter"] == 60  # the design stage's own quick settings (QUICK_CASE)
    assert q.problem.design["initial"] == "bending"  # reproducible: no round-off symmetry break
    # values given in the config win over --quick
    q2 = pipeline.config_from_dict("c-shape", {"verify": {"steps": 3}}, quick=True)
    assert q2.verify["steps"] == 3
    for bad, msg in [({"patern": {}}, "patern"),
                     ({"pattern": {"refin": 1}}, "refin"),
                     ({"verify": {"steps": 0}}, "verify.steps"),
                     ({"verify": {"control": "force"}}, "verify.control"),
                     ({"pattern": {"fraction": 1.5}}, "pattern.fraction"),
                     ({"pattern": {"t_min": 9000.0}}, "pattern.t_min"),
                     ({"pattern": {"refine": "some"}},
                      "pattern.refine: must be >= 0, 'auto' or 'print'"),
                     ({"pattern": {"refine": -1}}, "pattern.refine"),
                     ({"verify": {"compare_design": 1}}, "verify.compare_design"),
                     ({"verify": {"match_rule": "volume"}}, "verify.match_rule"),
                     ({"geometry": {"n_circ": 3}}, "geometry.n_circ"),
                     ({"pattern": []}, "pattern")]:
        with pytest.raises(ValueError, match=re.escape(msg)):
            pipeline.config_from_dict("c-shape", bad)
    with pytest.raises(ValueError, match="custom"):
        pipeline.config_from_dict("custom", {})
    with pytest.raises(ValueError, match="unknown case"):
        pipeline.config_from_dict("d-shape")
    p = tmp_path / "bad.toml"
    p.write_text("[pattern\n")
    with pytest.raises(ValueError, match="invalid TOML"):
        pipeline.load_config("c-shape", p)
    with pytest.raises(ValueError, match="no such config"):
        pipeline.load_config("c-shape", tmp_path / "none.toml")


def test_stage_hashes_invalidate_downstream_only():
    h = pipeline.config_from_dict("c-shape").stage_hashes()
    hv = pipeline.config_from_dict("c-shape", {"verify": {"steps": 5}}).stage_hashes()
    hp = pipeline.config_from_dict("c-shape", {"pattern": {"seed": 3}}).stage_hashes()
    hd = pipeline.config_from_dict("c-shape", {"load": {"pressure_kpa": 30.0}}).stage_hashes()
    assert hv["design"] == h["design"] and hv["pattern"] == h["pattern"]
    assert hv["verify"] != h["verify"]
    assert hp["design"] == h["design"] and hp["pattern"] != h["pattern"]
    assert hp["verify"] != h["verify"]
    assert all(hd[s] != h[s] for s in pipeline.STAGES)
    assert pipeline.config_from_dict("c-shape").stage_hashes() == h  # deterministic


def test_refine_stage_is_optional_and_sits_before_verify(tmp_path):
    c = pipeline.config_from_dict("c-shape")
    assert c.stages == pipeline.STAGES and "refine" not in c.to_dict()
    r = pipeline.config_from_dict("c-shape", {"refine": {"iterations": 3}})
    assert r.stages == ("design", "pattern", "refine", "verify")
    h, hr = c.stage_hashes(), r.stage_hashes()
    # refining changes the refine and verify hashes only
    assert hr["design"] == h["design"] and hr["pattern"] == h["pattern"]
    assert hr["verify"] != h["verify"]
    hr2 = pipeline.config_from_dict("c-shape", {"refine": {"iterations": 3, "move": 0.2}}).stage_hashes()
    assert hr2["pattern"] == hr["pattern"] and hr2["refine"] != hr["refine"]
    assert hr2["verify"] != hr["verify"]
    with pytest.raises(ValueError, match="refine.iterations"):
        pipeline.config_from_dict("c-shape", {"refine": {"iterations": -1}})
    with pytest.raises(ValueError, match="refine: unknown field"):
        pipeline.config_from_dict("c-shape", {"refine": {"iters": 2}})
    # command-line overrides go over the file
    p = tmp_path / "run.toml"
    p.write_text("[refine]\nmove = 0.2\n")
    o = pipeline.load_config("c-shape", p, overrides={"refine": {"iterations": 4}})
    assert o.refine["iterations"] == 4 and o.refine["move"] == 0.2


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("run")
    cfg = root / "tiny.toml"
    cfg.write_text(TINY)
    rc = main(["run", "c-shape", "-c", str(cfg), "-o", str(root / "out"), "--quiet"])
    assert rc == 0
    return root


def test_run_outputs_and_report(run_dir):
    out = run_dir / "out"
    for f in ("design/design.npz", "design/summary.json", "pattern/pattern.npz",
              "pattern/stats.json", "verify/summary.json", "verify/bend_angle.csv",
              "figures/deformed_shapes.png", "report.md", "summary.json"):
        assert (out / f).stat().st_size > 0, f
    report = (out / "report.md").read_text()
    links = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", report)
    # fibre field, history, pattern, S5 histogram, deformed shapes, bend-angle curves
    assert sorted(links) == sorted(pipeline.FIGURES.values())
    for rel in links:
        assert not rel.startswith("/") and (out / rel).stat().st_size > 0, rel
    s = json.loads((out / "summary.json").read_text())
    ds = json.loads((out / "design" / "summary.json").read_text())
    vs = json.loads((out / "verify" / "summary.json").read_text())
    ps = json.loads((out / "pattern" / "stats.json").read_text())
    assert s["design"]["objective"] == ds["objective"] and ds["iterations"] == 1
    assert s["verify"]["final_bend_angle_deg"] == vs["final_bend_angle_deg"]
    assert s["verify"]["final_pressure_kPa"] == pytest.approx(1.0)
    assert s["pattern"]["stripe_period_mm"] == ps["s5"]["stripe_period_mm"]
    # verify re-runs the design at its own load case in its own material: the design's bend
    d = verify.read_design_shape(out / "design")
    assert float(d.material.constants.E1) == pytest.approx(0.5 * 30.0 + 0.5 * 0.7)
    curve = vs["matched"]["design_curve"]
    assert curve["load_fraction"][-1] == pytest.approx(1.0)
    assert curve["bend_deg"][-1] == pytest.approx(ds["bend_angle_deg"], rel=1e-6, abs=1e-6)
    # the tiny design's tip turns < 5°: the default rule (auto) matched the closest shape
    assert ds["bend_angle_deg"] < 5.0 and vs["matched"]["rule"].startswith("closest shape")
    assert "closest_shape" not in vs["matched"] and "note" not in vs["matched"]
    # the pattern stage ran on the design stage's mesh, refined twice (4^2 x the triangles)
    assert ps["triangles"] == 16 * ds["elements"]
    assert ps["design"]["directory"].endswith("design")
    assert not any(v["skipped"] for v in s["stages"].values())
    assert f"{s['design']['objective']:.4g}" in report


def test_resume_skips_finished_and_reruns_changed(run_dir, capsys, monkeypatch):
    from jaxmorph import _jit_memory

    relieved = []  # every stage that runs first keeps the process under the map limit
    monkeypatch.setattr(_jit_memory, "relieve", lambda progress=None: relieved.append(1))
    out = run_dir / "out"
    before = {st: (out / st / pipeline.STAGE_FILES[st]).stat().st_mtime_ns
              for st in pipeline.STAGES}
    cfg = run_dir / "tiny.toml"
    assert main(["run", "c-shape", "-c", str(cfg), "-o", str(out), "--resume", "--quiet"]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert all(v["skipped"] for v in s["stages"].values())
    assert all((out / st / pipeline.STAGE_FILES[st]).stat().st_mtime_ns == before[st]
               for st in pipeline.STAGES)
    # a changed [verify] section reruns the verification only
    cfg2 = run_dir / "tiny2.toml"
    cfg2.write_text(TINY.replace("steps = 2", "steps = 1\ncompare_design = false\n"
                                              "match_rule = \"bend\""))
    assert main(["run", "c-shape", "-c", str(cfg2), "-o", str(out), "--resume", "--quiet"]) == 0
    s2 = json.loads((out / "summary.json").read_text())
    assert [s2["stages"][st]["skipped"] for st in pipeline.STAGES] == [True, True, False]
    assert len(relieved) == 1  # the verify stage only
    vs = json.loads((out / "verify" / "summary.json").read_text())
    assert "design_final_bend_angle_deg" not in vs
    # the rerun stage directory holds this config's outputs only (no stale shapes)
    # (and the print at the design's bend angle, `matched.vtu`: the tiny print never bends as
    # far in one step, so its closest state is compared and the summary says so)
    assert sorted(f.name for f in (out / "verify").glob("*.vtu")) == ["matched.vtu", "shape_0000.vtu"]
    assert vs["matched"]["reached"] in (True, False) and vs["matched"]["rms_mm"] >= 0
    # the bend rule forced on a design whose tip barely turns: a note, and the closest shape
    # on the same path beside it (never farther than the bend rule's state)
    m = vs["matched"]
    assert m["rule"] == "bend angle (S8)" and "ill-posed" in m["note"]
    assert m["closest_shape"]["rms_mm"] <= m["rms_mm"] + 1e-12
    rj = json.loads((out / "report.json").read_text())
    assert rj["print_closest_rms_mm"] == m["closest_shape"]["rms_mm"]
    assert rj["print_match_rule"] == "bend angle (S8)"
    assert (out / "design" / "summary.json").stat().st_mtime_ns == before["design"]
    # and the stage marks now hold the new verify hash
    h = pipeline.load_config("c-shape", cfg2).stage_hashes()
    assert pipeline.stage_finished(out, "verify", h["verify"])
    assert not pipeline.stage_finished(out, "verify", "0" * 16)


def test_run_cli_bad_config_is_one_line_error(tmp_path, capsys):
    cfg = tmp_path / "c.toml"
    cfg.write_text("[verify]\npresure_kpa = 2.0\n")
    assert main(["run", "c-shape", "-c", str(cfg), "-o", str(tmp_path / "o")]) == 1
    err = capsys.readouterr().err
    assert "presure_kpa" in err and "pressure_kpa" in err
    assert not (tmp_path / "o").exists()



def test_print_moduli_example_config_is_the_laminate_of_the_print():
    """examples/s_print_moduli.toml and c_print_moduli.toml load as run configs, and their
    [material] is exactly `materials.laminate_constants()` of the S7 pair (the numbers cannot
    drift from the print's)."""
    from pathlib import Path

    from jaxmorph import materials

    ex = Path(__file__).resolve().parents[1] / "examples" / "s_print_moduli.toml"
    c = pipeline.load_config("s-shape", ex)
    lam = materials.laminate_constants()
    assert {k: c.problem.material[k] for k in lam} == pytest.approx(lam, rel=1e-15)
    assert c.problem.material["law"] == "composite"
    assert c.problem.load["thickness"] == 1.0 and c.verify["match_rule"] == "shape"
    assert c.problem.objective["twist_deg"] == 0.0
    # the C's: the same laminate; the pattern formed and printed on the thrice-refined design
    # mesh (the run's own "print" level for this tube)
    c = pipeline.load_config("c-shape", ex.with_name("c_print_moduli.toml"), quick=True)
    assert {k: c.problem.material[k] for k in lam} == pytest.approx(lam, rel=1e-15)
    assert c.problem.load == {"pressure_kpa": 6.0, "thickness": 1.0}
    assert c.pattern["refine"] == 3 and c.verify["refine"] == 0
    # and that level is the run's own `refine = "print"` for this tube and wall
    tube = c.problem.build().mesh
    assert pipeline.print_refine_levels(tube, pipeline.pattern_model(c.pattern),
                                        c.verify["thickness"]) == c.pattern["refine"]
    # both keep the closest print of four pattern candidates
    assert c.pattern["candidates"] == 4
    assert pipeline.load_config("s-shape", ex).pattern["candidates"] == 4


def test_pattern_candidates_config_and_hashes():
    # a changed [verify] changes which candidate is kept: with candidates > 1 it reruns the
    # pattern stage too; with one candidate (the default) only the verification
    c1 = pipeline.config_from_dict("c-shape", {"pattern": {"candidates": 3}})
    c2 = pipeline.config_from_dict("c-shape", {"pattern": {"candidates": 3},
                                               "verify": {"ratio": 20.0}})
    h1, h2 = c1.stage_hashes(), c2.stage_hashes()
    assert h1["design"] == h2["design"] and h1["pattern"] != h2["pattern"]
    assert pipeline.config_from_dict("c-shape").pattern["candidates"] == 1
    for bad in (0, -2, 1.5, "3"):
        with pytest.raises(ValueError, match="pattern.candidates"):
            pipeline.config_from_dict("c-shape", {"pattern": {"candidates": bad}})
    # ranked by the matched print: refused where there is nothing to match, before any work
    for case, extra in (("c-shape", {"verify": {"match": False}}), ("ring-saddle", {})):
        with pytest.raises(ValueError, match=r"pattern.candidates > 1 .* \[verify\] match"):
            pipeline.config_from_dict(case, {"pattern": {"candidates": 2}, **extra})


def test_run_keeps_the_pattern_candidate_whose_print_is_closest(run_dir):
    """`[pattern] candidates = 2` on the tiny run (its design stage reused): two seeds'
    patterns, each printed and matched; the kept one is the one of least RMS, its files are
    the stage's pattern, and the verify stage's matched RMS is the kept candidate's."""
    import shutil

    out = run_dir / "cand"
    shutil.copytree(run_dir / "out" / "design", out / "design")
    cfg = run_dir / "cand.toml"
    cfg.write_text(TINY.replace('refine = 2\n', 'refine = 2\ncandidates = 2\n', 1))
    assert main(["run", "c-shape", "-c", str(cfg), "-o", str(out), "--resume", "--quiet"]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert [s["stages"][st]["skipped"] for st in pipeline.STAGES] == [True, False, False]
    table = json.loads((out / "pattern" / "candidates.json").read_text())
    rows = table["candidates"]
    assert [r["seed"] for r in rows] == [0, 1] and all(r["error"] is None for r in rows)
    best = min(rows, key=lambda r: (not r["reached"], r["rms_mm"]))
    assert table["chosen_seed"] == best["seed"] and [r["chosen"] for r in rows].count(True) == 1
    # the two seeds give two different patterns, and the stage's pattern is the kept one's
    import numpy as np

    U = {r["seed"]: np.load(out / "pattern" / "candidates" / f"seed_{r['seed']}" / "pattern"
                            / "pattern.npz")["field.U"] for r in rows}
    assert not np.allclose(U[0], U[1])
    np.testing.assert_array_equal(np.load(out / "pattern" / "pattern.npz")["field.U"],
                                  U[best["seed"]])
    vs = json.loads((out / "verify" / "summary.json").read_text())
    assert vs["matched"]["rms_mm"] == pytest.approx(best["rms_mm"], rel=1e-9)
    rj = json.loads((out / "report.json").read_text())
    assert rj["pattern_seed"] == best["seed"] and rj["pattern_candidates"] == 2
    report = (out / "report.md").read_text()
    assert "## Pattern candidates" in report and report.count("**yes**") == 1


def test_pattern_candidates_none_verified_is_one_clear_error(tmp_path):
    from jaxmorph.pipeline._candidates import choose_pattern

    def make(src, dst, seed):
        dst.mkdir(parents=True)

    def fails(src, dst):
        raise ValueError("the print's shell solve did not converge")

    with pytest.raises(RuntimeError, match=r"none of the 2 pattern candidates \(seeds 4–5\).*"
                                           r"seed 4: ValueError: the print's shell"):
        choose_pattern(tmp_path, tmp_path / "p", 2, 4, make, fails)
    with pytest.raises(ValueError, match="n ≥ 2"):
        choose_pattern(tmp_path, tmp_path / "q", 1, 0, make, fails)
