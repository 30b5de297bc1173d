"""The CLIs' persistent compilation cache (xsrl_jax/training/compile_cache.py, config key ``compile_cache``)."""

import os
import subprocess
import sys
import textwrap

import pytest

from xsrl_jax.training import compile_cache

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_off_values_and_bad_path(tmp_path):
    for off in (None, "", "null", "None", "off"):
        assert compile_cache.enable(off) is None
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    with pytest.raises(ValueError, match=r"a_file/cache.*compile_cache=null"):
        compile_cache.enable(str(blocker / "cache"))


def test_unwritable_default_only_warns(tmp_path, monkeypatch):
    blocker = tmp_path / "home_is_a_file"
    blocker.write_text("x")
    monkeypatch.setattr(compile_cache, "DEFAULT_DIR", str(blocker / "cache"))
    with pytest.warns(UserWarning, match="running without it"):
        assert compile_cache.enable(str(blocker / "cache")) is None


@pytest.mark.parametrize("config_module, name", [("xsrl_jax.conf", "config"), ("xsrl_jax.conf_transfer", "config"),
                                                 ("xsrl_jax.conf_transfer", "rae")])
def test_every_cli_has_the_key(config_module, name, monkeypatch):
    from hydra import compose, initialize_config_module
    from omegaconf import OmegaConf

    from xsrl_jax.cli import resolvers

    resolvers.register_rae()
    resolvers.register_transfer()
    for env, want in ((None, os.path.expanduser(compile_cache.DEFAULT_DIR)), ("/tmp/somewhere", "/tmp/somewhere")):
        if env is None:
            monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR", raising=False)
        else:
            monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", env)
        with initialize_config_module(config_module, version_base="1.3"):
            cfg = OmegaConf.to_container(compose(name), resolve=True)
        assert os.path.expanduser(cfg["compile_cache"]) == want


def test_a_second_process_loads_instead_of_compiling(tmp_path):
    """Two fresh processes compile the same program: the second finds it in the cache directory."""
    code = textwrap.dedent(f"""
        import jax, jax.numpy as jnp
        from jax._src import monitoring
        from xsrl_jax.training import compile_cache
        hits = []
        monitoring.register_event_listener(lambda e, **kw: hits.append(e) if e.endswith("cache_hits") else None)
        compile_cache.enable({str(tmp_path / "cc")!r}, min_compile_time_s=0)
        f = jax.jit(lambda x: jnp.tanh(x @ x.T).sum())
        print(float(f(jnp.ones((32, 32)))), len(hits))
    """)
    env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
    runs = [subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True,
                           check=True).stdout.split()[-2:] for _ in range(2)]
    assert runs[0][0] == runs[1][0]  # same value
    assert int(runs[0][1]) == 0 and int(runs[1][1]) >= 1  # the second process hit the cache
    assert any(n.startswith("jit_") for n in os.listdir(tmp_path / "cc"))
