"""Run logging: TensorBoard (tensorboardX) + plain files (metrics.jsonl, PNG images, GIF videos) + a tqdm bar.

Layout of ``run_dir``::

    events.out.tfevents.*        TensorBoard event files (one per RunLogger, i.e. per start or resume)
    metrics.jsonl                one {"step": .., **values} line per ``scalars`` call, appended across resumes
    text.jsonl                   one {"tag": .., "text": .., "step": ..} line per ``text`` call
    images/{tag}_{step:08d}.png  ('/' in tags replaced by '_')
    videos/{tag}_{step:08d}.gif

A resumed run (same ``run_dir``) appends to ``metrics.jsonl``; ``read_metrics`` keeps only the last occurrence of
each step, so the values logged before a resume for steps the resumed run logs again are dropped.
"""

from __future__ import annotations

import json
import logging as _pylogging
import math
import os
import time
import uuid
import weakref
from typing import Any, Mapping

import numpy as np

__all__ = ["RunLogger", "read_metrics", "Progress", "RunProgress", "started", "flush_open"]

_log = _pylogging.getLogger(__name__)
_run_log = _pylogging.getLogger("xsrl_jax.run")  # the run's log lines (the CLIs write them to <run_dir>/<program>.log)
_STARTED: set[str] = set()  # run directories a RunLogger was opened on (the run has started)
_OPEN: "weakref.WeakSet[RunLogger]" = weakref.WeakSet()


def started(run_dir: str | os.PathLike) -> bool:
    """Whether a RunLogger was opened on ``run_dir`` in this process: the run has passed its checks and started."""
    return os.path.abspath(os.fspath(run_dir)) in _STARTED


def flush_open() -> None:
    """Flush every open RunLogger (before a process exits without unwinding, e.g. on Ctrl-C)."""
    for lg in list(_OPEN):
        try:
            lg.flush()
        except Exception:  # noqa: BLE001 - best effort on the way out
            pass

METRICS_FILE = "metrics.jsonl"
TEXT_FILE = "text.jsonl"
_STRIP_FRAMES = 8


def _scalar(name: str, v) -> bool | int | float:
    """A python scalar from a python/numpy/jax scalar (or size-1 array)."""
    if isinstance(v, (bool, int, float)):
        return v
    a = np.asarray(v)
    if a.size != 1:
        raise ValueError(f"scalar {name!r} must have exactly one element, got shape {a.shape}")
    x = a.reshape(()).item()
    if isinstance(x, (bool, int, float)):
        return x
    raise TypeError(f"scalar {name!r} must be a real number, got {type(v).__name__} ({x!r})")


def _safe_tag(tag: str) -> str:
    return tag.replace("/", "_").replace(os.sep, "_")


def _summary_writer_class():
    """tensorboardX's ``SummaryWriter``, imported without PyTorch.

    ``tensorboardX.writer`` runs ``import torch`` at import time whenever it can (only to accept torch tensors);
    this project never hands it one, and importing PyTorch into a process that already runs JAX's CUDA backend can
    kill it (``Intel oneMKL FATAL ERROR: Cannot load libtorch_cpu.so``). While tensorboardX is first imported,
    ``torch`` is marked missing in ``sys.modules`` (an ``ImportError``, which tensorboardX catches), unless the
    process imported PyTorch itself before. The writer's methods this module calls (scalars, HWC images, text) call
    no PyTorch."""
    import sys

    mark = "torch" not in sys.modules
    if mark:
        sys.modules["torch"] = None  # type: ignore[assignment]  # `import torch` raises ImportError
    try:
        from tensorboardX import SummaryWriter
    finally:
        if mark and sys.modules.get("torch", 0) is None:
            del sys.modules["torch"]
    return SummaryWriter


def _as_uint8_image(img, what: str) -> np.ndarray:
    a = np.asarray(img)
    if a.dtype != np.uint8:
        raise TypeError(f"{what} must be uint8, got {a.dtype}")
    return a


