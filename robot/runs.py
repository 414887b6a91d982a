"""What ``python -m robot.play`` and ``python -m robot.finetune`` run (configs:
``conf/robot_play.yaml``, ``conf/robot_finetune.yaml``)."""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from robot.config import HardwareConfig
from robot.episode_log import EpisodeLog
from robot.session import RobotWorld, install_estop, make_hardware
from ttrl.kinematics import Arm
from ttrl.training.problem import plain

log = logging.getLogger(__name__)


def hardware_config(cfg: Mapping[str, Any]) -> HardwareConfig:
    """``conf/robot/hardware/<cfg.hardware>.yaml`` with ``cfg.hardware_overrides`` on top."""
    from omegaconf import OmegaConf

    from ttrl.config import conf_dir

    name = cfg.get("hardware")
    path = conf_dir() / "robot" / "hardware" / f"{name}.yaml"
    if not isinstance(name, str) or not path.is_file():
        choices = sorted(p.stem for p in path.parent.glob("*.yaml"))
        raise ValueError(f"hardware: expected one of {choices}, got {name!r}")
    raw = OmegaConf.to_container(OmegaConf.load(path))
    assert isinstance(raw, dict)
    raw.pop("defaults", None)  # base_hardware: the schema's defaults below
    over = OmegaConf.create(dict(cfg.get("hardware_overrides") or {}))
    return HardwareConfig.from_mapping(OmegaConf.merge(OmegaConf.create(raw), over))


def _setup(cfg: Mapping[str, Any], run_dir: Path, ball_index: int = 0):
    hw = hardware_config(cfg)
    if cfg.get("dry_run"):
        hw.controller.dry_run = True
    arm = Arm.from_config(cfg["robot"]) if cfg.get("robot") else Arm.default()
    hardware = make_hardware(
        hw, cfg["env"], arm, int(cfg.get("seed", 0)), run_dir / "stops.jsonl", ball_index
    )
    install_estop(hardware.supervisor)
    if not hardware.controller.start():
        raise RuntimeError("the arm could not be enabled (see the stop log)")
    return hw, hardware


def _finish(hardware, run_dir: Path, extra: dict[str, Any]) -> dict[str, Any]:
    timing = hardware.controller.timing.summary()
    if hardware.twin is not None:  # simulated seconds, to compare with the run's wall time
        extra = {
            **extra,
            "twin_seconds": hardware.twin.clock.t,
            "wall_seconds": time.monotonic() - hardware.started,
        }
        if hardware.twin.cameras is not None:
            extra["vision_timing"] = hardware.twin.cameras.timing()
    stops = [e.__dict__ for e in hardware.supervisor.events if e.latched]
    summary = {**extra, "loop_timing": timing, "stops": stops}
    (run_dir / "robot_summary.json").write_text(json.dumps(summary, indent=2, default=str))
    log.info("loop timing: %s", timing)
    hardware.close()
    return summary


def run_play(cfg: Mapping[str, Any], run_dir: str | Path) -> dict[str, Any]:
    """Cooperative play: ``episodes`` balls with the model-based agent or a checkpoint's."""
    from ttrl.training.run import _agent_from

    cfg = plain(cfg)
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(1)
    problem, actor, _ = _agent_from(cfg)
    episodes = EpisodeLog(run_dir / "episodes.jsonl")
    hw, hardware = _setup(cfg, run_dir, ball_index=len(episodes))
    world = RobotWorld(
        hardware, cfg["env"], episodes, episodes, auto_rearm=bool(cfg.get("auto_rearm"))
    )
    base = world(1, int(cfg.get("seed", 0)), evaluation=True)
    if actor is None:  # the model-based agent reads the env's own observation
        env, policy = base, problem.make_model_based(base)
    else:  # a learning agent in its transforms (ttrl.training.problem)
        env, policy = problem.wrap(base), actor
    hits = returns = 0
    for k in range(int(cfg["episodes"])):
        with torch.no_grad():
            out = env.step(policy(env.reset()))
        info = out["next", "info"]
        hits += int(bool(info["hit"]))
        returns += int(bool(info["returned"]))
        log.info("ball %d: hit %s returned %s", k, bool(info["hit"]), bool(info["returned"]))
    n = int(cfg["episodes"])
    return _finish(
        hardware, run_dir, {"episodes": n, "hits": hits, "returns": returns, "hardware": hw.name}
    )


