"""Whether a run starts or resumes (``resume=false|true|auto``), decided before anything is built or written.

* ``resume=false`` (default): the run directory must hold no checkpoint (a finished or killed run is never
  overwritten by a new one);
* ``resume=true``: it must hold one (a typo in ``run_dir`` is refused, not started as a new run);
* ``resume=auto``: continue if it holds one, start otherwise (job scripts that are re-run after a cut).

The checkpoint a resume continues from is verified in full (every file against its manifest) before anything is
built: a corrupt newest checkpoint is refused, with the last intact one and the command that continues from it.
"""

from __future__ import annotations

import json
import os

from xsrl_jax.training.checkpoint import Checkpointer, CheckpointError
from xsrl_jax.errors import refusal

__all__ = ["check_resumable", "resume_mode"]


def resume_mode(cfg: dict) -> str:
    """'false', 'true' or 'auto' from ``cfg['resume']`` (a bool or 'auto')."""
    r = cfg.get("resume", False)
    if r == "auto":
        return "auto"
    if isinstance(r, bool):
        return str(r).lower()
    raise refusal(ValueError)(f"resume={r!r} is not valid: resume takes true, false or auto")


def _intact(ckpt: Checkpointer, step: int) -> str | None:
    """None if checkpoint ``step`` verifies, else why not."""
    try:
        ckpt.verify(step)
    except CheckpointError as e:
        return str(e)
    return None


def check_resumable(ckpt: Checkpointer, cfg: dict, fingerprint: dict, error_cls=RuntimeError) -> int | None:
    """The checkpoint step a run resumes from (None: a fresh start), from the checkpoints' manifests and meta alone,
    so that a refusal comes before anything is compiled or written into the run directory.

    Refusals (all marked :class:`xsrl_jax.errors.Refusal`): checkpoints without ``resume=true|auto`` and none
    with ``resume=true`` raise ``error_cls``; a checkpoint of another config and a corrupt newest checkpoint raise
    CheckpointError."""
    mode = resume_mode(cfg)
    run_dir = cfg["run_dir"]
    steps = ckpt.all_steps()
    if not steps:
        if mode == "true":
            raise refusal(error_cls)(f"resume=true but {run_dir} holds no checkpoint (is run_dir right?); nothing "
                                     f"was started: pass resume=auto to start a run where there is none")
        return None
    step = steps[-1]
    if mode == "false":
        raise refusal(error_cls)(f"{run_dir} already holds checkpoints (last epoch {step}); pass resume=true to "
                                 f"continue it, or choose another run_dir")
    bad = _intact(ckpt, step)
    if bad is not None:
        good = next((s for s in reversed(steps[:-1]) if _intact(ckpt, s) is None), None)
        where = ckpt.directory
        if good is None:
            raise refusal(CheckpointError)(f"{bad}; no intact checkpoint is left in {where}: start again in another "
                                           f"run_dir")
        aside = os.path.join(os.path.dirname(where), f"corrupt-checkpoint-{step}")
        raise refusal(CheckpointError)(
            f"{bad}; the last intact checkpoint is epoch {good}: to continue from it, move the corrupt one aside "
            f"(mv {os.path.join(where, str(step))} {aside}) and run the same command again")
    meta = ckpt.read_meta(step)
    if meta.get("fingerprint") != json.loads(json.dumps(fingerprint)):
        raise refusal(CheckpointError)(f"checkpoint in {run_dir} was made with {meta.get('fingerprint')}, not with "
                                       f"this config {fingerprint}: refusing to resume it")
    return step
