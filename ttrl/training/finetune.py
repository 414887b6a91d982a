"""Fine-tuning a trained agent in another world (section V-B, Table IV).

A fine-tune run continues TD3 from a parent run's agent (actor, twin critics and their
targets, both optimisers' state, exploration noise scale; the replay buffer optionally) on
balls of another world, in its own run folder with its own checkpoint and TensorBoard run,
the parent recorded in both. It is the TD3 loop of :class:`~ttrl.training.trainer.TD3Trainer`
(nothing is trained differently), started by :meth:`TD3Trainer.init_from`. The core,
:func:`finetune`, knows no simulator: the balls come from the problem's ``make_env``, a
``TableTennisProblem`` whose world is the simulator of an env config or any
:class:`~ttrl.training.problem.World` (the robot package's real arm):

    parent = load_checkpoint("outputs/train/hybrid_rl/<run>")
    problem = agent_problem(parent, env_cfg, robot_cfg)                   # a simulated world
    problem = agent_problem(parent, env_cfg, robot_cfg, world=real_world)  # any other world
    out = finetune(problem, parent, TrainSettings(episodes=200, env_batch=1), "runs/ft")
    out.actor, out.checkpoint, out.result                          # the agent, its file, its eval
    finetune(problem, None, settings, "runs/ft", resume=True)      # continue a stopped run

``experiments/finetune.py`` (``conf/finetune.yaml``) runs it on the simulated world of an
env config: :func:`run_finetune`.
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ttrl.training.checkpoint import CheckpointError, checkpoint_path, load_checkpoint
from ttrl.training.evaluation import EvalResult, rollout_batches, summarise, write_episodes
from ttrl.training.problem import TableTennisProblem, World, plain
from ttrl.training.trainer import Problem, TD3Trainer, TrainSettings

log = logging.getLogger("ttrl")

# Keys of a fine-tune run's config beyond a training run's (agent, env, robot, train, seed).
PARENT_KEY = "parent"  # the parent run (parent_record), stored in config and checkpoint
FINETUNE_KEY = "finetune"  # the fine-tune's own options (keep_replay)
# What a fine-tune changes in the parent's TD3 settings unless told otherwise: no uniformly
# random warm-up balls (the agent is trained), updates from the first ball, and plain TD3 on
# the new world's balls: neither the parent's imagined balls (Dyna's internal world is the
# parent's model of its own world) nor hindsight copies; a fine-tune's own td3 overrides
# turn them back on.
FINETUNE_TD3 = {
    "init_random_episodes": 0,
    "learning_starts": 0,
    "model_rollouts": 0,
    "relabel_targets": 0,
}


@dataclass
class Finetuned:
    """What :func:`finetune` returns.

    Attributes:
        run_dir: the fine-tune run's folder.
        checkpoint: its final checkpoint (``run_dir/checkpoint.pt``; None for 0 episodes).
        episodes: fine-tuning episodes (balls) played.
        parent: the parent record (:func:`parent_record`).
        actor: the fine-tuned deterministic actor (``observation -> action``).
        result: the evaluation after fine-tuning (None without one).
        arrays: the evaluation's per-ball arrays in play order (empty without one).
    """

    run_dir: Path
    checkpoint: Path | None
    episodes: int
    parent: dict[str, Any]
    actor: torch.nn.Module
    result: EvalResult | None
    arrays: dict[str, np.ndarray]


def parent_record(state: Mapping[str, Any], path: str | os.PathLike[str] | None) -> dict[str, Any]:
    """Who a fine-tune started from: the parent checkpoint's path, agent, seed, episodes,
    its world (``env`` config) and, for a parent that was itself fine-tuned, its own parent
    (the chain back to the simulation-trained run)."""
    cfg = state.get("config") or {}
    return {
        "checkpoint": None if path is None else str(checkpoint_path(path)),
        "agent": state.get("agent"),
        "seed": state.get("seed"),
        "episodes": state.get("episodes"),
        "env": cfg.get("env"),
        "parent": cfg.get(PARENT_KEY),
    }


def agent_config(state: Mapping[str, Any], td3: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The parent's agent config with its complete TD3 settings (``state["td3"]``), then
    :data:`FINETUNE_TD3`, then ``td3`` (the fine-tune's overrides) on top."""
    agent = plain(dict((state.get("config") or {}).get("agent") or {}))
    if not agent:
        raise CheckpointError("checkpoint has no agent config (not a training run's?)")
    agent["td3"] = {**dict(state.get("td3") or {}), **FINETUNE_TD3, **dict(td3 or {})}
    return agent


def agent_problem(
    state: Mapping[str, Any],
    env_cfg: Mapping[str, Any],
    robot_cfg: Mapping[str, Any] | None = None,
    *,
    td3: Mapping[str, Any] | None = None,
    world: World | None = None,
    device: str | torch.device = "cpu",
) -> TableTennisProblem:
    """The parent's agent (:func:`agent_config`, its observation size) in the world of
    ``env_cfg`` (simulated) or of ``world`` (any :class:`World`; ``env_cfg`` then describes
    it for the results' meta)."""
    return TableTennisProblem(
        agent_config(state, td3),
        env_cfg,
        robot_cfg,
        device=device,
        include_target=state.get("include_target"),
        world=world,
    )


