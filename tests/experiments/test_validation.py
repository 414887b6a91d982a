"""Periodic validation during training (Fig. 4's learning curves): the points are the
deterministic actor on the validation balls, and validating does not change the training."""

from __future__ import annotations

import json
from pathlib import Path

import torch
from _entry import ROOT, SMOKE
from hydra import compose, initialize_config_dir

from ttrl.training.checkpoint import load_checkpoint
from ttrl.training.evaluation import rollout_batches
from ttrl.training.problem import TableTennisProblem
from ttrl.training.run import load_actor, run_training


def _cfg(overrides: list[str]):
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        return compose(
            config_name="config", overrides=[*SMOKE, "train.eval_episodes=0", *overrides]
        )


def test_validation_curve_and_unchanged_training(tmp_path: Path) -> None:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    val = ["train.val_every=20", "train.val_episodes=15", "train.val_seed=5"]
    run_training(_cfg(val), tmp_path / "val")
    run_training(_cfg([]), tmp_path / "plain")
    a = load_checkpoint(tmp_path / "val")
    b = load_checkpoint(tmp_path / "plain")
    for k in a["actor"]:  # the same training with and without validation
        assert torch.equal(a["actor"][k], b["actor"][k]), k
    curve = json.loads((tmp_path / "val" / "validation.json").read_text())
    assert curve["val_episodes"] == 15 and curve["val_seed"] == 5
    assert [p["episodes"] for p in curve["points"]] == [20, 40]
    assert a["validation"] == curve["points"]
    assert not (tmp_path / "plain" / "validation.json").exists()
    # The last point is the final actor on 15 balls of the validation stream, evaluated apart.
    problem = TableTennisProblem(a["config"]["agent"], a["config"]["env"], a["config"].get("robot"))
    env = problem.make_env(10, 5, evaluation=True)
    arrays = rollout_batches(env, load_actor(a, problem), 15, 5, stream="validation")
    last = curve["points"][-1]
    assert last["hit_rate"] == arrays["hit"].mean()
    assert last["return_rate"] == arrays["returned"].mean()
    # ... and not the evaluation balls.
    evaluation = rollout_batches(env, load_actor(a, problem), 15, 5, stream="eval")
    assert not (evaluation["distance"] == arrays["distance"]).all()
    (events,) = (tmp_path / "val" / "tensorboard").glob("events.out.tfevents.*")
    acc = EventAccumulator(str(events))
    acc.Reload()
    steps = [e.step for e in acc.Scalars("val/hit_rate")]
    assert steps == [20, 40]
    assert acc.Scalars("val/hit_rate")[-1].value == torch.tensor(last["hit_rate"]).float().item()
