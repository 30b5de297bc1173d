"""xsrl_jax.training.checkpoint: real Orbax checkpoints on CPU (no mocks)."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import textwrap
import time

import flax.linen as nn
import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from xsrl_jax.training.checkpoint import Checkpointer, CheckpointError


class MLP(nn.Module):
    @nn.compact
    def __call__(self, x):
        x = nn.relu(nn.Dense(8)(x))
        return nn.Dense(2)(x)


@flax.struct.dataclass
class TrainState:
    params: dict
    opt_state: optax.OptState
    key: jax.Array  # raw uint32 PRNGKey
    typed_key: jax.Array  # new-style typed key
    step: int  # python int counter
    updates: jax.Array  # jax int32 counter
    obs_stats: np.ndarray  # numpy array
    bf16: jax.Array


TX = optax.adam(1e-2)


def make_state(seed: int) -> TrainState:
    params = MLP().init(jax.random.PRNGKey(seed), jnp.ones((1, 3)))
    return TrainState(
        params=params,
        opt_state=TX.init(params),
        key=jax.random.PRNGKey(seed + 100),
        typed_key=jax.random.key(seed + 200),
        step=0,
        updates=jnp.asarray(0, jnp.int32),
        obs_stats=np.zeros((2, 3), np.float64),
        bf16=jnp.zeros((4,), jnp.bfloat16),
    )


@jax.jit
def train_step(s: TrainState) -> TrainState:
    key, sub = jax.random.split(s.key)
    tkey, tsub = jax.random.split(s.typed_key)
    x = jax.random.normal(sub, (16, 3)) + jax.random.uniform(tsub, (16, 3))

    def loss(p):
        return jnp.mean(MLP().apply(p, x) ** 2)

    grads = jax.grad(loss)(s.params)
    upd, opt_state = TX.update(grads, s.opt_state, s.params)
    return s.replace(
        params=optax.apply_updates(s.params, upd), opt_state=opt_state, key=key, typed_key=tkey,
        updates=s.updates + 1, bf16=s.bf16 + jnp.asarray(0.1, jnp.bfloat16),
    )


def trained_state() -> TrainState:
    s = make_state(0)
    for i in range(3):
        s = train_step(s).replace(step=i + 1)
    return s.replace(obs_stats=np.random.default_rng(0).normal(size=(2, 3)))


def leaf_bytes(x):
    if isinstance(x, jax.Array) and jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
        return ("key", str(x.dtype), np.asarray(jax.random.key_data(x)).tobytes())
    if isinstance(x, (int, float, bool)):
        return (type(x).__name__, x)
    a = np.asarray(x)
    return (str(a.dtype), a.shape, a.tobytes())


def assert_bit_identical(a, b):
    assert jax.tree_util.tree_structure(a) == jax.tree_util.tree_structure(b)
    la = jax.tree_util.tree_flatten_with_path(a)[0]
    lb = jax.tree.leaves(b)
    for (path, x), y in zip(la, lb):
        assert type(x) is type(y) or (isinstance(x, jax.Array) and isinstance(y, jax.Array)), jax.tree_util.keystr(path)
        assert leaf_bytes(x) == leaf_bytes(y), jax.tree_util.keystr(path)


def data_files(step_dir: str) -> list[str]:
    """The Orbax/TensorStore array data files of a step directory, largest first."""
    out = []
    for root, _, files in os.walk(os.path.join(step_dir, "state")):
        if os.path.basename(root) == "d":
            out += [os.path.join(root, f) for f in files]
    return sorted(out, key=os.path.getsize, reverse=True)


# ---------------------------------------------------------------------------- round trip


def test_round_trip_bit_identical_and_resume_continues(tmp_path):
    state = trained_state()
    assert int(state.opt_state[0].count) == 3
    ck = Checkpointer(str(tmp_path / "ckpt"))
    ck.save(3, state, {"epoch": 1})
    restored, meta = ck.restore(make_state(7))  # template with different values
    ck.close()

    assert type(restored) is TrainState
    assert meta == {"epoch": 1}
    assert_bit_identical(state, restored)
    assert isinstance(restored.step, int) and restored.step == 3
    assert isinstance(restored.obs_stats, np.ndarray) and restored.obs_stats.dtype == np.float64
    assert jax.dtypes.issubdtype(restored.typed_key.dtype, jax.dtypes.prng_key)
    assert restored.typed_key.dtype == state.typed_key.dtype
    assert restored.bf16.dtype == jnp.bfloat16
    # a resumed run continues bit-for-bit
    assert_bit_identical(train_step(train_step(state)), train_step(train_step(restored)))


def test_restored_leaves_are_committed_as_the_template_so_jit_does_not_recompile(tmp_path, lowered):
    """A jit's outputs from uncommitted inputs are uncommitted, and whether an argument is committed is part of a
    jitted function's cache key: a resumed run must hit the compiled epoch of the uninterrupted one."""
    def init(seed):
        st = make_state(seed)
        return {"params": st.params, "opt_state": st.opt_state, "key": st.key, "typed_key": st.typed_key,
                "updates": st.updates}

    state = jax.jit(init, static_argnums=0)(0)
    step = jax.jit(lambda st: {**st, "key": jax.random.split(st["key"])[0], "updates": st["updates"] + 1,
                               "typed_key": jax.random.split(st["typed_key"])[0]})
    ck = Checkpointer(str(tmp_path))
    ck.save(1, step(state), {})
    restored, _ = ck.restore(state)
    committed = lambda t: [x.committed for x in jax.tree.leaves(t)]  # noqa: E731
    assert committed(restored) == committed(state) and not any(committed(state))
    step(step(state))
    with lowered() as names:
        step(restored)
    assert names == []  # the restored state hits the compiled program: same avals, shardings and commitment
    assert jax.dtypes.issubdtype(restored["typed_key"].dtype, jax.dtypes.prng_key)
    assert_bit_identical(step(state), restored)
    placed = jax.device_put(state, jax.devices()[0])  # a committed template restores committed
    assert all(committed(ck.restore(placed)[0]))