def finetune(
    problem: Problem,
    parent: Mapping[str, Any] | str | os.PathLike[str] | None,
    settings: TrainSettings,
    run_dir: str | os.PathLike[str],
    *,
    seed: int = 0,
    keep_replay: bool = False,
    resume: bool = False,
    config: Mapping[str, Any] | None = None,
    logger: Any = None,
    on_eval: Callable[[Any, dict[str, np.ndarray]], None] | None = None,
) -> Finetuned:
    """Continue TD3 from ``parent`` for ``settings.episodes`` balls of ``problem``'s world,
    then evaluate ``settings.eval_episodes`` balls (``eval_seed``, target at the centre).

    Args:
        problem: the episode source: ``make_env(batch_size, seed, evaluation)`` gives the
            agent's env (:func:`agent_problem`; ``BanditProblem`` in tests).
        parent: the parent checkpoint: its path, or a state dict from ``load_checkpoint``
            (an optional ``"path"`` entry names its file in the record); None only with
            ``resume`` (the record is then read from the run's checkpoint).
        settings: ``episodes`` (fine-tuning balls; 0: evaluate the parent as it is),
            ``env_batch`` (balls per update round; 1 on a real arm), checkpoints, eval.
        run_dir: the fine-tune run's folder (checkpoint.pt, TensorBoard run if ``logger``).
        seed: the fine-tune's seed (exploration, replay sampling, its balls).
        keep_replay: start with the parent's replay buffer (its balls of its own world).
        resume: continue this run from ``run_dir/checkpoint.pt`` exactly (same problem,
            settings and seed as the run that stopped).
        config: the run's config, stored in its checkpoints with the parent record (what
            rebuilding the problem for ``resume`` needs).
        logger: a TorchRL logger (``ttrl.training.run.make_logger``) or None.
        on_eval: ``on_eval(env, arrays)`` after the evaluation's last batch.

    Raises:
        CheckpointError: the parent (or the run's own checkpoint) does not fit ``problem``.
        TrainingInterrupted: SIGTERM/SIGINT, after a checkpoint (continue with ``resume``).
    """
    run_dir = Path(run_dir)
    own: dict[str, Any] | None = load_checkpoint(run_dir) if resume else None
    if own is not None:
        record = dict((own.get("config") or {}).get(PARENT_KEY) or {})
        if not record:
            raise CheckpointError(f"{run_dir} is not a fine-tune run (no parent recorded)")
    else:
        if parent is None:
            raise ValueError("parent: a checkpoint (or its path) is needed unless resume=True")
        if isinstance(parent, Mapping):
            path = parent.get("path")  # load_checkpoint's dict with the path it came from
        else:
            path, parent = parent, load_checkpoint(parent)
        record = parent_record(parent, path)
    stored = {
        **dict(config or {}),
        PARENT_KEY: record,
        FINETUNE_KEY: {"keep_replay": bool(keep_replay)},
    }
    if logger is not None:
        logger.experiment.add_text(PARENT_KEY, json.dumps(record, default=str), 0)
    actor: torch.nn.Module
    checkpoint: Path | None = None
    done = 0
    if settings.episodes > 0 or own is not None:
        trainer = TD3Trainer(problem, settings, seed, run_dir, config=stored, logger=logger)
        if own is not None:
            trainer.load_state_dict(own)
            log.info(f"resuming fine-tune {run_dir} at episode {trainer.episodes}")
        else:
            assert isinstance(parent, Mapping)
            trainer.init_from(parent, replay=keep_replay)
        log.info(
            f"fine-tuning {problem.name} from {record.get('checkpoint')} "
            f"({record.get('episodes')} episodes) for {settings.episodes} episodes"
        )
        trainer.train()
        actor, checkpoint, done = trainer.actor, run_dir / "checkpoint.pt", trainer.episodes
    else:
        assert isinstance(parent, Mapping)
        actor = _parent_actor(problem, parent)
        if settings.threads:
            torch.set_num_threads(settings.threads)
    result: EvalResult | None = None
    arrays: dict[str, np.ndarray] = {}
    if settings.eval_episodes > 0:
        batch = min(settings.eval_batch, settings.eval_episodes)
        env = problem.make_env(batch, settings.eval_seed, evaluation=True)
        arrays = rollout_batches(
            env,
            actor,
            settings.eval_episodes,
            settings.eval_seed,
            progress=settings.progress,
            desc=f"evaluate {problem.name}",
        )
        if on_eval is not None:
            on_eval(env, arrays)
        env.close()
        result = summarise(
            arrays,
            meta={
                "agent": problem.name,
                "eval_seed": settings.eval_seed,
                "train_seed": int(seed),
                "train_episodes": done,
                "parent_episodes": record.get("episodes"),
                "parent": record.get("checkpoint"),
            },
        )
    return Finetuned(run_dir, checkpoint, done, record, actor.eval(), result, arrays)


