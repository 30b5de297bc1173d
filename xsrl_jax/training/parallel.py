"""Data-parallel XSRL over the agents with ``jax.sharding`` (one code path for 1..N devices).

The agents (the leading axis of the env state and of the recurrent states s_t) are split across a 1-d mesh
``('agents',)``; parameters, optimiser states and keys are replicated. The jitted epoch is the same function as on
one device: XLA's SPMD partitioner runs every agent's env step on its own device, and the batch means of the losses
(next-frame loss, inverse model, intrinsic terms) become all-reduces, i.e. the gradients are averaged with
collectives inside the jitted epoch; every device then applies the same Adam step to its replica.

Several hosts: call ``jax.distributed.initialize()`` before building the mesh (``devices=all`` then spans every
process's devices); nothing here launches processes.
"""

from __future__ import annotations

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

AXIS = "agents"


def resolve_devices(devices, num_envs: int) -> list:
    """``devices``: 'all', an int N (the first N devices) or 1. The agents must split evenly."""
    avail = jax.devices()
    if devices in ("all", None):
        n = len(avail)
    else:
        try:
            n = int(devices)
        except (TypeError, ValueError):
            raise ValueError(f"devices must be 'all' or a positive int; got {devices!r}") from None
        if not 1 <= n <= len(avail):
            raise ValueError(f"devices={n} but {len(avail)} device(s) are available: {avail}")
    if num_envs % n:
        raise ValueError(f"num_envs ({num_envs}) must be a multiple of the number of devices ({n})")
    return avail[:n]


def make_mesh(devices: list) -> Mesh:
    return Mesh(np.asarray(devices), (AXIS,))


def carry_shardings(carry, mesh: Mesh, num_envs: int):
    """A pytree of shardings like ``carry``: leaves of the env state and of ``s`` whose leading axis is the agents
    are split over the mesh; everything else (learner state, keys) is replicated."""
    split = NamedSharding(mesh, PartitionSpec(AXIS))
    rep = NamedSharding(mesh, PartitionSpec())

    def per_agent(x):
        return split if np.ndim(x) >= 1 and np.shape(x)[0] == num_envs else rep

    return carry.replace(xsrl=jax.tree.map(lambda _: rep, carry.xsrl),
                         env_state=jax.tree.map(per_agent, carry.env_state), s=split, key=rep)


def shard(carry, mesh: Mesh, num_envs: int):
    """Places ``carry`` on the mesh (agents split, the rest replicated)."""
    return jax.device_put(carry, carry_shardings(carry, mesh, num_envs))


def jit_epoch(epoch_fn, carry, mesh: Mesh, num_envs: int):
    """``jax.jit`` of an epoch function whose carry stays sharded the same way from epoch to epoch."""
    sh = carry_shardings(carry, mesh, num_envs)
    return jax.jit(epoch_fn, in_shardings=(sh,), out_shardings=(sh, None), donate_argnums=0)
