"""Entry-point plumbing: check the command line before Hydra creates anything, and turn
user errors into one line on stderr with exit code 2.

Hydra makes its run directory (and ``.hydra/``) before the task runs; checking the agent
name, the checkpoint, the whole composed config of every job (all jobs of a ``-m`` sweep)
and that the output folder can be written first means a bad command writes nothing.
"""

from __future__ import annotations

import contextlib
import os
import sys
import tempfile
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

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


def run_task(run: Callable[[Any, str, Sequence[str]], Any], cfg: Any) -> None:
    """A training entry point's Hydra task: ``run(cfg, run directory, task overrides)`` with
    user errors in one line (exit code 2); a stop signal's checkpoint exits with its code."""
    from hydra.core.hydra_config import HydraConfig

    from ttrl.training.trainer import TrainingInterrupted

    with user_errors():
        hc = HydraConfig.get()
        try:
            run(cfg, hc.runtime.output_dir, hc.overrides.task)
        except TrainingInterrupted as stop:
            raise SystemExit(stop.exit_code) from None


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
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    from ttrl.training.store import compose

    task = [o for o in overrides if not o.lstrip("+~").startswith(("hydra.", "hydra/"))]
    try:
        return compose(config_name, task)
    except (HydraException, OmegaConfBaseException, ValueError) as err:
        msg = str(err).strip()
        raise UsageError(msg.splitlines()[0] if msg else "bad config") from err


def _check_exists(name: str, value: str) -> None:
    """Fail fast (before importing torch) when a checkpoint path does not exist."""
    p = Path(value)
    if not p.exists() or (p.is_dir() and not (p / "checkpoint.pt").is_file()):
        where = f"{value} (no checkpoint.pt inside)" if p.is_dir() else value
        fail(f"{'resume: ' if name == 'resume' else ''}checkpoint not found: {where}")


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _groups() -> set[str]:
    return {p.name for p in conf_dir().iterdir() if p.is_dir()}


def _sweep_jobs(config_name: str, overrides: Sequence[str]) -> list[list[str]]:
    """The override list of every job of a ``-m`` sweep, as Hydra's basic sweeper makes them
    (``hydra.sweeper.params`` of the config first, the command line after it)."""
    from hydra import compose, initialize_config_dir
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.core.global_hydra import GlobalHydra
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.errors import HydraException
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    from ttrl.training.store import register

    register()
    try:
        with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
            parser = OverridesParser.create(config_loader=GlobalHydra.instance().config_loader())
            parsed = parser.parse_overrides(list(overrides))
            fixed = [o for o in parsed if not o.is_sweep_override()]
            base = compose(
                config_name=config_name,
                overrides=[o.input_line for o in fixed if o.input_line is not None],
                return_hydra_config=True,
            )
            sweeper = OmegaConf.select(base, "hydra.sweeper")
            if sweeper is not None and "BasicSweeper" not in str(sweeper.get("_target_", "")):
                return [list(overrides)]  # another sweeper chooses its jobs as it goes
            params = OmegaConf.select(base, "hydra.sweeper.params") or {}
            args = [f"{k}={v}" for k, v in params.items()] + list(overrides)
            (jobs,) = BasicSweeper.split_arguments(parser.parse_overrides(args), None)
    except (HydraException, OmegaConfBaseException, ValueError) as err:
        fail(str(err))
    return [list(j) for j in jobs]


def _check_writable(path: str | Path, what: str) -> None:
    """Fail unless ``path`` (a folder, made if missing) can be written: probe its nearest
    existing ancestor with a temporary file, before any work is done."""
    p = Path(path).absolute()
    probe = p
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    if not probe.is_dir():
        fail(f"{what} {path}: {probe} is not a folder")
    try:
        fd, tmp = tempfile.mkstemp(prefix=".ttrl_write_probe_", dir=probe)
        os.close(fd)
        os.unlink(tmp)
    except OSError as err:
        fail(f"{what} {path} is not writable ({err.strerror or err})")


def _literal_dir(value: Any) -> str:
    """A Hydra directory pattern cut before its first interpolation (the part that exists)."""
    s = str(value)
    cut = s.split("${", 1)[0]
    return cut if cut == s else (str(Path(cut).parent) if not cut.endswith("/") else cut)


