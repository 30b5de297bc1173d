"""The epoch loop every online trainer shares (XSRL, RAE): resume check, NaN stop, early stopping, checkpoints,
logging, summary.

An algorithm hands the runner an :class:`Algorithm`: how to build a fresh carry and a restore target, the jitted
epoch, and how an epoch's logs become scalars; the runner does the rest (:func:`run`). The bookkeeping of one run
directory (config, checkpointer, logger, early stopper, summary) is a :class:`RunDir`, apart from the loop.

A population of runs (one carry with a leading member axis, ``jax.vmap`` of the epoch under one ``jax.jit``) fits
this split: one ``RunDir`` per member, each epoch's logs sliced per member (``jax.tree.map(lambda x: x[k], logs)``)
into ``Algorithm.metrics`` / ``RunDir.record_loss`` / ``RunDir.save``; a member whose losses are not finite or whose
early stopper fired is marked stopped (its slice of the carry kept frozen by a ``jnp.where`` on an ``active`` mask,
its last good checkpoint kept), and the loop ends when every member has stopped.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import time
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from xsrl_jax.training import compile_cache
from xsrl_jax.training import runs
from xsrl_jax.training.checkpoint import Checkpointer
from xsrl_jax.training.runlog import RunLogger, RunProgress
from xsrl_jax.training.resume import check_resumable  # resume=false|true|auto, the checkpoint's checks


def quiet_libraries() -> None:
    """Orbax logs every save at INFO; absl and the XLA bridge talk as much."""
    for noisy in ("absl", "jax._src.xla_bridge", "orbax"):
        logging.getLogger(noisy).setLevel(logging.WARNING)


def setup(cfg: dict) -> None:
    """What every CLI run does first: quiet logs, the persistent compilation cache."""
    quiet_libraries()
    compile_cache.enable(cfg.get("compile_cache"))


@dataclasses.dataclass
class EarlyStopping:
    """spec 3.7: the mean of the last ``window`` epoch losses must improve by ``rel_tol`` within ``patience``
    epochs, counted only after ``min_epochs``."""

    window: int = 40
    patience: int = 40
    min_epochs: int = 80
    rel_tol: float = 1e-4
    history: list = dataclasses.field(default_factory=list)
    best: float = math.inf
    counter: int = 0

    def update(self, epoch_loss: float) -> bool:
        """Adds an epoch's mean loss; True when training should stop."""
        self.history.append(float(epoch_loss))
        avg = float(np.mean(self.history[-self.window:]))
        if avg < self.best * (1 - self.rel_tol):
            self.best, self.counter = avg, 0
        elif len(self.history) > self.min_epochs:
            self.counter += 1
        return self.counter >= self.patience

    def to_json(self) -> dict:
        return dataclasses.asdict(self)


class Algorithm:
    """What a trainer supplies to the runner. Subclasses set the attributes and may override the hooks.

    ``init(key)``: a fresh carry; ``template(key)``: a restore target of the same structure (traced, not computed);
    ``epoch(carry) -> (carry, logs)``: one jitted epoch; ``losses(logs)``: the epoch's per-step losses (checked for
    NaN); ``metrics(carry, logs)``: the epoch's scalars, ``loss_key`` among them (early stopping, progress bar);
    ``evaluate(carry)``: the test-set error, logged as ``test/{eval_name}`` and summarised as ``test_{eval_name}``."""

    error: type[Exception] = RuntimeError  # a run that cannot go on
    loss_name: str = "loss"  # in the NaN message
    loss_key: str = "train/loss"
    eval_name: str = "error"
    progress_desc: str = "train"  # the progress bar's label
    steps_per_epoch: int
    num_envs: int
    init: Callable[[jax.Array], Any]
    template: Callable[[jax.Array], Any]
    epoch: Callable[[Any], tuple[Any, dict]]
    evaluate: Callable[[Any], Any]

    def losses(self, logs: dict) -> np.ndarray:
        raise NotImplementedError

    def metrics(self, carry, logs: dict) -> dict[str, float]:
        raise NotImplementedError

    def reconstruction(self, carry) -> np.ndarray | None:
        """An image of agent 0's observation and its prediction (None: none)."""
        return None

    # hooks (no-ops by default)
    def probes(self, carry, epoch: int) -> dict[str, float]:
        """The representation's probes against the ground truth after ``epoch`` (``probe_every``), as scalars."""
        return {}

    def restored(self, carry, meta: dict) -> None:
        """After a resume: the checkpoint's meta (what ``meta()`` saved)."""

    def after_epoch(self, run: "RunDir", carry, logs: dict, epoch: int, step: int) -> None:
        """Extra logging after an epoch's scalars (exploration maps, videos, ...)."""

    def meta(self) -> dict:
        """Extra entries of a checkpoint's meta."""
        return {}

    def stop_reason(self) -> str | None:
        """A reason to stop after this epoch (beyond early stopping and the budgets), or None."""
        return None

    def summary(self) -> dict:
        """Extra entries of summary.json."""
        return {}


