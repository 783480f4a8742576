"""Batch orientation sweeps: thin-wall theory (closed forms, netting limit), the vmapped FE sweep
against it (magic-angle sign change), and the sharded sweep on 4 CPU host devices equal to the
unsharded one (through `jaxmorph sweep`, in a subprocess: the device count is fixed at start)."""

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from jaxmorph import materials, sweep as S
from jaxmorph.cli import main


def test_theory_isotropic_closed_form():
    """Isotropic wall: ε_z = pR(1 − 2ν)/(2Et), ε_θ = pR(2 − ν)/(2Et), no twist, any angle."""
    E, nu, p, R, t = 3.0, 0.3, 2e-3, 10.0, 0.5
    r = S.thin_wall_tube(np.array([0.0, 33.0, 90.0]), materials.isotropic(E, nu), p, R, t)
    np.testing.assert_allclose(r["axial_strain"], p * R * (1 - 2 * nu) / (2 * E * t), rtol=1e-12)
    np.testing.assert_allclose(r["hoop_strain"], p * R * (2 - nu) / (2 * E * t), rtol=1e-12)
    np.testing.assert_allclose(r["shear_strain"], 0.0, atol=1e-15)


def test_theory_magic_angle_and_netting_limit():
    """Balanced winding: the axial strain changes sign near 54.7°; as the matrix stiffness
    vanishes (netting analysis: fibres carry all) the zero moves to arctan √2 exactly."""
    c = materials.rule_of_mixtures()
    a0 = S.zero_extension_angle(c)
    assert abs(a0 - S.MAGIC_ANGLE_DEG) < 1.0, a0  # measured 54.27°
    errs = [abs(S.zero_extension_angle(materials.rule_of_mixtures(Em=Em)) - S.MAGIC_ANGLE_DEG)
            for Em in (0.7, 0.07, 0.007)]
    assert errs[0] > errs[1] > errs[2] and errs[2] < 0.02, errs  # → 0 with E_m / E_f
    assert S.netting_angle() == pytest.approx(np.degrees(np.arctan(np.sqrt(2.0))), abs=1e-12)


def test_theory_single_helix_twists_and_always_extends():
    """Single helix: ε = A⁻¹N with the lamina's shear coupling — twist vanishes at 0° and 90°
    and is odd in α (mirror winding twists the other way); the extension stays positive."""
    c = materials.rule_of_mixtures()
    a = np.linspace(0.0, 90.0, 19)
    r = S.thin_wall_tube(a, c, 1e-4, 10.0, 0.2, "single")
    rm = S.thin_wall_tube(-a, c, 1e-4, 10.0, 0.2, "single")
    tw = np.asarray(r["twist_rate_deg_per_mm"])
    assert abs(tw[0]) < 1e-15 and abs(tw[-1]) < 1e-15 and np.all(tw[1:-1] < 0)
    np.testing.assert_allclose(np.asarray(rm["twist_rate_deg_per_mm"]), -tw, atol=1e-15)
    assert np.all(np.asarray(r["axial_strain"]) > 0)
    # γ = A⁻¹N in closed form from the compliance of the independently rotated lamina
    D = np.asarray(S.membrane_stiffness(40.0, c, "single"))
    eps = np.linalg.solve(0.2 * D, [1e-4 * 10 / 2, 1e-4 * 10, 0.0])
    r40 = S.thin_wall_tube(40.0, c, 1e-4, 10.0, 0.2, "single")
    assert float(r40["shear_strain"]) == pytest.approx(eps[2], rel=1e-12)


def test_bad_input():
    c = materials.rule_of_mixtures()
    with pytest.raises(ValueError, match="winding"):
        S.thin_wall_tube(30.0, c, 1e-4, 10.0, 0.2, "cross")
    with pytest.raises(ValueError, match="pressure"):
        S.thin_wall_tube(30.0, c, -1.0, 10.0, 0.2)
    with pytest.raises(ValueError, match="thickness"):
        S.TubeSweep.build(thickness=20.0)
    with pytest.raises(ValueError, match="no sign change"):
        S.zero_extension_angle(c, "single")
    assert main(["sweep", "-o", "x", "--n-steps", "0", "--n-circ", "8", "--n-axial", "4"]) == 1


def test_fe_sweep_matches_membrane_theory_balanced():
    """vmapped MITC3 sweep, balanced winding, n_circ = 12: axial contraction at 30°, 45°,
    extension at 60°, 75° (both sides of the magic angle), within 20 % of lamination theory
    (measured FE/theory 0.886, 0.838, 1.05, 1.02 at this mesh; 0.968 and 1.005 at 45° and
    60° with n_circ = 24, benchmarks/README.md); hoop strain within 25 % at 30° and 45°; no bending (axisymmetric)."""
    prob = S.TubeSweep.build(n_circ=12, winding="balanced")
    r = S.sweep(prob, [30.0, 45.0, 60.0, 75.0], shard=False)
    assert np.all(r.converged)
    ez, th = r.fe["axial_strain"], r.theory["axial_strain"]
    assert ez[0] < 0 and ez[1] < 0 and ez[2] > 0 and ez[3] > 0, ez
    np.testing.assert_allclose(ez / th, 1.0, atol=0.2)
    np.testing.assert_allclose(r.fe["hoop_strain"][:2] / r.theory["hoop_strain"][:2], 1.0,
                               atol=0.25)
    assert np.all(np.abs(r.fe["bend_deg"]) < 1e-3), r.fe["bend_deg"]
    assert "alpha" in r.table() and json.dumps(r.to_dict())


_SCRIPT = textwrap.dedent("""
    import json, sys
    import jax
    from jaxmorph.cli import main
    assert len(jax.devices()) == 4, jax.devices()
    out = sys.argv[1]
    args = ["sweep", "--angles", "0,20,45,60,90", "--n-circ", "8", "--n-axial", "4"]
    assert main(args + ["-o", out + "/sharded"]) == 0
    assert main(args + ["--no-shard", "-o", out + "/plain"]) == 0
""")


def test_sharded_sweep_equals_unsharded(tmp_path):
    """`jaxmorph sweep` on 4 host CPU devices (5 angles padded to 8, 2 per device) gives the
    numbers of the plain vmap on one device; files written."""
    # the suite's XLA flags (conftest: -O0) plus four host devices
    flags = os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=4"
    env = dict(os.environ, XLA_FLAGS=flags.strip(), JAX_PLATFORMS="cpu")
    p = subprocess.run([sys.executable, "-c", _SCRIPT, str(tmp_path)], env=env,
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    a = json.loads((tmp_path / "sharded" / "sweep.json").read_text())
    b = json.loads((tmp_path / "plain" / "sweep.json").read_text())
    assert a["n_devices"] == 4 and b["n_devices"] == 1
    assert a["angles_deg"] == b["angles_deg"] == [0.0, 20.0, 45.0, 60.0, 90.0]
    for k in S.MEASURES:
        x, y = np.asarray(a["fe"][k]), np.asarray(b["fe"][k])
        # round-off level: the measures are O(1e-3) (strains, deg/mm) where not zero by
        # symmetry (bend: ~1e-14 deg either way)
        np.testing.assert_allclose(x, y, rtol=1e-9, atol=1e-12)
    assert a["converged"] == [True] * 5
    for f in ("sweep.csv", "sweep.png"):
        assert (tmp_path / "sharded" / f).stat().st_size > 0
    csv = np.loadtxt(tmp_path / "sharded" / "sweep.csv", delimiter=",", skiprows=1)
    np.testing.assert_allclose(csv[:, 1], a["fe"]["axial_strain"], rtol=1e-9)
