"""Transfer: representations (frozen phi, RAE encoder, random network, ground truth, open loop) as the observation
of an env, and Brax's SAC on it (solo runs; populations are :mod:`xsrl_jax.populations.sac`)."""
