"""What the Hydra entry points run: ``experiments/train.py`` -> :func:`run_training`,
``experiments/evaluate.py`` -> :func:`run_evaluation`. Configs: ``conf/config.yaml``,
``conf/evaluate.yaml``.

Both write their results with one schema (:data:`RESULTS_SCHEMA`, see :func:`results_meta`):
the training run as ``<run>/eval_<backend>_<N>ep_seed<S>.json``, ``evaluate.py`` as
``evaluate_<backend>_<N>ep_seed<S>.json`` (next to the checkpoint: the two never overwrite
each other), each with the printed table beside it (``.txt``) and the evaluation's balls in
order (``.episodes.csv``, :func:`~ttrl.training.evaluation.write_episodes`).
"""

from __future__ import annotations

import json
import logging
import os
import tempfile
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ttrl.training.checkpoint import CheckpointError, checkpoint_path, load_checkpoint
from ttrl.training.evaluation import EvalResult, rollout_batches, summarise, write_episodes
from ttrl.training.logger import RunLogger
from ttrl.training.problem import TableTennisProblem, plain
from ttrl.training.td3 import make_actor
from ttrl.training.trainer import TD3Trainer, TrainingInterrupted, TrainSettings

log = logging.getLogger("ttrl")

RESULTS_SCHEMA = "ttrl-results/1"

# Overrides a resumed run accepts; everything else comes from its checkpoint.
RESUME_OVERRIDES = (
    "resume",
    "train.episodes",
    "train.progress",
    "train.log_every",
    "train.checkpoint_every",
    "train.checkpoint_minutes",
    "train.keep_checkpoints",
    "train.eval_episodes",
    "train.eval_batch",
    "train.eval_seed",
    "train.threads",
)

# The final metrics of a run: HParams metrics (the table ranks runs by them) and scalars.
RESULT_METRICS = (
    ("eval/hit_rate", "hit_rate"),
    ("eval/return_rate", "return_rate"),
    ("eval/distance", "distance_mean"),
)


