"""The one compatibility shim this project needs to run Brax training on jax >= 0.10 (spec 13).

brax 0.14.2 (``sac/train.py``, ``ppo/train.py``, ``training/pmap.py``) calls ``jax.device_put_replicated``, which
jax 0.10 removed. brax main fixed this in commit 303d89d (2026-03-25) but no release has the fix yet.
:func:`install` defines the function when it is missing, as JAX's migration note suggests: the pytree stacked once
per device and put with a sharding over those devices along the new leading axis (what ``jax.pmap`` expects).

Drop this module (and its callers' ``install()``) once a brax release with the upstream fix is required.
Tested in ``tests/test_transfer.py::test_brax_compat_shim``.
"""

from __future__ import annotations

from typing import Any, Sequence

import jax
import jax.numpy as jnp
import numpy as np

AXIS = "i"  # brax.training.agents.*.train._PMAP_AXIS_NAME


def device_put_replicated(x: Any, devices: Sequence[jax.Device]) -> Any:
    """Every leaf of ``x`` stacked ``len(devices)`` times, the copy ``i`` on ``devices[i]``."""
    devices = list(devices)
    if not devices:
        raise ValueError("device_put_replicated needs at least one device")
    # the axis is named as Brax's pmap axis ('i'): the replicated state then carries the same sharding as the pmap
    # outputs, and a program fed with either (Brax's first evaluation and the later ones) compiles once
    mesh = jax.sharding.Mesh(np.array(devices), (AXIS,))
    sharding = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec(AXIS))

    def put(leaf):
        leaf = jnp.asarray(leaf)
        return jax.device_put(jnp.broadcast_to(leaf[None], (len(devices),) + leaf.shape), sharding)

    return jax.tree.map(put, x)


def needed() -> bool:
    """Whether this jax lacks ``jax.device_put_replicated``."""
    return not hasattr(jax, "device_put_replicated")


def install() -> bool:
    """Defines ``jax.device_put_replicated`` if this jax has none. Returns True when it was installed now."""
    if not needed():
        return False
    jax.device_put_replicated = device_put_replicated
    return True
