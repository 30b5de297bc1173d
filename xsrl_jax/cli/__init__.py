"""Every entry point: config checks and refusals, list keys -> populations, Ctrl-C, exit statuses.

``python -m xsrl_jax.train`` (and ``rae``, ``transfer``, ``evaluate``, ``sac_population``, ``population``) are thin
entry modules that call the ``main`` of the module of the same name here. The convention they share (exit statuses
2 refused, 1 failed, 130 interrupted; one line without a traceback) is :mod:`xsrl_jax.cli.command`'s; list keys
(``seeds=[...]``) are parsed by :mod:`xsrl_jax.cli.lists` alone.
"""
