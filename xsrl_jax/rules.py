"""The types and ranges of every config key of the programs (``RULES``), and the check of a resolved config
against them, in one place (a leaf of the package beside :mod:`xsrl_jax.config`, whose defaults it checks):

* every key must be one of the config's own (a ``+key=value`` append is refused as ``key=value`` is; only the
  free-form mappings, e.g. ``env.options``, take new keys, which their consumer checks);
* every value must have the type of its default (an integer key takes an integer, ...) and lie in its range
  (``RULES``).

A broken key is one line of :class:`xsrl_jax.errors.ConfigError`. The CLIs check the whole config before anything
is built or written (``xsrl_jax.cli``), and the programs check theirs again when called from Python.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, Iterable

from xsrl_jax.config import IMPLS
from xsrl_jax.errors import ConfigError

__all__ = ["validate", "resolve", "reference_config", "as_config_error", "RULES", "Rule"]


# ---------------------------------------------------------------------------------------------------- rules
@dataclasses.dataclass(frozen=True)
class Rule:
    ok: Callable[[Any], bool]
    valid: str  # what is valid, as the message says it


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_num(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def Int(lo: int | None = None, hi: int | None = None) -> Rule:
    what = "an integer" + (f" >= {lo}" if lo is not None and hi is None else "") + \
        (f" in [{lo}, {hi}]" if lo is not None and hi is not None else "")
    return Rule(lambda v: _is_int(v) and (lo is None or v >= lo) and (hi is None or v <= hi), what)


def Num(lo: float | None = None, hi: float | None = None, open_lo: bool = False) -> Rule:
    if lo is not None and hi is not None:
        what = f"a number in {'(' if open_lo else '['}{lo}, {hi}]"
    elif lo is not None:
        what = f"a number {'>' if open_lo else '>='} {lo}"
    else:
        what = "a number"
    return Rule(lambda v: _is_num(v) and (lo is None or (v > lo if open_lo else v >= lo)) and (hi is None or v <= hi),
                what)


BOOL = Rule(lambda v: isinstance(v, bool), "true or false")
STR = Rule(lambda v: isinstance(v, str) and v != "", "a non-empty string")
ANY_STR = Rule(lambda v: isinstance(v, str), "a string")


def OneOf(*values) -> Rule:
    shown = [str(x).lower() if isinstance(x, bool) else str(x) for x in values]
    return Rule(lambda v: any(v == x and type(v) is type(x) for x in values),
                shown[0] if len(shown) == 1 else ", ".join(shown[:-1]) + " or " + shown[-1])


def Either(a: Rule, b: Rule) -> Rule:
    return Rule(lambda v: a.ok(v) or b.ok(v), f"{a.valid} or {b.valid}")


def Optional(r: Rule) -> Rule:
    return Rule(lambda v: v is None or r.ok(v), f"{r.valid} or null")


def ListOf(r: Rule) -> Rule:
    return Rule(lambda v: isinstance(v, list) and len(v) > 0 and all(r.ok(x) for x in v), f"a list of {r.valid}")


def _by_default(default) -> Rule | None:
    """The rule of a key without one in RULES: the type of its default (None: anything)."""
    if isinstance(default, bool):
        return BOOL
    if _is_int(default):
        return Int()
    if isinstance(default, float):
        return Num()
    if isinstance(default, str):
        return ANY_STR
    if isinstance(default, list):
        return Rule(lambda v: isinstance(v, list), "a list")
    return None


POS = Int(1)
NONNEG = Int(0)
RATE = Num(0, open_lo=True)
WEIGHT = Num(0)
INIT = OneOf("torch", "flax")
IMPL = OneOf("auto", *IMPLS)
EARLY_STOPPING = {"early_stopping.enabled": BOOL, "early_stopping.window": POS, "early_stopping.patience": POS,
                  "early_stopping.min_epochs": NONNEG, "early_stopping.rel_tol": WEIGHT}
RUN = {"seed": NONNEG, "compile_cache": Optional(ANY_STR), "run_dir": STR, "resume": OneOf(True, False, "auto"),
       "num_envs": POS, "max_steps": NONNEG, "max_epochs": POS, "max_time_s": NONNEG, "eval_every": NONNEG, "recon_every": NONNEG,
       "tensorboard": BOOL, "progress": BOOL, "checkpoint_keep": POS, "testset_dir": STR, "env.options": Rule(
           lambda v: isinstance(v, dict), "a mapping of env options"), **EARLY_STOPPING}
RULES: dict[str, dict[str, Rule]] = {
    "train": {**RUN, "devices": Either(POS, OneOf("all")), "video_every": NONNEG, "video_steps": POS,
              "visit_every": NONNEG, "stop_at_end": BOOL,
              "algo.state_dim": POS, "algo.alpha_dim": POS, "algo.n_policies": OneOf(1, 2), "algo.w_inverse": WEIGHT,
              "algo.w_lpb": WEIGHT, "algo.w_entropy": WEIGHT, "algo.auto_entropy": BOOL, "algo.temp_init": RATE,
              "algo.lr": RATE, "algo.lr_explor": RATE, "algo.lr_temp": RATE, "algo.pi_batch_size": POS,
              "algo.min_pi_update": POS, "algo.epoch_steps": POS, "algo.state_noise": WEIGHT,
              "algo.state_init": OneOf("phi", "noise"), "algo.beta_hidden": ListOf(POS), "algo.reset_margin": WEIGHT,
              "algo.reset_patience": POS, "algo.keep_first_after": NONNEG, "algo.max_resample": POS,
              "algo.visit_cell": RATE, "algo.init": INIT, "algo.impl": IMPL},
    "rae": {**RUN, "rae.state_dim": POS, "rae.lr": RATE, "rae.latent_lambda": WEIGHT, "rae.weight_decay": WEIGHT,
            "rae.epoch_steps": POS, "rae.explor": BOOL, "rae.explor_policy": Optional(STR),
            "rae.explor_prob": Num(0, 1), "rae.init": INIT, "rae.impl": IMPL},
    "transfer": {"seed": NONNEG, "compile_cache": Optional(ANY_STR), "run_dir": STR, "overwrite": BOOL,
                 "final_episodes": POS, "tensorboard": BOOL, "progress": BOOL, "env.sac_timesteps": POS,
                 "env.options": Rule(lambda v: isinstance(v, dict), "a mapping of env options"),
                 "sac.num_timesteps": POS, "sac.num_envs": POS, "sac.grad_updates_per_step": POS,
                 "sac.batch_size": POS, "sac.learning_rate": RATE, "sac.discounting": Optional(Num(0, 1, True)),
                 "sac.tau": Num(0, 1, True), "sac.max_replay_size": POS, "sac.min_replay_size": NONNEG,
                 "sac.hidden": ListOf(POS), "sac.normalize_observations": BOOL, "sac.num_evals": POS,
                 "sac.num_eval_envs": POS, "sac.reward_scaling": Num()},
}
FREE_FORM = ("env.options",)  # mappings whose keys their consumer checks (envs_mjx.make refuses unknown options)


# ------------------------------------------------------------------------------------------------ validation
def _flat(d: dict, prefix: str = "") -> Iterable[tuple[str, Any]]:
    for k, v in d.items():
        path = f"{prefix}{k}"
        yield path, v
        if isinstance(v, dict) and path not in FREE_FORM:
            yield from _flat(v, path + ".")


def _get(d: dict, path: str):
    for k in path.split("."):
        if not isinstance(d, dict) or k not in d:
            return KeyError
        d = d[k]
    return d


def _show(v) -> str:
    if isinstance(v, bool) or v is None:
        return {True: "true", False: "false", None: "null"}[v]
    return repr(v)


def validate(cfg: dict, reference: dict | None, rules: dict[str, Rule]) -> None:
    """Raises a one-line ConfigError for the first unknown key (one ``reference``, the config composed without the
    ``+`` appends, does not have) or the first value that breaks its rule (``rules``, else its default's type)."""
    ref = reference if reference is not None else cfg
    for path, value in _flat(cfg):
        parent, _, key = path.rpartition(".")
        default = _get(ref, path)
        if default is KeyError and path in rules:  # a key of the program's schema the yaml leaves at its default
            default = None
        if default is KeyError:
            siblings = _get(ref, parent) if parent else ref
            valid = sorted(siblings) if isinstance(siblings, dict) else []
            where = f"of {parent} " if parent else ""
            raise ConfigError(f"unknown config key {path!r} (+{path}={_show(value)}); valid keys {where}are {valid}")
        rule = rules.get(path) or _by_default(default)
        if isinstance(value, dict) and rule is None:
            continue
        if rule is not None and not rule.ok(value):
            raise ConfigError(f"{path}={_show(value)} is not valid: {path} takes {rule.valid}")


def resolve(cfg) -> dict:
    """The plain resolved dict of an OmegaConf config; a broken interpolation is a ConfigError."""
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    try:
        return OmegaConf.to_container(cfg, resolve=True)
    except OmegaConfBaseException as e:
        raise ConfigError(" ".join(str(e).split())) from None


def reference_config(config_name: str, overrides: list[str]) -> dict | None:
    """The config composed from the same command without its ``+`` / ``++`` appends: the keys a run may have."""
    from hydra import compose
    from omegaconf import OmegaConf

    kept = [o for o in overrides if not o.lstrip("~").startswith("+")]
    try:
        return OmegaConf.to_container(compose(config_name, overrides=kept), resolve=True)
    except Exception:  # noqa: BLE001 - e.g. an append the others depend on: the run's own config is the reference
        return None


def as_config_error(fn: Callable, *args, what: str = "", **kwargs):
    """``fn(*args, **kwargs)``, its ValueError/TypeError turned into a one-line ConfigError."""
    try:
        return fn(*args, **kwargs)
    except (ValueError, TypeError) as e:
        raise ConfigError(f"{what}{' '.join(str(e).split())}") from None
