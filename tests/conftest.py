"""Test set-up: CPU only, a persistent XLA compilation cache so that the same programs (an env step, an XSRL
epoch) compile once per pytest run even when built again by another test or a subprocess, and one directory of
test datasets per pytest run (``XSRL_TEST_TESTSETS``), shared by its tests, its subprocesses and its xdist workers,
and runs that several test files read (:func:`shared_run`), made once per pytest run."""

from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import os
import shutil
import subprocess
import sys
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
    os.environ.setdefault("XSRL_TEST_RUNS", os.path.join(tempfile.gettempdir(), f"xsrl_jax_runs_{uid}"))


def shared_run(name: str, make) -> str:
    """The directory ``$XSRL_TEST_RUNS/name``, made once per pytest run by ``make(path)`` (a training run that
    tests of several files read): the first worker to ask makes it under an exclusive lock, the others wait for it
    and reuse it. Tests read it; a test that writes into a run directory copies it first."""
    root = os.environ["XSRL_TEST_RUNS"]
    os.makedirs(root, exist_ok=True)
    path, done = os.path.join(root, name), os.path.join(root, name + ".done")
    with open(os.path.join(root, name + ".lock"), "a") as lock:  # closing it releases the lock
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not os.path.exists(done):
            if os.path.exists(path):  # a make that failed in another worker: start again
                shutil.rmtree(path)
            make(path)
            open(done, "w").close()
    return path


ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _train_cli(run_dir: str, args: list[str]) -> subprocess.CompletedProcess:
    """``python -m xsrl_jax.train run_dir=... testset_dir=<this run's> *args``, which must succeed."""
    cmd = [sys.executable, "-m", "xsrl_jax.train", f"run_dir={run_dir}",
           f"testset_dir={os.environ['XSRL_TEST_TESTSETS']}", *args]
    p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=1800)
    if p.returncode != 0:
        raise AssertionError(f"{cmd} failed:\n{p.stdout[-3000:]}\n{p.stderr[-3000:]}")
    return p


QUICK_EPOCHS = 2
QUICK_RUN = ["preset=quick", f"max_epochs={QUICK_EPOCHS}", f"video_every={QUICK_EPOCHS}", "video_steps=8"]


@pytest.fixture(scope="session")
def quick_run() -> str:
    """The quick preset's first ``QUICK_EPOCHS`` epochs on the pendulum, trained by the training CLI as a user runs
    it (``python -m xsrl_jax.train preset=quick ...``), once per pytest run: the CLI smoke test
    (tests/test_train.py) and the probes' learning test (tests/test_probes.py) read it."""
    return shared_run("quick", lambda path: _train_cli(path, QUICK_RUN))


# a small XSRL: 2 agents (one per policy), 64-step epochs, policy updates every 32 steps; early stopping that stops at
# epoch 3 exactly
SMALL_RUN = ["num_envs=2", "algo.pi_batch_size=8", "algo.min_pi_update=32", "algo.epoch_steps=64", "video_every=0",
             "tensorboard=false", "early_stopping.min_epochs=2", "early_stopping.patience=1",
             "early_stopping.rel_tol=1"]


@dataclasses.dataclass(frozen=True)
class SharedRun:
    path: str  # the run directory (read it; copy it to write into it)
    args: list  # the overrides it was trained with (run_dir and testset_dir aside)
    stderr: str  # what the training CLI printed to stderr


@pytest.fixture(scope="session")
def small_run() -> SharedRun:
    """A finished small XSRL run on the pendulum, trained by the training CLI once per pytest run (``SMALL_RUN`` and
    ``resume=auto`` on a fresh run directory, which starts it; early stopping ends it at epoch 3; a video at the
    end): tests/test_cli.py's refusals, corrupt checkpoint and Ctrl-C tests and tests/test_transfer.py's
    representation tests read it."""
    extra = ["resume=auto", "video_every=3", "video_steps=4"]

    def make(path):
        with open(path + ".stderr", "w") as f:
            f.write(_train_cli(path, SMALL_RUN + extra).stderr)

    path = shared_run("small", make)
    return SharedRun(path, list(SMALL_RUN), open(path + ".stderr").read())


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
# start early and the two workers end together. test_probes.py comes after test_train.py's start, which makes the
# quick run they share (quick_run), so that its worker finds the run made instead of waiting for it. The order
# within a file is kept; the rest stay in path order.
COSTLIEST_FIRST = ("test_population.py", "test_sac_population.py", "test_transfer.py", "test_envs.py", "test_cli.py",
                   "test_train.py", "test_physics.py", "test_networks.py", "test_maze.py", "test_rae.py",
                   "test_host.py", "test_probes.py")


def pytest_collection_modifyitems(session, config, items):
    rank = {name: i for i, name in enumerate(COSTLIEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # a stable sort
