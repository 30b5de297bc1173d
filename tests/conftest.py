"""Test set-up: CPU only, a persistent XLA compilation cache so that the same programs (an env step, an XSRL
epoch) compile once per pytest run even when built again by another test or a subprocess, and one directory of
test datasets per pytest run (``XSRL_TEST_TESTSETS``), shared by its tests, its subprocesses and its xdist workers."""

from __future__ import annotations

import contextlib
import os
import tempfile
import time
import uuid

import pytest

os.environ.setdefault("JAX_PLATFORMS", "cpu")
_CACHE = os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", os.path.join(tempfile.gettempdir(), "xsrl_jax_xla_cache"))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "0")

# the flags the CLIs set (envs_mjx/xla_flags.py): XLA_FLAGS is part of the persistent cache's key, so with the same
# flags a program built in a test and the same program built by a CLI subprocess compile once
from envs_mjx import xla_flags  # noqa: E402

xla_flags.apply()

import jax  # noqa: E402

jax.config.update("jax_compilation_cache_dir", _CACHE)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)


def pytest_configure(config):
    # set before xdist starts its workers, which inherit it; a worker started otherwise takes the run's uid
    uid = getattr(config, "workerinput", {}).get("testrunuid") or uuid.uuid4().hex
    os.environ.setdefault("XSRL_TEST_TESTSETS", os.path.join(tempfile.gettempdir(), f"xsrl_jax_testsets_{uid}"))


LOWER_EVENT = "/jax/core/compile/jaxpr_to_mlir_module_duration"  # jax.monitoring's event of one jit lowering


@contextlib.contextmanager
def lowered_functions():
    """Collects the names of the functions that ``jax.jit`` lowers inside the block (through jax.monitoring's public
    listeners). A program called again with arguments of the same shapes, dtypes, shardings and commitment hits its
    in-memory cache and lowers nothing; any miss (a new trace, or only a committed argument) lowers it again."""
    names: list[str] = []

    def listen(event: str, duration: float, **kwargs) -> None:
        if event == LOWER_EVENT:
            name = str(kwargs.get("fun_name", ""))
            names.append(name[4:-1] if name.startswith("jit(") else name)

    jax.monitoring.register_event_duration_secs_listener(listen)
    try:
        yield names
    finally:
        jax.monitoring.unregister_event_duration_listener(listen)


@pytest.fixture
def lowered():
    """:func:`lowered_functions` for a test: ``with lowered() as names: ...``."""
    return lowered_functions


def wait_for_checkpoint(proc, run_dir, timeout: float = 900, poll: float = 0.2) -> None:
    """Waits until the run in ``run_dir`` (a ``subprocess.Popen`` of a trainer CLI) has written its first checkpoint,
    or has exited, or ``timeout`` seconds passed."""
    from xsrl_jax.checkpoint import Checkpointer

    ck = os.path.join(str(run_dir), "checkpoints")
    deadline = time.time() + timeout
    while time.time() < deadline and proc.poll() is None:
        if os.path.exists(ck) and Checkpointer(ck).latest_step() is not None:
            return
        time.sleep(poll)


@pytest.fixture
def checkpoint_wait():
    """:func:`wait_for_checkpoint` for a test."""
    return wait_for_checkpoint


# The costliest test files first (one worker's seconds per file: BENCHMARKS.md, "Test suite"). scripts/test.sh runs
# xdist with --dist loadfile --no-loadscope-reorder: each worker takes whole files in this order, so the long files
# start early and the two workers end together. The order within a file is kept; the rest stay in path order.
COSTLIEST_FIRST = ("test_population.py", "test_sac_population.py", "test_transfer.py", "test_envs.py", "test_cli.py",
                   "test_train.py", "test_physics.py", "test_probes.py", "test_networks.py", "test_maze.py",
                   "test_rae.py", "test_host.py")


def pytest_collection_modifyitems(session, config, items):
    rank = {name: i for i, name in enumerate(COSTLIEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # a stable sort
