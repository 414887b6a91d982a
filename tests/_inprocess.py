"""Run a command-line program (a script file or a ``python -m`` module) in this process.

A ``python experiments/<x>.py`` subprocess pays the torch/torchrl import (seconds on a loaded
2-core machine) before it does anything; the suite keeps one real process per entry point
(its command-line path) and runs its other cases here: the same file executed as
``__main__`` with the same ``sys.argv``, working directory and environment, its exit code
taken from ``SystemExit`` (0 when it returns) and its stdout/stderr captured at the
file-descriptor level (what its worker processes print is caught too). What the program
changes in this process (working directory, ``sys.argv``/``sys.path``, the environment,
SIGTERM/SIGINT handlers, logging handlers and levels, warning filters) is put back.
"""

from __future__ import annotations

import contextlib
import logging
import os
import runpy
import signal
import subprocess
import sys
import tempfile
import warnings
from collections.abc import Iterator, Mapping
from pathlib import Path


@contextlib.contextmanager
def _fd_captured(fd: int, name: str, out: list[str]) -> Iterator[None]:
    """Send file descriptor ``fd`` and ``sys.<name>`` to a temporary file for the block;
    its text is appended to ``out`` afterwards."""
    old_stream = getattr(sys, name)
    old_stream.flush()
    saved = os.dup(fd)
    with tempfile.TemporaryFile() as tmp:
        os.dup2(tmp.fileno(), fd)
        stream = open(fd, "w", buffering=1, encoding="utf-8", errors="replace", closefd=False)
        setattr(sys, name, stream)
        try:
            yield
        finally:
            stream.flush()
            setattr(sys, name, old_stream)
            os.dup2(saved, fd)
            os.close(saved)
            tmp.seek(0)
            out.append(tmp.read().decode("utf-8", errors="replace"))


def _loggers() -> dict[str | None, logging.Logger]:
    """The root logger (key None) and every named logger made so far."""
    named = logging.Logger.manager.loggerDict.items()
    return {
        None: logging.getLogger(),
        **{n: lg for n, lg in named if isinstance(lg, logging.Logger)},
    }


@contextlib.contextmanager
def _logging_kept() -> Iterator[None]:
    """Undo what a Hydra job's logging config does to this process's loggers (handlers and
    levels), closing the handlers it added (its <run dir>/<job>.log file among them)."""
    kept = {
        n: (lg.level, lg.disabled, lg.propagate, lg.handlers[:]) for n, lg in _loggers().items()
    }
    try:
        yield
    finally:
        for name, lg in _loggers().items():
            level, disabled, propagate, handlers = kept.get(name, (logging.NOTSET, False, True, []))
            for h in lg.handlers:
                if h not in handlers:
                    h.close()
            lg.handlers[:] = handlers
            lg.setLevel(level)
            lg.disabled, lg.propagate = disabled, propagate


def run_in_process(
    target: str | Path, args: list[str], cwd: str | Path, env: Mapping[str, str] | None = None
) -> subprocess.CompletedProcess[str]:
    """``python <target> args...`` (a script path) or ``python -m <target> args...`` (a
    module name, given as a str without a ``.py`` suffix) run in this process, in ``cwd``
    with ``env`` added to the environment; returns what ``subprocess.run(...,
    capture_output=True, text=True)`` would. An exception the program lets out propagates
    (where the process would print a traceback and exit 1)."""
    is_file = isinstance(target, Path) or str(target).endswith(".py")
    argv = [str(target), *args]
    out: list[str] = []
    err: list[str] = []
    code = 0
    env = dict(env or {})
    saved_argv, saved_path, saved_cwd = sys.argv[:], sys.path[:], os.getcwd()
    saved_env = {k: os.environ.get(k) for k in env}
    saved_signals = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        os.environ.update(env)
        os.chdir(cwd)
        sys.argv = argv
        # As the interpreter does: the script's folder, or the working directory for -m.
        sys.path.insert(0, str(Path(target).resolve().parent) if is_file else str(Path.cwd()))
        with (
            _logging_kept(),
            warnings.catch_warnings(),
            _fd_captured(2, "stderr", err),
            _fd_captured(1, "stdout", out),
        ):
            if "ignore" in env.get("PYTHONWARNINGS", ""):
                warnings.simplefilter("ignore")
            try:
                if is_file:
                    runpy.run_path(str(target), run_name="__main__")
                else:
                    runpy.run_module(str(target), run_name="__main__", alter_sys=True)
            except SystemExit as stop:
                c = stop.code
                code = c if isinstance(c, int) else (0 if c is None else 1)
                if c is not None and not isinstance(c, int):
                    print(c, file=sys.stderr)  # sys.exit("message"): printed, exit 1
    finally:
        sys.argv, sys.path[:] = saved_argv, saved_path
        os.chdir(saved_cwd)
        for k, v in saved_env.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
        for s, h in saved_signals.items():
            signal.signal(s, h)
    return subprocess.CompletedProcess(argv, code, "".join(out), "".join(err))
