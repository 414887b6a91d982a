"""Tiny-budget runs of experiments/reproduce.py +experiment=table4_sim and +experiment=fig6:
every kind of job (train, evaluate a nominal agent in another world, fine-tune it) and the
table / figure they make, with the nominal agent trained by the fallback (20 balls). The
script runs in this process (its own process: tests/experiments/test_reproduce.py)."""

from __future__ import annotations

import csv
from pathlib import Path

from _entry import run_in_process

# The nominal parent trained in the sweep itself: 20 balls of a small TD3.
NOMINAL = [
    "hydra/launcher=basic",
    "seed=0",
    "train.eval_episodes=10",
    "train.eval_batch=10",
    "train.env_batch=10",
    "++nominal.train.episodes=20",
    "++nominal.train.env_batch=10",
    "++nominal.agent.td3.hidden=[16,16]",
    "++nominal.agent.td3.batch_size=16",
]


def test_table4_sim_tiny(tmp_path: Path) -> None:
    rows = "t4_model_based,t4_hybrid_sim,t4_hybrid_ft100,t4_hybrid_scratch400"
    args = [
        "-m",
        "+experiment=table4_sim",
        f"+experiment@_global_={rows}",
        *NOMINAL,
        "train.episodes=20",  # the from-scratch row's budget
        "hydra.sweep.dir=sw",
    ]
    proc = run_in_process("reproduce", args, tmp_path)
    sw = tmp_path / "sw"
    table = (sw / "table4_sim.md").read_text()
    # The rows not run are listed without values; the command exits 0 (no run failed).
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-2000:]
    assert "| longest rally |" in table
    with (sw / "table4_sim.csv").open() as f:
        got = {r["row"]: r for r in csv.DictReader(f)}
    for row in rows.split(","):
        assert got[row]["n_seeds"] == "1", row
        assert 0 <= float(got[row]["return_mean"]) <= 100
        assert 0 <= float(got[row]["rally_mean"]) <= 10  # at most the 10 evaluation balls
    assert got["t4_pure_rl_sim"]["n_seeds"] == "0"
    # One nominal parent, trained once for the three jobs that need it.
    assert (sw / "nominal" / "hybrid_rl_1500_seed0" / "checkpoint.pt").is_file()
    assert proc.stdout.count("parent: training hybrid_rl_1500 seed 0") == 1
    from ttrl.training.checkpoint import load_checkpoint

    ft = load_checkpoint(sw / "t4_hybrid_ft100_seed0")
    assert ft["episodes"] == 100
    assert ft["config"]["parent"]["checkpoint"].endswith(
        "nominal/hybrid_rl_1500_seed0/checkpoint.pt"
    )
    assert ft["config"]["env"]["actuator"]["velocity_scale"] == 0.9  # the perturbed world
    assert ft["config"]["parent"]["env"]["actuator"]["velocity_scale"] == 1.0
    # Table IV's fine-tune recipe: the parent's replay buffer, then its own 100 balls, and
    # the actor's pull to the box centre at 10 (the parent trained with 1).
    parent = load_checkpoint(sw / "nominal" / "hybrid_rl_1500_seed0")
    size = lambda state: int(state["replay"]["_storage"]["_len"])  # noqa: E731
    assert size(parent) >= 20 and size(ft) == size(parent) + 100
    assert (parent["td3"]["actor_reg"], ft["td3"]["actor_reg"]) == (1.0, 10.0)


def test_fig6_tiny(tmp_path: Path) -> None:
    args = [
        "-m",
        "+experiment=fig6",
        *NOMINAL,
        "robot.velocity_scale=1.0,0.5",
        "hydra.sweep.dir=sw",
    ]
    proc = run_in_process("reproduce", args, tmp_path)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-2000:]
    sw = tmp_path / "sw"
    assert (sw / "fig6.png").stat().st_size > 10_000
    with (sw / "fig6.csv").open() as f:
        got = list(csv.DictReader(f))
    for row in ("fig6_hybrid", "fig6_model_based", "fig6_model_based_paper"):
        mine = [r for r in got if r["row"] == row]
        assert len(mine) == 11  # the bins of conf/experiment/fig6.yaml
        # Every feasible ball of the two runs (2 x 10) is in exactly one bin.
        balls = sum(int(r["balls"]) for r in mine)
        assert 0 < balls <= 20
    # Halving the speed limits stretches the swings: sigma > 1 balls exist at 0.5.
    assert any(float(r["sigma_lo"]) > 1.0 and int(r["balls"]) > 0 for r in got)
