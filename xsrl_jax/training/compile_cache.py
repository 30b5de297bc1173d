"""JAX's persistent compilation cache for the CLIs (config key ``compile_cache``; ``null`` turns it off).

A training step takes 30-60 s to compile on the GPU and 1-3 minutes on the 2-core CPU (BENCHMARKS.md); with the
cache, a resumed run, a second seed or the next run of the same config loads the compiled programs instead. JAX keys
each entry on the program, the compile options and flags, the backend and its version: a different config simply
misses. The default directory is ``$JAX_COMPILATION_CACHE_DIR`` if set, else ``~/.cache/xsrl_jax/jax``.
"""

from __future__ import annotations

import os
import warnings

import jax

DEFAULT_DIR = "~/.cache/xsrl_jax/jax"


def enable(path: str | None, min_compile_time_s: float = 1.0) -> str | None:
    """Points JAX's persistent cache at ``path`` (created if missing) for programs that took at least
    ``min_compile_time_s`` to compile; returns the absolute directory, or None when ``path`` is empty / None.

    A ``path`` that cannot be created is an error, except the default directory, which only warns.
    Takes effect only if the process has not compiled anything yet (JAX reads the setting at its first compile)."""
    if path is None or str(path).strip().lower() in ("", "none", "null", "false", "off"):
        return None
    path = os.path.abspath(os.path.expanduser(str(path)))
    try:
        os.makedirs(path, exist_ok=True)
    except OSError as e:
        if path == os.path.abspath(os.path.expanduser(DEFAULT_DIR)):  # the default (e.g. a read-only home): go on
            warnings.warn(f"compilation cache directory {path} cannot be created ({e}); running without it")
            return None
        raise ValueError(f"compile_cache={path!r} cannot be created ({e}); pass compile_cache=null to run without "
                         f"the persistent compilation cache") from e
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", float(min_compile_time_s))
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return path
