"""Checkpoint/resume: pytree round trip bit for bit, resumed optimisation identical to the
uninterrupted one, clear errors for corrupted or mismatched checkpoints."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmorph.optim import (
    GCMMA,
    CheckpointError,
    Stopping,
    load_metadata,
    load_pytree,
    minimize,
    run_host,
    save_pytree,
    tree_signature,
)
from test_mma import beam, beam_constraint, beam_objective

X0 = jnp.full(5, 5.0)


def _tree():
    return {"a": jnp.arange(6, dtype=jnp.float64).reshape(2, 3) / 7.0,
            "b": (jnp.asarray(3, jnp.int32), jnp.array([True, False])),
            "c": jnp.array([jnp.nan, jnp.inf, -0.0])}


def test_round_trip_bit_exact(tmp_path):
    tree = _tree()
    p = save_pytree(tmp_path / "t.npz", tree, {"iteration": 7})
    back, meta = load_pytree(p, tree)
    assert meta == {"iteration": 7} and load_metadata(p) == meta
    for x, y in zip(jax.tree.leaves(tree), jax.tree.leaves(back)):
        assert x.dtype == y.dtype and x.shape == y.shape
        assert np.asarray(x).tobytes() == np.asarray(y).tobytes()
    # a ShapeDtypeStruct template works too (no computation needed to resume)
    back2, _ = load_pytree(p, jax.eval_shape(lambda: tree))
    assert jax.tree.structure(back2) == jax.tree.structure(tree)
    # the file is a plain npz readable without pickle
    with np.load(p, allow_pickle=False) as z:
        assert json.loads(str(z["__signature__"])) == tree_signature(tree)


def test_corrupted_and_mismatched(tmp_path):
    tree = _tree()
    p = save_pytree(tmp_path / "t.npz", tree)
    # mismatched structure / shape / dtype
    with pytest.raises(CheckpointError, match="arrays"):
        load_pytree(p, {"a": tree["a"]})
    with pytest.raises(CheckpointError, match=r"\['a'\].*shape \[2, 3\].*expected shape \[3, 2\]"):
        load_pytree(p, {**tree, "a": jnp.zeros((3, 2))})
    with pytest.raises(CheckpointError, match="float32"):
        load_pytree(p, {**tree, "c": jnp.zeros(3, jnp.float32)})
    # a flipped byte in the payload: checksum (or zip CRC) failure, never silent
    raw = bytearray(p.read_bytes())
    with np.load(p) as z:
        needle = np.asarray(z["leaf_00000"]).tobytes()
    i = raw.find(needle)
    assert i > 0
    raw[i + 9] ^= 0xFF
    bad = tmp_path / "bad.npz"
    bad.write_bytes(bytes(raw))
    with pytest.raises(CheckpointError, match="corrupted"):
        load_pytree(bad, tree)
    # truncated file
    bad.write_bytes(p.read_bytes()[:200])
    with pytest.raises(CheckpointError, match="corrupted"):
        load_pytree(bad, tree)
    with pytest.raises(CheckpointError, match="does not exist"):
        load_pytree(tmp_path / "missing.npz", tree)
    # a valid npz that is not a checkpoint
    np.savez(tmp_path / "plain.npz", a=np.zeros(3))
    with pytest.raises(CheckpointError, match="not a jaxmorph checkpoint"):
        load_pytree(tmp_path / "plain.npz", tree)
    with pytest.raises(CheckpointError, match="not an array"):
        save_pytree(tmp_path / "x.npz", {"f": lambda: 0})


class _Crash(Exception):
    pass


def test_resume_reproduces_iterates_bit_for_bit(tmp_path):
    opt, stop = GCMMA(), Stopping(max_iter=12, kkt_tol=0.0)
    full = run_host(opt, beam, X0, 1.0, 10.0, stop)
    ck = tmp_path / "state.npz"

    def crash_at_7(s):
        if int(s.iteration) == 7:
            raise _Crash  # killed after the checkpoint at iteration 6, before the next one

    with pytest.raises(_Crash):
        run_host(opt, beam, X0, 1.0, 10.0, stop, callback=crash_at_7, checkpoint=ck,
                 checkpoint_every=3)
    assert load_metadata(ck)["iteration"] == 6
    resumed = run_host(opt, beam, X0, 1.0, 10.0, stop, checkpoint=ck, checkpoint_every=3,
                       resume=True)
    assert int(resumed.iterations) == 12
    for a, b in zip(jax.tree.leaves(full.state), jax.tree.leaves(resumed.state)):
        assert np.asarray(a).tobytes() == np.asarray(b).tobytes()
    assert load_metadata(ck)["iteration"] == 12


def test_resume_with_a_larger_budget_continues_the_run(tmp_path):
    # 5 iterations with max_iter 5, then resumed with max_iter 12: the same iterates as one
    # uninterrupted 12-iteration run, and the history keeps the first 5 records
    opt = GCMMA()
    full = run_host(opt, beam, X0, 1.0, 10.0, Stopping(max_iter=12, kkt_tol=0.0))
    ck = tmp_path / "state.npz"
    first = run_host(opt, beam, X0, 1.0, 10.0, Stopping(max_iter=5, kkt_tol=0.0),
                     checkpoint=ck, checkpoint_every=1)
    assert first.state.history.f.shape == (6,)
    more = run_host(opt, beam, X0, 1.0, 10.0, Stopping(max_iter=12, kkt_tol=0.0),
                    checkpoint=ck, checkpoint_every=1, resume=True)
    assert int(more.iterations) == 12 and more.state.history.f.shape == (13,)
    assert np.asarray(more.state.x).tobytes() == np.asarray(full.state.x).tobytes()
    np.testing.assert_array_equal(more.state.history.f, full.state.history.f)


def test_resume_rejects_other_problem(tmp_path):
    ck = tmp_path / "state.npz"
    minimize(beam_objective, X0, 1.0, 10.0, constraints=beam_constraint, method="mma",
             max_iter=3, loop="host", checkpoint=ck, checkpoint_every=1)
    # same file, other method (different state structure) or other size: clear error
    with pytest.raises(CheckpointError, match="does not match"):
        minimize(beam_objective, X0, 1.0, 10.0, constraints=beam_constraint, method="adam",
                 max_iter=3, loop="host", checkpoint=ck, resume=True)
    with pytest.raises(CheckpointError, match="does not match"):
        minimize(jnp.sum, jnp.full(4, 5.0), 1.0, 10.0,
                 constraints=lambda x: jnp.sum(1.0 / x**3, keepdims=True) - 1.0,
                 max_iter=3, loop="host", checkpoint=ck, resume=True)


def test_malformed_signature_is_a_checkpoint_error_not_a_key_error(tmp_path):
    # a hand-edited or foreign file whose signature lacks `leaves` (or is not JSON) must give a
    # CheckpointError naming the field, never a bare KeyError / JSONDecodeError
    tree = _tree()
    p = save_pytree(tmp_path / "t.npz", tree)
    with np.load(p) as z:
        data = {k: z[k] for k in z.files}
    sig = json.loads(str(data["__signature__"]))
    del sig["leaves"]
    bad = tmp_path / "noleaves.npz"
    np.savez(bad, **{**data, "__signature__": np.asarray(json.dumps(sig))})
    with pytest.raises(CheckpointError, match="signature lacks leaves"):
        load_pytree(bad, tree)
    with pytest.raises(CheckpointError, match="signature lacks leaves"):
        load_metadata(bad)
    np.savez(bad, **{**data, "__signature__": np.asarray("{not json")})
    with pytest.raises(CheckpointError, match="signature is not valid JSON"):
        load_pytree(bad, tree)
    np.savez(bad, **{**data, "__signature__": np.asarray(json.dumps({**sig, "leaves": [1, 2]}))})
    with pytest.raises(CheckpointError, match="'leaves' must be a list"):
        load_pytree(bad, tree)


def test_run_host_stores_extra_metadata(tmp_path):
    ck = tmp_path / "state.npz"
    run_host(GCMMA(), beam, X0, 1.0, 10.0, Stopping(max_iter=2, kkt_tol=0.0), checkpoint=ck,
             checkpoint_every=1, metadata={"problem_signature": {"hash": "abc"}})
    meta = load_metadata(ck)
    assert meta["problem_signature"] == {"hash": "abc"} and meta["iteration"] == 2
    # written atomically: no temporary file is left beside it
    assert sorted(x.name for x in tmp_path.iterdir()) == ["state.npz"]
