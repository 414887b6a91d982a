"""Entry-point plumbing: check the command line before Hydra creates anything, and turn
user errors into one line on stderr with exit code 2.

Hydra makes its run directory (and ``.hydra/``) before the task runs; checking the agent
name, the checkpoint and the whole composed config first means a bad command writes
nothing.
"""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path

from ttrl.config import conf_dir

EXIT_USAGE = 2


class UsageError(ValueError):
    """A bad command line or config: reported in one line."""


def fail(message: str) -> None:
    """Print ``error: message`` (first line only) to stderr and exit with code 2."""
    line = str(message).strip().splitlines()[0] if str(message).strip() else "unknown error"
    print(f"error: {line}", file=sys.stderr)
    raise SystemExit(EXIT_USAGE)


@contextlib.contextmanager
def user_errors() -> Iterator[None]:
    """Report ValueError/FileNotFoundError/KeyError (bad input) in one line, exit code 2."""
    try:
        yield
    except KeyError as err:
        fail(f"missing config entry {err.args[0]!r}" if err.args else "missing config entry")
    except (ValueError, FileNotFoundError) as err:
        fail(str(err))


def _overrides(argv: Sequence[str]) -> list[str]:
    return [a for a in argv if not a.startswith("-") and "=" in a]


def _value(overrides: Sequence[str], key: str) -> str | None:
    for o in overrides:
        k, _, v = o.lstrip("+~").partition("=")
        if k == key:
            return v
    return None


def _check_agent(value: str | None) -> None:
    if value is None or any(c in value for c in "()[]{}*"):
        return  # default, or a sweep expression Hydra expands itself
    known = sorted(p.stem for p in (conf_dir() / "agent").glob("*.yaml"))
    for name in value.split(","):
        if name not in known:
            fail(f"unknown agent '{name}'; choices: {', '.join(known)}")


def _compose(config_name: str, overrides: Sequence[str]):
    from hydra import compose, initialize_config_dir
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    task = [o for o in overrides if not o.lstrip("+~").startswith("hydra.")]
    try:
        with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
            return compose(config_name=config_name, overrides=task)
    except (HydraException, OmegaConfBaseException, ValueError) as err:
        fail(str(err))


def _check_exists(name: str, value: str) -> None:
    """Fail fast (before importing torch) when a checkpoint path does not exist."""
    p = Path(value)
    if not p.exists() or (p.is_dir() and not (p / "checkpoint.pt").is_file()):
        where = f"{value} (no checkpoint.pt inside)" if p.is_dir() else value
        fail(f"{'resume: ' if name == 'resume' else ''}checkpoint not found: {where}")


def prepare_argv(kind: str, argv: list[str] | None = None) -> list[str]:
    """Validate ``sys.argv`` for ``experiments/<kind>.py`` and return it (possibly with the
    run directory of a resumed run added); exits with one error line on bad input."""
    if kind not in ("train", "evaluate"):
        raise ValueError(f"kind must be train or evaluate, got {kind!r}")
    argv = list(sys.argv if argv is None else argv)
    overrides = _overrides(argv[1:])
    multirun = any(a in ("-m", "--multirun") for a in argv[1:])
    _check_agent(_value(overrides, "agent"))
    key = "resume" if kind == "train" else "checkpoint"
    path = _value(overrides, key)
    if path not in (None, "", "null"):
        _check_exists(key, path)

    from ttrl.training.checkpoint import CheckpointError, load_checkpoint
    from ttrl.training.problem import TableTennisProblem
    from ttrl.training.run import RESUME_OVERRIDES
    from ttrl.training.trainer import TrainSettings

    if kind == "train":
        resume = _value(overrides, "resume")
        if resume not in (None, "", "null"):
            try:
                load_checkpoint(resume)
            except CheckpointError as err:
                fail(f"resume: {err}")
            bad = [
                o.partition("=")[0]
                for o in overrides
                if not o.lstrip("+~").startswith("hydra.")
                and o.lstrip("+~").partition("=")[0] not in RESUME_OVERRIDES
            ]
            if bad:
                fail(
                    f"resume: the run's config comes from its checkpoint; cannot override "
                    f"{', '.join(bad)} (allowed: {', '.join(RESUME_OVERRIDES)})"
                )
            from ttrl.training.checkpoint import checkpoint_path

            run_dir = str(checkpoint_path(resume).parent)
            argv += [f"hydra.run.dir={run_dir}", "hydra.output_subdir=.hydra_resume"]
            return argv
    if kind == "evaluate":
        ckpt = _value(overrides, "checkpoint")
        if ckpt not in (None, "", "null"):
            try:
                state = load_checkpoint(ckpt)
            except CheckpointError as err:
                fail(str(err))
            agent = _value(overrides, "agent")
            if agent is not None and agent != state["agent"]:
                fail(f"checkpoint was trained with agent {state['agent']}, not {agent}")
    if multirun:
        return argv
    cfg = _compose("config" if kind == "train" else kind, overrides)
    with user_errors():
        problem = TableTennisProblem(
            cfg.agent, cfg.env, cfg.get("robot"), device=cfg.get("device", "cpu")
        )
        if kind == "train":
            TrainSettings.from_mapping(cfg.train)
        elif problem.learning and cfg.get("checkpoint") in (None, ""):
            raise ValueError(f"agent {problem.name} needs checkpoint=<run dir or .pt file>")
    return argv
