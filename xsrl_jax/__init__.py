"""XSRL (eXploratory State Representation Learning, Merckling et al. 2022) in JAX/Flax."""

__version__ = "0.1.0"

import envs_mjx.xla_flags as _xla_flags  # noqa: E402  (XLA_FLAGS defaults, before JAX's backend starts)

_xla_flags.apply()
