"""The population CLIs: ``xsrl_jax.train`` and ``xsrl_jax.rae`` with lists of seeds (and of variants).

    python -m xsrl_jax.train env=maze seeds=[0,1,2,3,4] algos=[xsrl,xsrl_maxent,xsrl_random] [key=value ...]
    python -m xsrl_jax.rae env=pendulum seeds=[0,1,2] [rae.explor=[false,true]] [key=value ...]

A list key makes the command a population: its members are the product of the lists (``seeds`` x ``algos``, ``seeds`` x
``rae.explor``), each the solo run of ``seed=k algo=a`` (``rae.explor=e``) with the other overrides. Every member's
config is composed and checked as the solo CLI checks it (:mod:`xsrl_jax.rules`: keys, types, ranges;
:mod:`xsrl_jax.cli.checks`: the program's own) and the list values are checked first (:mod:`xsrl_jax.cli.lists`); a
refusal is one line naming the bad value and the valid ones (exit status 2), and writes nothing. Members of one program
structure train as one vmapped program, the structures one after another (:mod:`xsrl_jax.populations.xsrl`,
:mod:`xsrl_jax.populations.rae`).

Run directories: the solo default (``runs/{env}_{algo}_s{seed}``, RAE ``runs/{env}_rae[_explor]_s{seed}``);
``run_dir=DIR``: ``DIR/{algo}_s{seed}``; a ``run_dir`` with ``{env}``, ``{algo}`` or ``{seed}`` in it is a template
(``run_dir='runs/srl/{env}_{algo}_s{seed}'``; RAE's ``{algo}`` is ``rae`` or ``rae_explor``). Each member's
directory gets ``<program>.log`` (the command and how the member stopped). ``resume=auto`` continues the members that
have a checkpoint and starts the others; ``resume=true`` needs one in every member.
"""

from __future__ import annotations

import itertools
import json
import os
import sys
import time

from hydra import compose, initialize_config_module

from xsrl_jax import config, rules
from xsrl_jax.cli import checks, command, lists
from xsrl_jax.cli import resolvers
from xsrl_jax.errors import CheckpointError, ConfigError, RAEError, TrainingError
from xsrl_jax.populations import rae as population_rae
from xsrl_jax.populations import xsrl as population
from xsrl_jax.training import host, runs

__all__ = ["PROGRAMS", "list_keys", "configs", "main"]

# program -> (config module, config name, {list key: (the solo key it repeats)}, run, errors of a failed run)
PROGRAMS = {
    "train": ("xsrl_jax.conf", "config", {"seeds": "seed", "algos": "algo"}, population.run,
              (TrainingError, CheckpointError)),
    "rae": ("xsrl_jax.conf_transfer", "rae", {"seeds": "seed", "rae.explor": "rae.explor"}, population_rae.run,
            (RAEError, CheckpointError)),
}


def list_keys(program: str) -> dict[str, str]:
    return PROGRAMS[program][2]


def _run_dir(template: str | None, cfg: dict, program: str) -> str:
    name = cfg["algo"]["name"] if program == "train" else ("rae_explor" if cfg["rae"]["explor"] else "rae")
    if template is None:
        return cfg["run_dir"]
    fields = {"env": cfg["env"]["name"], "algo": name, "seed": cfg["seed"]}
    if any("{" + f + "}" in template for f in fields):
        try:
            return template.format(**fields)
        except (KeyError, IndexError, ValueError) as e:
            raise ConfigError(f"run_dir={template} is not valid: a run_dir template takes the fields {{env}}, "
                              f"{{algo}} and {{seed}} ({e})") from None
    return os.path.join(template, f"{name}_s{cfg['seed']}")


