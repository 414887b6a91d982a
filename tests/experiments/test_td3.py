"""TD3 (TorchRL) learns a contextual bandit; configs are validated; resume is exact."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

from ttrl.training.bandit import ContextualBanditEnv
from ttrl.training.checkpoint import CheckpointError, load_checkpoint
from ttrl.training.problem import BanditProblem
from ttrl.training.td3 import TD3Config
from ttrl.training.trainer import TD3Trainer, TrainSettings

# actor_reg 0: the bandit's best actions lie anywhere in the box, and the default pull to its
# centre (1.0, chosen for the hybrid agent) leaves the learned reward at -0.127, on the
# margin of the test below.
TD3 = TD3Config(
    actor_reg=0.0,
    hidden=(64, 64),
    batch_size=64,
    init_random_episodes=64,
    updates_per_episode=0.5,
    explore_std=0.2,
    explore_anneal_episodes=1000,
    actor_lr=1e-3,
    critic_lr=1e-3,
)
SETTINGS = TrainSettings(
    episodes=1024,
    env_batch=16,
    checkpoint_every=512,
    log_every=128,
    eval_episodes=0,
    progress=False,
    threads=1,
)


def test_td3_learns_the_bandit(tmp_path: Path) -> None:
    """Optimum 0, uniform random about -0.66: TD3 must close >= 80 % of the gap (margin 0.53)
    after 1,024 episodes (measured: -0.028)."""
    trainer = TD3Trainer(BanditProblem(TD3), SETTINGS, seed=0, run_dir=tmp_path)
    trainer.train()
    random_reward = ContextualBanditEnv().random_policy_reward()
    result = trainer.evaluate(512, seed=7, batch=256)
    learned = result.rewards["reward"]
    assert learned >= 0.2 * random_reward  # i.e. >= random + 0.8 * |random|
    assert learned - random_reward >= 0.5
    assert trainer.updates == pytest.approx((1024 - 64) * 0.5, abs=16)
    assert (tmp_path / "checkpoint.pt").is_file()


def test_resume_is_exact(tmp_path: Path) -> None:
    td3 = dataclasses.replace(TD3, hidden=(32, 32), batch_size=32, init_random_episodes=32)
    s = dataclasses.replace(SETTINGS, episodes=256, checkpoint_every=128)
    full = TD3Trainer(BanditProblem(td3), s, seed=3, run_dir=tmp_path / "full")
    full.train()
    part = TD3Trainer(
        BanditProblem(td3), dataclasses.replace(s, episodes=112), seed=3, run_dir=tmp_path / "part"
    )
    part.train()
    resumed = TD3Trainer(BanditProblem(td3), s, seed=3, run_dir=tmp_path / "part")
    resumed.load_state_dict(load_checkpoint(tmp_path / "part"))
    assert resumed.episodes == 112
    resumed.train()
    assert (resumed.episodes, resumed.updates) == (full.episodes, full.updates)
    a, b = full.replay[:], resumed.replay[:]
    assert len(full.replay) == len(resumed.replay) == 256
    for key in a.keys(True, True):
        assert torch.equal(a[key], b[key]), key
    for (k, x), y in zip(
        full.loss.state_dict().items(), resumed.loss.state_dict().values(), strict=True
    ):
        assert torch.equal(x, y), k
    # A checkpoint of another run is refused with the reason.
    other = TD3Trainer(BanditProblem(td3), s, seed=4, run_dir=tmp_path / "other")
    with pytest.raises(CheckpointError, match="seed"):
        other.load_state_dict(load_checkpoint(tmp_path / "part"))


def test_configs_are_validated() -> None:
    with pytest.raises(ValueError, match="policy_delay"):
        TD3Config(policy_delay=0)
    with pytest.raises(ValueError, match="typo"):
        TD3Config.from_mapping({"typo": 1})
    with pytest.raises(ValueError, match="multiple of train.env_batch"):
        TrainSettings(episodes=105, env_batch=10)
    with pytest.raises(ValueError, match="episodes"):
        TrainSettings.from_mapping({"episodes": -5})


def test_checkpoints_by_time(tmp_path: Path) -> None:
    """checkpoint_minutes writes a checkpoint after every batch once that much time has
    passed (here: any time at all), however far the next checkpoint by episodes is."""
    td3 = dataclasses.replace(TD3, hidden=(16, 16), batch_size=16, init_random_episodes=16)
    for minutes, expected in ((1e-9, [16, 32, 48]), (None, [])):
        s = dataclasses.replace(
            SETTINGS,
            episodes=64,
            checkpoint_every=64,
            keep_checkpoints=True,
            checkpoint_minutes=minutes,
        )
        run = tmp_path / str(minutes)
        TD3Trainer(BanditProblem(td3), s, seed=1, run_dir=run).train()
        kept = sorted(int(p.stem[2:]) for p in (run / "checkpoints").glob("ep*.pt"))
        assert kept == expected
        assert load_checkpoint(run)["episodes"] == 64  # the final one


def test_resumed_tensorboard_has_each_point_once(tmp_path: Path) -> None:
    """A run resumed from an earlier checkpoint than its last logged point: the resumed
    writer's purge step hides the killed process's points after the checkpoint."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from ttrl.training.run import make_logger

    td3 = dataclasses.replace(TD3, hidden=(16, 16), batch_size=16, init_random_episodes=16)
    s = dataclasses.replace(
        SETTINGS,
        episodes=128,
        checkpoint_every=64,
        log_every=16,
        keep_checkpoints=True,
        checkpoint_minutes=None,
    )
    first = make_logger(tmp_path)
    TD3Trainer(BanditProblem(td3), s, seed=2, run_dir=tmp_path, logger=first).train()
    first.flush()
    state = load_checkpoint(tmp_path / "checkpoints" / "ep0000064.pt")
    again = make_logger(tmp_path, purge_step=state["episodes"] + 1)
    resumed = TD3Trainer(BanditProblem(td3), s, seed=2, run_dir=tmp_path, logger=again)
    resumed.load_state_dict(state)
    resumed.train()
    again.flush()
    assert len(list((tmp_path / "tensorboard").glob("events.out.tfevents.*"))) == 2
    acc = EventAccumulator(str(tmp_path / "tensorboard"))
    acc.Reload()
    assert [e.step for e in acc.Scalars("train/reward")] == list(range(16, 129, 16))


