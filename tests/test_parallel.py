"""Data-parallel XSRL (xsrl_jax/training/parallel.py): 4 CPU devices give the parameters of 1 device, up to float
reassociation (a drift of a few % of what training moved them). Runs in a subprocess, since the device count is fixed
when JAX starts."""

from __future__ import annotations

import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

SCRIPT = r"""
import jax, jax.numpy as jnp, numpy as np
import envs_mjx
from xsrl_jax.training import parallel
from xsrl_jax.algos import xsrl
from xsrl_jax.algos import xsrl_epoch
assert len(jax.devices()) == 4, jax.devices()
B = 4
venv = envs_mjx.make("maze", num_envs=B, check_actions=False, srl_horizon=6, srl_stagger=3)
cfg = xsrl.XSRLConfig(num_envs=B, pi_batch_size=4, min_pi_update=8, epoch_steps=16)
spec = xsrl.Spec(n_stack=1, action_dim=2)
carry0 = jax.jit(lambda k: xsrl_epoch.init_carry(venv, cfg, spec, k))(jax.random.PRNGKey(0))
epoch = xsrl_epoch.make_epoch(venv, cfg, spec)
start = jax.tree.map(np.array, carry0.xsrl)  # the epochs donate carry0
one, logs1 = jax.jit(epoch)(carry0)
mesh = parallel.make_mesh(parallel.resolve_devices("all", B))
sharded = parallel.shard(carry0, mesh, B)
assert len(sharded.s.sharding.device_set) == 4 and sharded.s.addressable_shards[0].data.shape == (1, 20)
four, logs4 = parallel.jit_epoch(epoch, sharded, mesh, B)(sharded)
assert len(four.s.sharding.device_set) == 4
np.testing.assert_array_equal(np.asarray(logs1["steps"]["done"]), np.asarray(logs4["steps"]["done"]))
# Adam moves every weight by about lr a step whatever its gradient's size, so a reassociated all-reduce does not give
# the same bits and the two trajectories drift apart a little (on some CPUs up to 3 % of a leaf's change in 16 steps,
# 6.7e-5 absolute in the first conv: more than an elementwise rtol 2e-4 / atol 2e-5 allows). Every leaf must stay within 10 % of how far training moved it from the same start.
for path, a, b, c in zip(jax.tree_util.tree_leaves_with_path(one.xsrl), jax.tree.leaves(one.xsrl),
                         jax.tree.leaves(four.xsrl), jax.tree.leaves(start)):
    a, b, c = (np.asarray(x, np.float64) for x in (a, b, c))
    moved, apart = np.linalg.norm(a - c), np.linalg.norm(a - b)
    assert apart <= 0.1 * moved or apart == 0.0, (jax.tree_util.keystr(path[0]), apart, moved)
np.testing.assert_allclose(np.asarray(logs1["steps"]["loss_next_obs"]), np.asarray(logs4["steps"]["loss_next_obs"]),
                           rtol=1e-4)
np.testing.assert_array_equal(np.asarray(one.env_state.obs["pixels"]), np.asarray(four.env_state.obs["pixels"]))
try:
    parallel.resolve_devices(3, B)
except ValueError as e:
    assert "multiple" in str(e)
else:
    raise AssertionError("3 devices for 4 agents must be refused")
print("OK")
"""


def test_four_devices_match_one():
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4", JAX_PLATFORMS="cpu")
    p = subprocess.run([sys.executable, "-c", SCRIPT], cwd=ROOT, env=env, capture_output=True, text=True,
                       timeout=900)
    assert p.returncode == 0 and "OK" in p.stdout, p.stdout[-3000:] + p.stderr[-5000:]
