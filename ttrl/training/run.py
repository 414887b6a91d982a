"""What the Hydra entry points run: ``experiments/train.py`` -> :func:`run_training`,
``experiments/evaluate.py`` -> :func:`run_evaluation`. Configs: ``conf/train.yaml``,
``conf/evaluate.yaml``."""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import torch

from ttrl.training.checkpoint import CheckpointError, checkpoint_path, load_checkpoint
from ttrl.training.evaluation import EvalResult, rollout_batches, summarise
from ttrl.training.problem import TableTennisProblem, plain
from ttrl.training.td3 import make_actor
from ttrl.training.trainer import TD3Trainer, TrainSettings

# Overrides a resumed run accepts; everything else comes from its checkpoint.
RESUME_OVERRIDES = (
    "resume",
    "train.episodes",
    "train.progress",
    "train.log_every",
    "train.checkpoint_every",
    "train.keep_checkpoints",
    "train.eval_episodes",
    "train.eval_batch",
    "train.eval_seed",
    "train.threads",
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


def make_logger(run_dir: Path) -> Any:
    """TorchRL's TensorBoard logger writing to ``run_dir/tensorboard``."""
    from torchrl.record.loggers import TensorboardLogger

    return TensorboardLogger(exp_name="tensorboard", log_dir=str(run_dir))


def _log_eval(logger: Any, result: EvalResult, step: int) -> None:
    """The evaluation's rates and distance as TensorBoard scalars ``eval/*``."""
    for k, v in (
        ("eval/hit_rate", result.hit_rate),
        ("eval/return_rate", result.return_rate),
        ("eval/distance", result.distance_mean),
    ):
        if v == v:  # not NaN
            logger.log_scalar(k, v, step=step)


def _eval_filename(backend: str, episodes: int, seed: int) -> str:
    return f"eval_{backend}_{episodes}ep_seed{seed}.json"


def run_training(
    cfg: Mapping[str, Any], run_dir: str | Path, overrides: Sequence[str] = ()
) -> dict[str, Any]:
    """Train (or resume) the configured agent, evaluate it, write checkpoint, logs and JSON.

    ``cfg`` is the composed ``conf/config.yaml``; ``overrides`` the command line's
    ``key=value`` overrides (a resumed run takes its config from the checkpoint and applies
    only those of :data:`RESUME_OVERRIDES`). The model-based agent has nothing to train: it
    is evaluated only. Returns the evaluation dict (empty without evaluation).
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
    if not problem.learning:
        print(f"{problem.name}: nothing to train; evaluating it")
        result = evaluate_problem(
            problem,
            None,
            settings.eval_episodes,
            settings.eval_seed,
            settings.eval_batch,
            settings.progress,
        )
        print(result.table(problem.name))
        logger = make_logger(run_dir)  # its own TensorBoard run, beside the learning ones
        _log_eval(logger, result, 0)
        logger.experiment.flush()
        write_json(
            run_dir
            / _eval_filename(problem.env_config.backend, result.episodes, settings.eval_seed),
            result.to_dict(),
        )
        return result.to_dict()
    stored = {k: v for k, v in cfg.items() if k != "resume"}
    logger = make_logger(run_dir)
    trainer = TD3Trainer(problem, settings, seed, run_dir, config=stored, logger=logger)
    if state is not None:
        trainer.load_state_dict(state)
        print(f"resuming {run_dir} at episode {trainer.episodes} of {settings.episodes}")
    else:
        logger.log_hparams(flatten(stored))
    trainer.train()
    out: dict[str, Any] = {}
    if settings.eval_episodes > 0:
        result = trainer.evaluate(
            settings.eval_episodes,
            settings.eval_seed,
            settings.eval_batch,
            progress=settings.progress,
        )
        print(result.table(f"{problem.name} after {trainer.episodes} episodes"))
        _log_eval(logger, result, trainer.episodes)
        out = result.to_dict()
        write_json(
            run_dir
            / _eval_filename(problem.env_config.backend, result.episodes, settings.eval_seed),
            out,
        )
    logger.experiment.flush()
    print(f"checkpoint: {run_dir / 'checkpoint.pt'}")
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
) -> EvalResult:
    """The evaluation protocol of V-A-2 for a learned actor or the model-based agent."""
    env = problem.make_env(min(batch, episodes), seed, evaluation=True)
    policy = actor if actor is not None else problem.make_model_based(env)
    arrays = rollout_batches(
        env, policy, episodes, seed, progress=progress, desc=f"evaluate {problem.name}"
    )
    env.close()
    info = {
        "agent": problem.name,
        "backend": problem.env_config.backend,
        "eval_seed": seed,
        "contact": problem.env_config.contact,
        **(meta or {}),
    }
    return summarise(arrays, meta=info)


def run_evaluation(cfg: Mapping[str, Any]) -> dict[str, Any]:
    """Evaluate a checkpoint (or the model-based agent) by the paper's protocol; print the
    table and write the JSON next to the checkpoint (or to ``out``)."""
    cfg = plain(cfg)
    ckpt = cfg.get("checkpoint")
    meta: dict[str, Any] = {}
    if ckpt:
        state = load_checkpoint(ckpt)
        agent_cfg = state["config"]["agent"]
        problem = TableTennisProblem(
            agent_cfg,
            cfg["env"],
            cfg.get("robot"),
            device=cfg.get("device", "cpu"),
            include_target=state.get("include_target"),
        )
        actor = load_actor(state, problem)
        threads = cfg.get("threads") or state["config"].get("train", {}).get("threads")
        meta = {
            "checkpoint": str(checkpoint_path(ckpt)),
            "train_episodes": state["episodes"],
            "train_seed": state.get("seed"),
        }
        train_env = state["config"].get("env", {})
        diff = sorted(
            k
            for k in set(train_env) | set(cfg["env"])
            if k != "target" and train_env.get(k) != cfg["env"].get(k)
        )
        if diff:
            print(f"note: evaluation env differs from the training env in: {', '.join(diff)}")
    else:
        problem = TableTennisProblem(
            cfg["agent"], cfg["env"], cfg.get("robot"), device=cfg.get("device", "cpu")
        )
        if problem.learning:
            raise CheckpointError(f"agent {problem.name} needs checkpoint=<run dir or .pt file>")
        actor = None
        threads = cfg.get("threads")
    if threads is not None and (
        isinstance(threads, bool) or not isinstance(threads, int) or threads < 1
    ):
        raise ValueError(f"threads must be an int >= 1 or null, got {threads!r}")
    if threads:
        # The thread count changes float round-off in torch's reductions (a last-bit change
        # in a landing distance): the training run's count reproduces its evaluation.
        torch.set_num_threads(threads)
    episodes, seed, batch = int(cfg["episodes"]), int(cfg["seed"]), int(cfg["batch"])
    if episodes < 1 or batch < 1:
        raise ValueError(f"episodes and batch must be >= 1, got {episodes} / {batch}")
    result = evaluate_problem(
        problem, actor, episodes, seed, batch, bool(cfg.get("progress", True)), meta
    )
    print(result.table(problem.name))
    name = _eval_filename(problem.env_config.backend, episodes, seed)
    if cfg.get("out"):
        out = Path(cfg["out"])
    elif ckpt:
        out = checkpoint_path(ckpt).parent / name
    else:
        out = Path("outputs") / "evaluate" / f"{problem.name}_{name}"
    write_json(out, result.to_dict())
    print(f"results: {out}")
    return result.to_dict()
