"""``python -m xsrl_jax.population ...``: the same as ``python -m xsrl_jax.train seeds=[...] algos=[...] ...``
(:mod:`xsrl_jax.cli.population`)."""

from xsrl_jax.cli.population import main as _population_main


def main(argv: list[str] | None = None) -> None:
    from envs_mjx import xla_flags

    xla_flags.apply()  # as xsrl_jax.train, before JAX's backend starts
    _population_main("train", argv)


if __name__ == "__main__":
    main()