def test_python_scalar_vs_array_counter(tmp_path):
    """A counter saved as a jax array restores into a python-int template leaf (and vice versa)."""
    ck = Checkpointer(str(tmp_path))
    ck.save(1, {"n": jnp.asarray(41, jnp.int32), "m": 5}, {})
    out, _ = ck.restore({"n": 0, "m": jnp.asarray(0, jnp.int32)})
    assert isinstance(out["n"], int) and out["n"] == 41
    assert isinstance(out["m"], jax.Array) and out["m"].dtype == jnp.int32 and int(out["m"]) == 5
    with pytest.raises(CheckpointError, match=r"\['n'\].*python float"):
        ck.restore({"n": 0.0, "m": 0})


def test_zero_size_leaves(tmp_path):
    """Orbax refuses zero-size arrays; they are kept as shape/dtype only."""
    ck = Checkpointer(str(tmp_path))
    state = {"e": jnp.zeros((0, 3)), "n": np.zeros((2, 0), np.int32), "x": jnp.arange(4.0)}
    ck.save(1, state, {})
    out, _ = ck.restore({"e": jnp.ones((0, 3)), "n": np.ones((2, 0), np.int32), "x": jnp.zeros(4)})
    assert_bit_identical(state, out)
    ck.save(2, {"e": jnp.zeros((0,))}, {})
    out, _ = ck.restore({"e": jnp.zeros((0,))})
    assert out["e"].shape == (0,)
    with pytest.raises(CheckpointError, match=r"\['e'\].*\(0,\).*\(1,\)"):
        ck.restore({"e": jnp.zeros((1,))})


# ---------------------------------------------------------------------------- steps / retention / meta


def test_latest_step_all_steps_max_to_keep(tmp_path):
    d = str(tmp_path / "ckpt")
    ck = Checkpointer(d, max_to_keep=3)
    assert ck.latest_step() is None and ck.all_steps() == []
    for step in [0, 10, 20, 30, 40]:
        ck.save(step, {"x": jnp.full((3,), step, jnp.float32)}, {"step": step})
        assert ck.latest_step() == step
    assert ck.all_steps() == [20, 30, 40]
    assert sorted(os.listdir(d)) == ["20", "30", "40"]  # no tmp/trash left behind
    # a fresh Checkpointer (a restarted process) sees the same steps
    ck2 = Checkpointer(d, max_to_keep=3)
    assert ck2.latest_step() == 40
    x, meta = ck2.restore({"x": jnp.zeros((3,), jnp.float32)})
    assert meta == {"step": 40} and np.all(np.asarray(x["x"]) == 40)
    x, meta = ck2.restore({"x": jnp.zeros((3,), jnp.float32)}, step=20)
    assert meta == {"step": 20} and np.all(np.asarray(x["x"]) == 20)
    with pytest.raises(CheckpointError, match=r"no checkpoint in .*ckpt.* step 0"):
        ck2.restore({"x": jnp.zeros((3,), jnp.float32)}, step=0)
    # re-saving an existing step replaces it
    ck2.save(30, {"x": jnp.full((3,), -1, jnp.float32)}, {"again": True})
    x, meta = ck2.restore({"x": jnp.zeros((3,), jnp.float32)}, step=30)
    assert meta == {"again": True} and np.all(np.asarray(x["x"]) == -1)
    assert ck2.all_steps() == [20, 30, 40]


