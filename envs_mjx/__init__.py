"""Vmapped, jitted MJX pixel environments of XSRL: ``envs_mjx.make(name, mode=..., **overrides)``.

Importing the package has no side effect on the process: the project's XLA flags are set by the CLIs, which call
``envs_mjx.xla_flags.apply()`` first (see that module). MuJoCo's MJX prints a line when its optional Warp backend is
not installed; that line (and only that one) is dropped here.
"""

from __future__ import annotations

import contextlib
import io
import re
import sys


def _import_mjx_quietly() -> None:
    """Imports ``mujoco.mjx``, dropping the lines its optional Warp backend prints when Warp is not installed
    ("Failed to import warp: No module named 'warp'"); anything else it prints goes to stdout as before."""
    if "mujoco.mjx" in sys.modules:
        return
    absent = re.compile(r"Failed to import (mujoco_)?warp: No module named '(warp|mujoco_warp)[\w.]*'\n?$")
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        import mujoco.mjx  # noqa: F401
    for line in buf.getvalue().splitlines(keepends=True):
        if not absent.match(line):
            sys.stdout.write(line)


_import_mjx_quietly()

import dataclasses  # noqa: E402
import functools  # noqa: E402

from envs_mjx.base import MODES, EnvConfig, Offers, PixelEnv  # noqa: E402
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


def name_of(env: PixelEnv | VecEnv) -> str:
    """The registry name of ``env`` (or of a subclass of a registered env; a VecEnv's env)."""
    inner = env.env if isinstance(env, VecEnv) else env
    for name, cls in _REGISTRY.items():
        if isinstance(inner, cls):
            return name
    raise ValueError(f"{type(inner).__name__} is not one of the registered envs {names()}")


@functools.lru_cache(maxsize=None)
def offers(name: str) -> Offers:
    """What env ``name`` declares (:class:`envs_mjx.base.Offers`, of its default config), without a caller having
    to build it: e.g. the mode its test trajectory runs in, or its score's normalisation."""
    return make(name).offers


__all__ = ["EnvConfig", "Offers", "PixelEnv", "VecEnv", "make", "names", "default_config", "offers", "name_of"]
