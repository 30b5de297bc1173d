"""The project's XLA_FLAGS defaults (envs_mjx/xla_flags.py): added once, never over a user's value, set on import."""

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


def test_import_sets_the_flag_before_the_backend_starts():
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "XSRL_KEEP_XLA_FLAGS")}
    code = ("import envs_mjx, os, jax; print(os.environ['XLA_FLAGS']); "
            "print(float(jax.jit(lambda x: x + 1)(1.0)))")  # the backend accepts the flag
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True).stdout
    assert out.strip().split("\n")[-2:] == [f"{FLAG}=false", "2.0"]  # (MJX may print 'Failed to import warp' first)
