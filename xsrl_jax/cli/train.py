"""``python -m xsrl_jax.train``: one XSRL run (Hydra, :func:`xsrl_jax.cli.command.hydra_main`), or with
``seeds=[...]`` / ``algos=[...]`` a population (:mod:`xsrl_jax.cli.population`)."""

from __future__ import annotations

import json
import sys

from envs_mjx import xla_flags
from xsrl_jax import config
from xsrl_jax.cli import checks, command, lists
from xsrl_jax.cli import population as population_cli
from xsrl_jax.errors import CheckpointError, TrainingError
from xsrl_jax.training import train_xsrl

__all__ = ["main"]


def main() -> None:
    xla_flags.apply()  # the project's XLA flags (envs_mjx/xla_flags.py), before JAX's backend starts
    if lists.wanted(population_cli.list_keys("train"), sys.argv[1:]):  # seeds=[...] / algos=[...]: one population
        return population_cli.main("train", sys.argv[1:])
    config.register()
    command.hydra_main("train", "../conf", "config", train_xsrl.run, checks=checks.check_train,
                       errors=(TrainingError, CheckpointError),
                       report=lambda s: print(json.dumps({k: v for k, v in s.items() if k != "loss_history"},
                                                         indent=1)))
