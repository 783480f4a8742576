"""Reliability (issue 16): every bad input ends in one clear line and a non-zero exit, before any
work; checkpoints refuse another problem's resume (`--force` overrides); atomic writes (a
truncated `best_x.npy` does not block `--resume`); SIGINT names the checkpoint; size guards.

`BAD_INPUTS` is the README's bad-input table ("Bad inputs and their messages"): each row is one
case of `test_bad_input_gives_one_line`, and `test_readme_table_matches_the_cases` keeps the two
in step. One tiny c-shape design (24 mm tube, 6 nodes around, stopped after 1 of 2 MMA
iterations) is run once per module and copied for each case that needs a checkpoint."""

import json
import os
import shutil
import time
from pathlib import Path

import numpy as np
import pytest

from jaxmorph import design, io
from jaxmorph.cli import main as cli_main

README = Path(__file__).resolve().parents[1] / "README.md"

TINY = """[geometry]
length = 24.0
radius = 4.0
n_circ = 6
[newton]
n_steps = 3
[optimiser]
method = "mma"
max_iter = 2
checkpoint_every = 1
"""
# MMA (one evaluation per iteration), not the c-shape case's GCMMA: these tests exercise the
# run's bookkeeping, not the optimiser
TINY_DICT = {"geometry": {"length": 24.0, "radius": 4.0, "n_circ": 6}, "newton": {"n_steps": 3},
             "optimiser": {"method": "mma", "max_iter": 2, "checkpoint_every": 1}}


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    """`(config path, design directory)`: a c-shape design interrupted after iteration 1 of 2
    (checkpoint.npz, best_x.npy, best.json and, as at every stop, the outputs)."""
    root = tmp_path_factory.mktemp("base")
    cfg = root / "tiny.toml"
    cfg.write_text(TINY)
    p = design.builtin_problem("c-shape", overrides=TINY_DICT)
    from jaxmorph.design._problem import read_toml

    assert p == design.builtin_problem("c-shape", overrides=read_toml(cfg))  # as the CLI builds
    d = root / "D"
    s = design.run_design(p, d, progress=None, stop_after=1)
    assert s["iterations"] == 1 and (d / "checkpoint.npz").is_file()
    return cfg, d


def _copy(base, tmp_path):
    cfg, d = base
    dst = tmp_path / "D"
    shutil.copytree(d, dst)
    return cfg, dst


def _readonly_dir(tmp_path):
    """An output directory that cannot be written (chmod for users; /sys for root, which
    ignores permission bits)."""
    if os.geteuid() != 0:
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o555)
        return ro / "out"
    probe = Path("/sys/jaxmorph-test-out")
    try:
        io.check_output_dir(probe)
    except io.OutputError:
        return probe
    pytest.skip("no read-only location available")


def _cfg(tmp_path, text, name="c.toml", base=TINY):
    """A config file: `base` + `text` (str), or raw bytes."""
    p = tmp_path / name
    p.write_text(base + text) if isinstance(text, str) else p.write_bytes(text)
    return p


def _resume_with_metadata(base, tmp_path, edit):
    """A copy of the base checkpoint whose metadata/signature is changed by `edit(data)`."""
    cfg, d = _copy(base, tmp_path)
    ck = d / "checkpoint.npz"
    with np.load(ck) as z:
        data = {k: z[k] for k in z.files}
    edit(data)
    np.savez(ck, **data)
    return ["design", "c-shape", "-c", str(cfg), "-o", str(d), "--resume", "--quiet"]


def _drop_signature(data):
    meta = json.loads(str(data["__metadata__"]))
    del meta["problem_signature"]
    data["__metadata__"] = np.asarray(json.dumps(meta))


def _drop_leaves(data):
    sig = json.loads(str(data["__signature__"]))
    del sig["leaves"]
    data["__signature__"] = np.asarray(json.dumps(sig))


def _bad_bundle(base, tmp_path, edit, name="design.npz"):
    """A directory holding the base design's bundle (as `name`) with its mesh arrays changed by
    `edit(points, triangles) -> (points, triangles)`, written raw (no checks on save)."""
    d = tmp_path / "bad"
    d.mkdir(parents=True)
    with np.load(base[1] / "design.npz") as z:
        data = {k: z[k] for k in z.files}
    p, t = edit(data["mesh.points"].copy(), data["mesh.triangles"].copy())
    data["mesh.points"], data["mesh.triangles"] = p, t
    if name == "pattern.npz":  # the fields a pattern directory has
        data["field.U"] = np.zeros(len(p))
        data["field.phase"] = np.zeros(len(t))
    np.savez(d / name, **data)
    return d


