"""Smoke runs of every agent through the Hydra entry points, and their bad-input exits.

The real ``python experiments/train.py`` / ``evaluate.py`` processes are the shared
training run (conftest.py) and the evaluation of its checkpoint; the bad commands run the
same scripts in this process (``run_in_process``: same argv, exit code and stderr)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
import torch
from _entry import ROOT, SMOKE, run_entry, run_in_process
from hydra import compose, initialize_config_dir

from ttrl.training.checkpoint import CheckpointError, load_checkpoint
from ttrl.training.evaluation import wilson_interval
from ttrl.training.run import run_evaluation, run_training


def _compose(name: str, overrides: list[str]):
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        return compose(config_name=name, overrides=overrides)


def _one_error_line(proc) -> str:
    assert proc.returncode == 2, (proc.returncode, proc.stderr[-1500:])
    assert "Traceback" not in proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    errors = [ln for ln in lines if ln.startswith("error: ")]
    assert len(errors) == 1, lines
    return errors[0]


def _hparams_plugin_data(events: Path) -> dict[str, object]:
    """The HParams plugin's protos in one event file, parsed by tensorboard itself."""
    from tensorboard.backend.event_processing.event_file_loader import EventFileLoader
    from tensorboard.plugins.hparams.plugin_data_pb2 import HParamsPluginData

    found: dict[str, object] = {}
    for event in EventFileLoader(str(events)).Load():
        for v in event.summary.value:
            if v.tag.startswith("_hparams_/"):
                found[v.tag] = HParamsPluginData.FromString(v.metadata.plugin_data.content)
    return found


def test_train_writes_checkpoint_logs_and_results(trained_run: Path) -> None:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    assert (trained_run / "checkpoint.pt").is_file()
    (result_file,) = trained_run.glob("eval_torch_20ep_seed2024.json")
    res = json.loads(result_file.read_text())
    assert res["schema"] == "ttrl-results/1"
    assert res["episodes"] == 20 and 0 <= res["hits"] <= 20
    assert res["hit_ci"] == pytest.approx(list(wilson_interval(res["hits"], 20)))
    meta = dict(res["meta"])
    ckpt = Path(meta.pop("checkpoint"))
    assert ckpt.resolve() == (trained_run / "checkpoint.pt").resolve()
    assert meta == {
        "source": "train",
        "agent": "hybrid_rl",
        "backend": "torch",
        "contact": "analytic",
        "eval_seed": 2024,
        "train_seed": 0,
        "train_episodes": 40,
        "threads": 1,
    }
    # The printed table is kept beside the JSON and in train.log.
    table = result_file.with_suffix(".txt").read_text()
    assert f"hit rate       {100 * res['hit_rate']:5.1f} %" in table
    log = (trained_run / "train.log").read_text()
    assert table.splitlines()[1] in log and "training hybrid_rl: episode 0 of 40" in log
    # One TensorBoard run per job: one event file, no time-stamped hparams sub-run.
    assert [p.name for p in (trained_run / "tensorboard").iterdir() if p.is_dir()] == []
    (events,) = (trained_run / "tensorboard").glob("events.out.tfevents.*")
    acc = EventAccumulator(str(events), size_guidance={"scalars": 0, "histograms": 0, "images": 0})
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    for tag in (
        "train/hit_rate",
        "train/return_rate",
        "train/reward",
        "train/r_hit",
        "train/r_net",
        "train/r_height",
        "train/r_land",
        "train/r_distance",
        "train/loss_qvalue",
        "train/loss_actor",
        "train/sigma",
        "eval/hit_rate",
        "eval/return_rate",
    ):
        assert tag in tags, tag
    assert {"train/sigma_hist", "eval/sigma_hist"} <= set(acc.Tags()["histograms"])
    (hist,) = acc.Histograms("eval/sigma_hist")
    assert hist.step == 40 and hist.histogram_value.num == 20  # every evaluation episode
    (image,) = acc.Images("eval/episode")  # the Fig. 5 picture of an evaluation episode
    assert image.step == 40 and image.width > 300 and image.encoded_image_string[:4] == b"\x89PNG"
    assert [e.step for e in acc.Scalars("train/hit_rate")] == [20, 40]
    (final,) = acc.Scalars("eval/hit_rate")
    assert (final.step, final.value) == (40, pytest.approx(res["hit_rate"]))
    # HParams: the config with the final results as its metrics, in the same run.
    hp = _hparams_plugin_data(events)
    metrics = {m.name.tag for m in hp["_hparams_/experiment"].experiment.metric_infos}
    assert {"eval/hit_rate", "eval/return_rate"} <= metrics
    assert metrics <= {"eval/hit_rate", "eval/return_rate", "eval/distance"}
    start = hp["_hparams_/session_start_info"].session_start_info.hparams
    assert start["seed"].number_value == 0 and start["agent.name"].string_value == "hybrid_rl"
    assert start["train.threads"].number_value == 1


