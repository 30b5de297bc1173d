"""Saved SAC policies: a transfer run saves its final policy under ``<run_dir>/policy/`` (Orbax);
:func:`load_policy` reads it back (RAE-explor acts with a ground-truth one).
"""

from __future__ import annotations

import os

import jax
import numpy as np
from brax.training.agents.sac import networks as sac_networks

from xsrl_jax.algos.sac import policy_template
from xsrl_jax.errors import CheckpointError, ReprError
from xsrl_jax.training import runs
from xsrl_jax.training.checkpoint import Checkpointer

__all__ = ["save_policy", "load_policy"]


def save_policy(run_dir: str, params, meta: dict) -> None:
    with Checkpointer(os.path.join(run_dir, "policy"), max_to_keep=1) as ck:
        ck.save(0, jax.tree.map(np.asarray, params), meta)


def load_policy(run_dir: str, deterministic: bool = False, env_name: str | None = None,
                repr_name: str | None = None):
    """A policy saved by a transfer run: ``(policy_fn(obs, key) -> action, meta)``. With ``env_name`` /
    ``repr_name``, a run of another env or representation is refused."""
    cfg = runs.read_config(run_dir, "transfer", "python -m xsrl_jax.transfer env=... repr=ground_truth")
    if env_name is not None and cfg["env"]["name"] != env_name:
        raise ReprError(f"transfer run {run_dir!r} is for env {cfg['env']['name']!r}, not {env_name!r}")
    if repr_name is not None and cfg["repr"]["name"] != repr_name:
        raise ReprError(f"transfer run {run_dir!r} uses repr {cfg['repr']['name']!r}, not {repr_name!r}")
    ck = Checkpointer(os.path.join(run_dir, "policy"))
    if ck.latest_step() is None:
        raise ReprError(f"transfer run {run_dir!r} has no saved policy (did it finish?)")
    meta = ck.read_meta(ck.latest_step())
    template, nets = policy_template(int(meta["obs_size"]), int(meta["action_size"]), tuple(meta["hidden"]),
                                     bool(meta.get("normalize", True)))
    try:
        params, meta = ck.restore(template)
    except CheckpointError as e:
        raise ReprError(f"transfer run {run_dir!r}: its saved policy does not match its config: {e}") from e
    finally:
        ck.close()
    policy = sac_networks.make_inference_fn(nets)(params, deterministic=deterministic)
    return (lambda obs, key: policy(obs, key)[0]), meta