def _td3_sections() -> list[tuple[str, dict]]:
    """``(file, td3 section)`` of every agent and experiment YAML that has one."""
    from omegaconf import OmegaConf

    from ttrl.config import conf_dir

    out = []
    for path in sorted((conf_dir() / "agent").glob("*.yaml")):
        td3 = OmegaConf.to_container(OmegaConf.load(path)).get("td3")
        if td3 is not None:
            out.append((f"agent/{path.name}", td3))
    for path in sorted((conf_dir() / "experiment").glob("*.yaml")):
        td3 = (OmegaConf.to_container(OmegaConf.load(path)).get("agent") or {}).get("td3")
        if td3 is not None:
            out.append((f"experiment/{path.name}", td3))
    return out


def test_yaml_td3_sections_only_override_dataclass_fields() -> None:
    """Every td3 key in conf/ names a TD3Config field, and none restates its default (the
    dataclass is the one source of defaults; the YAML holds deliberate overrides)."""
    fields = {f.name: f.default for f in dataclasses.fields(TD3Config)}
    sections = _td3_sections()
    assert "agent/pure_rl.yaml" in {name for name, _ in sections}  # hybrid_rl: no overrides
    for name, td3 in sections:
        assert set(td3) <= set(fields), (name, sorted(set(td3) - set(fields)))
        for key, value in td3.items():
            default = fields[key]
            same = list(value) == list(default) if isinstance(default, tuple) else value == default
            assert not same, f"{name}: td3.{key} = {value!r} restates the default"


