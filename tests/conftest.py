"""Test set-up: CPU only, a persistent XLA compilation cache so that the same programs (an env step, an XSRL
epoch) compile once per pytest run even when built again by another test or a subprocess, and one directory of
test datasets per pytest run (``XSRL_TEST_TESTSETS``), shared by its tests, its subprocesses and its xdist workers,
runs that several test files read (:func:`shared_run`), made once per pytest run, and the small XSRL and RAE
configurations the training tests share (``XSRL_SMALL``, ``RAE_SMALL``: one set of programs each)."""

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

# PyTorch stands in as a module that raises RuntimeError when imported (tests/no_torch/torch), first on the path of
# the tests and of every CLI they start: many users have PyTorch beside the project, which must never import it
# (tensorboardX imports it whenever it can; importing it into a process that runs JAX's CUDA backend can kill it)
NO_TORCH = os.path.join(os.path.dirname(os.path.abspath(__file__)), "no_torch")
sys.path.insert(0, NO_TORCH)
os.environ["PYTHONPATH"] = os.pathsep.join([NO_TORCH, *filter(None, [os.environ.get("PYTHONPATH")])])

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


# Env options for tests that step an env's programs with in-range actions: no range check. The check is a host
# callback inside the jitted step (tests/test_envs.py tests it), and JAX keeps no program with a host callback in the
# persistent compilation cache: each env instance's step would compile again, in every test and process.
UNCHECKED = {"check_actions": False}


QUICK_EPOCHS = 2
# no video (the small run makes one: tests/test_cli.py): its rollout would be one more program of this config
QUICK_RUN = ["preset=quick", f"max_epochs={QUICK_EPOCHS}", "video_every=0"]


@pytest.fixture(scope="session")
def quick_run() -> str:
    """The quick preset's first ``QUICK_EPOCHS`` epochs on the pendulum, trained by the training CLI as a user runs
    it (``python -m xsrl_jax.train preset=quick ...``), once per pytest run: the CLI smoke test
    (tests/test_train.py) and the probes' learning test (tests/test_probes.py) read it."""
    return shared_run("quick", lambda path: _train_cli(path, QUICK_RUN))


# The tests' one small XSRL on the pendulum, for every test that trains one (in process, as a population or by the
# CLI): 4 agents (two per policy), 16-step epochs, intrinsic sampling every 2 steps, policy updates every 8, the
# convolutions as matmuls (impl=matmul: the formulation a population takes on CPU for impl=auto, so that a
# population's member and the solo run compute the same formulas, tests/test_population.py). One configuration:
# its programs (init, epoch, evaluation) compile once per pytest run, in process or in a CLI subprocess. No probes
# after each epoch (phi over the probe set, ~1.3 s of CPU an epoch): the quick run has them (tests/test_probes.py).
XSRL_SMALL = ["num_envs=4", "algo.pi_batch_size=8", "algo.min_pi_update=8", "algo.epoch_steps=16", "video_every=0",
              "progress=false", "tensorboard=false", "early_stopping.enabled=false", "algo.impl=matmul",
              "probe_every=0"]
# the tests' small RAE on the pendulum: 2 agents, 8-step epochs, no probes, the convolutions as matmuls
RAE_SMALL = ["num_envs=2", "rae.epoch_steps=8", "progress=false", "tensorboard=false", "early_stopping.enabled=false",
             "probe_every=0", "rae.impl=matmul"]
# XSRL_SMALL with its progress line and early stopping that stops at epoch 3 exactly: the same programs (the runner's
# options are not part of them). The transfer tests run SAC on its phi with repr.impl's default (auto), whatever
# the run trained with: SAC's programs on a matmul phi compile much longer (BENCHMARKS.md, "Test suite").
SMALL_RUN = [o for o in XSRL_SMALL if not o.startswith(("progress=", "early_stopping."))] + [
    "early_stopping.min_epochs=2", "early_stopping.patience=1", "early_stopping.rel_tol=1"]


def hydra_config(run_dir, overrides: list, module: str = "xsrl_jax.conf", name: str = "config") -> dict:
    """The resolved config of a CLI's Hydra tree (``module``, its primary config ``name``) for ``run_dir``, this
    pytest run's test sets and ``overrides``, as the CLI would build it."""
    from hydra import compose, initialize_config_module
    from omegaconf import OmegaConf

    with initialize_config_module(module, version_base="1.3"):
        cfg = compose(name, overrides=[f"run_dir={run_dir}", f"testset_dir={os.environ['XSRL_TEST_TESTSETS']}",
                                       *overrides])
    return OmegaConf.to_container(cfg, resolve=True)


def xsrl_config(run_dir, overrides: list) -> dict:
    """The training CLI's resolved config (``python -m xsrl_jax.train``) for ``run_dir`` and ``overrides``."""
    return hydra_config(run_dir, overrides)


def rae_config(run_dir, overrides: list) -> dict:
    """The RAE CLI's resolved config (``python -m xsrl_jax.rae``) for ``run_dir`` and ``overrides``."""
    from xsrl_jax import config
    from xsrl_jax.cli import resolvers

    config.register()
    resolvers.register_rae()
    return hydra_config(run_dir, overrides, "xsrl_jax.conf_transfer", "rae")


def run_leaves(run_dir, epoch: int) -> list:
    """The leaves (numpy arrays) of the carry a training run directory's checkpoint of ``epoch`` holds."""
    import json

    import jax
    import numpy as np

    from xsrl_jax.training import host
    from xsrl_jax.training import runs
    from xsrl_jax.training import train_xsrl as train
    from xsrl_jax.algos import xsrl
    from xsrl_jax.training.checkpoint import Checkpointer

    cfg = json.load(open(os.path.join(run_dir, "config.json")))
    xcfg = runs.algo_config(cfg["algo"], cfg["num_envs"])
    if cfg["env"]["name"] in host.HOST_ENVS:
        venv = runs.make_env(cfg["env"], cfg["num_envs"])
        template = host.init_carry(venv, xcfg, xsrl.Spec(venv.config.n_stack, venv.action_size),
                                   jax.random.PRNGKey(0))
        venv.close()
    else:
        template = train.programs(cfg["env"], xcfg).init(jax.random.PRNGKey(0))
    carry, _ = Checkpointer(os.path.join(run_dir, "checkpoints")).restore(template, step=epoch)
    return [np.asarray(x) for x in jax.tree.leaves(carry)]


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
    from xsrl_jax.training.checkpoint import Checkpointer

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
