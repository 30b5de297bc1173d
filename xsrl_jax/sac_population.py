"""``python -m xsrl_jax.sac_population``: the command is :mod:`xsrl_jax.cli.sac_population`."""

from xsrl_jax.cli.sac_population import main

if __name__ == "__main__":
    main()