def configs(program: str, argv: list[str]) -> list[dict]:
    """The checked member configs of ``python -m xsrl_jax.<program> <argv>`` (list keys among ``argv``), in the
    order of the product (variants outer, seeds inner); a refusal raises :class:`ConfigError`."""
    module, name, keys = PROGRAMS[program][:3]
    opts = [a for a in argv if a.startswith("-")]
    if opts:
        raise ConfigError(f"{opts[0]} is not valid with a population ({'/'.join(keys)}= lists): a population runs "
                          f"its members in one process; pass key=value overrides only")
    lists_, rest = lists.split(keys, argv)
    template = next((o.partition("=")[2] for o in rest if o.startswith("run_dir=")), None)
    rest = [o for o in rest if not o.startswith("run_dir=")]
    variant_keys = [k for k in lists_ if k != "seeds"]
    variants = list(itertools.product(*[lists_[k] for k in variant_keys]))
    out = []
    with initialize_config_module(module, version_base="1.3"):
        reference = rules.reference_config(name, rest + [f"{keys[k]}={lists_[k][0]}" for k in lists_])
        for variant in variants:
            for seed in lists_.get("seeds", [None]):
                extra = [f"{keys[k]}={v}" for k, v in zip(variant_keys, variant)]
                extra += [] if seed is None else [f"seed={seed}"]
                try:
                    hcfg = compose(name, overrides=rest + extra)
                except Exception as e:  # noqa: BLE001 - Hydra's own refusals (an unknown group option, a typo)
                    raise ConfigError(" ".join(str(e).split())) from None
                cfg = rules.resolve(hcfg)
                rules.validate(cfg, reference, rules.RULES[program])
                _check_program(program, cfg)
                cfg["run_dir"] = _run_dir(template, cfg, program)
                out.append(cfg)
    rules.as_config_error(population.check_members, out, _host_envs(program))
    return out


def _host_envs(program: str):
    return host.HOST_ENVS if program == "train" else ()


def _check_program(program: str, cfg: dict) -> None:
    if program == "train":
        checks.check_train(cfg)
        if cfg["env"]["name"] in _host_envs(program):
            jax_envs = [n for n in runs.env_names() if n not in _host_envs(program)]
            raise ConfigError(f"env={cfg['env']['name']!r} is not valid for a population: it steps on the host; "
                              f"populations run on the JAX envs {jax_envs}")
    else:
        checks.check_rae(cfg)


def _log(cfgs: list[dict], summaries: list, program: str, line: str) -> None:
    """``<run_dir>/<program>.log`` of every member that ran: the command and how the member stopped."""
    for k, (c, s) in enumerate(zip(cfgs, summaries)):
        if s is None or not os.path.isdir(c["run_dir"]):
            continue
        with open(os.path.join(c["run_dir"], f"{program}.log"), "a", encoding="utf-8") as f:
            f.write(f"command: {line}\n{time.strftime('%Y-%m-%d %H:%M:%S')} INFO member {k} of {len(cfgs)}: "
                    f"stopped ({s['stopped']}) after epoch {s['epochs']}"
                    + (f": {s['error']}" if "error" in s else f": summary in {c['run_dir']}/summary.json") + "\n")


def main(program: str, argv: list[str] | None = None) -> None:
    """``python -m xsrl_jax.<program>`` with list keys: compose and check every member, train, print the summaries.
    Exit statuses as every command's (:mod:`xsrl_jax.cli.command`); a member stopped on a NaN is a failed run (1)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    config.register()
    if program == "rae":
        resolvers.register_rae()
    line = command.command_line(program, argv)
    try:
        cfgs = configs(program, argv)
    except ConfigError as e:
        command.fail(f"error: {command.one_line(e)}", command.REFUSED)
    run, errors = PROGRAMS[program][3:]
    hint = command.command_line(program, [a for a in argv if not a.startswith("resume=")] + ["resume=auto"])
    # Ctrl-C: the message names member 0's kept epoch (the members save each epoch together)
    summaries = command.run_command(lambda _: run(cfgs), {}, errors, run_dir=cfgs[0]["run_dir"], resume_command=hint)
    _log(cfgs, summaries, program, line)
    print(json.dumps([{k: v for k, v in s.items() if k != "loss_history"} for s in summaries], indent=1))
    if any(s["stopped"] == "nan" for s in summaries):
        raise SystemExit(command.FAILED)
