"""Transfer: SAC (Brax) on a frozen representation of the MJX pixel envs (spec 6, 7).

    python -m xsrl_jax.transfer env=pendulum repr=xsrl repr.run_dir=runs/pendulum_xsrl_s0 seed=0
    python -m xsrl_jax.transfer -m env=pendulum repr=ground_truth,position,open_loop,random_network seed=0,1

The representations and the env SAC sees are in :mod:`xsrl_jax.transfer.representations`, Brax's SAC in
:mod:`xsrl_jax.transfer.sac`; this module is one transfer run and its score (spec 6.6, 6.7); the command is
:mod:`xsrl_jax.cli.transfer`.

A run directory holds ``config.json``, TensorBoard events and ``metrics.jsonl`` (the learning curve: ``eval/score``
= the original's score of 10 deterministic episodes), the final policy (``policy/``, Orbax) and ``result.json``
(the score of ``final_episodes`` deterministic episodes, normalised as Table 4).
"""

from __future__ import annotations

import os
import time

import jax
import numpy as np

import envs_mjx
from xsrl_jax.errors import refusal
from xsrl_jax.training import runner
from xsrl_jax.training import runs
from xsrl_jax.transfer import sac
from xsrl_jax.training.runlog import RunLogger
from xsrl_jax.transfer.representations import PIXEL_REPRS, REPRS, Representation, ReprEnv, ReprError, make_repr, make_task_env

LABELS = {"xsrl": "XSRL", "xsrl_maxent": "XSRL-MaxEnt", "xsrl_random": "XSRL-random", "rae": "RAE",
          "rae_explor": "RAE-explor", "random_network": "random network", "ground_truth": "ground truth",
          "position": "position", "open_loop": "open-loop"}


def env_score(env_name: str) -> envs_mjx.base.Score:
    """What the env's score is (spec 6.6) and its normalisation constants (spec 6.7), as the env declares them."""
    if env_name not in envs_mjx.names():
        raise ValueError(f"no normalisation constants for env {env_name!r}; known: {envs_mjx.names()}")
    return envs_mjx.offers(env_name).score


def normalise_score(env_name: str, score):
    """spec 6.7: (score - lo) / (hi - lo) with the original's constants (the open-loop and ground-truth averages of
    the original's rl/plot.py)."""
    return env_score(env_name).normalise(score)


def label(rep: Representation) -> str:
    """The name of a representation in Table 4 (its XSRL variant, RAE or RAE-explor)."""
    if rep.name == "xsrl":
        return LABELS.get(rep.meta.get("algo", "xsrl"), rep.meta.get("algo", "xsrl"))
    if rep.name == "rae":
        return LABELS["rae_explor" if rep.meta.get("explor") else "rae"]
    return LABELS[rep.name]


