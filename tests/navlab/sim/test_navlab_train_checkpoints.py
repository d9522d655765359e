"""navlab.sim.checkpoints: exact round trip, content hash, refusal of another network or config."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from navlab.sim.checkpoints import load_checkpoint, read_checkpoint_meta, save_checkpoint
from navlab.sim.nets import NetworkSpec, make_network
from navlab.sim.errors import CheckpointError, CheckpointMismatchError

SPEC = NetworkSpec(hidden=(8, 4))


def _state(spec=SPEC, seed=0):
    params = make_network(spec).init(jax.random.PRNGKey(seed))
    opt = optax.adam(1e-3)
    opt_state = opt.init(params)
    grads = jax.tree_util.tree_map(jnp.ones_like, params)
    _, opt_state = opt.update(grads, opt_state, params)
    return {"params": params, "opt": opt_state, "step": jnp.array(7, jnp.int32)}


@pytest.mark.slow
def test_round_trip_exact(tmp_path):
    state = _state()
    digest = save_checkpoint(tmp_path / "c.npz", state, kind="bc", network=SPEC, config={"lr": 1e-3},
                             metrics={"val_loss": 0.25})
    ck = load_checkpoint(tmp_path / "c.npz", _state(seed=1), kind="bc", network=SPEC, config={"lr": 1e-3})
    assert ck.sha256 == digest and len(digest) == 64
    assert ck.metrics == {"val_loss": 0.25}
    assert jax.tree_util.tree_structure(ck.state) == jax.tree_util.tree_structure(state)
    for a, b in zip(jax.tree_util.tree_leaves(ck.state), jax.tree_util.tree_leaves(state)):
        assert a.dtype == b.dtype
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    meta = read_checkpoint_meta(tmp_path / "c.npz")
    assert meta["network"]["hidden"] == [8, 4] and meta["sha256"] == digest


def test_same_content_same_hash(tmp_path):
    a = save_checkpoint(tmp_path / "a.npz", _state(), kind="bc", network=SPEC, config={})
    b = save_checkpoint(tmp_path / "b.npz", _state(), kind="bc", network=SPEC, config={})
    c = save_checkpoint(tmp_path / "c.npz", _state(seed=2), kind="bc", network=SPEC, config={})
    assert a == b != c


def test_checkpoint_from_another_network_is_refused(tmp_path):
    save_checkpoint(tmp_path / "c.npz", _state(), kind="bc", network=SPEC, config={})
    other = NetworkSpec(hidden=(16, 4))
    with pytest.raises(CheckpointMismatchError) as err:
        load_checkpoint(tmp_path / "c.npz", _state(other), kind="bc", network=other)
    msg = str(err.value)
    assert "network.hidden: checkpoint has [8, 4], expected [16, 4]" in msg
    assert "read_checkpoint_meta" in msg
    # without the spec, the shapes alone give it away
    with pytest.raises(CheckpointMismatchError, match="parameter"):
        load_checkpoint(tmp_path / "c.npz", _state(other))


def test_wrong_kind_and_config_refused(tmp_path):
    save_checkpoint(tmp_path / "c.npz", _state(), kind="bc", network=SPEC, config={"lr": 1e-3})
    with pytest.raises(CheckpointMismatchError, match="kind"):
        load_checkpoint(tmp_path / "c.npz", _state(), kind="iql")
    with pytest.raises(CheckpointMismatchError, match="config.lr"):
        load_checkpoint(tmp_path / "c.npz", _state(), config={"lr": 5e-3})


def test_corrupted_and_missing(tmp_path):
    path = tmp_path / "c.npz"
    save_checkpoint(path, _state(), kind="bc", network=SPEC, config={})
    import io
    with np.load(path) as z:
        entries = {k: z[k] for k in z.files}
    entries["leaf_00000"] = entries["leaf_00000"] + 1.0
    buf = io.BytesIO()
    np.savez(buf, **entries)
    path.write_bytes(buf.getvalue())
    with pytest.raises(CheckpointError, match="sha256"):
        load_checkpoint(path, _state())
    with pytest.raises(CheckpointError, match="does not exist"):
        load_checkpoint(tmp_path / "nope.npz", _state())
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(CheckpointError, match="not a readable"):
        load_checkpoint(tmp_path / "junk.npz", _state())


def test_dataclass_config_serialised(tmp_path):
    @dataclasses.dataclass(frozen=True)
    class Cfg:
        network: NetworkSpec = SPEC
        clip: tuple = (0.0, 5.0)

    save_checkpoint(tmp_path / "c.npz", _state(), kind="x", network=SPEC, config=Cfg())
    load_checkpoint(tmp_path / "c.npz", _state(), config=Cfg())
    with pytest.raises(CheckpointMismatchError, match="config.clip"):
        load_checkpoint(tmp_path / "c.npz", _state(), config=Cfg(clip=(0.0, 4.0)))
