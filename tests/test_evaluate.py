"""Test datasets on disk (xsrl_jax/eval/testsets.py): runs started together share one file, made once (CPU)."""

from __future__ import annotations

import os
import threading
import time

import numpy as np
import pytest

from xsrl_jax.eval import testsets


def test_runs_started_together_make_the_test_set_once(tmp_path, monkeypatch):
    calls = []

    def slow_make(name, options=None, seed=testsets.TESTSET_SEED):
        calls.append(name)
        time.sleep(0.5)  # long enough for the other runs to find the file missing and wait for it
        return {"observations": np.full((3, 9, 64, 64), len(calls), np.uint8), "actions": np.zeros((2, 1), np.float32),
                "measures": np.zeros((3, 5), np.float32), "env": np.asarray(name), "seed": np.asarray(0)}

    monkeypatch.setattr(testsets, "make_testset", slow_make)
    out, errors = [None] * 4, []

    def load(i):
        try:
            out[i] = testsets.load_or_make_testset("pendulum", str(tmp_path / "testsets"))
        except Exception as e:  # noqa: BLE001
            errors.append(e)

    threads = [threading.Thread(target=load, args=(i,)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors and calls == ["pendulum"]
    for o in out:
        np.testing.assert_array_equal(o["observations"], out[0]["observations"])
    assert sorted(os.listdir(tmp_path / "testsets")) == ["testset_pendulum.npz", "testset_pendulum.npz.lock"]
    # a file of another env under this name is refused, not used
    os.replace(tmp_path / "testsets" / "testset_pendulum.npz", tmp_path / "testsets" / "testset_cheetah.npz")
    with pytest.raises(ValueError, match="not a test set of 'cheetah'"):
        testsets.load_or_make_testset("cheetah", str(tmp_path / "testsets"))


def test_xsrl_states_follow_phi_as_training_runs_it():
    """Row 0 is the reset state phi(o_0, 0, 0), row t+1 = phi(o_t, s_t, a_t) (spec 3.1, 6.3); the codes of an
    encoder are its output on each observation."""
    import jax
    import jax.numpy as jnp

    from xsrl_jax.algos import xsrl

    cfg = xsrl.XSRLConfig(num_envs=2, pi_batch_size=8, min_pi_update=32, epoch_steps=64)
    spec = xsrl.Spec(n_stack=3, action_dim=1)
    nets = xsrl.make_nets(cfg, spec)
    rng = np.random.default_rng(0)
    obs = jnp.asarray(rng.integers(0, 256, (5, 9, 64, 64), dtype=np.uint8))
    acts = jnp.asarray(rng.uniform(-1, 1, (4, 1)).astype(np.float32))

    @jax.jit
    def both(key):
        k = jax.random.split(key, 3)  # phi only: the three networks of xsrl.init
        phi = {"alpha": nets.alpha.init(k[0], jnp.zeros((1, 64, 64, 9))),
               "beta": nets.beta.init(k[1], jnp.zeros((1, 21))), "gamma": nets.gamma.init(k[2], jnp.zeros((1, 51)))}
        o = xsrl.pixels_to_input(obs)
        s = xsrl.phi_apply(nets, phi, o[:1], jnp.zeros((1, 20)), jnp.zeros((1, 1)))
        want = [s[0]]
        for t in range(4):
            s = xsrl.phi_apply(nets, phi, o[t:t + 1], s, acts[t:t + 1])
            want.append(s[0])
        codes = testsets.encoder_codes(nets.alpha, phi["alpha"], obs)
        states = testsets.xsrl_states(nets, cfg, phi, obs, acts)
        return states, jnp.stack(want), codes, nets.alpha.apply(phi["alpha"], o)

    states, want, codes, alpha = both(jax.random.PRNGKey(0))
    assert states.shape == (5, 20)
    np.testing.assert_allclose(states, want, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(codes, alpha, rtol=1e-6)
    assert testsets.measure_names({"env": np.asarray("pendulum"), "measures": np.zeros((3, 5))})[2] == "cos_theta"
    assert testsets.measure_names({"env": np.asarray("other"), "measures": np.zeros((3, 2))}) == ["0", "1"]