def _nan_node(p, t):
    p[3, 1] = np.nan
    return p, t


def _out_of_range(p, t):
    t[5, 2] = len(p) + 7
    return p, t


def _non_manifold(p, t):
    a, b_, c = t[0]
    q = p[a] + p[b_] - p[c]  # a third triangle on the edge (a, b): three faces share it
    return np.vstack([p, q + 1.0]), np.vstack([t, [[a, b_, len(p)]]])


def _duplicate_node(p, t):
    # triangle 0 refers to a copy of its first node: the surface is cut there
    copy = len(p)
    return np.vstack([p, p[t[0, 0]]]), np.vstack([[[copy, t[0, 1], t[0, 2]]], t[1:]])


# README input -> (argv builder(tmp_path, base) -> (argv, env), message fragment). The README
# table "Bad inputs and their messages" has exactly these inputs (test below).
BAD_INPUTS = {
    "target curve of identical points": (
        lambda t, b: (["design", "c-shape", "-o", str(t / "o"), "-c", str(_cfg(
            t, '[objective]\nkind = "centreline"\ncurve = [[0, 0, 0], [0, 0, 0]]\n'))], {}),
        "objective.curve: all 2 points are identical"),
    "distance target `inf`": (
        lambda t, b: (["design", "c-shape", "-o", str(t / "o"), "-c", str(_cfg(
            t, '[objective]\nkind = "distance"\ntarget = inf\n'))], {}),
        "objective.target: a distance target must be a finite number >= 0"),
    "`function = 5`": (
        lambda t, b: (["design", "c-shape", "-o", str(t / "o"), "-c", str(_cfg(
            t, '[objective]\nkind = "function"\nfunction = 5\n'))], {}),
        "objective.function: give 'module:attr'"),
    "`function = \"os:getcwd\"` with `JAXMORPH_ALLOW_CODE=0`": (
        lambda t, b: (["design", "c-shape", "-o", str(t / "o"), "-c", str(_cfg(
            t, '[objective]\nkind = "function"\nfunction = "os:getcwd"\n'))],
            {"JAXMORPH_ALLOW_CODE": "0"}),
        "would import and run code, which JAXMORPH_ALLOW_CODE=0 forbids"),
    "`function = \"os:getcwd\"` (not a factory)": (
        lambda t, b: (["design", "c-shape", "-o", str(t / "o"), "-c", str(_cfg(
            t, '[objective]\nkind = "function"\nfunction = "os:getcwd"\n'))], {}),
        "objective.function: the factory 'os:getcwd' failed on the mesh"),
    "binary (non-UTF-8) config file": (
        lambda t, b: (["design", "c-shape", "-o", str(t / "o"), "-c",
                       str(_cfg(t, b"\x89PNG\r\n\x1a\n\x00\xff\xfe", "bin.toml"))], {}),
        "bin.toml: not a TOML text file (invalid UTF-8 at byte 0)"),
    "`n_circ = 1000000`": (
        lambda t, b: (["design", "c-shape", "-o", str(t / "o"), "-c", str(_cfg(
            t, "", base=TINY.replace("n_circ = 6", "n_circ = 1000000")))], {}),
        "problem too large: geometry.length = 24.0, geometry.radius = 4.0, "
        "geometry.n_circ = 1000000"),
    "read-only output directory": (
        lambda t, b: (["design", "c-shape", "-c", str(b[0]), "-o", str(_readonly_dir(t))], {}),
        "is not writable (cannot create it in"),
    "`--force` without `--resume`": (
        lambda t, b: (["design", "c-shape", "-o", str(t / "o"), "--force"], {}),
        "--force only applies with --resume"),
    "`design s-shape --resume` on a c-shape checkpoint": (
        lambda t, b: (["design", "s-shape", "-c", str(b[0]), "-o", str(_copy(b, t)[1]),
                       "--resume"], {}),
        "belongs to a different problem; differing fields: description"),
    "`--resume --pressure 50` on a 60 kPa checkpoint": (
        lambda t, b: (["design", "c-shape", "-c", str(b[0]), "-o", str(_copy(b, t)[1]),
                       "--resume", "--pressure", "50"], {}),
        "differing fields: load.pressure_kpa: checkpoint 60.0, now 50.0"),
    "`--resume` on a checkpoint without a problem signature": (
        lambda t, b: (_resume_with_metadata(b, t, _drop_signature), {}),
        "records no problem signature"),
    "`--resume` on a checkpoint whose signature lacks `leaves`": (
        lambda t, b: (_resume_with_metadata(b, t, _drop_leaves), {}),
        "signature lacks leaves"),
    "`mesh tube -o t.unknownext`": (
        lambda t, b: (["mesh", "tube", "-o", str(t / "t.unknownext")], {}),
        "extension '.unknownext' is not a mesh format meshio writes"),
    "`mesh tube --n-circ 20000000`": (
        lambda t, b: (["mesh", "tube", "--n-circ", "20000000", "-o", str(t / "t.vtu")], {}),
        "mesh too large: about 7e+14 nodes"),
    "`pattern` on a design.npz with a NaN coordinate": (
        lambda t, b: (["pattern", str(_bad_bundle(b, t, _nan_node)), "-o", str(t / "p")], {}),
        "unusable mesh: non-finite coordinates at nodes [3]"),
    "`pattern` on a design.npz with inward normals": (
        lambda t, b: (["pattern", str(_bad_bundle(b, t, lambda p, q: (p, q[:, ::-1]))), "-o",
                       str(t / "p")], {}),
        "unusable mesh: inward normals: the closed surface encloses a negative volume"),
    "`pattern` on a design.npz with a node index out of range": (
        lambda t, b: (["pattern", str(_bad_bundle(b, t, _out_of_range)), "-o", str(t / "p")], {}),
        "unusable mesh: triangles [5] reference nodes outside"),
    "`pattern` on a design.npz with a non-manifold edge": (
        lambda t, b: (["pattern", str(_bad_bundle(b, t, _non_manifold)), "-o", str(t / "p")], {}),
        "unusable mesh: non-manifold: edges"),
    "`pattern` on a design.npz with duplicate nodes": (
        lambda t, b: (["pattern", str(_bad_bundle(b, t, _duplicate_node)), "-o", str(t / "p")],
                      {}),
        "unusable mesh: duplicate nodes: nodes"),
    "`verify` on a pattern.npz with a NaN coordinate": (
        lambda t, b: (["verify", str(_bad_bundle(b, t, _nan_node, "pattern.npz")), "-o",
                       str(t / "v")], {}),
        "unusable mesh: non-finite coordinates at nodes [3]"),
    "`pattern DIR --fraction 2`": (
        lambda t, b: (["pattern", str(b[1]), "-o", str(t / "p"), "--fraction", "2"], {}),
        "fraction (the stiff area fraction) must lie in (0, 1), got 2.0"),
    "`pattern DIR --refine 12`": (
        lambda t, b: (["pattern", str(b[1]), "-o", str(t / "p"), "--refine", "12"], {}),
        "nodes refined 12 times gives about"),
    "`verify DIR --refine 12`": (
        lambda t, b: (["verify", str(_bad_bundle(b, t, lambda p, q: (p, q), "pattern.npz")),
                       "-o", str(t / "v"), "--refine", "12"], {}),
        "refine 12: the pattern's 44 nodes refined 12 times give about"),
    "`sweep --n-circ 400000`": (
        lambda t, b: (["sweep", "-o", str(t / "s"), "--n-circ", "400000"], {}),
        "TubeSweep.build: a tube of length 40.0, radius 10.0, n_circ 400000"),
}
_NEEDS_BASE = {k for k in BAD_INPUTS if "checkpoint" in k or k.startswith(("`pattern", "`verify"))
               or k == "read-only output directory"}