def test_meta_round_trip_exact(tmp_path):
    meta = {
        "config": {"lr": 0.001, "layers": [64, 64], "name": "xsrl-ünïcode", "use_bn": False, "extra": None},
        "int": 3, "float_int": 2.0, "big": 2**62, "neg": -1.5e-300, "nan": float("nan"), "inf": float("inf"),
        "list_of_dicts": [{"a": 1}, {"b": [True, None]}], "empty": {},
    }
    ck = Checkpointer(str(tmp_path))
    ck.save(5, {"w": jnp.ones(2)}, meta)
    _, got = ck.restore({"w": jnp.zeros(2)})
    assert type(got["float_int"]) is float and type(got["int"]) is int and type(got["big"]) is int
    assert math.isnan(got.pop("nan")) and math.isnan(meta.pop("nan"))
    assert got == meta


def test_read_meta_without_the_arrays(tmp_path):
    ck = Checkpointer(str(tmp_path / "c"))
    with pytest.raises(CheckpointError, match="no checkpoint in"):
        ck.read_meta()
    ck.save(1, {"w": jnp.ones(2)}, {"epoch": 1})
    ck.save(2, {"w": jnp.ones(2)}, {"epoch": 2})
    assert ck.read_meta() == {"epoch": 2} and ck.read_meta(1) == {"epoch": 1}
    with pytest.raises(CheckpointError, match=r"for step 7 \(available steps: \[1, 2\]\)"):
        ck.read_meta(7)
    with open(os.path.join(tmp_path, "c", "2", "meta.json"), "w") as f:
        f.write('{"epoch": 3}')  # a tampered meta is refused, as by restore
    with pytest.raises(CheckpointError, match=r"step 2 .*corrupt: checksum mismatch in file meta.json"):
        ck.read_meta()


def test_meta_not_json_rejected_and_nothing_written(tmp_path):
    ck = Checkpointer(str(tmp_path / "c"))
    for bad in [{"t": (1, 2)}, {1: "int key"}, {"a": np.float32(1.0)}, {"o": object()}]:
        with pytest.raises(CheckpointError, match=r"step 1 in .*c.*JSON"):
            ck.save(1, {"w": jnp.ones(2)}, bad)
    assert ck.all_steps() == []


# ---------------------------------------------------------------------------- failures


def test_missing_directory_or_empty(tmp_path):
    missing = str(tmp_path / "nope")
    ck = Checkpointer(missing)
    with pytest.raises(CheckpointError, match=r"no checkpoint in .*nope"):
        ck.restore({"w": jnp.zeros(2)})
    with pytest.raises(CheckpointError, match=r"no checkpoint in .*nope"):
        ck.restore({"w": jnp.zeros(2)}, step=3)
    assert not os.path.exists(missing)  # restoring does not create the directory
    os.makedirs(missing)
    with pytest.raises(CheckpointError, match=r"no checkpoint in .*nope"):
        ck.restore({"w": jnp.zeros(2)})


