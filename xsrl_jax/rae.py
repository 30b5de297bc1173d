"""``python -m xsrl_jax.rae``: the command is :mod:`xsrl_jax.cli.rae`."""

from xsrl_jax.cli.rae import main

if __name__ == "__main__":
    main()
