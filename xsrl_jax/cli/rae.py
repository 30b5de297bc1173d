"""``python -m xsrl_jax.rae``: one RAE run (Hydra, :func:`xsrl_jax.cli.command.hydra_main`), or with
``seeds=[...]`` / ``rae.explor=[false,true]`` a population (:mod:`xsrl_jax.cli.population`)."""

from __future__ import annotations

import json
import sys

from envs_mjx import xla_flags
from xsrl_jax import config
from xsrl_jax.cli import checks, command, lists, resolvers
from xsrl_jax.cli import population as population_cli
from xsrl_jax.errors import CheckpointError, RAEError
from xsrl_jax.training import train_rae

__all__ = ["main"]


def main() -> None:
    xla_flags.apply()  # the project's XLA flags (envs_mjx/xla_flags.py), before JAX's backend starts
    if lists.wanted(population_cli.list_keys("rae"), sys.argv[1:]):  # seeds=[...] / rae.explor=[...]: a population
        return population_cli.main("rae", sys.argv[1:])
    config.register()
    resolvers.register_rae()
    command.hydra_main("rae", "../conf_transfer", "rae", train_rae.run, checks=checks.check_rae,
                       errors=(RAEError, CheckpointError),
                       report=lambda s: print(json.dumps({k: v for k, v in s.items() if k != "loss_history"},
                                                         indent=1)))