class RunLogger:
    """Scalars / images / videos / text to TensorBoard and to plain files in ``run_dir``.

    ``resume_step``: when resuming from a checkpoint at that step, TensorBoard is told to purge the events of the
    earlier run at steps >= ``resume_step`` (tensorboardX ``purge_step``).
    """

    def __init__(self, run_dir: str | os.PathLike, tensorboard: bool = True, resume_step: int | None = None):
        self.run_dir = os.path.abspath(os.fspath(run_dir))
        os.makedirs(self.run_dir, exist_ok=True)
        self.metrics_path = os.path.join(self.run_dir, METRICS_FILE)
        self._writer = None
        if tensorboard:
            SummaryWriter = _summary_writer_class()
            # tensorboardX names event files by the second and opens them with 'wb': a run restarted within the
            # same second would truncate the previous one's events, hence a unique suffix
            self._writer = SummaryWriter(
                logdir=self.run_dir, purge_step=resume_step, flush_secs=30,
                filename_suffix=f".{os.getpid()}.{uuid.uuid4().hex[:8]}",
            )
        # a run killed mid-write may have left a partial last line: start ours on a fresh line
        needs_newline = False
        if os.path.exists(self.metrics_path) and os.path.getsize(self.metrics_path) > 0:
            with open(self.metrics_path, "rb") as f:
                f.seek(-1, os.SEEK_END)
                needs_newline = f.read(1) != b"\n"
        self._metrics = open(self.metrics_path, "a", encoding="utf-8")  # append: never truncate on resume
        if needs_newline:
            self._metrics.write("\n")
            self._metrics.flush()
        self._closed = False
        _STARTED.add(self.run_dir)
        _OPEN.add(self)

    # -- helpers
    def _path(self, sub: str, tag: str, step: int, ext: str) -> str:
        d = os.path.join(self.run_dir, sub)
        os.makedirs(d, exist_ok=True)
        return os.path.join(d, f"{_safe_tag(tag)}_{int(step):08d}.{ext}")

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError(f"RunLogger({self.run_dir!r}) is closed")

    # -- API
    def scalars(self, step: int, values: Mapping[str, Any]) -> None:
        self._check_open()
        step = int(step)
        if "step" in values:
            raise ValueError("'step' is reserved in scalars()")
        vals = {str(k): _scalar(k, v) for k, v in values.items()}
        self._metrics.write(json.dumps({"step": step, **vals}) + "\n")
        self._metrics.flush()
        if self._writer is not None:
            for k, v in vals.items():
                self._writer.add_scalar(k, float(v), global_step=step)

    def image(self, step: int, tag: str, img) -> str:
        """uint8 [H, W, 3] (also [H, W], [H, W, 1], [H, W, 4]) -> PNG file + TensorBoard image. Returns the PNG path."""
        self._check_open()
        a = _as_uint8_image(img, "image")
        if a.ndim == 3 and a.shape[-1] == 1:
            a = a[..., 0]
        if not (a.ndim == 2 or (a.ndim == 3 and a.shape[-1] in (3, 4))):
            raise ValueError(f"image must be [H, W, 3] (or [H, W], [H, W, 1|4]), got shape {a.shape}")
        import imageio.v3 as iio

        path = self._path("images", tag, step, "png")
        iio.imwrite(path, a)
        if self._writer is not None:
            hwc = a[..., None] if a.ndim == 2 else a
            self._writer.add_image(tag, hwc, global_step=int(step), dataformats="HWC")
        return path

    def video(self, step: int, tag: str, frames, fps: int = 15) -> str:
        """uint8 [T, H, W, 3] -> GIF file + a TensorBoard image strip of up to 8 evenly spaced frames."""
        self._check_open()
        a = _as_uint8_image(frames, "video frames")
        if a.ndim == 4 and a.shape[-1] == 1:
            a = np.repeat(a, 3, axis=-1)
        if a.ndim != 4 or a.shape[-1] not in (3, 4) or a.shape[0] < 1:
            raise ValueError(f"video frames must be [T, H, W, 3] with T >= 1, got shape {a.shape}")
        if a.shape[-1] == 4:
            a = a[..., :3]
        import imageio.v3 as iio

        path = self._path("videos", tag, step, "gif")
        iio.imwrite(path, a, extension=".gif", is_batch=True, duration=1000.0 / max(fps, 1), loop=0)
        if self._writer is not None:
            idx = np.unique(np.linspace(0, a.shape[0] - 1, min(_STRIP_FRAMES, a.shape[0])).round().astype(int))
            strip = np.concatenate(list(a[idx]), axis=1)  # [H, n*W, 3]
            self._writer.add_image(f"{tag}/frames", strip, global_step=int(step), dataformats="HWC")
        return path

    def text(self, tag: str, text: str, step: int | None = None) -> None:
        self._check_open()
        with open(os.path.join(self.run_dir, TEXT_FILE), "a", encoding="utf-8") as f:
            f.write(json.dumps({"tag": tag, "text": str(text), "step": step, "time": time.time()}) + "\n")
        if self._writer is not None:
            self._writer.add_text(tag, str(text), global_step=step)

    def flush(self) -> None:
        if self._closed:
            return
        self._metrics.flush()
        if self._writer is not None:
            self._writer.flush()

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._metrics.close()
        if self._writer is not None:
            self._writer.close()
            self._writer = None

    def __enter__(self) -> "RunLogger":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def read_metrics(run_dir: str | os.PathLike) -> list[dict]:
    """Parse ``run_dir/metrics.jsonl``: one dict per step, in step order.

    The last occurrence of a step wins: a run resumed from an earlier checkpoint re-logs steps, and those lines
    replace the earlier ones. Consecutive lines with the same step (several ``scalars`` calls for one step) form one
    occurrence and are merged. Unparseable lines (e.g. a partial last line of a killed run) are skipped.
    """
    path = os.path.join(os.fspath(run_dir), METRICS_FILE)
    if not os.path.exists(path):
        return []
    by_step: dict[int, dict] = {}
    prev_step = None
    with open(path, encoding="utf-8") as f:
        for lineno, line in enumerate(f, 1):
            line = line.strip()
            if not line:
                continue
            try:
                rec = json.loads(line)
                step = rec["step"]
                if not isinstance(rec, dict) or isinstance(step, bool) or not isinstance(step, int):
                    raise ValueError("no integer 'step'")
            except (ValueError, KeyError, TypeError) as e:
                _log.warning("%s:%d: skipping unparseable metrics line (%s)", path, lineno, e)
                prev_step = None
                continue
            if step == prev_step:
                by_step[step].update(rec)
            else:
                by_step[step] = dict(rec)
            prev_step = step
    return [by_step[s] for s in sorted(by_step)]


