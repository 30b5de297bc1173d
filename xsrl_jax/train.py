"""``python -m xsrl_jax.train``: the command is :mod:`xsrl_jax.cli.train`."""

from xsrl_jax.cli.train import main

if __name__ == "__main__":
    main()
