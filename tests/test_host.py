"""XSRL on the PyBullet maze through the host path (xsrl_jax/training/host.py, env=maze_bullet)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import run_leaves, xsrl_config
from xsrl_jax.cli import evaluate
from xsrl_jax.training import host
from xsrl_jax.training import runs
from xsrl_jax.training import train_xsrl as train

# 2 agents (one per policy), 32-step epochs, policy updates every 32 steps
TINY = ["num_envs=2", "algo.pi_batch_size=8", "algo.min_pi_update=32", "algo.epoch_steps=32", "video_every=0",
        "progress=false", "tensorboard=false", "env=maze_bullet", "eval_every=0", "recon_every=0"]


def test_maze_bullet_trains_never_bumps_and_resumes_exactly(tmp_path):
    a, b = str(tmp_path / "a"), str(tmp_path / "b")
    full = train.run(xsrl_config(a, TINY + ["max_epochs=2"]))
    assert full["epochs"] == 2 and np.isfinite(full["final_loss"])
    rows = [json.loads(x) for x in open(tmp_path / "a" / "metrics.jsonl")]
    assert sum(r.get("bump/unresolved", 0) for r in rows) == 0  # colliding actions were re-drawn
    assert any("explore/end_reached" in r for r in rows) and (tmp_path / "a" / "visits").is_dir()
    # evaluating the run restores it over a traced template: no PyBullet env is started, the error is the run's
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(host.HostEnv, "__init__", lambda *a, **k: pytest.fail("evaluate_run started PyBullet envs"))
        out = evaluate.evaluate_run(a)
    assert out["epoch"] == 2 and out["test_next_frame_error"] == full["test_next_frame_error"]
    # one epoch, then a new process-like start that resumes: the PyBullet envs come back from the checkpoint
    train.run(xsrl_config(b, TINY + ["max_epochs=1"]))
    with pytest.MonkeyPatch.context() as mp:  # the resume restores over a template: no env reset, no fresh carry
        mp.setattr(host, "init_carry", lambda *a, **k: pytest.fail("the resume computed a fresh carry"))
        resumed = train.run(xsrl_config(b, TINY + ["max_epochs=2", "resume=true"]))
    assert resumed["loss_history"] == full["loss_history"]
    for x, y in zip(run_leaves(a, 2), run_leaves(b, 2)):
        np.testing.assert_array_equal(x, y)


def test_maze_bullet_bad_option():
    with pytest.raises(ValueError, match="valid options"):
        runs.make_env({"name": "maze_bullet", "options": {"colour": 1}}, 2)
