"""Compile once (issue 13, item 6): the design evaluator compiles each of its kernels once over a
whole MMA run, and the persistent compilation cache that the CLI turns on is hit by a second
process."""

import logging
import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import pytest

from jaxmorph import design
from jaxmorph.cli import build_parser


def _compiles(records, name):
    return sum(1 for r in records if r.getMessage().startswith(f"Compiling jit({name})"))


def test_design_run_compiles_each_kernel_once(tmp_path, caplog):
    over = {"geometry": {"length": 24.0, "radius": 4.0, "n_circ": 6}, "newton": {"n_steps": 3},
            "optimiser": {"max_iter": 3, "checkpoint_every": 1}}
    p = design.builtin_problem("c-shape", overrides=over)
    # another test in this worker may have compiled the same kernels already (e.g. the MMA update
    # for the same number of variables): count from an empty in-memory cache
    jax.clear_caches()
    caplog.set_level(logging.WARNING)
    # the global flag, not the `jax.log_compiles()` context: that is thread-local, and the
    # optimiser's evaluations run in XLA's callback thread
    jax.config.update("jax_log_compiles", True)
    try:
        s = design.run_design(p, tmp_path, progress=None)
    finally:
        jax.config.update("jax_log_compiles", False)
    assert s["iterations"] == 3 and s["evaluations"] >= 4
    rec = caplog.records
    # one forward (equilibrium + factorised tangent), one gradient (autodiff through the kept
    # factorisation, the default), one MMA update
    assert _compiles(rec, "_forward") == 1, [r.getMessage()[:200] for r in rec]
    assert _compiles(rec, "_gradient_autodiff") == 1
    assert _compiles(rec, "_update") == 1


_PROBE = textwrap.dedent("""
    import sys, jax, jax.numpy as jnp
    from jax import monitoring
    import jaxmorph.compilation_cache as cc
    hits = []
    monitoring.register_event_listener(
        lambda name, **kw: hits.append(name) if name == "/jax/compilation_cache/cache_hits" else None)
    print("dir", cc.enable(sys.argv[1], min_compile_seconds=0.0))
    f = jax.jit(lambda x: jnp.linalg.solve(x @ x.T + jnp.eye(40), jnp.sin(x).sum(1)))
    f(jnp.ones((40, 40))).block_until_ready()
    print("hits", len(hits))
""")


def _probe(cache):
    env = {k: v for k, v in os.environ.items() if k != "JAXMORPH_CACHE_DIR"}
    out = subprocess.run([sys.executable, "-c", _PROBE, str(cache)], capture_output=True,
                         text=True, env=env, timeout=300)
    assert out.returncode == 0, out.stderr
    lines = dict(line.split(" ", 1) for line in out.stdout.splitlines())
    return lines["dir"], int(lines["hits"])


def test_persistent_cache_is_hit_by_a_second_process(tmp_path):
    cache = tmp_path / "xla"
    d, hits = _probe(cache)
    assert d == str(cache) and hits == 0
    assert any(cache.iterdir()), "the first process wrote no cache entry"
    _, hits = _probe(cache)
    assert hits >= 1