def test_evaluate_checkpoint_writes_beside_the_training_results(
    trained_run: Path, tmp_path: Path
) -> None:
    result_file = trained_run / "eval_torch_20ep_seed2024.json"
    at_training = json.loads(result_file.read_text())
    proc = run_entry(
        "evaluate",
        [f"checkpoint={trained_run}", "episodes=20", "batch=10", "progress=false"],
        tmp_path,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "hit rate" in proc.stdout and "return rate" in proc.stdout
    res = json.loads((trained_run / "evaluate_torch_20ep_seed2024.json").read_text())
    assert json.loads(result_file.read_text()) == at_training  # the training's file is kept
    assert (trained_run / "evaluate_torch_20ep_seed2024.txt").is_file()
    assert res["meta"]["checkpoint"].endswith("checkpoint.pt")
    assert list(tmp_path.iterdir()) == []  # evaluate writes only next to the checkpoint
    # One schema: the same keys, top level and meta; only the writer differs.
    assert res.keys() == at_training.keys() and res["meta"].keys() == at_training["meta"].keys()
    assert (res["meta"]["source"], at_training["meta"]["source"]) == ("evaluate", "train")
    for key in ("agent", "train_seed", "train_episodes", "eval_seed", "threads"):
        assert res["meta"][key] == at_training["meta"][key], key
    # Same seed and batch: the same balls and numbers as the evaluation at the end of training.
    for key in ("hits", "returns", "distance_mean", "rewards"):
        assert res[key] == at_training[key], key


def test_evaluate_mismatched_and_corrupt_checkpoints(trained_run: Path, tmp_path: Path) -> None:
    line = _one_error_line(
        run_in_process("evaluate", [f"checkpoint={trained_run}", "agent=pure_rl"], tmp_path)
    )
    assert "hybrid_rl" in line and "pure_rl" in line
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint at all")
    line = _one_error_line(run_in_process("evaluate", [f"checkpoint={bad}"], tmp_path))
    assert "corrupt" in line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.pt"]
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes((trained_run / "checkpoint.pt").read_bytes()[:5000])
    with pytest.raises(CheckpointError, match="corrupt"):
        load_checkpoint(truncated)
    state = torch.load(trained_run / "checkpoint.pt", weights_only=True)
    state.pop("actor")
    torch.save(state, tmp_path / "incomplete.pt")
    with pytest.raises(CheckpointError, match="actor"):
        load_checkpoint(tmp_path / "incomplete.pt")


def test_bad_commands_exit_with_one_line(tmp_path: Path) -> None:
    line = _one_error_line(run_in_process("train", ["agent=nope"], tmp_path))
    assert "unknown agent 'nope'" in line and "hybrid_rl" in line
    _one_error_line(run_in_process("evaluate", ["agent=nope"], tmp_path))
    assert "not found" in _one_error_line(
        run_in_process("evaluate", ["checkpoint=missing"], tmp_path)
    )
    assert "not found" in _one_error_line(run_in_process("train", ["resume=missing_dir"], tmp_path))
    assert "needs checkpoint" in _one_error_line(
        run_in_process("evaluate", ["agent=hybrid_rl"], tmp_path)
    )
    assert "train.episodes" in _one_error_line(
        run_in_process("train", ["train.episodes=45", "train.env_batch=10"], tmp_path)
    )
    assert "threads" in _one_error_line(run_in_process("evaluate", ["threads=0"], tmp_path))
    assert list(tmp_path.iterdir()) == []  # nothing half-written, not even Hydra's run dir


def test_resume_refuses_config_changes(trained_run: Path, tmp_path: Path) -> None:
    line = _one_error_line(
        run_in_process("train", [f"resume={trained_run}", "agent=pure_rl"], tmp_path)
    )
    assert "agent" in line and "checkpoint" in line


def test_every_agent_runs(tmp_path: Path) -> None:
    """Pure RL trains (compose API, same code as the script); the model-based agents evaluate."""
    cfg = _compose("config", ["agent=pure_rl", *SMOKE, "train.eval_episodes=10"])
    out = run_training(cfg, tmp_path / "pure")
    assert out["episodes"] == 10 and (tmp_path / "pure" / "checkpoint.pt").is_file()
    res = {}
    for agent in ("model_based", "model_based_paper", "model_based_no_safety"):
        cfg = _compose(
            "evaluate",
            [
                f"agent={agent}",
                "episodes=20",
                "batch=20",
                "progress=false",
                f"out={tmp_path / agent}.json",
            ],
        )
        res[agent] = run_evaluation(cfg)
        assert res[agent]["episodes"] == 20
        assert json.loads((tmp_path / f"{agent}.json").read_text())["hits"] == res[agent]["hits"]
    assert res["model_based"]["hit_rate"] >= 0.4
    assert res["model_based_no_safety"]["sigma_mean"] == 1.0  # no time scaling without safety
    assert res["model_based_paper"]["sigma_mean"] > 1.0  # the paper's agent: scaled swings


def test_same_seed_same_numbers(tmp_path: Path) -> None:
    outs = []
    for i in range(2):
        cfg = _compose("config", [*SMOKE, "train.episodes=20", "train.eval_episodes=10", "seed=7"])
        outs.append(run_training(cfg, tmp_path / f"r{i}"))
    assert outs[0]["hits"] == outs[1]["hits"] and outs[0]["rewards"] == outs[1]["rewards"]
    a = torch.load(tmp_path / "r0" / "checkpoint.pt", weights_only=True)
    b = torch.load(tmp_path / "r1" / "checkpoint.pt", weights_only=True)
    for k in a["actor"]:
        assert torch.equal(a["actor"][k], b["actor"][k])
    cfg = _compose("config", [*SMOKE, "train.episodes=20", "train.eval_episodes=10", "seed=8"])
    other = run_training(cfg, tmp_path / "r2")
    c = torch.load(tmp_path / "r2" / "checkpoint.pt", weights_only=True)
    assert not all(torch.equal(a["actor"][k], c["actor"][k]) for k in a["actor"])
    assert math.isfinite(other["rewards"]["reward"])


def test_same_numbers_whatever_the_machine_default_thread_count(tmp_path: Path) -> None:
    """The default config fixes torch's thread count (train.threads = 1): a machine whose
    torch default is 2 or 3 threads gives the same run bit for bit."""
    cfg = _compose("config", [*SMOKE, "train.episodes=20", "train.eval_episodes=10"])
    assert cfg.train.threads == 1  # from conf/train/default.yaml, not set by the smoke config
    outs, actors = [], []
    try:
        for default in (2, 3):
            torch.set_num_threads(default)  # what torch would use on that machine
            outs.append(run_training(cfg, tmp_path / f"t{default}"))
            assert torch.get_num_threads() == 1
            actors.append(torch.load(tmp_path / f"t{default}" / "checkpoint.pt")["actor"])
    finally:
        torch.set_num_threads(1)
    assert outs[0]["meta"]["threads"] == outs[1]["meta"]["threads"] == 1
    for key in ("hits", "returns", "distance_mean", "sigma_mean", "rewards"):
        assert outs[0][key] == outs[1][key], key
    for k in actors[0]:
        assert torch.equal(actors[0][k], actors[1][k]), k