def _parent_actor(problem: Problem, state: Mapping[str, Any]) -> torch.nn.Module:
    """The parent's deterministic actor in ``problem``'s sizes (0 fine-tuning episodes)."""
    from ttrl.training.run import load_actor

    if not isinstance(problem, TableTennisProblem):
        raise TypeError("evaluating a parent without fine-tuning needs a TableTennisProblem")
    if state.get("agent") != problem.name:
        raise CheckpointError(
            f"checkpoint agent = {state.get('agent')!r} does not match {problem.name!r}"
        )
    return load_actor(state, problem)


# ---------------------------------------------------------------------- the command
def run_finetune(
    cfg: Mapping[str, Any], run_dir: str | Path, overrides: Sequence[str] = ()
) -> dict[str, Any]:
    """What ``experiments/finetune.py`` runs (``conf/finetune.yaml``): fine-tune
    ``checkpoint`` for ``episodes`` balls of the simulated world ``env``, evaluate it there
    and write ``checkpoint.pt``, ``tensorboard/`` (with the parent as text and HParams),
    ``eval_<backend>_<N>ep_seed<S>.json`` (+ ``.txt``, ``.episodes.csv``) into ``run_dir``.
    ``resume=<fine-tune run>`` continues a stopped one from its own config (only the
    overrides of ``ttrl.training.run.RESUME_OVERRIDES`` apply). Returns the results dict.
    """
    from ttrl.training.run import (
        RESULT_METRICS,
        RESUME_OVERRIDES,
        _log_evaluation,
        episodes_path,
        flatten,
        make_logger,
        results_filename,
        results_meta,
        write_results,
    )

    cfg = plain(cfg)
    resume = cfg.get("resume")
    if resume:
        own = load_checkpoint(resume)
        base = dict(own["config"])
        if PARENT_KEY not in base:
            raise CheckpointError(f"resume: {resume} is not a fine-tune run (no parent recorded)")
        given = {o.lstrip("+~").partition("=")[0] for o in overrides}
        base["train"] = {
            **base["train"],
            **{
                k: v
                for k, v in cfg["train"].items()
                if f"train.{k}" in given & set(RESUME_OVERRIDES)
            },
        }
        run_dir = checkpoint_path(resume).parent
        parent_state: Mapping[str, Any] | None = None
        stored = {k: v for k, v in base.items() if k not in (PARENT_KEY, FINETUNE_KEY)}
        keep_replay = bool((base.get(FINETUNE_KEY) or {}).get("keep_replay", False))
        problem = TableTennisProblem(
            stored["agent"],
            stored["env"],
            stored.get("robot"),
            device=stored.get("device", "cpu"),
            include_target=own.get("include_target"),
        )
    else:
        own = None
        parent_path = cfg.get("checkpoint")
        if not parent_path:
            raise ValueError("checkpoint: the parent run (<run dir> or its checkpoint.pt)")
        parent_state = {**load_checkpoint(parent_path), "path": str(parent_path)}
        keep_replay = bool(cfg.get("keep_replay", False))
        if not isinstance(keep_replay, bool):
            raise ValueError(f"keep_replay: expected true or false, got {keep_replay!r}")
        problem = agent_problem(
            parent_state,
            cfg["env"],
            cfg.get("robot"),
            td3=cfg.get("td3"),
            device=cfg.get("device", "cpu"),
        )
        stored = {
            "agent": problem.agent_cfg,
            "env": cfg["env"],
            "robot": cfg.get("robot"),
            "train": cfg["train"],
            "seed": int(cfg["seed"]),
            "device": cfg.get("device", "cpu"),
        }
    settings = TrainSettings.from_mapping(stored["train"])
    seed = int(stored["seed"])
    run_dir = Path(run_dir)
    logger = make_logger(run_dir, purge_step=None if not resume else own["episodes"] + 1)
    name = results_filename(
        "train", problem.env_config.backend, settings.eval_episodes, settings.eval_seed
    )
    out = finetune(
        problem,
        parent_state,
        settings,
        run_dir,
        seed=seed,
        keep_replay=keep_replay,
        resume=bool(resume),
        config=stored,
        logger=logger,
        on_eval=_log_evaluation(logger, settings.episodes),
    )
    data: dict[str, Any] = {}
    if out.result is not None:
        meta = results_meta(
            "finetune", problem, settings.eval_seed, seed, out.episodes, out.checkpoint
        )
        out.result.meta = {
            **out.result.meta,
            **meta,
            "parent": out.parent.get("checkpoint"),
            "parent_episodes": out.parent.get("episodes"),
        }
        write_episodes(episodes_path(run_dir / name), out.arrays)
        title = f"{problem.name} fine-tuned {out.episodes} episodes"
        data = write_results(run_dir / name, out.result, title)
        metrics = {k: float(data[f]) for k, f in RESULT_METRICS if data[f] is not None}
        metrics["eval/longest_rally"] = float(out.result.longest_rally)
        hparams = flatten({**stored, PARENT_KEY: out.parent})
        logger.log_results(hparams, metrics, step=out.episodes)
    logger.flush()
    if out.checkpoint is not None:
        log.info(f"checkpoint: {out.checkpoint}")
    return data