def test_cache_directory_resolution(tmp_path, monkeypatch):
    from jaxmorph import compilation_cache as cc

    monkeypatch.setenv("JAXMORPH_CACHE_DIR", "off")
    assert cc.default_directory() is None
    monkeypatch.setenv("JAXMORPH_CACHE_DIR", str(tmp_path / "c"))
    assert cc.default_directory() == tmp_path / "c"
    monkeypatch.delenv("JAXMORPH_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert cc.default_directory() == tmp_path / "jaxmorph" / "xla"
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(OSError, match="compilation cache directory"):
        cc.enable(blocker / "sub")
    args = build_parser().parse_args(["--no-cache", "mesh", "tube", "-o", "t.vtu"])
    assert args.no_cache and args.cache_dir is None


def test_every_module_the_readme_names_is_an_attribute_of_the_package():
    """`jaxmorph.compilation_cache.enable()` as the README writes it (no import of the
    submodule first) in a fresh process, and every public module by attribute."""
    code = ("import jaxmorph\n"
            "assert callable(jaxmorph.compilation_cache.enable)\n"
            "for name in jaxmorph.__all__:\n"
            "    getattr(jaxmorph, name)\n"
            "print('ok')\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr


def test_long_runs_clear_the_compiled_programs_near_the_memory_map_limit(monkeypatch):
    """Every compiled CPU program holds memory maps; past `vm.max_map_count` LLVM fails with
    "Cannot allocate memory". `relieve` clears JAX's caches above half the limit (here a
    limit just above what this process holds), and the maps are given back."""
    from jaxmorph import _jit_memory as jm

    if jm.map_count() is None or jm.map_limit() is None:
        pytest.skip("no /proc maps here")
    n0 = jm.map_count()
    assert not jm.relieve()  # far below the real limit: nothing happens
    monkeypatch.setattr(jm, "map_limit", lambda: 2 * (n0 + 30))
    fns = [jax.jit(lambda x, k=k: x * k + k) for k in range(40)]
    for k, f in enumerate(fns):
        f(jnp.ones(k + 1)).block_until_ready()
    del fns
    held = jm.map_count()
    assert held > n0 + 30  # ≈ 3 maps per compiled program
    lines = []
    assert jm.relieve(lines.append)
    assert jm.map_count() < held - 40 and "memory maps" in lines[0]


def test_host_side_constructors_compile_nothing(caplog):
    """`jnp.asarray` of a NumPy array compiles a `stage` program for every new shape and dtype
    (jax 0.12; 8–30 ms each, tens of them at the start of a design run): a mesh, its sets, its
    wall sections and a sparsity pattern — each of a new shape at nearly every call — reach the
    device through `jaxmorph._host_arrays.to_device` without compiling, and hold the same
    values and dtypes."""
    import numpy as np

    from jaxmorph import linalg, materials, mesh, tube
    from jaxmorph._host_arrays import to_device

    jax.clear_caches()
    caplog.set_level(logging.WARNING)
    jax.config.update("jax_log_compiles", True)
    try:
        m = mesh.closed_tube(23.0, 3.0, 7)  # sizes no other test uses
        sec = tube.sections(m)
        dofs = (6 * np.asarray(m.triangles)[:, :, None] + np.arange(6)).reshape(-1, 18)
        pat = linalg.sparsity_pattern(dofs, 6 * m.n_nodes)
        tb = tube.Tube.from_mesh(m)
        comp = materials.rule_of_mixtures(111.0, 0.9, 0.45)  # the constants: host arithmetic
        nh = materials.NeoHookean(0.3, 0.7)
    finally:
        jax.config.update("jax_log_compiles", False)
    compiled = [r.getMessage()[:120] for r in caplog.records
                if r.getMessage().startswith("Compiling")]
    assert compiled == []
    assert m.triangles.dtype == jnp.int32 and m.points.dtype == jnp.float64
    assert sec.weights.shape[1] == m.n_nodes and pat.rows.dtype == jnp.int32
    assert tb.tip_ring.dtype == jnp.int32 and nh.C10.dtype == jnp.float64
    # the same IEEE operations as eager jnp: the same bits
    E1 = jnp.asarray(0.45) * 111.0 + (1.0 - jnp.asarray(0.45)) * 0.9
    E2 = 1.0 / (jnp.asarray(0.45) / 111.0 + (1.0 - jnp.asarray(0.45)) / 0.9)
    nu21 = 0.49 * E2 / E1
    assert float(comp.E1) == float(E1) and float(comp.E2) == float(E2)
    assert float(comp.G12) == float(E2 / (2.0 * (1.0 + nu21)))
    x = np.arange(6, dtype=np.int64).reshape(2, 3)
    for dtype in (None, np.int32, float):
        a, b = to_device(x, dtype), jnp.asarray(x, dtype=dtype)
        assert a.dtype == b.dtype and bool(jnp.all(a == b))


def test_material_constants_stay_differentiable():
    """The host arithmetic of `rule_of_mixtures` is for concrete numbers only: traced moduli
    (a sweep's `vmap`, a gradient) take the jnp path. dE2/dEm = E2² (1 − Vf)/Em² (Eq. S4)."""
    from jaxmorph import materials

    Ef, Em, Vf = 122.0, 0.7, 0.5
    g = jax.grad(lambda e: materials.rule_of_mixtures(Ef, e, Vf).E2)(Em)
    E2 = 1.0 / (Vf / Ef + (1.0 - Vf) / Em)
    assert abs(float(g) - E2**2 * (1.0 - Vf) / Em**2) < 1e-12 * E2**2 / Em**2
    E1 = jax.vmap(lambda v: materials.rule_of_mixtures(Ef, Em, v).E1)(jnp.array([0.2, 0.6]))
    assert jnp.allclose(E1, jnp.array([0.2, 0.6]) * Ef + (1 - jnp.array([0.2, 0.6])) * Em,
                        rtol=1e-15, atol=0)
    C10 = jax.grad(lambda c: materials.NeoHookean(c, 0.2).C10 * 3.0)(0.5)
    assert float(C10) == 3.0


def test_an_eager_gradient_traces_the_newton_solve_once(monkeypatch):
    """`jax.grad` of an objective through `sensitivity.equilibrium` (the README example) traces
    the custom VJP's primal and its forward rule; both reach the solve through one jitted
    function, so the Newton loops are traced once (they were traced twice: ≈ 1 s of the
    example's cached run)."""
    from jaxmorph import materials, mesh, newton, sensitivity, shell
    from jaxmorph.design import NodeDisplacement, orientation

    calls = []
    solve = newton.solve
    monkeypatch.setattr(newton, "solve", lambda *a, **k: calls.append(1) or solve(*a, **k))
    jax.clear_caches()
    m = mesh.closed_tube(21.0, 3.0, 6)
    model = shell.ShellModel.build(m, [shell.clamped("clamped")])
    frames, par = mesh.node_frames(m), orientation("angle")
    law = shell.StVenantKirchhoff(materials.rule_of_mixtures())
    tip = NodeDisplacement(m, "tip_center", (1.0, 0.0, 0.0))

    def J(theta):
        params = model.init_params(law, thickness=0.4, a=par.tensor(theta[:, None], frames),
                                   pressure=0.02)
        return tip(sensitivity.equilibrium(params, model), params)

    jaxpr = jax.make_jaxpr(jax.grad(J))(jnp.full(m.n_nodes, 0.3))
    assert len(calls) == 1
    assert jaxpr.out_avals[0].shape == (m.n_nodes,)
