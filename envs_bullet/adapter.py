"""The PyBullet maze behind the contract the trainer asks of an env (``HostEnv``): the same ``Offers`` as the JAX
maze, its functions working on the host side.

The trainer steps a host env in Python (``xsrl_jax.host``): ``vec`` (an ``envs_bullet.vector.VecMaze``) steps the
agents and ``offers.bump(None, actions)`` tests actions against the envs' own bump test; ``offers.exploration.stats``
reads the positions from the step's ``info``. ``env`` is the JAX twin with the same options, used for what needs a
jitted env (the discovery-policy video; its frames equal PyBullet's, scripts/parity_maze.py), and ``testset`` names
the JAX env whose test trajectory the run is evaluated on. Importing this module starts no PyBullet.
"""

from __future__ import annotations

import dataclasses

import numpy as np

# env options of maze_bullet -> VecMaze / MazeEnv keywords (srl_horizon is the base of the 500..531 stagger)
MAZE_BULLET_OPTIONS = {"distractor": "distractor", "srl_horizon": "horizon", "workers": "workers"}


@dataclasses.dataclass(frozen=True)
class HostConfig:
    n_stack: int = 1
    image_size: int = 64
    mode: str = "srl"


class HostEnv:
    """A batch of host-stepped envs: ``vec``, ``env`` (the JAX twin), ``config``, ``action_size``, ``offers``,
    ``testset`` ((env name, options) of the JAX test set), ``num_envs``, ``close()``."""

    config = HostConfig()
    action_size: int

    def __init__(self) -> None:
        """Subclasses start their envs after this (a test can patch it to prove none are started)."""

    def close(self) -> None:
        self.vec.close()


class MazeBullet(HostEnv):
    """``VecMaze`` of ``num_envs`` original mazes (agent i seeded ``seed + i + 1`` as the original)."""

    action_size = 2  # the TurtleBot's moves in x and y

    def __init__(self, num_envs: int, seed: int, options: dict):
        import envs_mjx
        from envs_bullet.vector import VecMaze

        super().__init__()
        unknown = sorted(set(options) - set(MAZE_BULLET_OPTIONS))
        if unknown:
            raise ValueError(f"unknown option(s) {unknown} for env 'maze_bullet'; valid options: "
                             f"{sorted(MAZE_BULLET_OPTIONS)}")
        kw = {MAZE_BULLET_OPTIONS[k]: v for k, v in options.items()}
        self.vec = VecMaze(num_envs, seed=seed, mode="srl", **kw)
        twin = {k: v for k, v in options.items() if k in ("distractor", "srl_horizon")}
        self.env = envs_mjx.make("maze", check_actions=False, **twin)
        self.num_envs = num_envs
        self.testset = testset_of("maze_bullet", options)
        o = self.env.offers
        self.offers = dataclasses.replace(
            o, bump=lambda state, actions: self.vec.bumps(np.asarray(actions)),
            exploration=dataclasses.replace(o.exploration, stats=_maze_stats))


def _maze_stats(info: dict) -> dict[str, np.ndarray]:
    """Per-agent exploration quantities from ``VecMaze.step``'s info (positions before any reset)."""
    return {"xy": info["last_obs"]["ground_truth"][:, :2], "end_reached": np.asarray(info["end_reached"], bool)}


_HOST_ENVS: dict[str, type[HostEnv]] = {"maze_bullet": MazeBullet}
HOST_ENVS = tuple(sorted(_HOST_ENVS))


def make(name: str, num_envs: int, seed: int, options: dict) -> HostEnv:
    if name not in _HOST_ENVS:
        raise ValueError(f"unknown host env {name!r}; valid names: {list(HOST_ENVS)}")
    return _HOST_ENVS[name](num_envs, seed, options)


def action_size(name: str) -> int:
    return _HOST_ENVS[name].action_size


def testset_of(name: str, options: dict) -> tuple[str, dict]:
    """The test set of a host-env run: the JAX twin's (the twins' frames agree), with the run's distractor."""
    if name not in _HOST_ENVS:
        raise ValueError(f"unknown host env {name!r}; valid names: {list(HOST_ENVS)}")
    return "maze", {k: v for k, v in options.items() if k == "distractor"}
