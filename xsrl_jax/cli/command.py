"""One convention for every command: exit statuses, one-line errors, Ctrl-C, and the Hydra entry point.

Exit statuses: 0 done, ``REFUSED`` (2) a command refused before anything was written (:class:`ConfigError`, an
error marked :class:`xsrl_jax.errors.Refusal`), ``FAILED`` (1) a run that failed (the program's own errors),
``INTERRUPTED`` (130) Ctrl-C (:mod:`xsrl_jax.cli.interrupt`). A refusal or a known failure is one line on stderr,
without a traceback; anything else keeps its traceback.

:func:`hydra_main` runs a program under Hydra (``train``, ``rae``, ``transfer``): compose, check the whole config
(:mod:`xsrl_jax.rules`, then the program's own checks), run interruptibly, and write the run's log lines to
``<run_dir>/<program>.log`` once the run has started. :func:`run_command` is the same minus Hydra, for the commands
that compose their configs themselves (populations, ``evaluate``).
"""

from __future__ import annotations

import logging
import os
import shlex
import sys
from typing import Any, Callable, NoReturn

from xsrl_jax import rules
from xsrl_jax.cli import interrupt
from xsrl_jax.errors import ConfigError, Refusal
from xsrl_jax.training.runlog import started

__all__ = ["REFUSED", "FAILED", "INTERRUPTED", "one_line", "fail", "run_command", "hydra_main", "command_line"]

REFUSED = 2
FAILED = 1
INTERRUPTED = interrupt.INTERRUPTED  # 130


def one_line(e: BaseException) -> str:
    return " ".join(str(e).split()) or type(e).__name__


def fail(msg: str, code: int) -> NoReturn:
    """Print ``msg`` on stderr and exit with ``code``."""
    print(msg, file=sys.stderr, flush=True)
    raise SystemExit(code)


def command_line(program: str, argv: list[str]) -> str:
    """``python -m xsrl_jax.<program> <argv>``, quoted for a shell."""
    return " ".join(["python -m", f"xsrl_jax.{program}", *map(shlex.quote, argv)])


def run_command(fn: Callable[[dict], Any], cfg: dict, errors: tuple[type[BaseException], ...] = (),
                run_dir: str | None = None, resume_command: str | None = None,
                on_failure: Callable[[BaseException], None] | None = None) -> Any:
    """``fn(cfg)``, interruptible (Ctrl-C: status 130, see :mod:`xsrl_jax.cli.interrupt`); a refusal exits with
    ``REFUSED``, one of ``errors`` with ``FAILED``, each as one line."""
    try:
        return interrupt.run_interruptible(fn, cfg, run_dir=run_dir, resume_command=resume_command)
    except (ConfigError, Refusal) as e:
        fail(f"error: {one_line(e)}", REFUSED)
    except errors as e:
        if on_failure is not None:
            on_failure(e)
        fail(f"error: {one_line(e)}", FAILED)


class _RunLog(logging.FileHandler):
    """``<run_dir>/<program>.log``: the run's log lines, opened only once the run has started (its RunLogger
    exists), so that a refused command writes nothing; its first line is the command."""

    def __init__(self, run_dir: str, name: str, command: str):
        super().__init__(os.path.join(run_dir, f"{name}.log"), delay=True, encoding="utf-8")
        self.run_dir, self.command = os.path.abspath(run_dir), command
        self.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s", "%Y-%m-%d %H:%M:%S"))

    def emit(self, record) -> None:
        if not started(self.run_dir):
            return
        if self.stream is None:
            self.stream = self._open()
            self.stream.write(f"command: {self.command}\n")
        super().emit(record)


def hydra_main(program: str, config_path: str, config_name: str, run: Callable[[dict], Any],
               checks: Callable[[dict], None] | None = None, report: Callable[[Any], None] | None = None,
               errors: tuple[type[BaseException], ...] = (), resume_hint: bool = True) -> None:
    """The Hydra entry point of ``python -m xsrl_jax.<program>``: compose (``config_path`` relative to this
    folder), check (``rules.RULES[program]``, then ``checks(cfg)``), run ``run(cfg)`` interruptibly, print
    ``report(result)``."""
    import hydra
    from hydra.core.hydra_config import HydraConfig

    @hydra.main(config_path=config_path, config_name=config_name, version_base="1.3")
    def _main(hcfg) -> None:
        overrides = list(HydraConfig.get().overrides.task)
        command = command_line(program, overrides)
        try:
            cfg = rules.resolve(hcfg)
            rules.validate(cfg, rules.reference_config(config_name, overrides), rules.RULES[program])
            if checks is not None:
                checks(cfg)
        except ConfigError as e:
            fail(f"error: {one_line(e)}", REFUSED)
        handler = _RunLog(cfg["run_dir"], program, command)
        handler.setLevel(logging.INFO)
        console = logging.StreamHandler(sys.stderr)  # warnings of xsrl_jax.* (Hydra's job logging is off)
        console.setLevel(logging.WARNING)
        pkg = logging.getLogger("xsrl_jax")
        pkg.addHandler(handler)
        pkg.addHandler(console)
        pkg.setLevel(logging.INFO)
        hint = None
        if resume_hint:
            hint = command_line(program, [o for o in overrides if not o.startswith("resume=")] + ["resume=true"])
        try:
            result = run_command(run, cfg, errors, run_dir=cfg["run_dir"], resume_command=hint,
                                 on_failure=lambda e: logging.getLogger("xsrl_jax.run").info("failed: %s", one_line(e)))
        finally:
            pkg.removeHandler(handler)
            pkg.removeHandler(console)
            handler.close()
        if report is not None:
            report(result)

    _main()
