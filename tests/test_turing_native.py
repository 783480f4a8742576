"""The compiled explicit reaction–diffusion steps (`turing._native`, `_native_rd.cc`) against
the JAX steps they replace (`turing.euler_step`): same states to round-off on open, closed and
periodic meshes, the same bits for any number of steps per sweep, and clear errors."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmorph import mesh, native, turing
from jaxmorph.turing import _native

needs_kernel = pytest.mark.skipif(not turing.native_status()[0],
                                  reason="no C++ compiler: the kernel cannot be compared")
KIN = turing.Kinetics()


def _jax_steps(op, x, dt, steps):
    def body(x, _):
        return turing.euler_step(x, op, KIN, dt), None

    prev = jax.lax.scan(body, x, None, length=steps - 1)[0]
    return turing.euler_step(prev, op, KIN, dt), prev


def _case(geometry, angle=0.5):
    n = geometry.n_nodes
    fibres = np.tile([np.cos(angle), np.sin(angle), 0.3], (n, 1))
    op = turing.surface_operator(geometry, fibres, turing.TuringModel())
    dt = 0.9 * float(turing.critical_time_step(op, KIN))
    x0 = turing.initial_state(n, KIN, seed=3, amplitude=0.05)
    return op, dt, x0


CASES = {
    "capped tube": lambda: mesh.closed_tube(20.0, 5.0, 12, caps="flat"),
    "open cylinder": lambda: mesh.open_cylinder(30.0, 6.0, 11),
    "hemisphere": lambda: mesh.hemisphere(8.0, 13),
    "odd periodic grid": lambda: turing.periodic_grid(7, 9, 7.0, 9.0),
    # Long enough that intermediate levels live in windows (W = 512 < N): rows wrap around.
    "windowed tube": lambda: mesh.closed_tube(120.0, 5.0, 16, caps="flat", diagonals="alternate"),
}


@needs_kernel
@pytest.mark.parametrize("name", list(CASES))
def test_compiled_steps_equal_the_jax_steps(name):
    """37 steps (not a multiple of the sweep's levels): the state and the state one step
    before equal the JAX steps' to round-off; odd node counts use a padding row."""
    op, dt, x0 = _case(CASES[name]())
    blocked = turing.prepare_explicit(op, KIN, dt)
    new, prev = jax.jit(lambda x: turing.explicit_steps(blocked, x, 37))(x0)
    ref_new, ref_prev = jax.jit(lambda x: _jax_steps(op, x, dt, 37))(x0)
    scale = float(jnp.max(jnp.abs(ref_new)))
    assert float(jnp.max(jnp.abs(new - ref_new))) < 1e-13 * scale
    assert float(jnp.max(jnp.abs(prev - ref_prev))) < 1e-13 * scale
    assert float(jnp.max(jnp.abs(new - x0))) > 1e-6  # it did move


@needs_kernel
@pytest.mark.parametrize("name", ["capped tube", "windowed tube"])
def test_any_sweep_depth_and_any_chunking_give_the_same_bits(name):
    """The wavefront computes each row of each step exactly once in the same arithmetic: 1, 3,
    8 and 16 steps per sweep (whole arrays, or windows for the intermediate levels), and 20
    steps as 7 + 13, all give identical states."""
    op, dt, x0 = _case(CASES[name]())
    outs = [turing.explicit_steps(turing.prepare_explicit(op, KIN, dt, levels=lv), x0, 20)[0]
            for lv in (1, 3, 8, 16)]
    blocked = turing.prepare_explicit(op, KIN, dt, levels=3)
    x7 = turing.explicit_steps(blocked, x0, 7)[0]
    outs.append(turing.explicit_steps(blocked, x7, 13)[0])
    for o in outs[1:]:
        assert bool(jnp.all(o == outs[0]))


def test_a_tube_wall_is_read_in_vector_loads_at_the_ring_bandwidth():
    """`prepare` picks the row order: on a capped tube whose quads are all cut one way the
    breadth-first rings from a pole (band n_circ + 1) with ≥ 90 % of the blocks read without
    gathers; with checkerboard cuts the mesh's own ring order (band 2 n_circ − 1: a diagonal
    across the seam), not reverse Cuthill–McKee, which scrambles the rings. The blocks that
    gather are those on the seam (one of the nc/4 per ring) and on the caps."""
    nc = 64
    for diagonals, band in (("uniform", nc + 1), ("alternate", 2 * nc - 1)):
        op, dt, _ = _case(mesh.closed_tube(80.0, 5.0, nc, diagonals=diagonals))
        blocked = turing.prepare_explicit(op, KIN, dt)
        assert blocked.bandwidth == band, diagonals
        assert blocked.contiguous_fraction > 0.9, diagonals
        rcm = turing.prepare_explicit(op, KIN, dt, order=_native.bandwidth_order(op.nbr))
        assert rcm.contiguous_fraction < blocked.contiguous_fraction - 0.1, diagonals
    asc, desc = _native.level_orders(np.asarray(op.nbr))
    for o in (asc, desc):
        assert sorted(o.tolist()) == list(range(op.n_nodes))


def test_a_subdivided_tube_keeps_its_rings_by_surface_coordinates():
    """Midpoint subdivision (the pattern stage's refine) appends its new nodes: the mesh's own
    order and the level orders lose the rings, reverse Cuthill–McKee keeps half; ordering by
    (u, v) finds them again (measured on the quick c-shape's pattern mesh: 81 % against RCM's
    50 %, at half its band)."""
    m = mesh.closed_tube(40.0, 5.0, 24, diagonals="alternate")
    fine, _ = turing.subdivide(m, np.tile([0.0, 0.0, 1.0], (m.n_nodes, 1)))
    op, dt, _ = _case(fine)
    chosen = turing.prepare_explicit(op, KIN, dt)
    rcm = turing.prepare_explicit(op, KIN, dt, order=_native.bandwidth_order(op.nbr))
    assert chosen.contiguous_fraction > 0.7
    assert chosen.contiguous_fraction > rcm.contiguous_fraction + 0.2
    assert chosen.bandwidth < rcm.bandwidth


@needs_kernel
def test_the_bandwidth_order_is_a_permutation_that_narrows_the_band():
    op, _, _ = _case(turing.periodic_grid(20, 20, 10.0, 10.0))
    order = np.asarray(op.order)
    assert sorted(order.tolist()) == list(range(op.n_nodes))
    nbr = np.asarray(op.nbr)
    inv = np.empty_like(order)
    inv[order] = np.arange(len(order))
    natural = np.abs(nbr - np.arange(nbr.shape[1])[None]).max()
    ordered = np.abs(inv[nbr] - inv[None]).max()
    assert ordered < natural / 4  # the periodic wrap makes the natural band N − 20 wide


@needs_kernel
def test_simulate_uses_the_kernel_and_agrees_with_jax():
    op, dt, _ = _case(mesh.closed_tube(20.0, 5.0, 12, caps="flat"))
    runs = {k: turing.simulate(op, KIN, scheme="explicit", dt=dt, t_max=300 * dt, chunk=100,
                               kernel=k) for k in ("jax", "native", "auto")}
    ref = runs["jax"]
    for k in ("native", "auto"):
        assert runs[k].steps == ref.steps == 300
        assert np.max(np.abs(runs[k].U - ref.U)) < 1e-12 * np.max(np.abs(ref.U))
        assert abs(runs[k].residual - ref.residual) < 1e-9 * ref.residual


def test_bad_inputs_get_clear_errors():
    op, dt, x0 = _case(turing.periodic_grid(6, 6, 6.0, 6.0))
    with pytest.raises(ValueError, match="dt must be > 0"):
        turing.prepare_explicit(op, KIN, 0.0)
    with pytest.raises(ValueError, match="levels must be 0 \\(auto\\) … 16"):
        turing.prepare_explicit(op, KIN, dt, levels=17)
    with pytest.raises(ValueError, match="order must be a permutation of the 36 nodes"):
        turing.prepare_explicit(op, KIN, dt, order=np.zeros(36, int))
    with pytest.raises(ValueError, match="kernel must be one of"):
        turing.simulate(op, KIN, scheme="explicit", t_max=dt, kernel="fortran")
    if turing.native_status()[0]:
        blocked = turing.prepare_explicit(op, KIN, dt)
        with pytest.raises(ValueError, match="need steps ≥ 1"):
            turing.explicit_steps(blocked, x0, 0)
        with pytest.raises(ValueError, match=r"x must have shape \(2, 36\)"):
            turing.explicit_steps(blocked, x0[:, :5], 3)
        # A layout whose reads leave the band or the rows: refused, not misread.
        far = eqx.tree_at(lambda b: b.gather_col, blocked,
                          blocked.gather_col.at[0, 0, 0].set(1000))
        with pytest.raises(Exception, match="a read lies outside the rows or beyond the band"):
            turing.explicit_steps(far, x0, 3)[0].block_until_ready()
        wild = eqx.tree_at(lambda b: b.gather_index, blocked, blocked.gather_index.at[0].set(99))
        with pytest.raises(Exception, match="gather index out of range"):
            turing.explicit_steps(wild, x0, 3)[0].block_until_ready()


def test_without_the_kernel_auto_falls_back_and_native_says_why(monkeypatch):
    monkeypatch.setattr(native, "_load", lambda source, targets: (False, "no C++ compiler found"))
    monkeypatch.setattr(native, "_warned", set())
    with pytest.warns(RuntimeWarning, match="reaction–diffusion kernel.*no C\\+\\+ compiler"):
        assert not _native.use_kernel("auto", "simulate")
    with pytest.raises(ValueError, match="kernel='native' needs the compiled kernel.*no C\\+\\+"):
        _native.use_kernel("native", "simulate")
    op, dt, _ = _case(turing.periodic_grid(6, 6, 6.0, 6.0))
    with pytest.warns(RuntimeWarning):
        monkeypatch.setattr(native, "_warned", set())
        res = turing.simulate(op, KIN, scheme="explicit", dt=dt, t_max=5 * dt)
    assert res.steps == 5 and np.all(np.isfinite(res.U))
