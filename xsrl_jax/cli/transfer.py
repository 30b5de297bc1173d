"""``python -m xsrl_jax.transfer``: SAC on a frozen representation (Hydra, :func:`xsrl_jax.cli.command.hydra_main`;
the run is :mod:`xsrl_jax.transfer.run`'s). Several seeds and representations as one vmapped population:
``python -m xsrl_jax.sac_population`` (:mod:`xsrl_jax.cli.sac_population`)."""

from __future__ import annotations

import json

from envs_mjx import xla_flags
from xsrl_jax import config
from xsrl_jax.cli import checks, command, resolvers
from xsrl_jax.errors import ReprError
from xsrl_jax.transfer import run as transfer

__all__ = ["main"]


def main() -> None:
    xla_flags.apply()  # the project's XLA flags (envs_mjx/xla_flags.py), before JAX's backend starts
    config.register()
    resolvers.register_transfer()
    command.hydra_main("transfer", "../conf_transfer", "config", transfer.run, checks=checks.check_transfer,
                       errors=(ReprError,), resume_hint=False, report=lambda r: print(json.dumps(
                           {k: v for k, v in r.items() if k not in ("curve", "final_scores")}, indent=1)))