def flatten(cfg: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested dict -> ``{"a.b": value}`` with scalars kept and lists as strings (hparams)."""
    out: dict[str, Any] = {}
    for k, v in cfg.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(flatten(v, key + "."))
        elif isinstance(v, bool | int | float | str):
            out[key] = v
        else:
            out[key] = str(v)
    return out


def write_json(path: Path, data: Mapping[str, Any]) -> Path:
    """Write JSON atomically (temp file + rename: never a half-written file)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".tmp_", suffix=".json", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(data, f, indent=2, sort_keys=False)
            f.write("\n")
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def make_logger(run_dir: Path, purge_step: int | None = None) -> RunLogger:
    """The run's TensorBoard logger writing to ``run_dir/tensorboard`` (one run per job)."""
    return RunLogger("tensorboard", str(run_dir), purge_step=purge_step)


def results_filename(source: str, backend: str, episodes: int, seed: int) -> str:
    """``eval_...json`` for a training run's evaluation, ``evaluate_...json`` for
    ``experiments/evaluate.py``."""
    prefix = {"train": "eval", "evaluate": "evaluate"}[source]
    return f"{prefix}_{backend}_{episodes}ep_seed{seed}.json"


def results_meta(
    source: str,
    problem: TableTennisProblem,
    eval_seed: int,
    train_seed: int | None,
    train_episodes: int | None,
    checkpoint: str | Path | None,
) -> dict[str, Any]:
    """The ``meta`` block of the results JSON, the same keys from both entry points."""
    return {
        "source": source,
        "agent": problem.name,
        "backend": problem.env_config.backend,
        "contact": problem.env_config.contact,
        "eval_seed": int(eval_seed),
        "train_seed": None if train_seed is None else int(train_seed),
        "train_episodes": None if train_episodes is None else int(train_episodes),
        "checkpoint": None if checkpoint is None else str(checkpoint),
        "threads": torch.get_num_threads(),
    }


def shown(path: str | Path) -> str:
    """``path`` relative to the working directory when inside it (what a user typed)."""
    p = Path(path).absolute()
    try:
        return str(p.relative_to(Path.cwd()))
    except ValueError:
        return str(path)


def episodes_path(results: Path) -> Path:
    """The per-ball file beside a results JSON: ``<name>.episodes.csv``."""
    return results.with_suffix(".episodes.csv")


def write_results(path: Path, result: EvalResult, title: str) -> dict[str, Any]:
    """The results JSON at ``path`` and the printed table beside it (``.txt``); logs the
    table. Returns the JSON's dict."""
    data = {"schema": RESULTS_SCHEMA, **result.to_dict()}
    table = result.table(title)
    log.info(table)
    write_json(path, data)
    path.with_suffix(".txt").write_text(table + "\n")
    log.info(f"results: {shown(path)}")
    return data


def _log_evaluation(logger: RunLogger, step: int) -> Callable[[Any, dict[str, np.ndarray]], None]:
    """After the evaluation: the first episode of its last batch as a picture (Fig. 5) and
    the histogram of the time-scaling factor sigma over all evaluation episodes."""

    def hook(env: Any, arrays: dict[str, np.ndarray]) -> None:
        from ttrl.envs.render import plot_episode

        if "sigma" in arrays:
            logger.log_histogram(
                "eval/sigma_hist", torch.as_tensor(arrays["sigma"]), step=step, bins="auto"
            )
        base = getattr(env, "base_env", env)
        if getattr(base, "last_step", None) is not None:
            logger.log_figure("eval/episode", plot_episode(base, 0), step=step)

    return hook


def run_training(
    cfg: Mapping[str, Any], run_dir: str | Path, overrides: Sequence[str] = ()
) -> dict[str, Any]:
    """Train (or resume) the configured agent, evaluate it, write checkpoint, logs and JSON.

    ``cfg`` is the composed ``conf/config.yaml``; ``overrides`` the command line's
    ``key=value`` overrides (a resumed run takes its config from the checkpoint and applies
    only those of :data:`RESUME_OVERRIDES`). The model-based agent has nothing to train: it
    is evaluated only. Returns the results dict (empty without evaluation).

    Raises:
        TrainingInterrupted: SIGTERM/SIGINT during training, after writing a checkpoint.
    """
    cfg = plain(cfg)
    run_dir = Path(run_dir)
    resume = cfg.get("resume")
    state = None
    if resume:
        state = load_checkpoint(resume)
        base = dict(state["config"])
        given = {o.lstrip("+~").partition("=")[0] for o in overrides}
        base["train"] = {
            **base["train"],
            **{
                k: v
                for k, v in cfg["train"].items()
                if f"train.{k}" in given & set(RESUME_OVERRIDES)
            },
        }
        base["resume"] = resume
        cfg = base
        run_dir = checkpoint_path(resume).parent
    settings = TrainSettings.from_mapping(cfg["train"])
    if settings.threads:
        torch.set_num_threads(settings.threads)
    problem = TableTennisProblem(
        cfg["agent"],
        cfg["env"],
        cfg.get("robot"),
        device=cfg.get("device", "cpu"),
        include_target=None if state is None else state.get("include_target"),
    )
    seed = int(cfg["seed"])
    name = results_filename(
        "train", problem.env_config.backend, settings.eval_episodes, settings.eval_seed
    )
    if not problem.learning:
        log.info(f"{problem.name}: nothing to train; evaluating it")
        logger = make_logger(run_dir)  # its own TensorBoard run, beside the learning ones
        result = evaluate_problem(
            problem,
            None,
            settings.eval_episodes,
            settings.eval_seed,
            settings.eval_batch,
            settings.progress,
            meta=results_meta("train", problem, settings.eval_seed, None, None, None),
            on_done=_log_evaluation(logger, 0),
            episodes_file=episodes_path(run_dir / name),
        )
        data = write_results(run_dir / name, result, problem.name)
        metrics = {k: float(data[f]) for k, f in RESULT_METRICS if data[f] is not None}
        logger.log_results(flatten(cfg), metrics, step=0)
        logger.flush()
        return data
    if settings.episodes < 1:
        raise ValueError(f"train.episodes: expected an int >= 1, got {settings.episodes}")
    stored = {k: v for k, v in cfg.items() if k != "resume"}
    logger = make_logger(run_dir, purge_step=None if state is None else state["episodes"] + 1)
    trainer = TD3Trainer(problem, settings, seed, run_dir, config=stored, logger=logger)
    if state is not None:
        trainer.load_state_dict(state)
        log.info(f"resuming {shown(run_dir)} at episode {trainer.episodes} of {settings.episodes}")
    log.info(f"run {shown(run_dir)}: {problem.name}, seed {seed}, {settings.episodes} episodes")
    try:
        trainer.train()
    except TrainingInterrupted as stop:
        logger.flush()
        log.info(f"{stop}; continue with: experiments/train.py resume={shown(run_dir)}")
        raise
    out: dict[str, Any] = {}
    if settings.eval_episodes > 0:
        result = evaluate_problem(
            problem,
            trainer.actor,
            settings.eval_episodes,
            settings.eval_seed,
            settings.eval_batch,
            settings.progress,
            meta=results_meta(
                "train",
                problem,
                settings.eval_seed,
                seed,
                trainer.episodes,
                run_dir / "checkpoint.pt",
            ),
            on_done=_log_evaluation(logger, trainer.episodes),
            episodes_file=episodes_path(run_dir / name),
        )
        out = write_results(
            run_dir / name, result, f"{problem.name} after {trainer.episodes} episodes"
        )
        metrics = {k: float(out[f]) for k, f in RESULT_METRICS if out[f] is not None}
        logger.log_results(flatten(stored), metrics, step=trainer.episodes)
    logger.flush()
    log.info(f"checkpoint: {shown(run_dir / 'checkpoint.pt')}")
    return out


def load_actor(state: Mapping[str, Any], problem: TableTennisProblem) -> torch.nn.Module:
    """The deterministic actor of a checkpoint, checked against the problem's sizes."""
    if problem.td3 is None:
        raise CheckpointError(f"agent {problem.name} has no networks to load")
    if state["obs_dim"] != problem.obs_dim or state["act_dim"] != problem.act_dim:
        raise CheckpointError(
            f"checkpoint observation/action sizes {state['obs_dim']}/{state['act_dim']} do not "
            f"match agent {problem.name}'s {problem.obs_dim}/{problem.act_dim}"
        )
    actor = make_actor(problem.obs_dim, problem.act_dim, problem.td3)
    try:
        actor.load_state_dict(state["actor"])
    except (RuntimeError, KeyError) as err:
        raise CheckpointError(
            f"checkpoint actor does not fit agent {problem.name}: "
            f"{str(err).strip().splitlines()[0]}"
        ) from err
    return actor.eval()


def evaluate_problem(
    problem: TableTennisProblem,
    actor: torch.nn.Module | None,
    episodes: int,
    seed: int,
    batch: int,
    progress: bool,
    meta: Mapping[str, Any] | None = None,
    on_done: Callable[[Any, dict[str, np.ndarray]], None] | None = None,
    episodes_file: Path | None = None,
) -> EvalResult:
    """The evaluation protocol of V-A-2 for a learned actor or the model-based agent.

    ``on_done(env, arrays)`` is called after the last batch, before the env is closed (the
    env still holds that batch's step, e.g. for pictures); ``episodes_file`` gets the balls
    one per line (:func:`~ttrl.training.evaluation.write_episodes`)."""
    env = problem.make_env(min(batch, episodes), seed, evaluation=True)
    policy = actor if actor is not None else problem.make_model_based(env)
    arrays = rollout_batches(
        env, policy, episodes, seed, progress=progress, desc=f"evaluate {problem.name}"
    )
    if on_done is not None:
        on_done(env, arrays)
    env.close()
    if episodes_file is not None:
        write_episodes(episodes_file, arrays)
    info = {
        "agent": problem.name,
        "backend": problem.env_config.backend,
        "eval_seed": seed,
        "contact": problem.env_config.contact,
        **(meta or {}),
    }
    return summarise(arrays, meta=info)


def _agent_from(cfg: Mapping[str, Any]) -> tuple[TableTennisProblem, Any, dict[str, Any]]:
    """The problem and actor of ``evaluate.py`` / ``render.py``: a checkpoint's (its agent,
    the given env) or the model-based agent's (actor None); sets torch's thread count.
    Returns ``(problem, actor, training)`` with the checkpoint's seed / episodes / path."""
    ckpt = cfg.get("checkpoint")
    threads = cfg.get("threads")
    if threads is not None and (
        isinstance(threads, bool) or not isinstance(threads, int) or threads < 1
    ):
        raise ValueError(f"threads: expected null or an int >= 1, got {threads!r}")
    training: dict[str, Any] = {"seed": None, "episodes": None, "checkpoint": None}
    if ckpt:
        state = load_checkpoint(ckpt)
        problem = TableTennisProblem(
            state["config"]["agent"],
            cfg["env"],
            cfg.get("robot"),
            device=cfg.get("device", "cpu"),
            include_target=state.get("include_target"),
        )
        actor = load_actor(state, problem)
        # The thread count changes float round-off in torch's reductions (a last-bit change
        # in a landing distance): the training run's count reproduces its evaluation.
        threads = threads or state["config"].get("train", {}).get("threads") or 1
        training = {
            "seed": state.get("seed"),
            "episodes": state["episodes"],
            "checkpoint": checkpoint_path(ckpt),
        }
        train_env = state["config"].get("env", {})
        diff = sorted(
            k
            for k in set(train_env) | set(cfg["env"])
            if k != "target" and train_env.get(k) != cfg["env"].get(k)
        )
        if diff:
            log.info(f"note: evaluation env differs from the training env in: {', '.join(diff)}")
    else:
        problem = TableTennisProblem(
            cfg["agent"], cfg["env"], cfg.get("robot"), device=cfg.get("device", "cpu")
        )
        if problem.learning:
            raise CheckpointError(f"agent {problem.name} needs checkpoint=<run dir or .pt file>")
        actor = None
        threads = threads or 1
    torch.set_num_threads(threads)
    return problem, actor, training


def _positive_ints(cfg: Mapping[str, Any], keys: Sequence[str]) -> None:
    for key in keys:
        v = cfg[key]
        low = 0 if key in ("seed", "index") else 1
        if isinstance(v, bool) or not isinstance(v, int) or v < low:
            raise ValueError(f"{key}: expected an int >= {low}, got {v!r}")


def run_evaluation(cfg: Mapping[str, Any]) -> dict[str, Any]:
    """Evaluate a checkpoint (or the model-based agent) by the paper's protocol; print the
    table and write the results (JSON + table) next to the checkpoint (or to ``out``)."""
    cfg = plain(cfg)
    _positive_ints(cfg, ("episodes", "batch", "seed"))
    episodes, seed, batch = cfg["episodes"], cfg["seed"], cfg["batch"]
    problem, actor, training = _agent_from(cfg)
    ckpt = training["checkpoint"]
    name = results_filename("evaluate", problem.env_config.backend, episodes, seed)
    if cfg.get("out"):
        out = Path(cfg["out"])
    elif ckpt:
        out = ckpt.parent / name
    else:
        out = Path("outputs") / "evaluate" / f"{problem.name}_{name}"
    meta = results_meta("evaluate", problem, seed, training["seed"], training["episodes"], ckpt)
    result = evaluate_problem(
        problem,
        actor,
        episodes,
        seed,
        batch,
        bool(cfg.get("progress", True)),
        meta,
        episodes_file=episodes_path(out),
    )
    return write_results(out, result, problem.name)


RENDER_SUFFIXES = (".png", ".pdf", ".svg", ".mp4")


def run_render(cfg: Mapping[str, Any]) -> Path:
    """One episode of the first evaluation batch as a Fig. 5 picture or an mp4
    (``conf/render.yaml``); returns the file written."""
    from ttrl.envs.render import plot_episode, record_video

    cfg = plain(cfg)
    _positive_ints(cfg, ("batch", "seed", "index"))
    out = Path(cfg["out"])
    if out.suffix not in RENDER_SUFFIXES:
        raise ValueError(f"out: expected a {'/'.join(RENDER_SUFFIXES)} file, got {str(out)!r}")
    batch, index, seed = cfg["batch"], cfg["index"], cfg["seed"]
    if index >= batch:
        raise ValueError(f"index: expected < batch ({batch}), got {index}")
    problem, actor, _ = _agent_from(cfg)
    env = problem.make_env(batch, seed, evaluation=True)
    policy = actor if actor is not None else problem.make_model_based(env)
    arrays = rollout_batches(env, policy, batch, seed)  # the evaluation's first batch
    base = getattr(env, "base_env", env)
    if out.suffix == ".mp4":
        frames = record_video(base, out, index)
        what = f"{frames} frames"
    else:
        import matplotlib.pyplot as plt

        plt.close(plot_episode(base, index, out))
        what = "Fig. 5"
    env.close()
    row = {k: float(v[index]) for k, v in arrays.items()}
    log.info(
        f"{out}: {what}, {problem.name} episode {index} of seed {seed}: "
        f"hit={bool(row.get('hit'))} returned={bool(row.get('returned'))} "
        f"sigma={row.get('sigma', float('nan')):.2f}"
    )
    return out