class RunDir:
    """The bookkeeping of one run directory: ``config.json``, checkpoints, logger, early stopper, ``summary.json``.

    Construction checks that the run may start (``check_resumable``) before writing anything."""

    def __init__(self, cfg: dict, fingerprint: dict, error_cls=RuntimeError):
        self.cfg = cfg
        self.path = cfg["run_dir"]
        self.fingerprint = fingerprint
        self.ckpt = Checkpointer(os.path.join(self.path, "checkpoints"), max_to_keep=int(cfg.get("checkpoint_keep", 2)))
        self.resume_step = check_resumable(self.ckpt, cfg, fingerprint, error_cls)  # a refusal changes nothing
        es = cfg["early_stopping"]
        self.early_stopping = bool(es["enabled"])
        self.stopper = EarlyStopping(window=es["window"], patience=es["patience"], min_epochs=es["min_epochs"],
                                     rel_tol=es["rel_tol"])
        self.epoch = 0
        self.logger: RunLogger | None = None
        # max_time_s: the run stops after the epoch that ends past this time (a population's members share one)
        budget = float(cfg.get("max_time_s", 0) or 0)
        self.deadline: float | None = clock() + budget if budget > 0 else None

    def start(self, carry):
        """A fresh start, or the checkpoint ``resume_step`` restored over ``carry`` (the template). Returns
        (carry, meta or None) and opens the logger (a resume purges TensorBoard's later events of the killed run)."""
        meta = None
        if self.resume_step is not None:  # resume=true without a checkpoint was refused by check_resumable
            carry, meta = self.ckpt.restore(carry, step=self.resume_step)
            self.epoch = int(meta["epoch"])
            self.stopper = EarlyStopping(**meta["early_stopping"])
        runs.write_config(self.path, cfg=self.cfg)  # after the restore: a failed resume leaves the run dir as it was
        purge = None if meta is None else self.epoch * self.steps_per_epoch + 1  # events after the checkpoint
        self.logger = RunLogger(self.path, tensorboard=bool(self.cfg.get("tensorboard", True)), resume_step=purge)
        return carry, meta

    steps_per_epoch: int = 1
    progress: RunProgress | None = None  # the run's progress bar, for an algorithm's status words

    def record_loss(self, loss: float) -> bool:
        """The epoch's loss into the early stopper; True when it says stop."""
        if self.early_stopping:
            return self.stopper.update(loss)
        self.stopper.history.append(loss)
        return False

    def save(self, carry, extra_meta: dict) -> None:
        self.ckpt.save(self.epoch, carry, {"epoch": self.epoch, "fingerprint": self.fingerprint,
                                           "early_stopping": self.stopper.to_json(), **extra_meta})

    def close(self) -> None:
        if self.logger is not None:
            self.logger.close()
        self.ckpt.close()

    def write_summary(self, summary: dict) -> dict:
        h = self.stopper.history
        summary.update(epochs=self.epoch, steps=self.epoch * self.steps_per_epoch, final_loss=h[-1] if h else None,
                       loss_history=h)
        runs.write_summary(self.path, summary)
        return summary


def clock() -> float:
    """The wall clock of ``max_time_s`` (seconds)."""
    return time.monotonic()


def epoch_budget(cfg: dict, steps_per_epoch: int) -> tuple[int, int | None]:
    """(max_epochs, max_steps or None) of a config."""
    max_steps = int(cfg.get("max_steps", 0)) or None
    max_epochs = int(cfg["max_epochs"])
    if max_steps:
        max_epochs = min(max_epochs, math.ceil(max_steps / steps_per_epoch))
    return max_epochs, max_steps


def run(cfg: dict, algo: Algorithm, run_dir: RunDir, summary: dict | None = None) -> dict:
    """Trains ``algo`` in ``run_dir`` (its resume already checked) until a budget, early stopping or the
    algorithm's own stop; writes summary.json and returns the summary."""
    spe = algo.steps_per_epoch
    run_dir.steps_per_epoch = spe
    key = jax.random.PRNGKey(int(cfg["seed"]))
    # a resume restores every leaf of the carry: its target is traced, not computed (no env reset to compile)
    carry = algo.init(key) if run_dir.resume_step is None else algo.template(key)
    try:
        carry, meta = run_dir.start(carry)
        if meta is not None:
            algo.restored(carry, meta)
        max_epochs, max_steps = epoch_budget(cfg, spe)
        bound = "max_steps" if max_steps and max_epochs < int(cfg["max_epochs"]) else "max_epochs"
        progress = RunProgress(max_epochs, run_dir.epoch, spe, run_dir.stopper if run_dir.early_stopping else None,
                               bound, disable=not cfg.get("progress", True), desc=algo.progress_desc)
        run_dir.progress = progress
        summary = {"run_dir": run_dir.path, "stopped": "max_epochs", **(summary or {})}
        try:
            carry = _loop(cfg, algo, run_dir, carry, max_epochs, max_steps, progress, summary)
            progress.status("summary")
        finally:
            progress.close()
    finally:
        run_dir.close()
    summary.update(algo.summary())
    if run_dir.epoch:
        summary[f"test_{algo.eval_name}"] = float(algo.evaluate(carry))
    summary = run_dir.write_summary(summary)
    logging.getLogger("xsrl_jax.run").info("stopped (%s) after epoch %d: summary in %s", summary["stopped"],
                                           run_dir.epoch, os.path.join(run_dir.path, "summary.json"))
    return summary


