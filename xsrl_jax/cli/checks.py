"""The programs' own checks of a resolved config, after :mod:`xsrl_jax.rules`' keys, types and ranges: ``algo``
options, env names and options, devices, the representation's name; each broken value is one
:class:`xsrl_jax.errors.ConfigError` line.
"""

from __future__ import annotations

import envs_mjx
from xsrl_jax.algos import rae as algos_rae
from xsrl_jax.algos import sac
from xsrl_jax.errors import ConfigError
from xsrl_jax.rules import as_config_error
from xsrl_jax.training import host, parallel, runs
from xsrl_jax.transfer import representations

__all__ = ["check_train", "check_rae", "check_transfer"]


def _check_env_options(name: str, options: dict, mode: str = "srl") -> None:
    """The env's own check of its options (names and values), without a VecEnv or anything compiled."""
    if name in envs_mjx.names():
        as_config_error(envs_mjx.make, name, mode=mode, what="env.options: ", **options)


def check_train(cfg: dict) -> None:
    """``xsrl_jax.train``: the algo options, the env name and options, the devices."""
    name = cfg["env"]["name"]
    if name not in runs.env_names():
        raise ConfigError(f"env={name!r} is not valid: env takes one of {runs.env_names()}")
    as_config_error(runs.algo_config, cfg["algo"], cfg["num_envs"], what="algo: ")
    if name in host.HOST_ENVS:
        if cfg["devices"] != 1:
            raise ConfigError(f"devices={cfg['devices']!r} is not valid for env {name!r}: a host env runs on one "
                              f"device (devices=1)")
        return
    _check_env_options(name, cfg["env"].get("options") or {})
    as_config_error(parallel.resolve_devices, cfg["devices"], cfg["num_envs"], what="devices: ")


def check_rae(cfg: dict) -> None:
    """``xsrl_jax.rae``: the rae options, the env name and options."""
    name = cfg["env"]["name"]
    if name not in envs_mjx.names():
        raise ConfigError(f"env={name!r} is not valid: env takes one of {envs_mjx.names()}")
    rcfg = as_config_error(algos_rae.rae_config, cfg["rae"], cfg["num_envs"], what="rae: ")
    starts = envs_mjx.offers(name).random_starts
    if rcfg.explor and starts is not None and starts.policy and not rcfg.explor_policy:
        raise ConfigError(f"rae.explor=true on {name} takes half its steps from a ground-truth SAC policy: pass "
                          f"rae.explor_policy=<run dir of `python -m xsrl_jax.transfer env={name} repr=ground_truth`>")
    mode = starts.mode if rcfg.explor and starts is not None else "srl"
    _check_env_options(name, cfg["env"].get("options") or {}, mode)


def check_transfer(cfg: dict) -> None:
    """``xsrl_jax.transfer``: the SAC options and the representation's name."""
    as_config_error(sac.sac_config, cfg["sac"], what="sac: ")
    reprs = representations.REPRS
    if cfg["repr"].get("name") not in reprs:
        raise ConfigError(f"repr={cfg['repr'].get('name')!r} is not valid: repr takes one of {list(reprs)}")
