"""`jaxmorph verify DIR -o OUT` end to end on a small pattern directory (half stiff, half soft)."""

import json

import numpy as np
import pytest

from jaxmorph import mesh
from jaxmorph.cli import main
from jaxmorph.io import save_bundle


def test_verify_cli_half_stiff_tube_bends(tmp_path):
    """A tube stiff on the side x > 0 and soft on x < 0 bends (towards the stiff side, which
    lengthens less): bend angle > 1°, while a uniform tube stays < 1e-6° (test_verify)."""
    m = mesh.closed_tube(30.0, 5.0, n_circ=10, caps="flat")
    X = np.asarray(m.points)
    U = X[:, 0] / 5.0  # stiff where U > 0
    phase = (U[np.asarray(m.triangles)].mean(1) > 0).astype(np.int32)
    fibre = np.tile([0.0, 0.0, 1.0], (m.n_nodes, 1))
    d = tmp_path / "pattern"
    d.mkdir()
    save_bundle(d / "pattern.npz", m, {"U": U, "V": -U, "phase": phase,
                                       "stiff_fraction": phase.astype(float), "fibre": fibre},
                {"kind": "pattern", "threshold": {"level": 0.0, "target_fraction": 0.5}})
    out = tmp_path / "out"
    rc = main(["verify", str(d), "-o", str(out), "--pressure", "0.6", "--steps", "2",
               "--thickness", "0.5", "--no-design", "--quiet"])
    assert rc == 0
    for f in ("bend_angle.csv", "bend_angle.png", "shapes.pvd", "shape_0001.vtu", "summary.json"):
        assert (out / f).exists(), f
    rows = np.loadtxt(out / "bend_angle.csv", delimiter=",", skiprows=1, ndmin=2)
    assert rows.shape == (2, 3)
    assert np.all(rows[:, 2] > 1.0)  # V/V0: inflated
    np.testing.assert_allclose(rows[:, 0], [0.3, 0.6])
    assert rows[-1, 1] > 1.0 and rows[-1, 1] > rows[0, 1]
    s = json.loads((out / "summary.json").read_text())
    assert abs(s["modulus_ratio"] - 0.643 / 0.01067) < 1e-9
    # The tip moved towards +x (the stiff side is the inside of the bend).
    x1 = np.asarray(__import__("meshio").read(out / "shape_0001.vtu").points)
    tip = np.asarray(m.node_sets["tip_ring"])
    assert x1[tip, 0].mean() > 0.0


def test_verify_past_the_pressure_maximum_keeps_the_converged_path(tmp_path, capsys):
    """Pressure control asked past the tube's pressure maximum (soft Neo-Hookean wall: about
    μ t / R = 1 kPa here) stops there: exit 1 with one line naming the last converged load, and
    the converged part of the path written (shapes, CSV, summary with `stopped`)."""
    m = mesh.closed_tube(30.0, 5.0, n_circ=10, caps="flat")
    phase = np.zeros(m.n_elements, np.int32)  # all soft
    d = tmp_path / "pattern"
    d.mkdir()
    save_bundle(d / "pattern.npz", m, {"U": np.zeros(m.n_nodes), "phase": phase,
                                       "fibre": np.tile([0.0, 0.0, 1.0], (m.n_nodes, 1))},
                {"kind": "pattern"})
    out = tmp_path / "out"
    rc = main(["verify", str(d), "-o", str(out), "--pressure", "6", "--steps", "6",
               "--thickness", "0.5", "--no-design", "--quiet"])
    err = capsys.readouterr().err.strip()
    assert rc == 1 and "\n" not in err
    assert "pressure control stopped after" in err and "of 6 kPa" in err
    assert "use control='volume'" in err and f"is written in {out}" in err
    s = json.loads((out / "summary.json").read_text())
    last = s["stopped"]["last_converged_kPa"]
    assert 0.9 <= last < 6.0 and s["final_pressure_kPa"] == pytest.approx(last)
    rows = np.loadtxt(out / "bend_angle.csv", delimiter=",", skiprows=1, ndmin=2)
    assert rows[-1, 0] == pytest.approx(last) and len(rows) == len(list(out.glob("shape_*.vtu")))


def test_verify_cli_bad_directory(tmp_path, capsys):
    rc = main(["verify", str(tmp_path), "-o", str(tmp_path / "o")])
    assert rc == 1
    assert "pattern.npz" in capsys.readouterr().err