def _truncate(path):
    with open(path, "r+b") as f:
        f.truncate(os.path.getsize(path) // 2)


def _garble(path):
    """Same size, a few bytes flipped in the middle: TensorStore alone restores this silently."""
    with open(path, "r+b") as f:
        n = os.path.getsize(path)
        f.seek(n // 2)
        chunk = f.read(8)
        f.seek(n // 2)
        f.write(bytes(b ^ 0x5A for b in chunk))


@pytest.mark.parametrize(
    "damage",
    ["truncate_data", "garble_data", "delete_data", "delete_meta", "delete_orbax_metadata", "garble_manifest",
     "garble_meta"],
)
def test_corrupt_checkpoint_raises(tmp_path, damage):
    d = str(tmp_path / "ckpt")
    state = trained_state()
    ck = Checkpointer(d)
    ck.save(1, state, {"ok": 1})
    ck.save(2, state, {"ok": 2})
    step_dir = os.path.join(d, "2")
    if damage == "truncate_data":
        _truncate(data_files(step_dir)[0])
    elif damage == "garble_data":
        _garble(data_files(step_dir)[0])
    elif damage == "delete_data":
        os.remove(data_files(step_dir)[0])
    elif damage == "delete_meta":
        os.remove(os.path.join(step_dir, "meta.json"))
    elif damage == "delete_orbax_metadata":
        os.remove(os.path.join(step_dir, "state", "_METADATA"))
    elif damage == "garble_manifest":
        _garble(os.path.join(step_dir, "manifest.json"))
    elif damage == "garble_meta":
        with open(os.path.join(step_dir, "meta.json"), "w") as f:
            f.write('{"ok": 3}')
    assert ck.latest_step() == 2
    with pytest.raises(CheckpointError, match="corrupt") as ei:
        ck.restore(make_state(0))  # latest: no silent fallback to step 1 nor a fresh start
    assert d in str(ei.value) and "step 2" in str(ei.value)
    # the older checkpoint is still usable, explicitly
    restored, meta = ck.restore(make_state(0), step=1)
    assert meta == {"ok": 1}
    assert_bit_identical(state, restored)


def test_incompatible_template(tmp_path):
    ck = Checkpointer(str(tmp_path / "ckpt"))
    ck.save(4, make_state(0), {})
    good = make_state(1)

    # a leaf with another shape
    p = jax.tree_util.tree_map(lambda x: x, good.params)
    p["params"]["Dense_0"]["kernel"] = jnp.zeros((3, 16))
    with pytest.raises(CheckpointError) as ei:
        ck.restore(good.replace(params=p))
    msg = str(ei.value)
    assert "['Dense_0']['kernel']" in msg and "(3, 8)" in msg and "(3, 16)" in msg and "step 4" in msg

    # another dtype
    with pytest.raises(CheckpointError, match=r"\.obs_stats.*float64.*float32"):
        ck.restore(good.replace(obs_stats=np.zeros((2, 3), np.float32)))
    # a raw key where a typed key was saved
    with pytest.raises(CheckpointError, match=r"\.typed_key.*key<fry>.*uint32"):
        ck.restore(good.replace(typed_key=jax.random.PRNGKey(0)))
    # another tree structure
    p2 = dict(good.params["params"])
    p2["Dense_2"] = {"bias": jnp.zeros(2)}
    with pytest.raises(CheckpointError, match=r"structure.*Dense_2"):
        ck.restore(good.replace(params={"params": p2}))
    with pytest.raises(CheckpointError, match="structure"):
        ck.restore({"w": jnp.zeros(2)})


def test_partial_and_temporary_dirs_ignored(tmp_path):
    d = str(tmp_path / "ckpt")
    ck = Checkpointer(d)
    ck.save(5, {"w": jnp.arange(3.0)}, {"s": 5})
    # a process that is gone (its pid is named in the temporary dir)
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale_tmp = os.path.join(d, f".tmp-9-{dead.pid}-0123abcd")
    os.makedirs(os.path.join(stale_tmp, "state"))
    open(os.path.join(stale_tmp, "meta.json"), "w").write("{}")
    # a digit-named step dir without manifest (not committed) and an orbax-style tmp dir
    os.makedirs(os.path.join(d, "8", "state", "d"))
    open(os.path.join(d, "8", "meta.json"), "w").write('{"s": 8}')
    os.makedirs(os.path.join(d, "7.orbax-checkpoint-tmp-1234567"))

    ck2 = Checkpointer(d)
    assert ck2.all_steps() == [5] and ck2.latest_step() == 5
    w, meta = ck2.restore({"w": jnp.zeros(3)})
    assert meta == {"s": 5} and np.array_equal(np.asarray(w["w"]), np.arange(3.0))
    with pytest.raises(CheckpointError, match=r"step 8 .*(corrupt|incomplete)"):
        ck2.restore({"w": jnp.zeros(3)}, step=8)
    ck2.save(6, {"w": jnp.arange(3.0) + 1}, {"s": 6})
    assert not os.path.exists(stale_tmp)  # stale temporary dir of a dead process cleaned up by the next save
    assert ck2.all_steps() == [5, 6]


_KILL_CHILD = textwrap.dedent(
    """
    import sys, jax.numpy as jnp
    from xsrl_jax.training.checkpoint import Checkpointer
    ck = Checkpointer(sys.argv[1], max_to_keep=2)
    step = 0
    while True:
        step += 1
        ck.save(step, {"a": jnp.full((512, 1024), step, jnp.float32), "b": jnp.arange(step)}, {"step": step})
        print(step, flush=True)
    """
)


@pytest.mark.parametrize("delay", [0.0, 0.05, 0.12])
def test_killed_during_save_leaves_usable_checkpoint(tmp_path, delay):
    """SIGKILL a process that saves in a loop: the latest committed checkpoint restores, consistent."""
    d = str(tmp_path / "ckpt")
    proc = subprocess.Popen([sys.executable, "-c", _KILL_CHILD, d], stdout=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()  # first save completed
        assert line.strip() == "1"
        time.sleep(delay)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    ck = Checkpointer(d, max_to_keep=2)
    step = ck.latest_step()
    assert step is not None and step >= 1
    out, meta = ck.restore({"a": jnp.zeros((512, 1024), jnp.float32), "b": jnp.zeros((step,), jnp.int32)})
    assert meta == {"step": step}
    assert np.all(np.asarray(out["a"]) == step) and np.array_equal(np.asarray(out["b"]), np.arange(step))
