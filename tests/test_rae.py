"""RAE baseline (spec 5): the loss and the decoder's coupled weight decay, the CLI (RAE-explor with a saved
ground-truth SAC policy), and the encoder as a transfer representation (CPU)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from xsrl_jax.algos import rae
from xsrl_jax.training import train_rae
from xsrl_jax.transfer import representations
from xsrl_jax.transfer import sac
from xsrl_jax.transfer import run as transfer
from xsrl_jax.algos import xsrl
from xsrl_jax.algos import xsrl_epoch
from xsrl_jax.training.runlog import read_metrics

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


class _Enc(nn.Module):
    out: int

    @nn.compact
    def __call__(self, o):
        return nn.Dense(self.out)(o.reshape(o.shape[0], -1))


class _Dec(nn.Module):
    shape: tuple

    @nn.compact
    def __call__(self, z):
        return nn.Dense(int(np.prod(self.shape)))(z).reshape((z.shape[0],) + self.shape)


def _tiny():
    cfg = rae.RAEConfig(state_dim=4, num_envs=3)
    nets = rae.Nets(encoder=_Enc(4), decoder=_Dec((2, 2, 9)))
    o = jax.random.uniform(jax.random.PRNGKey(0), (3, 2, 2, 9))
    enc = nets.encoder.init(jax.random.PRNGKey(1), o)
    dec = nets.decoder.init(jax.random.PRNGKey(2), jnp.zeros((1, 4)))
    return cfg, nets, o, enc, dec


def test_loss_is_the_original_formula():
    cfg, nets, o, enc, dec = _tiny()
    loss, (rec, lat) = rae.loss_fn(nets, cfg, enc, dec, o, n_stack=3)
    z = np.asarray(nets.encoder.apply(enc, o), np.float64)
    x_hat = 1 / (1 + np.exp(-np.asarray(nets.decoder.apply(dec, jnp.asarray(z, jnp.float32)), np.float64)))
    x = np.asarray(o, np.float64)
    pp = 3 * 64 * 64 / 4  # prod([3, 64, 64]) / state_dim, not multiplied by n_stack
    # per agent sum (x - x_hat)^2 / (B n_stack) + pp lambda_z 0.5 |z|^2 / B, summed over the B agents
    want = sum(((x[i] - x_hat[i]) ** 2).sum() / (3 * 3) + pp * 1e-6 * 0.5 * (z[i] ** 2).sum() / 3 for i in range(3))
    np.testing.assert_allclose(float(loss), want, rtol=1e-5)
    np.testing.assert_allclose(float(rec + lat), want, rtol=1e-5)
    assert np.isclose(cfg.latent_weight, 3 * 64 * 64 / 4 * 1e-6)


def test_decoder_weight_decay_is_coupled_l2_and_encoder_has_none():
    cfg, nets, o, enc, dec = _tiny()
    cfg = rae.RAEConfig(state_dim=4, num_envs=3, weight_decay=0.1)  # large, to see it
    etx, dtx = rae._optimizers(cfg)
    st = rae.RAEState(step=jnp.zeros((), jnp.int32), enc=enc, dec=dec, enc_opt=etx.init(enc), dec_opt=dtx.init(dec))
    new, logs = rae.update(nets, cfg, st, o, n_stack=3)
    ge, gd = jax.grad(lambda e, d: rae.loss_fn(nets, cfg, e, d, o, 3)[0], argnums=(0, 1))(enc, dec)
    adam = optax.adam(cfg.lr)
    # PyTorch Adam(weight_decay=w): the moments see grad + w * param
    gd_l2 = jax.tree.map(lambda g, p: g + 0.1 * p, gd, dec)
    ud, _ = adam.update(gd_l2, adam.init(dec), dec)
    ue, _ = adam.update(ge, adam.init(enc), enc)
    for got, p, u in [(new.dec, dec, ud), (new.enc, enc, ue)]:
        for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(optax.apply_updates(p, u))):
            np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-9)
    assert int(new.step) == 1 and np.isfinite(float(logs["loss"]))


def _fake_gt_policy_run(path):
    """A transfer run directory holding an (untrained) ground-truth SAC policy of the pendulum."""
    path.mkdir()
    json.dump({"env": {"name": "pendulum"}, "repr": {"name": "ground_truth"}}, open(path / "config.json", "w"))
    params, _ = sac.policy_template(5, 1)
    sac.save_policy(str(path), params, {"obs_size": 5, "action_size": 1, "hidden": [128, 512, 128],
                                             "normalize": True})
    return str(path)


def test_rae_explor_cli_and_its_encoder_as_representation(tmp_path):
    with pytest.raises(rae.RAEError, match="rae.explor_policy"):
        train_rae.explor_policy("pendulum", rae.RAEConfig(explor=True))
    policy_dir = _fake_gt_policy_run(tmp_path / "gt_policy")
    run_dir = tmp_path / "pendulum_rae_explor_s0"
    cmd = [sys.executable, "-m", "xsrl_jax.rae", "env=pendulum", "rae_preset=quick", "num_envs=2", "max_epochs=2",
           "rae.epoch_steps=24", "rae.explor=true", f"rae.explor_policy={policy_dir}",
           f"testset_dir={os.environ['XSRL_TEST_TESTSETS']}", "progress=false", "tensorboard=false"]
    p = subprocess.run(cmd + [f"run_dir={run_dir}"], cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stderr[-3000:]
    summary = json.load(open(run_dir / "summary.json"))
    assert summary["epochs"] == 2 and summary["explor"] is True
    assert np.isfinite(summary["test_reconstruction_error"]) and summary["test_reconstruction_error"] > 0
    # a run killed after its first epoch's checkpoint resumes bit-for-bit: the same losses and encoder at epoch 2
    cut = tmp_path / "cut"
    shutil.copytree(run_dir, cut)
    shutil.rmtree(cut / "checkpoints" / "2")
    os.remove(cut / "summary.json")
    first = open(cut / "metrics.jsonl").readlines()[:1]  # what the killed run had logged: epoch 1
    open(cut / "metrics.jsonl", "w").writelines(first)
    p = subprocess.run(cmd + [f"run_dir={cut}", "resume=true"], cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stderr[-3000:]
    timings = ("steps_per_s", "agent_steps_per_s")
    untimed = [[{k: v for k, v in m.items() if k not in timings} for m in read_metrics(str(d))]
               for d in (run_dir, cut)]
    assert len(untimed[0]) == 2 and untimed[0] == untimed[1]
    env = representations.make_task_env("pendulum")
    a, b = train_rae.load_encoder(str(run_dir), env), train_rae.load_encoder(str(cut), env)
    assert a["epoch"] == b["epoch"] == 2
    for x, y in zip(jax.tree.leaves(a["params"]), jax.tree.leaves(b["params"])):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    m = read_metrics(str(run_dir))[-1]  # the summary's error is the last epoch's
    # one coin per step for the whole batch, p = 0.5: some steps from the policy, some random (P(fail) = 2^-23)
    assert 0.0 < m["train/policy_fraction"] < 1.0
    assert np.isclose(m["train/loss"], m["train/reconstruction"] + m["train/latent"], rtol=1e-4)
    assert m["test/reconstruction_error"] == summary["test_reconstruction_error"]
    assert any(f.startswith("reconstruction") for f in os.listdir(run_dir / "images"))
    # the encoder as the transfer representation; refused for another env / state dimension / as repr=xsrl
    rep = representations.make_repr(env, {"name": "rae", "run_dir": str(run_dir)})
    assert rep.dim == 20 and rep.meta["explor"] is True and transfer.label(rep) == "RAE-explor"
    renv = representations.ReprEnv(env, rep)
    assert jax.eval_shape(renv.reset, jax.random.split(jax.random.PRNGKey(0), 2)).obs.shape == (2, 20)
    with pytest.raises(representations.ReprError, match="not on 'cheetah'"):
        representations.make_repr(representations.make_task_env("cheetah"), {"name": "rae", "run_dir": str(run_dir)})
    with pytest.raises(representations.ReprError, match="state dimension 20"):
        representations.make_repr(env, {"name": "rae", "run_dir": str(run_dir), "state_dim": 30})
    with pytest.raises(representations.ReprError, match="use repr=rae"):
        representations.make_repr(env, {"name": "xsrl", "run_dir": str(run_dir)})


def test_maze_random_actions_are_redrawn_until_none_hits_a_wall():
    def bumps(a):  # "a wall" wherever a_0 > 0
        return a[:, 0] > 0.0

    def draw(k):
        return jax.random.uniform(k, (4, 2), minval=-1.0, maxval=1.0), jnp.zeros((4, 2))

    a0 = jnp.array([[0.5, 0.0], [-0.5, 0.0], [0.9, 0.9], [-0.1, 1.0]])
    a, _, _, unresolved = xsrl_epoch.resample_bumps(bumps, draw, a0, a0, jax.random.PRNGKey(0), 500)
    assert int(unresolved) == 0 and bool(jnp.all(a[:, 0] <= 0)) and bool(jnp.all(jnp.abs(a) <= 1))
    np.testing.assert_array_equal(a[jnp.array([1, 3])], a0[jnp.array([1, 3])])  # the free ones are kept
    _, _, rounds, unresolved = xsrl_epoch.resample_bumps(lambda a: a[:, 0] < 9, draw, a0, a0, jax.random.PRNGKey(0), 3)
    assert int(unresolved) == 4 and int(rounds) == 3
    # the maze's RAE-explor: random starts, 50..81-step episodes, bump-free random actions (traced, not compiled)
    cfg = rae.RAEConfig(num_envs=2, epoch_steps=1, explor=True)
    venv = rae.make_env({"name": "maze"}, cfg)
    assert venv.config.start == "random" and list(venv.horizons) == [50, 81]
    assert train_rae.explor_policy("maze", cfg) is None
    carry = jax.eval_shape(lambda k: rae.init_carry(venv, cfg, k), jax.random.PRNGKey(0))
    _, logs = jax.eval_shape(rae.make_epoch(venv, cfg, venv.config.n_stack), carry)
    assert logs["loss"].shape == (1,) and logs["bump_unresolved"].shape == (1,)

