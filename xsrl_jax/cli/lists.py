"""List keys: the one parser of ``key=[a,b,...]`` overrides that make a command a population.

A program declares its list keys as ``{list key: the solo key it repeats}`` (``{"seeds": "seed", "algos":
"algo"}``). A list key named otherwise than its solo key (``seeds``, ``algos``) is always a list; one that is its
own solo key (``rae.explor``, ``repr.run_dir``) is a list when its value is one (``rae.explor=[false,true]``), else
the solo override it always was. A list is ``[a,b,...]``: non-empty, comma-separated, each value once (members need
distinct run directories); ``seeds`` takes integers >= 0, ``algos`` the algos of :data:`xsrl_jax.config.ALGOS`,
``rae.explor`` true or false. Every refusal is one :class:`xsrl_jax.errors.ConfigError` line naming the bad value.
"""

from __future__ import annotations

from xsrl_jax import config
from xsrl_jax.errors import ConfigError

__all__ = ["is_list", "wanted", "items", "split"]


def is_list(keys: dict[str, str], override: str) -> bool:
    """Whether ``override`` (``key=value``) is one of the list keys ``keys``."""
    key, eq, value = override.partition("=")
    if not eq or key not in keys:
        return False
    return key != keys[key] or value.strip().startswith("[")


def wanted(keys: dict[str, str], argv: list[str]) -> bool:
    """Whether ``argv`` asks for a population (a list key among its overrides)."""
    return any(is_list(keys, a) for a in argv)


def _check(key: str, value: str, items: list[str]) -> list[str]:
    if key == "seeds":
        bad = [x for x in items if not x.isdigit()]
        if bad:
            raise ConfigError(f"seeds={value} is not valid: {bad[0]!r} is not a seed; seeds takes a list of integers "
                              f">= 0, e.g. seeds=[0,1,2]")
        return [str(int(x)) for x in items]
    if key == "algos":
        bad = [x for x in items if x not in config.ALGOS]
        if bad:
            raise ConfigError(f"algos={value} is not valid: {bad[0]!r} is not an algo; algos takes a list of "
                              f"{', '.join(config.ALGOS)}")
    if key == "rae.explor":
        bad = [x for x in items if x.lower() not in ("true", "false")]
        if bad:
            raise ConfigError(f"rae.explor={value} is not valid: {bad[0]!r} is not true or false; rae.explor takes "
                              f"true, false or a list of them, e.g. rae.explor=[false,true]")
        return [x.lower() for x in items]
    return items


def items(key: str, value: str) -> list[str]:
    """The checked values of ``key=value``, a list key."""
    v = value.strip()
    parts = [x.strip() for x in v[1:-1].split(",")] if v.startswith("[") and v.endswith("]") else []
    if not parts or not all(parts):
        raise ConfigError(f"{key}={value} is not valid: {key} takes a non-empty list of comma-separated values, "
                          f"e.g. {key}=[0,1]")
    parts = _check(key, value, parts)
    twice = sorted({x for x in parts if parts.count(x) > 1})
    if twice:
        raise ConfigError(f"{key}={value} is not valid: it repeats {twice[0]} (members need distinct run "
                          f"directories)")
    return parts


def split(keys: dict[str, str], argv: list[str]) -> tuple[dict[str, list[str]], list[str]]:
    """``(lists, rest)``: the checked items of every list key among ``argv`` (in their order) and the other
    overrides; a solo key given with its list key (``seed=`` with ``seeds=``) is refused."""
    lists: dict[str, list[str]] = {}
    rest = []
    for a in argv:
        if is_list(keys, a):
            key, _, value = a.partition("=")
            lists[key] = items(key, value)
        else:
            rest.append(a)
    given = {o.lstrip("+~").partition("=")[0] for o in rest}
    for many, one in keys.items():
        if many in lists and one in given and one != many:
            raise ConfigError(f"pass either {one}= or {many}=, not both")
    return lists, rest
