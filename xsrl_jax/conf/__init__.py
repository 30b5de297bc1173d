"""Hydra configs of the training CLI (a package so that Hydra can find them by module). The ``algo`` group
(``xsrl``, ``xsrl_maxent``, ``xsrl_random``) is made of ``xsrl_jax.config.XSRLConfig``'s defaults, registered here;
the YAML files hold only what an env, a preset or a run changes."""

from xsrl_jax import config

config.register()
