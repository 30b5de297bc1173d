"""What an env declares beyond the step contract (``env.offers``, see :mod:`envs_mjx.base`): typed, immutable
declarations that learners read instead of asking which env they have."""

from __future__ import annotations

import dataclasses
from typing import Any, Callable

import jax
import numpy as np
from brax.envs.base import State

Controller = Callable[[np.ndarray, int], np.ndarray]  # (ground truth, decision index) -> action in [-1, 1]


@dataclasses.dataclass(frozen=True)
class Score:
    """What the task's score is (spec 6.6) and the original's normalisation constants (spec 6.7)."""

    name: str  # e.g. 'return', 'accumulated progress'
    low: float  # normalised to 0 (the original's open-loop average)
    high: float  # normalised to 1 (the original's ground-truth average)

    def normalise(self, score):
        """spec 6.7: (score - low) / (high - low), float64."""
        return (np.asarray(score, np.float64) - self.low) / (self.high - self.low)


@dataclasses.dataclass(frozen=True)
class ScriptedTestset:
    """The scripted test trajectory of the next-frame error (spec 8): ``decisions`` decisions of ``controller``
    (fed the ground truth of the current state) from a reset of the env in ``mode``. Where that reset starts from a
    random state, the probe set holds ``probe_rollouts`` such trajectories (from the next seeds), held out by
    rollout; one trajectory otherwise."""

    mode: str
    decisions: int
    controller: Controller
    probe_rollouts: int = 1


@dataclasses.dataclass(frozen=True)
class RandomStarts:
    """The original's ``randomExplor=True`` for this env (spec 5, RAE-explor): the env in ``mode`` with ``options``
    (defaults under the user's own) starts its episodes at random states; with ``policy``, half of the exploration
    steps come from a pretrained ground-truth policy."""

    mode: str
    options: tuple[tuple[str, Any], ...]
    policy: bool


@dataclasses.dataclass(frozen=True)
class Exploration:
    """Where the agents went (the paper's Figure 6): the extent of the visited-positions map, the walls to draw on
    it, and the per-agent quantities after a step (batched on a VecEnv)."""

    extent: tuple[tuple[float, float], tuple[float, float]]  # (x0, x1), (y0, y1)
    walls: tuple[tuple[tuple[float, float], tuple[float, float]], ...]  # segments ((xa, ya), (xb, yb))
    stats: Callable[[State], dict[str, jax.Array]]  # {'xy': float32[..., 2], 'end_reached': bool[...]}


@dataclasses.dataclass(frozen=True)
class Offers:
    """What an env declares beyond the step contract; None (or ()) where it has nothing of the kind."""

    ground_truth: tuple[str, ...]  # the names of the components of obs['ground_truth'], in order
    score: Score
    testset: ScriptedTestset | None = None
    random_starts: RandomStarts | None = None
    bump: Callable[[State, jax.Array], jax.Array] | None = None  # would the action be reverted (hit a wall)? bool
    exploration: Exploration | None = None
    position: tuple[str, ...] = ()  # the names of the components of obs['position'] where the env has one