@pytest.mark.parametrize("case", list(BAD_INPUTS))
def test_bad_input_gives_one_line(case, tmp_path, request, capsys, monkeypatch):
    build, fragment = BAD_INPUTS[case]
    b = request.getfixturevalue("base") if case in _NEEDS_BASE else None
    argv, env = build(tmp_path, b)
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    capsys.readouterr()
    t0 = time.perf_counter()
    rc = cli_main(["--no-cache", *argv])
    seconds = time.perf_counter() - t0
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert rc == 1, err
    assert len(lines) == 1 and lines[0].startswith(f"jaxmorph {argv[0]}: error: "), err
    assert fragment in lines[0], lines[0]
    assert seconds < 5.0, f"{case}: refused only after {seconds:.1f} s"  # before any work


def _readme_table():
    text = README.read_text()
    sec = text.split("### Bad inputs and their messages", 1)[1].split("\n#", 1)[0]
    rows = [r for r in sec.splitlines() if r.startswith("| ") and not r.startswith("| input")]
    return {c[0]: c[1] for c in (
        [x.strip() for x in r.strip().strip("|").split(" | ")] for r in rows)}


def test_readme_table_matches_the_cases():
    table = _readme_table()
    assert set(table) == set(BAD_INPUTS)
    for k, (_, fragment) in BAD_INPUTS.items():  # the README quotes the tested message
        assert table[k] == f"`{fragment}`", (k, table[k])


