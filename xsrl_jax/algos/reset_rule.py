"""The twin-policy reset rule of XSRL (spec 3.6): once per epoch the two discovery policies' mean intrinsic rewards
are compared with a 5 % margin; a policy that stays better for ``patience`` epochs replaces the other, a tie
re-creates pi2, and after ``keep_first_after`` wins of pi1 pi2 is copied from pi1 instead (keep-first)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class ResetCounters:
    pi2_wins: jax.Array
    pi1_wins: jax.Array
    ties: jax.Array
    keep_first_count: jax.Array
    keep_first: jax.Array  # bool


NONE, PI2_BETTER, PI1_BETTER, TIE = 0, 1, 2, 3
EVENTS = {NONE: "none", PI2_BETTER: "pi2_better", PI1_BETTER: "pi1_better", TIE: "tie"}


def reset_decision(c: ResetCounters, r1: jax.Array, r2: jax.Array, margin: float = 0.05, patience: int = 2,
                   keep_first_after: int = 5) -> tuple[ResetCounters, jax.Array, jax.Array]:
    """spec 3.6: once per epoch, compare the policies' mean intrinsic rewards with a 5 % margin.

    Returns (counters, event, copy_first): event is what reached its patience (NONE, PI2_BETTER, PI1_BETTER, TIE);
    copy_first says pi2 <- pi1 instead of re-creating pi2 (the keep-first-policy rule)."""
    f = lambda x: x * (1 - jnp.sign(x) * margin)  # noqa: E731
    z = jnp.zeros((), jnp.int32)
    pi2 = f(r2) > r1
    pi1 = ~pi2 & (f(r1) > r2)
    tie = ~pi2 & ~pi1 & ~c.keep_first  # under keep-first, ties stop counting
    p2 = jnp.where(pi2, c.pi2_wins + 1, jnp.where(pi1 | tie, z, c.pi2_wins))
    p1 = jnp.where(pi1, c.pi1_wins + 1, jnp.where(pi2 | tie, z, c.pi1_wins))
    tt = jnp.where(tie, c.ties + 1, jnp.where(pi2 | pi1, z, c.ties))
    event = jnp.where(p2 >= patience, PI2_BETTER, jnp.where(p1 >= patience, PI1_BETTER,
                                                              jnp.where(tt >= patience, TIE, NONE)))
    kcount = jnp.where(event == PI1_BETTER, c.keep_first_count + 1,
                       jnp.where(event == PI2_BETTER, z, c.keep_first_count))
    keep = jnp.where(event == PI2_BETTER, False, c.keep_first | (kcount >= keep_first_after))
    copy_first = (event == PI1_BETTER) & keep
    fired = event != NONE
    counters = ResetCounters(jnp.where(fired, z, p2), jnp.where(fired, z, p1), jnp.where(fired, z, tt), kcount,
                             keep)
    return counters, event.astype(jnp.int32), copy_first
