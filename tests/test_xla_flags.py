"""The project's XLA_FLAGS defaults (envs_mjx/xla_flags.py): added once, never over a user's value, set by the CLIs
(not on import)."""

import os
import subprocess
import sys

from envs_mjx import xla_flags

FLAG = "--xla_gpu_experimental_enable_fusion_autotuner"


def test_defaults_added_once_and_user_value_kept():
    f = xla_flags.with_defaults("")
    assert f == f"{FLAG}=false"
    assert xla_flags.with_defaults(f) == f  # idempotent
    assert xla_flags.with_defaults("--xla_dump_to=/tmp/x") == f"--xla_dump_to=/tmp/x {FLAG}=false"
    for user in (f"{FLAG}=true", f"--a=1 {FLAG}=true --b=2", FLAG):
        assert xla_flags.with_defaults(user) == user
    # a longer flag sharing the prefix is not the same flag
    assert xla_flags.with_defaults(f"{FLAG}_x=1").endswith(f"{FLAG}=false")


def test_apply_respects_opt_out():
    env = {"XSRL_KEEP_XLA_FLAGS": "1", "XLA_FLAGS": "--a=1"}
    xla_flags.apply(env)
    assert env["XLA_FLAGS"] == "--a=1"
    env = {}
    xla_flags.apply(env)
    assert env["XLA_FLAGS"] == f"{FLAG}=false"


def _clean_env() -> dict:
    return {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "XSRL_KEEP_XLA_FLAGS")}


def test_importing_the_envs_changes_nothing_and_prints_nothing():
    code = "import os, envs_mjx, xsrl_jax.train; print(os.environ.get('XLA_FLAGS', '<unset>'))"
    p = subprocess.run([sys.executable, "-c", code], env=_clean_env(), capture_output=True, text=True, check=True)
    assert p.stdout == "<unset>\n"  # no flag set, and no "Failed to import warp" from MJX's optional backend
    assert "warp" not in p.stderr


def test_the_trainer_cli_sets_the_flag_before_the_backend_starts():
    code = ("import os, sys\n"
            "from jax._src import xla_bridge\n"
            "from xsrl_jax import train\n"
            "assert not xla_bridge.backends_are_initialized()  # importing the trainer starts no backend\n"
            "sys.argv = ['train', '--help']\n"
            "try:\n    train.main()\nexcept SystemExit:\n    pass\n"
            "import jax\n"
            "print(os.environ['XLA_FLAGS']); print(float(jax.jit(lambda x: x + 1)(1.0)))\n")
    out = subprocess.run([sys.executable, "-c", code], env=_clean_env(), capture_output=True, text=True,
                         check=True).stdout
    assert out.strip().split("\n")[-2:] == [f"{FLAG}=false", "2.0"]  # set, and the backend accepts it