def test_force_resumes_a_foreign_checkpoint(base, tmp_path, capsys):
    cfg, d = _copy(base, tmp_path)
    rc = cli_main(["--no-cache", "design", "s-shape", "-c", str(cfg), "-o", str(d), "--resume",
                   "--force", "--quiet"])
    err = capsys.readouterr().err
    assert rc == 0, err
    assert "warning: --force: resuming checkpoint" in err and "objective.curve" in err
    s = json.loads((d / "summary.json").read_text())
    assert s["case"] == "s-shape" and s["iterations"] == 2
    # the checkpoint now records the s-shape problem: a plain resume of it is accepted
    meta = json.loads(json.dumps(__import__("jaxmorph").optim.load_metadata(d / "checkpoint.npz")))
    assert meta["problem_signature"]["problem"]["name"] == "s-shape"
    # best.json came from the c-shape history: not taken over (another problem's hash)
    assert "ignoring best_x.npy/best.json" in err


def test_jaxmorph_run_restarts_a_design_stage_of_another_problem(base, tmp_path):
    import io as stdio

    from jaxmorph import pipeline

    cfg, d = _copy(base, tmp_path)
    (d / "stage.json").write_text(json.dumps({"stage": "design", "hash": "h1", "finished": False}))
    same = design.builtin_problem("c-shape", overrides=TINY_DICT)
    other = design.builtin_problem("c-shape", overrides={**TINY_DICT, "load": {
        "pressure_kpa": 45.0}})
    assert pipeline.design_resumable(d, "h1", same)
    assert not pipeline.design_resumable(d, "h2", same)  # another config hash
    log = stdio.StringIO()
    assert not pipeline.design_resumable(d, "h1", other, progress=log)
    assert "not resuming" in log.getvalue() and "load.pressure_kpa" in log.getvalue()


