"""XLA flags this project sets by default, before JAX's backend starts (XLA reads ``XLA_FLAGS`` once, then).

- ``--xla_gpu_experimental_enable_fusion_autotuner=false``: with XLA's fusion autotuner on (its default in jax 0.11),
  the GPU compile of the maze's reset took 163 s on an H200, 159.5 s of it in the priority-fusion pass, and its
  training step did not compile in 200 s; with it off, 2.6 s and 12.9 s on an H100 (BENCHMARKS.md, "The maze's GPU
  compile"). The autotuner also picks some fusions' emitters by timing them on the card, so two processes could compile
  different code: off, a resumed GPU run compiles what the killed one did. CPU backends ignore the flag.

Nothing is set on import: the CLIs (``xsrl_jax.train``, ``rae``, ``transfer``, ``evaluate``, ``envs_mjx.demo`` and the
benchmark scripts) call :func:`apply` first thing; a library user calls it before using JAX. A flag already named in
``XLA_FLAGS`` is left as the user gave it; ``XSRL_KEEP_XLA_FLAGS=1`` leaves ``XLA_FLAGS``
untouched altogether (to measure the defaults against XLA's own).
"""

from __future__ import annotations

import os
import re
from collections.abc import MutableMapping

DEFAULTS: dict[str, str] = {"xla_gpu_experimental_enable_fusion_autotuner": "false"}


def with_defaults(flags: str) -> str:
    """``flags`` (an ``XLA_FLAGS`` string) with every default it does not name appended."""
    for name, value in DEFAULTS.items():
        if not re.search(rf"--{re.escape(name)}(=|\s|$)", flags):
            flags = f"{flags} --{name}={value}".strip()
    return flags


def apply(environ: MutableMapping[str, str] = os.environ) -> None:
    """Sets the defaults in ``environ['XLA_FLAGS']`` unless ``XSRL_KEEP_XLA_FLAGS=1``. Has an effect only before
    JAX's backend has started (the first array or device query of the process)."""
    if environ.get("XSRL_KEEP_XLA_FLAGS", "") == "1":
        return
    environ["XLA_FLAGS"] = with_defaults(environ.get("XLA_FLAGS", ""))