def _fmt_postfix(v) -> str:
    if isinstance(v, str):
        return v
    try:
        x = _scalar("postfix", v)
    except (TypeError, ValueError):
        return str(v)
    if isinstance(x, float) and math.isfinite(x):
        return f"{x:.4g}"
    return str(x)


class Progress:
    """A tqdm progress bar (rate + ETA) over a known total number of steps.

    ``initial`` is the step a resumed run starts at (the ETA then covers the remaining steps only).
    ``disable=True`` for tests/CI (the step count ``n`` is still tracked).
    """

    def __init__(
        self,
        total: int,
        desc: str | None = None,
        initial: int = 0,
        disable: bool = False,
        unit: str = "step",
        **tqdm_kwargs,
    ):
        from tqdm import tqdm

        self.total = int(total)
        self.n = int(initial)
        self._bar = tqdm(
            total=self.total, initial=self.n, desc=desc, unit=unit, disable=disable, dynamic_ncols=True,
            smoothing=0.1, **tqdm_kwargs,
        )

    def update(self, n: int = 1, **postfix) -> None:
        self.n += int(n)
        if postfix:
            self._bar.set_postfix({k: _fmt_postfix(v) for k, v in postfix.items()}, refresh=False)
        self._bar.update(int(n))

    def write(self, msg: str) -> None:
        """Print a line without breaking the bar."""
        self._bar.write(msg)

    def close(self) -> None:
        self._bar.close()

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def set_total(self, total: int) -> None:
        """A new total (a horizon that moved); the bar is redrawn."""
        if int(total) != self.total:
            self.total = int(total)
            self._bar.total = self.total
            self._bar.refresh()

    def set_description(self, desc: str) -> None:
        self._bar.set_description_str(desc, refresh=True)

    def status(self, word: str | None, **postfix) -> None:
        """What the run is doing now (a word after the postfix, e.g. 'checkpoint'), drawn at once."""
        items = {k: _fmt_postfix(v) for k, v in postfix.items()}
        if word:
            items["now"] = word
        self._bar.set_postfix(items, refresh=True)


class RunProgress:
    """The progress of an epoch loop, in epochs, towards the nearest bound: ``max_epochs`` (or ``max_steps``), or,
    sooner, the earliest epoch early stopping can stop at (``stopper``: ``min_epochs``, ``patience``, ``counter``),
    recomputed after every epoch. tqdm's ETA is the time to that bound; ``status`` shows what happens between
    epochs (video, checkpoint, summary). Every epoch also goes to the ``xsrl_jax.run`` log."""

    def __init__(self, max_epochs: int, epoch: int, steps_per_epoch: int, stopper=None, bound: str = "max_epochs",
                 disable: bool = False, desc: str = "train"):
        self.max_epochs, self.steps_per_epoch = int(max_epochs), steps_per_epoch
        self.stopper, self.bound = stopper, bound
        self.desc, self.loss = desc, None
        total, why = self._horizon(epoch)
        self._bar = Progress(total=total, desc=self._desc(why), initial=epoch, disable=disable, unit="epoch")
        self._why = why
        _run_log.info("%s epoch %d of at most %d (%s)", "resumed at" if epoch else "started at", epoch, total, why)

    def _horizon(self, epoch: int) -> tuple[int, str]:
        s = self.stopper
        if s is not None:
            earliest = max(epoch, s.min_epochs) + s.patience - s.counter
            if earliest < self.max_epochs:
                return earliest, "early stopping, at the earliest"
        return self.max_epochs, self.bound

    def _desc(self, why: str) -> str:
        return f"{self.desc} (epochs until {why})"

    def epoch_done(self, epoch: int, loss: float, seconds: float | None = None) -> None:
        """Epoch ``epoch`` finished with mean loss ``loss`` (the stopper already updated)."""
        self.loss = f"{loss:.4g}"
        total, why = self._horizon(epoch)
        if why != self._why:
            self._bar.set_description(self._desc(why))
            self._why = why
        self._bar.set_total(max(total, epoch))
        self._bar.update(1, loss=self.loss)
        _run_log.info("epoch %d/%d (until %s): step %d, loss %s%s", epoch, max(total, epoch), why,
                      epoch * self.steps_per_epoch, self.loss, f", {seconds:.1f} s" if seconds is not None else "")

    def status(self, word: str | None) -> None:
        """What the run does now, e.g. 'video', 'checkpoint', 'summary' (None: nothing)."""
        self._bar.status(word, **({"loss": self.loss} if self.loss is not None else {}))

    def close(self, stopped: str | None = None) -> None:
        self._bar.close()
        if stopped:
            _run_log.info("stopped: %s", stopped)
