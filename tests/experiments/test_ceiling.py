"""experiments/ceiling.py (issue 11's oracle study) on a few validation balls: the replay of
the model-based action alone returns exactly the balls the agent's own evaluation returns,
more candidates never return fewer balls, and the script runs end to end."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest
import torch
from _entry import EXPERIMENTS
from tensordict import TensorDict

from ttrl.training.evaluation import rollout_batches
from ttrl.training.problem import TableTennisProblem
from ttrl.training.store import load_config


def _script() -> ModuleType:
    spec = importlib.util.spec_from_file_location("ceiling", EXPERIMENTS / "ceiling.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules["ceiling"] = mod  # its dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod


def test_hit_indices_spread_over_the_checked_samples() -> None:
    ceiling = _script()
    ok = torch.tensor([[False, True, True, True, True, False], [False] * 6])
    idx = ceiling.hit_indices(ok, torch.tensor([2, 0]), 3)
    # The paper's point first, then the first and last checked samples; none: not checked.
    assert idx[0].tolist() == [2, 1, 4]
    assert not bool(ok[1, idx[1]].any())


def test_hybrid_box_actions_sit_on_each_balls_own_prediction() -> None:
    """Policy outputs 0 and +-1 through the Hybrid's mapping: p_h at the ball's own predicted
    hitting point and +-10 cm from it, T_h at its time +-50 ms (conf/agent/hybrid_rl.yaml's
    box), each ball's samples in its own rows."""
    ceiling = _script()
    hybrid = TableTennisProblem(load_config("agent", "hybrid_rl"), load_config("env", "default"))
    pred = torch.tensor([[-1.0, 0.2, 1.0], [-1.2, -0.3, 1.1]], dtype=torch.float64)
    obs = TensorDict(
        {"target": torch.zeros(2, 2), "pred_hit_pos": pred,
         "pred_hit_time": torch.tensor([[0.5], [0.7]])}, [2],
    )  # fmt: skip
    u = torch.zeros(2, 3, 10, dtype=torch.float64)
    u[:, 1], u[:, 2] = 1.0, -1.0
    act = ceiling.box_actions(hybrid.mapping, obs, u)
    for j, sign in enumerate((0.0, 1.0, -1.0)):
        torch.testing.assert_close(act[:, j, :3], pred + sign * 0.10)
        torch.testing.assert_close(act[:, j, 9], torch.tensor([0.5, 0.7]).double() + sign * 0.05)


def test_model_based_only_oracle_is_the_agents_own_evaluation() -> None:
    ceiling = _script()
    torch.set_num_threads(1)
    n, seed = 12, 7
    alone = ceiling.CandidateSpec(hit_times=0, perturb=0, uniform=0, box=0, deep=0)
    a = ceiling.run(n, 6, seed, alone, repeats=1)
    problem = TableTennisProblem(load_config("agent", "model_based"), load_config("env", "default"))
    env = problem.make_env(6, seed, evaluation=True)
    own = rollout_batches(env, problem.make_model_based(env), n, seed, stream="validation")
    returned = own["returned"] > 0
    assert 0 < returned.sum() < n  # both outcomes occur, so the comparison can fail
    np.testing.assert_array_equal(a["n_returned"] > 0, returned)
    np.testing.assert_array_equal(a["repeat_returned"], returned)
    np.testing.assert_allclose(a["mb_sigma"], own["sigma"], rtol=0, atol=0)


def test_script_end_to_end(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    out = tmp_path / "ceiling"
    args = ["--balls", "6", "--batch", "6", "--hit-times", "2", "--flight-times", "0.6",
            "--aims", "0,0;0,0.3", "--perturb", "3", "--uniform", "2", "--refine", "1",
            "--box", "2", "--box-rounds", "1", "--deep", "1", "--deep-samples", "2",
            "--out", str(out)]  # fmt: skip
    monkeypatch.setattr(sys, "argv", ["ceiling.py", *args])
    _script().main()
    rep = json.loads((out / "ceiling.json").read_text())
    assert rep["meta"]["k"] == 1 + 2 * 2 + 3 + 2 + 3 + 2 * 2 * 2
    assert (out / "ceiling.md").read_text().startswith("# How many balls")
    s = rep["summary"]
    balls = rep["per_ball"]
    assert len(balls["n_returned"]) == 6 and s["overall"]["balls"] == 6
    # The agent's own action is a candidate: the oracle never returns fewer balls, per ball.
    for mb, k in zip(balls["mb_returned"], balls["n_returned"], strict=True):
        assert k >= int(mb)
    assert s["overall"]["ceiling"] >= s["overall"]["model_based"]
    assert sum(v["balls"] for v in s["sigma"].values()) == 6
    # Each stage adds candidates: the ceiling never falls from one to the next.
    assert s["ceiling_by_stage"] == sorted(s["ceiling_by_stage"])
    assert s["ceiling_by_stage"][-1] == s["overall"]["ceiling"]


def test_evaluation_seed_is_refused(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setattr(sys, "argv", ["ceiling.py", "--seed", "2024", "--balls", "1"])
    with pytest.raises(SystemExit):
        _script().main()
    assert "--seed: 2024 is the evaluation seed" in capsys.readouterr().err


@pytest.mark.parametrize("field", ["hit_times", "perturb"])
def test_bad_candidate_counts_are_named(field: str) -> None:
    with pytest.raises(ValueError, match=field):
        _script().CandidateSpec(**{field: -1})