class TransferRun:
    """One transfer run directory: its env and representation (built and checked by ``__init__``, which writes
    nothing), then :meth:`open` (config.json, the logger), :meth:`progress` per evaluation, :meth:`finish` (the
    policy, result.json). :func:`run` drives one with ``sac.train_sac``, ``xsrl_jax.sac_population`` many."""

    def __init__(self, cfg: dict):
        self.cfg = cfg
        env_cfg = cfg["env"]
        self.scfg = sac.sac_config(cfg["sac"])  # bad keys fail before anything is built
        repr_cfg = dict(cfg["repr"])
        if repr_cfg.get("name") not in REPRS:
            raise ReprError(f"unknown representation {repr_cfg.get('name')!r}; valid: {list(REPRS)}")
        self.seed = int(cfg["seed"])
        self.env_name = env_cfg["name"]
        env = make_task_env(env_cfg["name"], pixels=repr_cfg["name"] in PIXEL_REPRS,
                            **dict(env_cfg.get("options") or {}))
        self.rep = make_repr(env, repr_cfg, jax.random.fold_in(jax.random.PRNGKey(self.seed), 7))
        self.renv = ReprEnv(env, self.rep)
        self.run_dir = cfg["run_dir"]
        self.final_episodes = int(cfg.get("final_episodes", 100))
        if os.path.exists(os.path.join(self.run_dir, "result.json")) and not cfg.get("overwrite", False):
            raise refusal(ReprError)(f"{self.run_dir} already holds a finished transfer run (result.json); pass "
                            f"overwrite=true or choose another run_dir")
        self.curve: list[dict] = []
        self.logger = None

    def open(self) -> None:
        runs.write_config(self.run_dir, self.cfg)
        self.logger = RunLogger(self.run_dir, tensorboard=bool(self.cfg.get("tensorboard", True)))
        self.t0 = time.perf_counter()

    def close(self) -> None:
        if self.logger is not None:
            self.logger.close()
            self.logger = None

    def progress(self, step: int, metrics: dict, echo: bool = True) -> dict:
        score = float(metrics.get("eval/episode_score", np.nan))
        row = {"eval/score": score, "eval/score_normalised": float(normalise_score(self.env_name, score)),
               "eval/score_std": float(metrics.get("eval/episode_score_std", np.nan)),
               "eval/return": float(metrics.get("eval/episode_reward", np.nan)),
               "gradient_steps": sac.gradient_steps(self.scfg, step), "walltime_s": time.perf_counter() - self.t0}
        for k in ("training/critic_loss", "training/actor_loss", "training/alpha", "training/sps"):
            if k in metrics:
                row[k] = float(metrics[k])
        self.curve.append({"env_steps": int(step), **row})
        self.logger.scalars(int(step), row)
        if self.cfg.get("progress", True) and echo:
            print(f"[transfer] env steps {step}: score {score:.2f} (normalised {row['eval/score_normalised']:.3f})",
                  flush=True)
        return row

    def last_evaluation(self) -> dict | None:
        """Brax's last evaluation when it already is ``final_episodes`` deterministic episodes of the final policy."""
        if self.final_episodes == self.scfg.num_eval_envs and self.curve:
            last = self.curve[-1]
            return {"score": None, "mean": last["eval/score"], "std": last["eval/score_std"],
                    "reward": last["eval/return"]}
        return None

    @staticmethod
    def final_of(ep: dict) -> dict:
        return {"score": np.asarray(ep["score"]).tolist(), "mean": float(np.mean(ep["score"])),
                "std": float(np.std(ep["score"])), "reward": float(np.mean(ep["reward"]))}

    def finish(self, params, final: dict, train_time: float, eval_time: float, **extra) -> dict:
        """Saves the policy, logs the final score and writes result.json; returns its content."""
        env_name, scfg, renv, rep, curve = self.env_name, self.scfg, self.renv, self.rep, self.curve
        score = float(final["mean"])
        sac.save_policy(self.run_dir, params, {"obs_size": renv.observation_size, "action_size": renv.action_size,
                                               "hidden": list(scfg.hidden), "normalize": scfg.normalize_observations,
                                               "env": env_name, "repr": rep.name})
        result = {
            "env": env_name, "repr": rep.name, "label": label(rep), "seed": self.seed, "repr_meta": rep.meta,
            "score_name": env_score(env_name).name, "final_episodes": self.final_episodes,
            "final_score": score, "final_score_std": float(final["std"]),
            "final_score_normalised": float(normalise_score(env_name, score)),
            "final_return": float(final["reward"]), "final_scores": final["score"],
            "env_steps": int(scfg.num_timesteps), "gradient_steps": sac.gradient_steps(scfg, curve[-1]["env_steps"])
            if curve else 0, "train_time_s": train_time, "eval_time_s": eval_time,
            "obs_size": renv.observation_size, **extra, "curve": curve,
        }
        self.logger.scalars(int(curve[-1]["env_steps"]) if curve else 0,
                            {"final/score": score, "final/score_normalised": result["final_score_normalised"]})
        self.close()
        runs.write_json(os.path.join(self.run_dir, "result.json"), result)
        return result


def run(cfg: dict) -> dict:
    """A transfer run from a plain config dict (the resolved Hydra config); returns result.json's content."""
    runner.setup(cfg)
    tr = TransferRun(cfg)
    tr.open()
    try:
        make_policy, params, _ = sac.train_sac(tr.renv, tr.scfg, tr.seed, tr.progress)
        train_time = time.perf_counter() - tr.t0
        final = tr.last_evaluation()
        if final is None:
            final = tr.final_of(sac.evaluate_policy(tr.renv, make_policy, params, tr.final_episodes,
                                                    jax.random.PRNGKey(tr.seed + 10_000)))
        eval_time = time.perf_counter() - tr.t0 - train_time
        return tr.finish(params, final, train_time, eval_time)
    finally:
        tr.close()