def _output_dir(config_name: str, overrides: Sequence[str], multirun: bool) -> str:
    """Where Hydra will write for this command (run or sweep directory, interpolations of
    the job left out)."""
    key = "hydra.sweep.dir" if multirun else "hydra.run.dir"
    given = _value(overrides, key)
    if given is not None:
        return _literal_dir(given)
    from omegaconf import OmegaConf

    from ttrl.training.store import compose

    cfg = compose(config_name, return_hydra_config=True)
    try:
        return str(OmegaConf.select(cfg, key, throw_on_resolution_failure=True))
    except Exception:  # job-time interpolations (hydra.job.num, ...): the literal prefix
        return _literal_dir(OmegaConf.select(cfg, key, throw_on_resolution_failure=False) or ".")


def _check_job(kind: str, overrides: Sequence[str]) -> Any:
    """Compose one job's config and validate it; returns the composed config."""
    name = "config" if kind == "train" else kind
    cfg = _compose(name, overrides)
    groups = _groups()
    base = _compose(name, [o for o in overrides if o.lstrip("+~").partition("=")[0] in groups])
    unknown = sorted(set(cfg) - set(base))
    if unknown:
        known = ", ".join(sorted(map(str, base)))
        raise UsageError(f"unknown config key {unknown[0]!r}; known: {known}")
    int_keys = {
        "train": ("seed",),
        "evaluate": ("seed", "episodes", "batch"),
        "finetune": ("seed", "episodes"),
    }.get(kind, ("seed", "batch", "index"))
    for key in int_keys:
        v = cfg.get(key)
        if not _is_int(v):
            raise UsageError(f"{key}: expected an int, got {v!r}")
    if kind == "finetune":
        if cfg.episodes < 0:
            raise UsageError(f"episodes: expected an int >= 0, got {cfg.episodes!r}")
    elif kind != "train":
        for key in ("episodes", "batch"):
            if key in cfg and cfg[key] < 1:
                raise UsageError(f"{key}: expected an int >= 1, got {cfg[key]!r}")
        t = cfg.get("threads")
        if t is not None and (not _is_int(t) or t < 1):
            raise UsageError(f"threads: expected null or an int >= 1, got {t!r}")
    if kind == "render":
        from ttrl.training.run import RENDER_SUFFIXES

        if Path(str(cfg.out)).suffix not in RENDER_SUFFIXES:
            raise UsageError(f"out: expected a {'/'.join(RENDER_SUFFIXES)} file, got {cfg.out!r}")
        if not 0 <= cfg.index < cfg.batch:
            raise UsageError(f"index: expected an int in [0, batch = {cfg.batch}), got {cfg.index}")
    if not isinstance(cfg.get("device", "cpu"), str):
        raise UsageError(f"device: expected a string such as cpu or cuda, got {cfg.device!r}")
    return cfg


