"""``python -m xsrl_jax.transfer``: the command is :mod:`xsrl_jax.cli.transfer` (this package is the transfer
runs themselves; the entry point is the one module of it that imports the CLI layer)."""

from xsrl_jax.cli.transfer import main

if __name__ == "__main__":
    main()
