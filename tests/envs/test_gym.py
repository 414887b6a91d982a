"""The gymnasium interface: registered by ``import ttrl``, passes gymnasium's own checker,
numpy observations, the episode's outcome in ``info``."""

from __future__ import annotations

import subprocess
import sys

import gymnasium
import numpy as np
import torch
from _predicting import predicting
from gymnasium.utils.env_checker import check_env

from ttrl.agents.scripted import scripted_action
from ttrl.envs import Termination


def test_import_ttrl_registers_the_id_without_loading_torch() -> None:
    code = (
        "import sys, gymnasium, ttrl; "
        "print(ttrl.GYM_ENV_ID in gymnasium.registry, 'torch' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["True", "False"]


def test_gymnasium_checker_passes() -> None:
    env = gymnasium.make("ttrl/TableTennis-v0")
    check_env(env.unwrapped)  # raises on any failed check
    env.close()


def test_numpy_observations_and_outcome_in_info() -> None:
    env = gymnasium.make("ttrl/TableTennis-v0", cfg={"target": "center"})
    obs, info = env.reset(seed=6)
    assert info == {}
    assert all(isinstance(v, np.ndarray) for v in obs.values())
    assert obs["ball_pos"].shape == (3,) and obs["q_init"].shape == (6,)
    assert obs["ball_state"].dtype == np.float64  # the estimate keeps its precision
    assert env.observation_space.contains(obs)
    # The same ball in the batched TorchRL env (gymnasium seeds it from its np_random).
    ref = predicting({"target": "center"}, batch_size=1)  # + the agents' hitting point
    ref.set_seed(int(np.random.default_rng(6).integers(0, 2**62)))
    td = ref.reset()
    np.testing.assert_array_equal(td["ball_pos"][0].numpy(), obs["ball_pos"])
    action = scripted_action(td, ref.arm, ref.ball_model)
    td["action"] = action
    want = ref.step(td)["next", "info"]
    obs2, reward, terminated, truncated, info = env.step(action[0].numpy())
    assert (terminated, truncated) == (True, False) and isinstance(reward, float)
    assert info["hit"] == bool(want["hit"]) and info["returned"] == bool(want["returned"])
    assert info["sigma"] == float(want["sigma"]) and isinstance(info["plan_reason"], str)
    assert info["termination"] == Termination(int(want["termination"])).name
    assert (info["termination"] == "RETURNED") == info["returned"]
    assert np.isclose(reward, sum(info["reward_terms"].values()), rtol=1e-6)
    assert torch.is_tensor(td["action"]) and env.action_space.contains(action[0].numpy())
    env.close()
