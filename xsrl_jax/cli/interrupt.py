"""Ctrl-C for the CLIs: a prompt stop that keeps the last finished epoch.

A jitted epoch is one XLA program: Python cannot stop it part-way, and Python runs a signal handler only once the main
thread is back from such a call (a compile or an epoch can take minutes). :func:`run_interruptible` therefore runs the
program in a worker thread and keeps the main thread free for SIGINT: on Ctrl-C the epoch in progress is dropped and the
process exits at once (status 130), after any checkpoint being written is complete
(:func:`xsrl_jax.training.critical.critical`, which :meth:`xsrl_jax.training.checkpoint.Checkpointer.save` holds). Every
finished epoch was saved when it finished, so ``resume=true`` continues from the last one bit for bit; the message names
the kept epoch and the command. A second Ctrl-C stops at once even during a save (an unfinished save is never read:
checkpoints are published by an atomic rename).
"""

from __future__ import annotations

import logging
import os
import signal
import sys
import threading
from typing import Any, Callable

from xsrl_jax.training.checkpoint import Checkpointer
from xsrl_jax.training.critical import busy, critical, wait_idle  # noqa: F401 (interrupt.critical)
from xsrl_jax.training.runlog import flush_open

__all__ = ["critical", "run_interruptible", "INTERRUPTED"]

INTERRUPTED = 130  # the exit status of a process stopped by SIGINT (128 + 2)


def _kept(run_dir: str) -> int | None:
    try:
        return Checkpointer(os.path.join(run_dir, "checkpoints")).latest_step()
    except Exception:  # noqa: BLE001 - the message only
        return None


def run_interruptible(fn: Callable[[dict], Any], cfg: dict, run_dir: str | None = None,
                      resume_command: str | None = None) -> Any:
    """``fn(cfg)`` in a worker thread, its result or its exception; SIGINT ends the process as described above."""
    if threading.current_thread() is not threading.main_thread():
        return fn(cfg)
    box: dict[str, Any] = {}

    def work():
        try:
            box["result"] = fn(cfg)
        except BaseException as e:  # noqa: BLE001 - re-raised in the main thread
            box["error"] = e

    stopping = []

    def on_sigint(signum, frame):
        if stopping:  # a second Ctrl-C: now
            os._exit(INTERRUPTED)
        stopping.append(True)
        if busy():
            print("\ninterrupted: finishing the checkpoint being written (Ctrl-C again to stop now)",
                  file=sys.stderr, flush=True)
        wait_idle()
        flush_open()
        if run_dir is None:
            msg = "interrupted: stopped"
        else:
            kept = _kept(run_dir)
            if kept is None:
                msg = f"interrupted: stopped before the first checkpoint; {run_dir} holds none"
            else:
                msg = (f"interrupted: stopped, the epoch in progress is dropped; epoch {kept} (the last finished) is "
                       f"kept in {os.path.join(run_dir, 'checkpoints')}")
                if resume_command:
                    msg += f"; continue it with: {resume_command}"
        logging.getLogger("xsrl_jax.run").info("%s", msg)
        print(f"\n{msg}", file=sys.stderr, flush=True)
        sys.stdout.flush()
        os._exit(INTERRUPTED)

    previous = signal.signal(signal.SIGINT, on_sigint)
    worker = threading.Thread(target=work, name=f"xsrl_jax-{getattr(fn, '__module__', 'run')}", daemon=True)
    try:
        worker.start()
        while worker.is_alive():
            worker.join(0.2)
    finally:
        signal.signal(signal.SIGINT, previous)
    if "error" in box:
        raise box["error"]
    return box.get("result")