def _loop(cfg, algo: Algorithm, rd: RunDir, carry, max_epochs, max_steps, progress, summary):
    while rd.epoch < max_epochs:
        t0 = time.perf_counter()
        new_carry, logs = algo.epoch(carry)
        losses = np.asarray(algo.losses(logs))
        dt = time.perf_counter() - t0
        if not np.all(np.isfinite(losses)):
            raise algo.error(nan_message(algo, rd, losses))
        carry = new_carry
        reason = record_epoch(cfg, algo, rd, carry, logs, dt, max_steps, progress)
        if reason is not None:
            summary["stopped"] = reason
            break
    return carry


def nan_message(algo: Algorithm, rd: RunDir, losses: np.ndarray) -> str:
    """What a run that stops on a NaN/inf loss in the epoch after ``rd.epoch`` says."""
    bad = int(np.argmax(~np.isfinite(losses)))
    kept = (f"the last good checkpoint (epoch {rd.epoch}) is kept in {rd.ckpt.directory}" if rd.epoch
            else "no checkpoint was written")
    return (f"NaN/inf {algo.loss_name} at step {rd.epoch * algo.steps_per_epoch + bad} (epoch {rd.epoch + 1}); "
            f"stopped, {kept}")


def record_epoch(cfg: dict, algo: Algorithm, rd: RunDir, carry, logs: dict, dt: float, max_steps: int | None,
                 progress: RunProgress | None = None, extra: dict | None = None) -> str | None:
    """The bookkeeping of one finished epoch (its losses finite): scalars, test-set error, probes, early stopping,
    logs, images, checkpoint. Returns why the run stops after it (None: it goes on; ``max_epochs`` is the
    caller's)."""
    spe = algo.steps_per_epoch
    eval_every, recon_every = int(cfg.get("eval_every", 1) or 0), int(cfg.get("recon_every", 1) or 0)
    rd.epoch += 1
    scalars = algo.metrics(carry, logs)
    scalars["steps_per_s"] = spe / dt
    scalars["agent_steps_per_s"] = spe * algo.num_envs / dt
    scalars.update(extra or {})
    if eval_every and rd.epoch % eval_every == 0:
        scalars[f"test/{algo.eval_name}"] = float(algo.evaluate(carry))
    scalars.update(algo.probes(carry, rd.epoch))
    stop = rd.record_loss(scalars[algo.loss_key])
    step = rd.epoch * spe
    if progress is not None:
        progress.epoch_done(rd.epoch, scalars[algo.loss_key], dt)
    rd.logger.scalars(step, scalars)
    algo.after_epoch(rd, carry, logs, rd.epoch, step)
    if recon_every and rd.epoch % recon_every == 0:
        img = algo.reconstruction(carry)
        if img is not None:
            rd.logger.image(step, "reconstruction", img)
    if progress is not None:
        progress.status("checkpoint")
    rd.save(carry, algo.meta())
    if progress is not None:
        progress.status(None)
    if stop:
        return "early_stopping"
    if max_steps and step >= max_steps:
        return "max_steps"
    if rd.deadline is not None and clock() >= rd.deadline:
        return "max_time"
    return algo.stop_reason()


def reconstruction_image(pixels, pred, n_stack: int) -> np.ndarray:
    """Agent 0's observation ``pixels: uint8[C, H, W]`` (top) and a prediction ``pred: float[H, W, C]`` in [0, 1]
    (bottom), the stacked frames side by side: uint8[2*H, n_stack*W, 3]."""
    obs = np.asarray(pixels).transpose(1, 2, 0)
    pred = np.asarray(jnp.clip(pred * 255 + 0.5, 0, 255)).astype(np.uint8)
    row = lambda x: np.concatenate([x[..., 3 * i:3 * i + 3] for i in range(n_stack)], 1)  # noqa: E731
    return np.concatenate([row(obs), row(pred)], 0)