def prepare_argv(kind: str, argv: list[str] | None = None) -> list[str]:
    """Validate ``sys.argv`` for ``experiments/<kind>.py`` and return it (possibly with the
    run directory of a resumed run added); exits with one error line on bad input.

    Every job of a ``-m`` sweep is composed and checked before the first one runs, and the
    output folder is checked for writing: a bad command writes nothing.
    """
    if kind not in ("train", "evaluate", "render", "finetune"):
        raise ValueError(f"kind must be train, evaluate, render or finetune, got {kind!r}")
    argv = list(sys.argv if argv is None else argv)
    overrides = _overrides(argv[1:])
    multirun = any(a in ("-m", "--multirun") for a in argv[1:])
    _check_agent(_value(overrides, "agent"))
    if kind == "finetune":
        return _prepare_finetune(argv, overrides)
    key = "resume" if kind == "train" else "checkpoint"
    path = _value(overrides, key)
    if path not in (None, "", "null"):
        _check_exists(key, path)

    from ttrl.training.checkpoint import CheckpointError, checkpoint_path, load_checkpoint
    from ttrl.training.problem import TableTennisProblem, plain
    from ttrl.training.trainer import TrainSettings

    if kind == "train":
        resume = _value(overrides, "resume")
        if resume not in (None, "", "null"):
            try:
                load_checkpoint(resume)
            except CheckpointError as err:
                fail(f"resume: {err}")
            return [*argv, *_resume_in_place(resume, overrides)]
    if kind != "train":
        ckpt = _value(overrides, "checkpoint")
        if ckpt not in (None, "", "null"):
            try:
                state = load_checkpoint(ckpt)
            except CheckpointError as err:
                fail(str(err))
            agent = _value(overrides, "agent")
            if agent is not None and agent != state["agent"]:
                fail(f"checkpoint was trained with agent {state['agent']}, not {agent}")
    name = "config" if kind == "train" else kind
    jobs = _sweep_jobs(name, overrides) if multirun else [overrides]
    problems: dict[str, Any] = {}
    for i, job in enumerate(jobs):
        where = f"sweep job {i} of {len(jobs)} ({' '.join(job)}): " if multirun else ""
        try:
            cfg = _check_job(kind, job)
            ident = repr(plain(cfg.agent)) + repr(plain(cfg.env)) + repr(plain(cfg.get("robot")))
            try:
                if ident not in problems:
                    problems[ident] = TableTennisProblem(
                        cfg.agent, cfg.env, cfg.get("robot"), device=cfg.get("device", "cpu")
                    )
                problem = problems[ident]
                if kind == "train":
                    settings = TrainSettings.from_mapping(cfg.train)
                    if problem.learning and settings.episodes < 1:
                        raise UsageError(
                            f"train.episodes: expected an int >= 1, got {settings.episodes}"
                        )
                elif problem.learning and cfg.get("checkpoint") in (None, ""):
                    raise UsageError(f"agent {problem.name} needs checkpoint=<run dir or .pt file>")
            except KeyError as err:
                raise UsageError(f"missing config entry {err.args[0]!r}") from err
            except (ValueError, FileNotFoundError) as err:
                raise UsageError(str(err)) from err
        except UsageError as err:
            fail(where + str(err))
    # Where this command writes, checked before any work.
    if kind == "train":
        _check_writable(_output_dir(name, overrides, multirun), "output folder")
    else:
        out = _value(overrides, "out")
        ckpt = _value(overrides, "checkpoint")
        if out not in (None, "", "null"):
            target = Path(out).parent
        elif kind == "render":
            target = Path(".")  # episode.png in the working directory
        elif ckpt not in (None, "", "null"):
            target = checkpoint_path(ckpt).parent
        else:
            target = Path("outputs") / "evaluate"
        _check_writable(target, "output folder")
    return argv


def _resume_in_place(resume: str, overrides: Sequence[str]) -> list[str]:
    """The Hydra overrides that continue run ``resume`` in its own folder; fails (naming
    them) on overrides a resumed run cannot take, or on a folder that cannot be written."""
    from ttrl.training.checkpoint import checkpoint_path
    from ttrl.training.run import RESUME_OVERRIDES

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
    run_dir = checkpoint_path(resume).parent
    _check_writable(run_dir, "resume: run folder")
    return [f"hydra.run.dir={run_dir}", "hydra.output_subdir=.hydra_resume"]


def _prepare_finetune(argv: list[str], overrides: Sequence[str]) -> list[str]:
    """``experiments/finetune.py``: the parent checkpoint (or the run to resume) exists and
    loads, the composed config and the parent's agent in the new world are valid, and the
    output folder can be written."""
    from ttrl.training.checkpoint import CheckpointError, load_checkpoint
    from ttrl.training.finetune import PARENT_KEY, agent_problem
    from ttrl.training.problem import plain
    from ttrl.training.trainer import TrainSettings

    resume = _value(overrides, "resume")
    if resume not in (None, "", "null"):
        _check_exists("resume", resume)
        try:
            state = load_checkpoint(resume)
        except CheckpointError as err:
            fail(f"resume: {err}")
        if PARENT_KEY not in (state.get("config") or {}):
            fail(f"resume: {resume} is not a fine-tune run (no parent recorded)")
        return [*argv, *_resume_in_place(resume, overrides)]
    ckpt = _value(overrides, "checkpoint")
    if ckpt in (None, "", "null"):
        fail("checkpoint: name the parent run, checkpoint=<run dir or its checkpoint.pt>")
    assert ckpt is not None
    _check_exists("checkpoint", ckpt)
    try:
        state = load_checkpoint(ckpt)
    except CheckpointError as err:
        fail(str(err))
    try:
        cfg = _check_job("finetune", overrides)
        try:
            resolved = plain(cfg)  # train.episodes interpolates the top-level `episodes`
            agent_problem(state, resolved["env"], resolved.get("robot"), td3=resolved["td3"])
            TrainSettings.from_mapping(resolved["train"])
        except KeyError as err:
            raise UsageError(f"missing config entry {err.args[0]!r}") from err
        except (ValueError, FileNotFoundError) as err:
            raise UsageError(str(err)) from err
    except UsageError as err:
        fail(str(err))
    _check_writable(_output_dir("finetune", overrides, False), "output folder")
    return argv