@pytest.mark.parametrize("agent", ["hybrid_rl", "pure_rl"])
def test_composed_td3_is_dataclass_defaults_plus_yaml(agent: str) -> None:
    """Composing conf/config.yaml with the agent gives, field by field, the YAML's value
    where the agent overrides it and the dataclass default everywhere else."""
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from ttrl.config import conf_dir
    from ttrl.training.problem import TableTennisProblem, plain

    raw = OmegaConf.to_container(OmegaConf.load(conf_dir() / "agent" / f"{agent}.yaml"))
    yaml_td3 = raw.get("td3", {})  # hybrid_rl overrides nothing (the schema's td3: {})
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        cfg = plain(compose("config", overrides=[f"agent={agent}"]))
    td3 = TableTennisProblem(cfg["agent"], cfg["env"]).td3
    assert td3 is not None
    for f in dataclasses.fields(TD3Config):
        got = getattr(td3, f.name)
        want = yaml_td3.get(f.name, f.default)
        if isinstance(got, tuple):
            got, want = list(got), list(want)
        assert got == want, (agent, f.name, got, want)
    # A command-line override reaches the dataclass (++: the key need not be in the YAML).
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        cfg = plain(compose("config", overrides=[f"agent={agent}", "++agent.td3.actor_reg=0.25"]))
    td3 = TableTennisProblem(cfg["agent"], cfg["env"]).td3
    assert td3 is not None and td3.actor_reg == 0.25


def test_actor_final_init_puts_the_untrained_policy_at_the_box_centre() -> None:
    from torch import nn

    from ttrl.training.td3 import make_actor

    obs = TensorDict({"observation": torch.randn(64, 9) * 3}, [64])
    zero = make_actor(9, 10, TD3Config(actor_final_init=0.0))
    assert torch.equal(zero(obs.clone())["action"], torch.zeros(64, 10))
    small = make_actor(9, 10, TD3Config(actor_final_init=3e-3))
    last = [m for m in small.modules() if isinstance(m, nn.Linear)][-1]
    assert float(last.weight.detach().abs().max()) <= 3e-3 and not last.bias.any()
    hidden = obs["observation"]
    for layer in list(small[0].module)[:-1]:  # up to the last hidden layer's output
        hidden = layer(hidden)
    # |tanh(W h)| <= |W h| <= 3e-3 * sum|h| per row (triangle inequality).
    bound = 3e-3 * hidden.abs().sum(-1, keepdim=True)
    assert (small(obs.clone())["action"].abs() <= bound + 1e-7).all()
    torch_default = make_actor(9, 10, TD3Config(actor_final_init=None))
    last = [m for m in torch_default.modules() if isinstance(m, nn.Linear)][-1]
    assert float(last.weight.detach().abs().max()) > 3e-3  # kaiming-uniform bound 1/sqrt(256)