def test_failed_equilibrium_saves_the_last_converged_state(base, tmp_path, capsys):
    # 100 MPa with at most 8 Newton iterations per attempt: the load path must fail. (With the
    # default 25 the capped Newton now reaches it: the SVK wall balloons to 200× its radius.)
    cfg = tmp_path / "fail.toml"
    cfg.write_text(base[0].read_text().replace("n_steps = 3", "n_steps = 3\nmax_iter = 8"))
    out = tmp_path / "P"
    rc = cli_main(["--no-cache", "design", "c-shape", "-c", str(cfg), "-o", str(out),
                   "--pressure", "100000", "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 1 and len(err) == 1, err
    assert err[0].startswith("jaxmorph design: error: the shell equilibrium at "
                             "load.pressure_kpa = 100000 kPa did not converge")
    assert "Newton could not reach load factor 1" in err[0]  # the solver's reason, one line
    assert f"{out / 'failed_state.vtu'}" in err[0]
    b = io.load_bundle(out / "failed_state.npz")
    lam = b.metadata["load_factor"]
    assert b.metadata["kind"] == "failed_state" and 0 < lam <= 1
    assert b.metadata["pressure_kpa"] == pytest.approx(lam * 100000)
    assert np.all(np.isfinite(b.fields["displacement"]))
    mesh, pd, _ = io.read_mesh(out / "failed_state.vtu", check=False)  # deformed shape
    assert np.allclose(pd["displacement"], b.fields["displacement"])


def test_truncated_best_x_does_not_block_resume(base, tmp_path, capsys):
    cfg, d = _copy(base, tmp_path)
    raw = (d / "best_x.npy").read_bytes()
    (d / "best_x.npy").write_bytes(raw[: len(raw) // 2])  # a kill mid-write, before atomic writes
    rc = cli_main(["--no-cache", "design", "c-shape", "-c", str(cfg), "-o", str(d), "--resume",
                   "--quiet"])
    err = capsys.readouterr().err
    assert rc == 0, err
    assert "warning: ignoring best_x.npy/best.json" in err
    s = json.loads((d / "summary.json").read_text())
    assert s["iterations"] == 2 and s["objective"] < s["objective_initial"]
    # the files written at every iteration are whole again, and no temporary file is left
    assert np.load(d / "best_x.npy").shape == np.load(base[1] / "best_x.npy").shape
    assert not [p.name for p in d.iterdir() if ".tmp" in p.name]


def test_sigint_names_the_checkpoint_and_the_resume_command(base, tmp_path, capsys, monkeypatch):
    from jaxmorph.design import _run

    cfg, d = _copy(base, tmp_path)

    def interrupt(self, state):
        raise KeyboardInterrupt

    monkeypatch.setattr(_run._Progress, "__call__", interrupt)
    argv = ["--no-cache", "design", "c-shape", "-c", str(cfg), "-o", str(d), "--resume",
            "--quiet"]
    rc = cli_main(argv)
    err = capsys.readouterr().err.strip()
    assert rc == 130
    ck = d / "checkpoint.npz"
    assert err == (f"jaxmorph design: interrupted; the last checkpoint is {ck} (iteration 2). "
                   f"Resume with: jaxmorph {' '.join(argv)}")


def test_a_real_sigint_names_the_checkpoint_and_resume_continues(tmp_path):
    """Ctrl-C as a user sends it: SIGINT to a running `jaxmorph design` process (arriving
    wherever the process is, e.g. inside the optimiser's evaluation callback) ends it with
    status 130 and one line naming the last checkpoint and the resume command; that command
    then finishes the run."""
    import signal
    import subprocess
    import sys

    # a budget the run cannot finish before the signal (cached, an iteration takes a few ms)
    cfg = _cfg(tmp_path, "", base=TINY.replace("max_iter = 2", "max_iter = 400"))
    d = tmp_path / "run"
    # the suite's compilation cache where there is one (the kernels of the in-process tiny runs)
    cache = os.environ.get("JAXMORPH_TEST_CACHE")
    argv = [*(["--cache-dir", cache] if cache else ["--no-cache"]), "design", "c-shape", "-c",
            str(cfg), "-o", str(d)]
    # Python's Ctrl-C handler in the child, as in a terminal: pytest-xdist's workers ignore
    # SIGINT, an ignored signal stays ignored across exec, and Python then installs no handler
    # (measured: the signal had no effect under `make test`)
    launch = ("import runpy, signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler);"
              " sys.argv = ['jaxmorph', *sys.argv[1:]];"
              " runpy.run_module('jaxmorph.cli', run_name='__main__')")
    p = subprocess.Popen([sys.executable, "-c", launch, *argv], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    try:
        t0 = time.perf_counter()
        while not (d / "checkpoint.npz").is_file() and p.poll() is None:
            assert time.perf_counter() - t0 < 240, "no checkpoint within 240 s"
            time.sleep(0.05)
        time.sleep(0.3)  # inside the iterations
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=120)
    finally:
        p.kill()
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert p.returncode == 130, err[-2000:]
    assert lines[-1].startswith(f"jaxmorph design: interrupted; the last checkpoint is "
                                f"{d / 'checkpoint.npz'} (iteration "), lines[-1]
    assert lines[-1].endswith(f"Resume with: jaxmorph {' '.join(argv)} --resume"), lines[-1]
    assert "Traceback" not in err
    k = int(lines[-1].split("(iteration ")[1].split(")")[0])
    assert 1 <= k < 400
    # the resume command it names continues from there (with a smaller budget, to finish)
    rc = cli_main([*argv, "--resume", "--max-iter", str(k + 1), "--quiet"])
    assert rc == 0
    assert json.loads((d / "summary.json").read_text())["iterations"] == k + 1


def test_interrupt_inside_a_callback_is_recognised(capsys, monkeypatch, tmp_path):
    # Ctrl-C during a jax.pure_callback arrives as a runtime error wrapping KeyboardInterrupt
    import jaxmorph.cli._mesh as M
    from jaxmorph.cli import _is_interrupt

    class XlaRuntimeError(RuntimeError):
        pass

    e = XlaRuntimeError("INTERNAL: CpuCallback error calling callback: KeyboardInterrupt")
    assert _is_interrupt(e) and not _is_interrupt(RuntimeError("boom"))
    # jax 0.12 raises it as a ValueError carrying the traceback text (seen with a real SIGINT)
    wrapped = ValueError("INTERNAL: CpuCallback error calling callback: Traceback (most recent "
                         "call last):\n  File \"x.py\", line 1, in f\nKeyboardInterrupt: ")
    assert _is_interrupt(wrapped) and not _is_interrupt(ValueError("KeyboardInterrupt is a word"))
    # a wrapped solve failure whose traceback quotes a source line naming KeyboardInterrupt
    # (e.g. the evaluator's own check) is not an interrupt
    quoted = ValueError("INTERNAL: CpuCallback error calling callback: Traceback (most recent "
                        "call last):\n  File \"_run.py\", line 306, in _tolerate\n"
                        "    and \"KeyboardInterrupt\" not in str(e)):\n"
                        "equinox.EquinoxRuntimeError: Newton: no convergence at load 0.5")
    assert not _is_interrupt(quoted)
    # and a failed equilibrium inside the optimiser's callback is a solve failure (saved state,
    # one line), not an unexplained multi-line error
    from jaxmorph._interrupt import first_line as _first_line, is_solve_failure as _is_solve_failure

    solve = ValueError("INTERNAL: CpuCallback error calling callback: Traceback (most recent "
                       "call last):\n  File \"x.py\", line 1, in f\n"
                       "equinox.EquinoxRuntimeError: Newton: no convergence at load 0.5")
    assert _is_solve_failure(solve) and not _is_solve_failure(ValueError("bad field"))
    assert _first_line(solve) == "Newton: no convergence at load 0.5"
    # an error raised in a compiled program: Equinox's stack note first, the message after it
    jitted = ValueError("INTERNAL: CpuCallback error calling callback: Traceback:\n"
                        "EquinoxRuntimeError: Above is the stack outside of JIT. Below is the "
                        "stack inside of JIT:\n  File \"x.py\", line 1, in f\n"
                        "equinox.EquinoxRuntimeError: volume_equilibrium: no convergence")
    assert _first_line(jitted) == "volume_equilibrium: no convergence"

    def boom(*a, **k):
        raise e

    monkeypatch.setattr(M, "_write", boom)
    rc = cli_main(["--no-cache", "mesh", "tube", "-o", str(tmp_path / "t.vtu")])
    assert rc == 130
    assert capsys.readouterr().err.strip() == ("jaxmorph mesh: interrupted; nothing to resume "
                                               "(run the command again)")


def test_internal_errors_are_one_line_and_debug_shows_the_traceback(capsys, monkeypatch, tmp_path):
    import jaxmorph.cli._mesh as M

    def boom(*a, **k):
        raise RuntimeError("something broke\nsecond line")

    monkeypatch.setattr(M, "_write", boom)
    argv = ["--no-cache", "mesh", "tube", "-o", str(tmp_path / "t.vtu")]
    assert cli_main(argv) == 70
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["jaxmorph mesh: internal error: RuntimeError: something broke (...; --debug "
                   "for the full message) (run with --debug for the traceback)"]
    with pytest.raises(RuntimeError, match="something broke"):
        cli_main(["--debug", *argv])
    with pytest.raises(ValueError, match="unknownext"):
        cli_main(["--debug", "--no-cache", "mesh", "tube", "-o", str(tmp_path / "t.unknownext")])


def test_atomic_path_keeps_the_old_file_on_failure(tmp_path):
    target = tmp_path / "summary.json"
    io.write_json(target, {"a": 1})
    with pytest.raises(ZeroDivisionError):
        with io.atomic_path(target) as tmp:
            tmp.write_text('{"a": 2, "trunc')  # half written when the "kill" comes
            1 / 0
    assert json.loads(target.read_text()) == {"a": 1}
    assert [p.name for p in tmp_path.iterdir()] == ["summary.json"]
    io.save_npy(tmp_path / "x.npy", np.arange(3.0))
    assert np.array_equal(np.load(tmp_path / "x.npy"), np.arange(3.0))
    # permissions follow the umask like an ordinary open(), not mkstemp's 0600
    um = os.umask(0)
    os.umask(um)
    assert (tmp_path / "x.npy").stat().st_mode & 0o777 == 0o666 & ~um


def test_check_output_dir(tmp_path):
    assert io.check_output_dir(tmp_path / "new" / "deeper") == tmp_path / "new" / "deeper"
    assert not (tmp_path / "new").exists()  # nothing created by the check
    (tmp_path / "file").write_text("x")
    with pytest.raises(io.OutputError, match="exists and is not a directory"):
        io.check_output_dir(tmp_path / "file" / "out")
    with pytest.raises(io.OutputError, match="is not writable"):
        io.check_output_dir(_readonly_dir(tmp_path))


def test_size_guards_refuse_without_building():
    t0 = time.perf_counter()
    big = design.builtin_problem("c-shape", overrides={"geometry": {"n_circ": 1_000_000}})
    # the c-shape case's tube (80 × 5 mm): 1e6 × 2.55e6 wall nodes + two caps of 1.6e5 rings
    with pytest.raises(ValueError, match=r"problem too large: .*about 2\.71e\+12 nodes"):
        big.build()
    thin = design.builtin_problem("c-shape", overrides={"geometry": {"length": 1e7,
                                                                      "radius": 0.001}})
    with pytest.raises(ValueError, match="problem too large"):
        design.check_problem_size(thin)
    assert time.perf_counter() - t0 < 5.0
    ok = design.estimate_size(design.builtin_problem("c-shape"))
    assert 100 < ok["nodes"] < 1000 and ok["dofs"] == 5 * ok["nodes"]
    # the estimate against the mesh the generator builds (default tube, 12 around)
    m = design.builtin_problem("c-shape").build().mesh
    assert abs(ok["nodes"] - m.n_nodes) < 0.1 * m.n_nodes
    with pytest.raises(ValueError, match="machine has"):
        design.check_problem_size(design.builtin_problem("c-shape"), memory=10**6)
    from jaxmorph import turing

    with pytest.raises(ValueError, match="refine 12"):
        turing.check_refine_size(500, 1000, 12)
    assert turing.check_refine_size(500, 1000, 2)["nodes"] == 500 * 16


def test_verify_refine_and_sweep_sizes_are_refused_before_allocating(base, tmp_path):
    """`verify --refine` and the sweep's tube estimate the shell solve's memory first (issue 16
    item 3): refused in well under a second, the estimate and the fix in the message."""
    from jaxmorph import sweep, verify

    pat = _bad_bundle(base, tmp_path, lambda p, q: (p, q), "pattern.npz")  # a sound pattern
    t0 = time.perf_counter()
    with pytest.raises(ValueError, match=r"refine 12: the pattern's \d+ nodes refined 12 times "
                       r"give about .* nodes .* GiB \(at least\), but this machine has .*; use a "
                       r"smaller refine"):
        verify.verify_pattern(pat, tmp_path / "v", refine=12)
    with pytest.raises(ValueError, match=r"TubeSweep.build: .* about 1\.27e\+11 nodes .*use fewer"):
        sweep.TubeSweep.build(n_circ=400_000, length=40.0, radius=10.0)
    assert time.perf_counter() - t0 < 5.0
    assert not (tmp_path / "v").exists()


def test_bad_meshes_are_refused_by_the_api_naming_entities(base, tmp_path):
    from jaxmorph import turing, verify

    d = _bad_bundle(base, tmp_path, _out_of_range)
    with pytest.raises(io.BundleError, match=r"design\.npz: unusable mesh: triangles \[5\]"):
        io.load_bundle(d / "design.npz")
    with pytest.raises(ValueError, match="triangles \\[5\\] reference nodes outside"):
        turing.read_design(d)
    assert io.load_bundle(d / "design.npz", check=False).mesh.n_elements > 5  # opt-out
    v = _bad_bundle(base, tmp_path / "v", lambda p, q: (p, q[:, ::-1]), "pattern.npz")
    with pytest.raises(ValueError, match="inward normals"):
        verify.read_pattern(v)
    two_d = _bad_bundle(base, tmp_path / "2d", lambda p, q: (p[:, :2], q))
    with pytest.raises(io.BundleError, match=r"points must have shape \(N, 3\)"):
        io.load_bundle(two_d / "design.npz")


@pytest.mark.parametrize("edit,fragment", [
    (_nan_node, "non-finite coordinates at nodes [3]"),
    (lambda p, q: (p, q[:, ::-1]), "inward normals"),
    (_out_of_range, "triangles [5] reference nodes outside"),
    (_non_manifold, "non-manifold: edges"),
    (_duplicate_node, "duplicate nodes: nodes")])
def test_verify_refuses_every_bad_pattern_mesh_naming_it(base, tmp_path, capsys, edit, fragment):
    """`jaxmorph verify` on a pattern.npz whose mesh fails a check: exit 1, one line naming
    the file, the check and the entities, before any inflation (issue 16 item 2; `pattern` is
    covered by the README table)."""
    d = _bad_bundle(base, tmp_path, edit, "pattern.npz")
    t0 = time.perf_counter()
    assert cli_main(["--no-cache", "verify", str(d), "-o", str(tmp_path / "v")]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "pattern.npz" in err and fragment in err, err
    assert time.perf_counter() - t0 < 5.0 and not (tmp_path / "v").exists()


def test_validation_before_work_api():
    with pytest.raises(ValueError, match=r"objective\.target: 'positions', position 1: non-finite coordinate"):
        design.builtin_problem("c-shape", overrides={"objective": {
            "kind": "positions", "nodes": [0, 1], "target": [[0, 0, 0], [0, float("nan"), 0]]}})
    with pytest.raises(ValueError, match=r"objective\.direction"):
        design.builtin_problem("c-shape", overrides={"objective": {
            "kind": "displacement", "direction": [float("inf"), 0, 0]}})
    from jaxmorph import turing

    with pytest.raises(ValueError, match="fraction"):
        turing.make_pattern("/nonexistent/design", "/tmp/unused", fraction=1.0)
    with pytest.raises(ValueError, match="t_max"):
        turing.check_run_options(t_max=float("nan"))
    assert design.code_allowed()


# ---------------------------------------------------------------------------------------------
# Property tests (hypothesis): generated configs, meshes and CLI arguments end in a result or a
# clear error (ValueError / exit status 1 with one line), never another exception.

from hypothesis import HealthCheck, given, settings, strategies as st  # noqa: E402

_SCALARS = st.one_of(st.none(), st.booleans(), st.integers(-10**7, 10**7),
                     st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=8))
_VALUES = st.one_of(_SCALARS, st.lists(_SCALARS, max_size=4),
                    st.lists(st.lists(st.floats(-50, 50) | st.integers(-5, 5), max_size=4),
                             max_size=4))


def _section(name):
    keys = list(design.SCHEMA[name]) + ["bogus"]
    return st.dictionaries(st.sampled_from(keys), _VALUES, max_size=4)


_CONFIGS = st.fixed_dictionaries({}, optional={s: _section(s) for s in design.SCHEMA}).map(
    lambda d: {**d, "objective": {"kind": "centreline", **d.get("objective", {})}}
    if "objective" not in d or "kind" not in d["objective"] else d)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_CONFIGS)
def test_property_design_configs_validate_or_name_the_error(cfg):
    try:
        p = design.problem_from_dict(cfg)
    except ValueError as e:
        assert str(e) and "\n" not in str(e)
        return
    est = design.estimate_size(p)  # what the size guard sees: finite and positive
    assert np.isfinite(est["bytes"]) and est["nodes"] > 0
    json.dumps(p.to_dict(), default=str)  # the checkpoint signature can always be made
    design.problem_signature(p)


@pytest.mark.filterwarnings("error::RuntimeWarning")  # no overflow on the way to the verdict
@settings(max_examples=200, deadline=None)
@given(st.integers(3, 9).flatmap(lambda n: st.tuples(
    st.lists(st.lists(st.floats(-1e3, 1e3) | st.sampled_from([np.nan, np.inf, 1e200]),
                      min_size=3, max_size=3), min_size=n, max_size=n),
    st.lists(st.lists(st.integers(-1, n), min_size=3, max_size=3), min_size=1, max_size=8))))
def test_property_meshes_are_accepted_or_refused_with_a_mesh_error(pt):
    from jaxmorph.mesh import MeshError, TriMesh

    pts, tris = pt
    try:
        m = TriMesh.from_arrays(np.asarray(pts, float), np.asarray(tris, np.int64))
    except MeshError as e:
        assert str(e)
        return
    assert np.all(np.abs(np.asarray(m.points)) <= 1e100)


@settings(max_examples=25, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(length=st.sampled_from(["30", "0", "-5", "nan", "inf", "1e9", "abc"]),
       radius=st.sampled_from(["4", "0", "-1", "nan", "1e-9"]),
       n_circ=st.sampled_from(["6", "8", "3", "0", "-4", "2.5", "20000000"]),
       ext=st.sampled_from([".vtu", ".xdmf", ".nope", ""]))
def test_property_mesh_cli_arguments(tmp_path, capsys, length, radius, n_circ, ext):
    # tmp_path and capsys are shared by the examples: a fresh file name, a cleared capture
    out = tmp_path / f"t{len(list(tmp_path.iterdir()))}{ext}"
    argv = ["--no-cache", "mesh", "tube", "--length", length, "--radius", radius, "--n-circ",
            n_circ, "-o", str(out)]
    capsys.readouterr()
    try:
        rc = cli_main(argv)
    except SystemExit as e:  # argparse: a non-number for a typed option, its own usage error
        assert e.code == 2
        return
    err = capsys.readouterr().err.strip().splitlines()
    if rc == 0:
        assert out.is_file()
    else:
        assert rc == 1 and len(err) == 1 and err[0].startswith("jaxmorph mesh: error: "), err