def run_robot_finetune(cfg: Mapping[str, Any], run_dir: str | Path) -> dict[str, Any]:
    """Fine-tune ``checkpoint`` for ``episodes`` strokes on the robot (or the twin) with the
    simulator's fine-tuning code (``ttrl.training.finetune.finetune``: the same TD3 loop),
    one ball per update round, a checkpoint after every stroke. Run it again with the same
    ``run_dir`` after a crash: it resumes from the checkpoint, serving the strokes the log holds
    beyond it from the log (nothing lost, nothing played or counted twice)."""
    from ttrl.training.checkpoint import load_checkpoint
    from ttrl.training.finetune import agent_problem, finetune
    from ttrl.training.trainer import TrainSettings

    cfg = plain(cfg)
    keep_replay = cfg.get("keep_replay", False)
    if not isinstance(keep_replay, bool):  # before anything is set up or moved
        raise ValueError(f"keep_replay: expected true or false, got {keep_replay!r}")
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    episodes = EpisodeLog(run_dir / "episodes.jsonl")
    own = run_dir / "checkpoint.pt"
    resume = own.is_file()
    done = int(load_checkpoint(own)["episodes"]) if resume else 0
    if len(episodes) < done:
        raise RuntimeError(
            f"episode log {episodes.path} has {len(episodes)} strokes, the checkpoint {done}"
        )
    replay = episodes.records[done:]
    if resume or replay:
        log.info("resuming at stroke %d (%d from the log)", done, len(replay))
    hw, hardware = _setup(cfg, run_dir, ball_index=len(episodes))
    world = RobotWorld(
        hardware,
        cfg["env"],
        episodes,
        EpisodeLog(run_dir / "eval_episodes.jsonl"),
        replay,
        auto_rearm=bool(cfg.get("auto_rearm")),
    )
    parent = {**load_checkpoint(cfg["checkpoint"]), "path": str(cfg["checkpoint"])}
    problem = agent_problem(parent, cfg["env"], cfg.get("robot"), td3=cfg.get("td3"), world=world)
    n = int(cfg["episodes"])
    settings = TrainSettings(
        episodes=n,
        env_batch=1,
        checkpoint_every=1,  # a stroke costs a person's time: never lose one
        checkpoint_minutes=None,
        log_every=max(1, min(10, n)),
        eval_episodes=int(cfg.get("eval_episodes", 0)),
        eval_batch=1,
        progress=bool(cfg.get("progress", False)),
    )
    from ttrl.training.run import make_logger

    # TensorBoard (run_dir/tensorboard): the fine-tune's curves; a resumed run hides the
    # stopped process's points after its checkpoint.
    logger = make_logger(run_dir, purge_step=done + 1 if resume else None)
    out = finetune(
        problem,
        None if resume else parent,
        settings,
        run_dir,
        seed=int(cfg.get("seed", 0)),
        keep_replay=keep_replay,
        resume=resume,
        config={"env": cfg["env"], "robot": cfg.get("robot"), "hardware": hw.name},
        logger=logger,
    )
    result = None if out.result is None else out.result.as_dict()
    between = np.asarray([x for e in world.envs for x in e.between_strokes]) * 1e3
    gaps = {"strokes": int(between.size)}
    if between.size:
        gaps |= {
            "ms_p50": float(np.percentile(between, 50)),
            "ms_p99": float(np.percentile(between, 99)),
            "ms_max": float(between.max()),
        }
    return _finish(
        hardware,
        run_dir,
        {
            "episodes": out.episodes,
            "logged": len(episodes),
            "checkpoint": str(out.checkpoint),
            "played": sum(e.strokes for e in world.envs),
            "served_from_log": len(replay),
            "evaluation": result,
            "hardware": hw.name,
            "between_strokes": gaps,
        },
    )
