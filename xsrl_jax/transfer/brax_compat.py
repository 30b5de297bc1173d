"""The compatibility shims this project needs to run Brax training on jax >= 0.10 (spec 13).

brax 0.14.2 (``sac/train.py``, ``ppo/train.py``, ``training/pmap.py``) calls ``jax.device_put_replicated``, which
jax 0.10 removed. brax main fixed this in commit 303d89d (2026-03-25) but no release has the fix yet.
:func:`install` defines the function when it is missing, as JAX's migration note suggests: the pytree stacked once
per device and put with a sharding over those devices along the new leading axis (what ``jax.pmap`` expects).

With it, :func:`install` also makes Brax's ``acting.Evaluator`` compile its evaluation once: the evaluation env state
it starts from (``jit(reset)`` of plain keys) carries no mesh, while the state each evaluation returns carries the
policy parameters' one-device mesh (jax's sharding-in-types), so the second evaluation of every training run traced
and compiled the program again. The first state is put on that mesh (one device only: the case of every run here).

Drop this module (and its callers' ``install()``) once a brax release with the upstream fix is required.
Tested in ``tests/test_transfer.py::test_brax_compat_shim``.
"""

from __future__ import annotations

import functools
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


def _evaluator_init(init):
    @functools.wraps(init)
    def wrapped(self, *args, **kwargs):
        init(self, *args, **kwargs)
        devices = jax.local_devices()
        if len(devices) == 1:  # the evaluations' outputs live on device_put_replicated's mesh of this device
            sharding = jax.sharding.NamedSharding(jax.sharding.Mesh(np.array(devices), (AXIS,)),
                                                  jax.sharding.PartitionSpec())
            self._eval_state_to_donate = jax.device_put(self._eval_state_to_donate, sharding)

    wrapped.xsrl_jax_shim = True
    return wrapped


def install() -> bool:
    """Defines ``jax.device_put_replicated`` if this jax has none, and puts the first state of Brax's evaluations
    on the mesh of the later ones (module docstring). Returns True when it was installed now."""
    if not needed():
        return False
    from brax.training import acting

    jax.device_put_replicated = device_put_replicated
    if not getattr(acting.Evaluator.__init__, "xsrl_jax_shim", False):
        acting.Evaluator.__init__ = _evaluator_init(acting.Evaluator.__init__)
    return True
