"""``python -m xsrl_jax.evaluate``: the command is :mod:`xsrl_jax.cli.evaluate`."""

from xsrl_jax.cli.evaluate import main

if __name__ == "__main__":
    main()
