"""Vmapped, jitted MJX pixel environments of XSRL: ``envs_mjx.make(name, mode=..., **overrides)``."""

from __future__ import annotations

from envs_mjx import xla_flags

xla_flags.apply()  # before anything starts JAX's backend (hence the late imports below)

import dataclasses  # noqa: E402

from envs_mjx.base import MODES, EnvConfig, PixelEnv  # noqa: E402
from envs_mjx.cheetah import Cheetah  # noqa: E402
from envs_mjx.maze import Maze  # noqa: E402
from envs_mjx.pendulum import Pendulum  # noqa: E402
from envs_mjx.wrappers import VecEnv  # noqa: E402

_REGISTRY: dict[str, type[PixelEnv]] = {"pendulum": Pendulum, "cheetah": Cheetah, "maze": Maze}


def names() -> list[str]:
    """The env names ``make`` accepts."""
    return sorted(_REGISTRY)


def default_config(name: str, mode: str = "srl") -> EnvConfig:
    return _env_class(name).config_cls(mode=mode)


def _env_class(name: str) -> type[PixelEnv]:
    if name not in _REGISTRY:
        raise ValueError(f"unknown env {name!r}; valid names: {names()}")
    return _REGISTRY[name]


def make(name: str, mode: str = "srl", num_envs: int | None = None, **overrides) -> PixelEnv | VecEnv:
    """Builds env ``name`` in ``mode`` ('srl' or 'task'); ``overrides`` replace fields of its config.

    With ``num_envs`` the result is a :class:`VecEnv` of that many agents (auto-reset, staggered horizons).
    """
    cls = _env_class(name)
    if mode not in MODES:
        raise ValueError(f"unknown mode {mode!r}; valid modes: {list(MODES)}")
    fields = [f.name for f in dataclasses.fields(cls.config_cls)
              if f.name != "mode" and f.name not in cls.unsupported_options]
    unknown = sorted(set(overrides) - set(fields))
    if unknown:
        raise ValueError(f"unknown option(s) {unknown} for env {name!r}; valid options: {fields}")
    env = cls(cls.config_cls(mode=mode, **overrides))
    return env if num_envs is None else VecEnv(env, num_envs)


__all__ = ["EnvConfig", "PixelEnv", "VecEnv", "make", "names", "default_config"]
