"""``python -m xsrl_jax.sac_population env=pendulum repr=ground_truth seeds=[0,1,2] [repr.run_dir=[a,b]] ...``:
SAC transfer runs of several seeds and representations as vmapped populations (:mod:`xsrl_jax.populations.sac`).

Every member's config is the solo ``xsrl_jax.transfer`` config, composed and checked as that command checks it; the
list keys are parsed by :mod:`xsrl_jax.cli.lists`; exit statuses and Ctrl-C as every command's
(:mod:`xsrl_jax.cli.command`).
"""

from __future__ import annotations

import json
import os
import sys

from hydra import compose, initialize_config_module

from envs_mjx import xla_flags
from xsrl_jax import config, rules
from xsrl_jax.cli import checks, command, lists, resolvers
from xsrl_jax.errors import ConfigError, ReprError
from xsrl_jax.populations import sac as sac_population

__all__ = ["LIST_KEYS", "configs", "main"]

LIST_KEYS = {"seeds": "seed", "repr.run_dir": "repr.run_dir"}


def configs(overrides: list[str]) -> list[dict]:
    """The member configs of ``python -m xsrl_jax.sac_population seeds=[0,1,...] [repr.run_dir=[a,b,...]] key=value
    ...``: the resolved ``xsrl_jax.transfer`` config (its ``conf_transfer/``) of every (representation run, seed) of
    the product, each with its own ``run_dir``: the transfer config's default, or ``run_dir=...`` +
    ``/{repr}{tag}_s{seed}``. Templates pair seeds with runs: ``repr.run_dir=runs/xsrl_s{seed}`` gives seed s the
    representation of run s (not the product), ``run_dir=out/rae_explor_s{seed}`` names each member's directory
    (``{repr}`` is the representation's name and tag)."""
    lists_, rest = lists.split(LIST_KEYS, overrides)
    run_dir = next((o.partition("=")[2] for o in rest if o.startswith("run_dir=")), None)
    rest = [o for o in rest if not o.startswith("run_dir=")]
    per_seed = next((o.partition("=")[2] for o in rest if o.startswith("repr.run_dir=") and "{seed}" in o), None)
    seeds = lists_.get("seeds", [None])
    if per_seed is not None:  # repr.run_dir=runs/{seed}: seed s transfers the representation of run s (a zip)
        rest = [o for o in rest if not o.startswith("repr.run_dir=")]
        if "seeds" not in lists_:
            raise ConfigError(f"repr.run_dir={per_seed} is a per-seed template: give seeds=[...] with it")
        members = [(per_seed.replace("{seed}", seed), seed) for seed in seeds]
    else:  # the product of the representation runs and the seeds
        members = [(rd, seed) for rd in lists_.get("repr.run_dir", [None]) for seed in seeds]
    template = run_dir is not None and any(f in run_dir for f in ("{seed}", "{repr}"))
    config.register()
    resolvers.register_transfer()
    out = []
    with initialize_config_module("xsrl_jax.conf_transfer", version_base="1.3"):
        for rd, seed in members:
            extra = ([f"repr.run_dir={rd}"] if rd else []) + ([f"seed={seed}"] if seed is not None else [])
            try:
                cfg = rules.resolve(compose("config", overrides=rest + extra))
            except Exception as e:  # noqa: BLE001 - Hydra's override and composition errors
                raise ConfigError(" ".join(str(e).split())) from None
            rules.validate(cfg, None, rules.RULES["transfer"])
            checks.check_transfer(cfg)
            if run_dir:
                name = f"{cfg['repr']['name']}{cfg['repr'].get('tag', '')}"
                cfg["run_dir"] = (run_dir.replace("{seed}", str(cfg["seed"])).replace("{repr}", name) if template
                                  else os.path.join(run_dir, f"{name}_s{cfg['seed']}"))
            out.append(cfg)
    return out


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else list(argv)
    xla_flags.apply()  # the project's XLA flags, before JAX's backend starts
    try:
        cfgs = configs(argv)
    except ConfigError as e:
        command.fail(f"error: {command.one_line(e)}", command.REFUSED)
    results = command.run_command(lambda _: sac_population.run(cfgs), {}, (ReprError,))
    print(json.dumps([{k: v for k, v in r.items() if k not in ("curve", "final_scores")} for r in results], indent=1))
