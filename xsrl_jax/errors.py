"""The exceptions every layer raises, a leaf of the package (it imports nothing of it).

A refused command (:class:`ConfigError`, or any error marked :class:`Refusal` by :func:`refusal`) exits with
status 2 before its run directory is touched; a run that failed (the other errors here) exits with status 1
(``xsrl_jax.cli.exits``).
"""

from __future__ import annotations

__all__ = ["ConfigError", "Refusal", "refusal", "ReprError", "NotARunDir", "CheckpointError", "TrainingError",
           "RAEError"]


class ConfigError(ValueError):
    """A config that is refused before anything is built or written."""


class Refusal(Exception):
    """Marks an error raised before the run touched its run directory (the command is refused, exit status 2)."""


_REFUSALS: dict[type, type] = {}


def refusal(error_cls: type[Exception]) -> type[Exception]:
    """``error_cls`` marked as a :class:`Refusal` (still an ``error_cls`` for its callers)."""
    if error_cls not in _REFUSALS:
        _REFUSALS[error_cls] = type(error_cls.__name__, (error_cls, Refusal), {"__module__": error_cls.__module__})
    return _REFUSALS[error_cls]


class ReprError(ValueError):
    """A run directory that cannot be used: missing, of another kind, env or size, without a checkpoint, ..."""


class NotARunDir(ReprError, FileNotFoundError):
    """A path that is no run directory (missing, or without config.json)."""


class CheckpointError(RuntimeError):
    """Any failure to save, find, verify or restore a checkpoint."""


class TrainingError(RuntimeError):
    """A run that cannot go on (NaN loss, incompatible checkpoint, ...)."""


class RAEError(RuntimeError):
    """A run that cannot go on (NaN loss, incompatible checkpoint, missing exploration policy, ...)."""
