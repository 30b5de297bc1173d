"""Critical sections: code that a Ctrl-C lets finish (a checkpoint save), so that the process exits after it.

:meth:`xsrl_jax.training.checkpoint.Checkpointer.save` holds :func:`critical`; the CLIs' SIGINT handler
(:mod:`xsrl_jax.cli.interrupt`) waits on :func:`wait_idle` before it exits.
"""

from __future__ import annotations

import contextlib
import threading

__all__ = ["critical", "busy", "wait_idle"]

_cond = threading.Condition()
_busy = 0


@contextlib.contextmanager
def critical():
    """A section an interrupt lets finish (a checkpoint save): the process exits after it, not during it."""
    global _busy
    with _cond:
        _busy += 1
    try:
        yield
    finally:
        with _cond:
            _busy -= 1
            _cond.notify_all()


def busy() -> bool:
    """Whether a critical section is running now."""
    with _cond:
        return _busy > 0


def wait_idle() -> None:
    """Returns once no critical section is running."""
    with _cond:
        while _busy:
            _cond.wait(0.1)
