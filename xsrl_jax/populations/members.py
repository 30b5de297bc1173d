"""What every population (XSRL, RAE, SAC) checks of its member configs before anything is built or written."""

from __future__ import annotations

import os

__all__ = ["check_run_dirs"]


def check_run_dirs(cfgs: list[dict], error_cls: type[Exception] = ValueError) -> None:
    """At least one member, and each member in a run directory of its own (``error_cls`` otherwise)."""
    if not cfgs:
        raise error_cls("a population needs at least one member config")
    dirs = [os.path.abspath(c["run_dir"]) for c in cfgs]
    if len(set(dirs)) != len(dirs):
        raise error_cls(f"population members need distinct run_dir, got {[c['run_dir'] for c in cfgs]}")
