"""The population CLIs: ``xsrl_jax.train`` and ``xsrl_jax.rae`` with lists of seeds (and of variants).

    python -m xsrl_jax.train env=maze seeds=[0,1,2,3,4] algos=[xsrl,xsrl_maxent,xsrl_random] [key=value ...]
    python -m xsrl_jax.rae env=pendulum seeds=[0,1,2] [rae.explor=[false,true]] [key=value ...]

A list key makes the command a population: its members are the product of the lists (``seeds`` x ``algos``,
``seeds`` x ``rae.explor``), each the solo run of ``seed=k algo=a`` (``rae.explor=e``) with the other overrides.
Every member's config is composed and checked as the solo CLI checks it (``xsrl_jax.cli_config``: keys, types,
ranges, the program's own checks) and the list values are checked first; a refusal is one line naming the bad value
and the valid ones (exit status 2), and writes nothing. Members of one program structure train as one vmapped
program, the structures one after another (``xsrl_jax.population``, ``xsrl_jax.population_rae``).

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
import shlex
import sys
import time

from xsrl_jax import cli_config
from xsrl_jax.cli_config import ConfigError, Refusal

# program -> (config module, config name, {list key: (the solo key it repeats, what one item is)})
PROGRAMS = {
    "train": ("xsrl_jax.conf", "config", {"seeds": "seed", "algos": "algo"}),
    "rae": ("xsrl_jax.conf_transfer", "rae", {"seeds": "seed", "rae.explor": "rae.explor"}),
}


def _list_keys(program: str) -> dict[str, str]:
    return PROGRAMS[program][2]


def _is_list(program: str, override: str) -> bool:
    key, eq, value = override.partition("=")
    if not eq or key not in _list_keys(program):
        return False
    return key != _list_keys(program)[key] or value.strip().startswith("[")  # rae.explor=true stays a solo key


def wanted(program: str, argv: list[str]) -> bool:
    """Whether ``argv`` asks ``program`` for a population (a list key among its overrides)."""
    return any(_is_list(program, a) for a in argv)


def _items(key: str, value: str) -> list[str]:
    v = value.strip()
    if v.startswith("[") != v.endswith("]"):
        raise ConfigError(f"{key}={value} is not valid: {key} takes a list, e.g. {key}=[0,1]")
    items = [x.strip() for x in v.strip("[]").split(",")]
    if not any(items) or not all(items):
        raise ConfigError(f"{key}={value} is not valid: {key} takes a non-empty list of comma-separated values, "
                          f"e.g. {key}=[0,1]")
    return items


def _check_items(program: str, key: str, value: str) -> list[str]:
    from xsrl_jax import config

    items = _items(key, value)
    if key == "seeds":
        bad = [x for x in items if not x.isdigit()]
        if bad:
            raise ConfigError(f"seeds={value} is not valid: {bad[0]!r} is not a seed; seeds takes a list of integers "
                              f">= 0, e.g. seeds=[0,1,2]")
        items = [str(int(x)) for x in items]
    elif key == "algos":
        bad = [x for x in items if x not in config.ALGOS]
        if bad:
            raise ConfigError(f"algos={value} is not valid: {bad[0]!r} is not an algo; algos takes a list of "
                              f"{', '.join(config.ALGOS)}")
    elif key == "rae.explor":
        bad = [x for x in items if x.lower() not in ("true", "false")]
        if bad:
            raise ConfigError(f"rae.explor={value} is not valid: {bad[0]!r} is not true or false; rae.explor takes "
                              f"true, false or a list of them, e.g. rae.explor=[false,true]")
        items = [x.lower() for x in items]
    twice = sorted({x for x in items if items.count(x) > 1})
    if twice:
        raise ConfigError(f"{key}={value} is not valid: {twice[0]} appears more than once (members need distinct "
                          f"run directories)")
    return items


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
    from hydra import compose, initialize_config_module

    from xsrl_jax import population

    module, name, keys = PROGRAMS[program]
    opts = [a for a in argv if a.startswith("-")]
    if opts:
        raise ConfigError(f"{opts[0]} is not valid with a population ({'/'.join(keys)}= lists): a population runs "
                          f"its members in one process; pass key=value overrides only")
    lists: dict[str, list[str]] = {}
    rest = []
    for a in argv:
        if _is_list(program, a):
            key, _, value = a.partition("=")
            lists[key] = _check_items(program, key, value)
        else:
            rest.append(a)
    given = {o.lstrip("+~").partition("=")[0] for o in rest}
    for many, one in keys.items():
        if many in lists and one in given and one != many:
            raise ConfigError(f"pass either {one}= or {many}=, not both")
    template = next((o.partition("=")[2] for o in rest if o.startswith("run_dir=")), None)
    rest = [o for o in rest if not o.startswith("run_dir=")]
    variant_keys = [k for k in lists if k != "seeds"]
    variants = list(itertools.product(*[lists[k] for k in variant_keys]))
    out = []
    with initialize_config_module(module, version_base="1.3"):
        reference = cli_config.reference_config(name, rest + [f"{keys[k]}={lists[k][0]}" for k in lists])
        for variant in variants:
            for seed in lists.get("seeds", [None]):
                extra = [f"{keys[k]}={v}" for k, v in zip(variant_keys, variant)]
                extra += [] if seed is None else [f"seed={seed}"]
                try:
                    hcfg = compose(name, overrides=rest + extra)
                except Exception as e:  # noqa: BLE001 - Hydra's own refusals (an unknown group option, a typo)
                    raise ConfigError(" ".join(str(e).split())) from None
                cfg = cli_config.resolve(hcfg)
                cli_config.validate(cfg, reference, cli_config.RULES[program])
                _check_program(program, cfg)
                cfg["run_dir"] = _run_dir(template, cfg, program)
                out.append(cfg)
    cli_config.as_config_error(population.check_members, out, _host_envs(program))
    return out


def _host_envs(program: str):
    from xsrl_jax import host

    return host.HOST_ENVS if program == "train" else ()


def _check_program(program: str, cfg: dict) -> None:
    if program == "train":
        cli_config.check_train(cfg)
        if cfg["env"]["name"] in _host_envs(program):
            from xsrl_jax import runs

            jax_envs = [n for n in runs.env_names() if n not in _host_envs(program)]
            raise ConfigError(f"env={cfg['env']['name']!r} is not valid for a population: it steps on the host; "
                              f"populations run on the JAX envs {jax_envs}")
    else:
        cli_config.check_rae(cfg)


def _runner(program: str):
    from xsrl_jax.checkpoint import CheckpointError

    if program == "train":
        from xsrl_jax import population, train

        return population.run, (train.TrainingError, CheckpointError)
    from xsrl_jax import population_rae, rae

    return population_rae.run, (rae.RAEError, CheckpointError)


def _log(cfgs: list[dict], summaries: list, program: str, command: str) -> None:
    """``<run_dir>/<program>.log`` of every member that ran: the command and how the member stopped."""
    for k, (c, s) in enumerate(zip(cfgs, summaries)):
        if s is None or not os.path.isdir(c["run_dir"]):
            continue
        with open(os.path.join(c["run_dir"], f"{program}.log"), "a", encoding="utf-8") as f:
            f.write(f"command: {command}\n{time.strftime('%Y-%m-%d %H:%M:%S')} INFO member {k} of {len(cfgs)}: "
                    f"stopped ({s['stopped']}) after epoch {s['epochs']}"
                    + (f": {s['error']}" if "error" in s else f": summary in {c['run_dir']}/summary.json") + "\n")


def main(program: str, argv: list[str] | None = None) -> None:
    """``python -m xsrl_jax.<program>`` with list keys: compose and check every member, train, print the summaries.
    Exit status 2 for a refused command, 1 for a failed run or a member stopped on a NaN."""
    from xsrl_jax import config, interrupt

    argv = sys.argv[1:] if argv is None else list(argv)
    config.register()
    if program == "rae":
        from xsrl_jax import rae

        rae.register_resolvers()
    command = " ".join(["python -m", f"xsrl_jax.{program}", *map(shlex.quote, argv)])
    try:
        cfgs = configs(program, argv)
    except ConfigError as e:
        _exit(f"error: {_one_line(e)}", 2)
    run, errors = _runner(program)
    hint = " ".join(["python -m", f"xsrl_jax.{program}",
                     *map(shlex.quote, [a for a in argv if not a.startswith("resume=")]), "resume=auto"])
    try:
        # Ctrl-C: the message names member 0's kept epoch (the members save each epoch together)
        summaries = interrupt.run_interruptible(lambda _: run(cfgs), {}, run_dir=cfgs[0]["run_dir"],
                                                resume_command=hint)
    except (ConfigError, Refusal) as e:
        _exit(f"error: {_one_line(e)}", 2)
    except errors as e:
        _exit(f"error: {_one_line(e)}", 1)
    _log(cfgs, summaries, program, command)
    print(json.dumps([{k: v for k, v in s.items() if k != "loss_history"} for s in summaries], indent=1))
    if any(s["stopped"] == "nan" for s in summaries):
        raise SystemExit(1)


def _one_line(e: BaseException) -> str:
    return " ".join(str(e).split()) or type(e).__name__


def _exit(msg: str, code: int) -> None:
    print(msg, file=sys.stderr, flush=True)
    raise SystemExit(code)