def test_actor_reg_pulls_the_pre_tanh_output_to_zero() -> None:
    """With a flat critic (output layer zero, frozen) only the regulariser moves the actor:
    ``actor_reg`` reports mean(param^2) of the batch, which falls; with 0 the actor stays."""
    from torch import nn

    from ttrl.training.td3 import init_lazy, make_actor, make_critic, make_loss, td3_update

    def run(reg: float) -> tuple[list[float], torch.Tensor, torch.Tensor]:
        torch.manual_seed(0)
        cfg = TD3Config(hidden=(32, 32), actor_final_init=None, actor_reg=reg)
        n = 128
        batch = TensorDict(
            {
                "observation": torch.randn(n, 4),
                "action": torch.rand(n, 3) * 2 - 1,
                "next": {
                    "observation": torch.randn(n, 4),
                    "reward": torch.randn(n, 1),
                    "done": torch.ones(n, 1, dtype=torch.bool),
                    "terminated": torch.ones(n, 1, dtype=torch.bool),
                },
            },
            [n],
        )
        actor, critic = make_actor(4, 3, cfg), make_critic(4, 3, cfg)
        init_lazy([actor, critic], batch)
        last = [m for m in critic.modules() if isinstance(m, nn.Linear)][-1]
        with torch.no_grad():
            last.weight.zero_()
        loss, target = make_loss(actor, critic, 3, cfg)
        actor_opt = torch.optim.Adam(list(loss.actor_network_params.flatten_keys().values()))
        frozen = torch.optim.SGD(list(loss.qvalue_network_params.flatten_keys().values()), lr=0)
        before = actor(batch.select("observation").clone())["param"].detach()
        regs = []
        for _ in range(20):
            out = td3_update(batch.clone(), loss, actor_opt, frozen, target, True, reg)
            regs.append(out.get("actor_reg", float("nan")))
        after = actor(batch.select("observation").clone())["param"].detach()
        return regs, before, after

    regs, before, after = run(1.0)
    assert regs[0] == pytest.approx(float(before.pow(2).mean()), rel=1e-5)
    assert float(after.pow(2).mean()) < 0.5 * float(before.pow(2).mean())
    assert regs[-1] < regs[0]
    _, before0, after0 = run(0.0)
    assert torch.allclose(before0, after0)


def test_learning_starts_delays_the_updates(tmp_path: Path) -> None:
    td3 = dataclasses.replace(TD3, hidden=(16, 16), init_random_episodes=16, learning_starts=96)
    s = dataclasses.replace(SETTINGS, episodes=128, checkpoint_every=128)
    trainer = TD3Trainer(BanditProblem(td3), s, seed=0, run_dir=tmp_path)
    trainer.train()
    # Updates from the batch that reaches 96 episodes on: (128 - 96 + 16) * 0.5 (16 a batch).
    assert trainer.updates == (128 - 96 + 16) // 2


def test_critic_norm_and_dropout() -> None:
    """``critic_norm: layer`` normalises each hidden layer: a hand-written LayerNorm (mean 0,
    variance 1 over the features, then the affine) of the layer's input reproduces it; dropout
    zeroes activations only in training mode; bad values name their field."""
    from torch import nn

    from ttrl.training.td3 import make_critic

    x = TensorDict({"observation": torch.randn(32, 5) * 4, "action": torch.rand(32, 3)}, [32])
    critic = make_critic(5, 3, TD3Config(hidden=(16, 8), critic_norm="layer"))
    layers = list(critic.module)
    norms = [m for m in layers if isinstance(m, nn.LayerNorm)]
    assert [n.normalized_shape for n in norms] == [(16,), (8,)]
    h = torch.cat([x["action"], x["observation"]], -1)
    pre = layers[0](h)
    with torch.no_grad():
        norms[0].weight.uniform_(0.5, 1.5)
        norms[0].bias.uniform_(-0.5, 0.5)
    mean, var = pre.mean(-1, keepdim=True), pre.var(-1, unbiased=False, keepdim=True)
    by_hand = (pre - mean) / torch.sqrt(var + 1e-5) * norms[0].weight + norms[0].bias
    assert torch.allclose(layers[1](pre), by_hand, atol=1e-5)
    plain = make_critic(5, 3, TD3Config(hidden=(16, 8), critic_norm=None))
    assert not any(isinstance(m, nn.LayerNorm | nn.Dropout) for m in plain.module.modules())

    drop = make_critic(5, 3, TD3Config(hidden=(64,), critic_dropout=0.5))
    drop.train()
    hidden = drop.module[1](drop.module[0](h))
    assert 0.3 < float((hidden == 0).float().mean()) < 0.7
    drop.eval()
    assert torch.equal(drop.module[1](drop.module[0](h)), drop.module[0](h))

    with pytest.raises(ValueError, match="critic_norm"):
        TD3Config(critic_norm="batch")
    with pytest.raises(ValueError, match="critic_dropout"):
        TD3Config(critic_dropout=1.0)
