"""Hydra configs of the transfer and RAE CLIs (a package so that Hydra can find them by module). The ``rae`` and
``sac`` sections start from ``xsrl_jax.config.RAEConfig`` / ``SACConfig``'s defaults, registered here; the YAML files
hold only what an env, a preset or a run changes."""

from xsrl_jax import config

config.register()
