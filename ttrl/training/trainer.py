"""The TD3 training loop (CleanRL-style: the whole algorithm in :meth:`TD3Trainer.train`).

One collector batch = one env step = ``env_batch`` single-step episodes. The balls of batch
k come from the env's k-th reset, made right after seeding the env with
``batch_seed(seed, k)`` (:class:`ReseedOnReset`); every other random draw (exploration,
replay sampling, target smoothing) comes from torch's global generator, whose state is
checkpointed. A run resumed from a checkpoint therefore continues exactly as if it had
never stopped.
"""

from __future__ import annotations

import logging
import math
import signal
import time
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.envs import EnvBase, TransformedEnv
from torchrl.envs.transforms import Transform

from ttrl.config import structured
from ttrl.training.checkpoint import (
    CheckpointError,
    rng_state,
    save_checkpoint,
    seed_everything,
    set_rng_state,
)
from ttrl.training.evaluation import (
    EvalResult,
    batch_seed,
    episode_arrays,
    rollout_batches,
    summarise,
)
from ttrl.training.td3 import (
    TD3Config,
    init_lazy,
    make_actor,
    make_collector,
    make_critic,
    make_exploration,
    make_loss,
    make_optimizers,
    make_replay_buffer,
    replay_keys,
    td3_update,
    value_scale,
)

log = logging.getLogger("ttrl")


@dataclass(frozen=True)
class TrainSettings:
    """Run settings: the schema of the ``train`` config group (``train/base_train``, which
    ``conf/train/default.yaml`` selects), holding every default.

    Attributes:
        episodes: training episodes (balls) in total; a multiple of ``env_batch`` (0: none,
            for a fine-tune that evaluates its parent as it is; ``train.py`` needs >= 1).
        env_batch: episodes per env step (TorchRL batch size of the training env).
        checkpoint_every: episodes between checkpoints (a multiple of ``env_batch``); the
            final checkpoint is always written.
        checkpoint_minutes: also write a checkpoint when this many minutes have passed since
            the last one (None: by episodes only). SIGTERM and SIGINT always write one before
            the run stops (:class:`TrainingInterrupted`).
        keep_checkpoints: also keep every periodic checkpoint as ``checkpoints/ep<N>.pt``.
        log_every: episodes between TensorBoard points (a multiple of ``env_batch``).
        eval_episodes: evaluation episodes after training (0: none).
        eval_batch: episodes per evaluation env step.
        eval_seed: seed of the evaluation balls (the same for every run: comparable numbers).
        val_every: episodes between validations of the deterministic actor (0: none; a
            multiple of ``env_batch``): learning curves (Fig. 4) on a fixed validation set.
        val_episodes: validation balls per validation (``eval_batch`` per env step).
        val_seed: seed of the validation balls (their own stream: never training or
            evaluation balls, see :func:`~ttrl.training.evaluation.batch_seed`).
        threads: torch CPU threads (default 1: the thread count changes float round-off in
            torch's reductions, so the same seed gives the same numbers only at the same
            count; None: torch's default, which depends on the machine).
        progress: tqdm progress bars.
    """

    episodes: int = 1500  # the paper's Hybrid RL 1.5k (Table III)
    # The torch backend is ~4x faster per ball at 50 than at 10, and TD3 still updates
    # every 50 balls.
    env_batch: int = 50
    checkpoint_every: int = 500
    checkpoint_minutes: float | None = 5.0
    keep_checkpoints: bool = False
    log_every: int = 100
    eval_episodes: int = 1000
    eval_batch: int = 250
    eval_seed: int = 2024
    val_every: int = 0
    val_episodes: int = 200
    val_seed: int = 7
    threads: int | None = 1
    progress: bool = True

    def __post_init__(self) -> None:
        for name in ("env_batch", "checkpoint_every", "log_every", "eval_batch"):
            v = getattr(self, name)
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= 1):
                raise ValueError(f"train.{name}: expected an int >= 1, got {v!r}")
        for name in ("episodes", "val_every", "val_episodes"):
            v = getattr(self, name)
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= 0):
                raise ValueError(f"train.{name}: expected an int >= 0, got {v!r}")
        if self.val_every % self.env_batch:
            raise ValueError(
                f"train.val_every ({self.val_every}) must be a multiple of "
                f"train.env_batch ({self.env_batch})"
            )
        if not (isinstance(self.eval_episodes, int) and self.eval_episodes >= 0):
            raise ValueError(
                f"train.eval_episodes: expected an int >= 0, got {self.eval_episodes!r}"
            )
        for name in ("episodes", "checkpoint_every", "log_every"):
            if getattr(self, name) % self.env_batch:
                raise ValueError(
                    f"train.{name} ({getattr(self, name)}) must be a multiple of "
                    f"train.env_batch ({self.env_batch})"
                )
        m = self.checkpoint_minutes
        if m is not None and (isinstance(m, bool) or not isinstance(m, int | float) or not m > 0):
            raise ValueError(f"train.checkpoint_minutes: expected null or a number > 0, got {m!r}")
        if self.threads is not None and not (isinstance(self.threads, int) and self.threads >= 1):
            raise ValueError(f"train.threads: expected null or an int >= 1, got {self.threads!r}")

    @classmethod
    def from_mapping(cls, cfg: Mapping[str, Any] | None) -> TrainSettings:
        """From the ``train`` config (a partial mapping on top of the defaults)."""
        return structured(cls, cfg, "train")


class TrainingInterrupted(RuntimeError):
    """SIGTERM or SIGINT stopped training; a checkpoint of the last full batch was written."""

    def __init__(self, signum: int, episodes: int, path: Path) -> None:
        self.signum, self.episodes, self.path = signum, episodes, path
        name = signal.Signals(signum).name
        super().__init__(f"{name}: stopped at episode {episodes}, checkpoint written to {path}")

    @property
    def exit_code(self) -> int:
        """The shell's convention for a process ended by a signal: 128 + its number."""
        return 128 + self.signum


VALIDATION_FILE = "validation.json"  # the learning curve of a run (read by training.aggregate)


def write_validation(path: Path, points: list[dict[str, Any]], settings: TrainSettings) -> None:
    """The learning curve as JSON: validation balls, their seed, one point per validation."""
    import json

    path.parent.mkdir(parents=True, exist_ok=True)
    data = {
        "val_episodes": settings.val_episodes,
        "val_seed": settings.val_seed,
        "points": points,
    }
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(data, indent=1) + "\n")
    tmp.replace(path)


class ReseedOnReset(Transform):
    """Seeds the wrapped env with ``batch_seed(seed, k)`` before its k-th reset, so every
    batch of balls is a function of (seed, k) alone, whoever resets the env and when."""

    def __init__(self, seed: int, count: int = 0) -> None:
        super().__init__()
        self.seed = int(seed)
        self.count = int(count)

    def _reset_env_preprocess(self, tensordict: TensorDictBase | None) -> TensorDictBase | None:
        self.container.base_env.set_seed(batch_seed(self.seed, self.count))
        self.count += 1
        return tensordict


class Problem(Protocol):
    """What the trainer needs from a problem (``ttrl.training.problem``)."""

    name: str
    obs_dim: int
    act_dim: int
    td3: TD3Config | None
    include_target: bool | None

    def make_env(self, batch_size: int, seed: int, evaluation: bool = False) -> EnvBase: ...


class TD3Trainer:
    """TD3 on a problem's env; owns the modules, buffer, counters and checkpoints.

    Args:
        problem: env factory and sizes (``TableTennisProblem`` or ``BanditProblem``).
        settings: run settings.
        seed: run seed (network init, exploration, balls).
        run_dir: where checkpoints (and TensorBoard logs, if a logger is given) go.
        config: the run's resolved config, stored in checkpoints.
        logger: a TorchRL logger (``TensorboardLogger``) or None.
    """

    def __init__(
        self,
        problem: Problem,
        settings: TrainSettings,
        seed: int,
        run_dir: str | Path,
        config: Mapping[str, Any] | None = None,
        logger: Any = None,
    ) -> None:
        if problem.td3 is None:
            raise ValueError(f"agent {problem.name} does not learn: nothing to train")
        self.problem, self.settings, self.seed = problem, settings, int(seed)
        self.cfg: TD3Config = problem.td3
        self.run_dir = Path(run_dir)
        self.config = dict(config or {})
        self.logger = logger
        if settings.threads:
            torch.set_num_threads(settings.threads)
        seed_everything(self.seed)
        self.reseed = ReseedOnReset(self.seed)
        env = problem.make_env(settings.env_batch, self.seed)
        if isinstance(env, TransformedEnv):
            env.append_transform(self.reseed)
        else:
            env = TransformedEnv(env, self.reseed)
        self.env = env
        o, a = problem.obs_dim, problem.act_dim
        self.actor = make_actor(o, a, self.cfg)
        self.critic = make_critic(
            o,
            a,
            self.cfg,
            value_range=getattr(problem, "value_range", None),
            value_terms=getattr(problem, "value_terms", None),
        )
        init_lazy([self.actor, self.critic], self.env.fake_tensordict())
        self.explore = make_exploration(self.actor, a, self.cfg)
        self.loss, self.target_update = make_loss(self.actor, self.critic, a, self.cfg)
        self.actor_opt, self.critic_opt = make_optimizers(self.loss, self.cfg)
        self.replay = make_replay_buffer(self.cfg)
        self.replay_keys = replay_keys(self.critic)
        self.episodes = 0
        self.batches = 0
        self.updates = 0
        self.update_credit = 0.0
        self._pending_rng: dict[str, Any] | None = None
        self._window: list[dict[str, np.ndarray]] = []
        self._losses: list[dict[str, float]] = []
        self.validation: list[dict[str, float]] = []  # learning curve (Fig. 4), checkpointed
        self._val_env: EnvBase | None = None

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue exactly (see :mod:`ttrl.training.checkpoint`)."""
        return {
            "agent": self.problem.name,
            "obs_dim": self.problem.obs_dim,
            "act_dim": self.problem.act_dim,
            "include_target": self.problem.include_target,
            "seed": self.seed,
            "episodes": self.episodes,
            "batches": self.batches,
            "updates": self.updates,
            "update_credit": self.update_credit,
            "config": self.config,
            "td3": asdict(self.cfg),
            "value_scale": value_scale(self.critic),
            "actor": self.actor.state_dict(),
            "loss": self.loss.state_dict(),
            "exploration": self.explore[1].state_dict(),
            "actor_opt": self.actor_opt.state_dict(),
            "critic_opt": self.critic_opt.state_dict(),
            "replay": self.replay.state_dict(),
            "rng": rng_state(),
            "validation": list(self.validation),
        }

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore :meth:`state_dict`; raises CheckpointError if it does not fit this run."""
        self._check_fits(state, seed=True)
        if state.get("td3") != asdict(self.cfg):
            raise CheckpointError("checkpoint TD3 hyper-parameters differ from this run's")
        self._check_scale(state)
        self._load_learner(state, replay=True)
        self.episodes = int(state["episodes"])
        self.batches = int(state["batches"])
        self.updates = int(state["updates"])
        self.update_credit = float(state["update_credit"])
        self.validation = [dict(v) for v in state.get("validation", [])]
        # Applied once the collector exists (building it draws random numbers).
        self._pending_rng = state["rng"]

    def init_from(self, state: Mapping[str, Any], replay: bool = False) -> None:
        """Start from another run's agent (fine-tuning): its actor, critics and their targets,
        exploration noise scale (the annealed ``sigma``; the noise's ``std`` and the
        schedule's ends stay this run's ``td3.explore_*``) and both optimisers' state (Adam
        moments and step counts; the learning rates and weight decay stay this run's), and
        with ``replay`` its replay buffer. Counters and RNG stay this run's: it counts its
        own episodes from 0 and draws its own balls. The observation normalisation is the
        agent config's fixed centre/scale, carried over with the config (there is no running
        normaliser).

        Raises:
            CheckpointError: the checkpoint's agent, sizes or networks do not fit this run.
        """
        self._check_fits(state, seed=False)
        theirs = state.get("td3") or {}
        # The keys that shape the networks' parameters (and what a histogram critic's bins
        # mean). A checkpoint written before a key existed has what was built then: plain
        # MLP critics (``critic_norm`` None), two scalar critics.
        missing = {"critic_norm": None, "critic_head": "scalar", "critics": 2}
        keys = ["hidden", "activation", "critic_norm", "critics", "critic_head"]
        if self.cfg.critic_head == "hl_gauss":
            keys += ["value_bins", "value_range"]
        seq = lambda v: tuple(v) if isinstance(v, list | tuple) else v  # noqa: E731
        for key in keys:
            want = asdict(self.cfg)[key]
            got = theirs.get(key, missing.get(key))
            if seq(got) != seq(want):
                raise CheckpointError(
                    f"checkpoint td3.{key} = {got!r} differs from this run's {want!r} (set "
                    f"++agent.td3.{key}=<the checkpoint's value> to continue from it)"
                )
        self._check_scale(state)
        groups = [
            [dict(lr=g["lr"], weight_decay=g["weight_decay"]) for g in o.param_groups]
            for o in (self.actor_opt, self.critic_opt)
        ]
        noise = self.explore[1]
        own_noise = {k: getattr(noise, k).clone() for k in ("std", "sigma_init", "sigma_end")}
        self._load_learner(state, replay=replay)
        for opt, kept in zip((self.actor_opt, self.critic_opt), groups, strict=True):
            for g, k in zip(opt.param_groups, kept, strict=True):
                g.update(k)
        for key, value in own_noise.items():  # the loaded state had the parent's
            getattr(noise, key).copy_(value)

    def _check_fits(self, state: Mapping[str, Any], seed: bool) -> None:
        """Raise CheckpointError unless ``state``'s agent and sizes (with ``seed``, also its
        seed) are this run's."""
        p = self.problem
        mine: dict[str, Any] = {"agent": p.name, "obs_dim": p.obs_dim, "act_dim": p.act_dim}
        if seed:
            mine["seed"] = self.seed
        for key, value in mine.items():
            if state.get(key) != value:
                raise CheckpointError(
                    f"checkpoint {key} = {state.get(key)!r} does not match this run's {value!r}"
                )

    def _check_scale(self, state: Mapping[str, Any]) -> None:
        """Raise CheckpointError unless ``state``'s critics' outputs mean what this run's do:
        a histogram or per-term critic's values are set by the reward's weights (with
        ``td3.value_range`` null), and the same parameters under other weights would mean
        other values. A checkpoint written before the key existed is not checked."""
        scale = value_scale(self.critic)
        if "value_scale" in state and state["value_scale"] != scale:
            raise CheckpointError(
                f"checkpoint critics' value scale {state['value_scale']} differs from this "
                f"run's {scale}: set env.reward.w_* (or agent.td3.value_range) as the "
                "checkpoint's run had them"
            )

    def _load_learner(self, state: Mapping[str, Any], replay: bool) -> None:
        """Load ``state``'s actor, critics and targets, noise scale, both optimisers' state and
        (with ``replay``) its replay buffer; CheckpointError if they do not fit."""
        try:
            self.actor.load_state_dict(state["actor"])
            self.loss.load_state_dict(state["loss"])
            self.explore[1].load_state_dict(state["exploration"])
            self.actor_opt.load_state_dict(state["actor_opt"])
            self.critic_opt.load_state_dict(state["critic_opt"])
            if replay:
                self.replay.load_state_dict(state["replay"])
        except (KeyError, RuntimeError, ValueError) as err:
            msg = str(err).strip().splitlines()[0]
            raise CheckpointError(f"checkpoint does not fit the networks: {msg}") from err

    def save(self, final: bool = False) -> Path:
        """Write ``run_dir/checkpoint.pt`` (and ``checkpoints/ep<N>.pt`` if kept)."""
        state = self.state_dict()
        path = save_checkpoint(self.run_dir / "checkpoint.pt", state)
        if self.settings.keep_checkpoints and not final:
            save_checkpoint(self.run_dir / "checkpoints" / f"ep{self.episodes:07d}.pt", state)
        return path

    # ------------------------------------------------------------------ training
    def train(self) -> None:
        """Collect and learn until ``settings.episodes``; checkpoints on the way and at the end.

        Raises:
            TrainingInterrupted: SIGTERM/SIGINT arrived; the batch in progress was finished
                and checkpointed first.
        """
        stop: list[int] = []
        previous = _catch_stop_signals(stop)
        try:
            log.info(
                f"training {self.problem.name}: episode {self.episodes} of "
                f"{self.settings.episodes} (torch threads: {torch.get_num_threads()}; "
                "SIGTERM/Ctrl-C checkpoints and stops)"
            )
            self._train(stop)
        finally:
            _restore_signals(previous)

    def _train(self, stop: list[int]) -> None:
        from tqdm import tqdm

        s, cfg = self.settings, self.cfg
        remaining = s.episodes - self.episodes
        if remaining <= 0:
            return
        self.reseed.count = self.batches  # the collector's first reset makes batch `batches`
        collector = make_collector(
            self.env,
            self.explore,
            remaining,
            max(0, cfg.init_random_episodes - self.episodes),
            reset_each_batch=bool(getattr(self.env, "reset_each_batch", False)),
        )
        if self._pending_rng is not None:
            set_rng_state(self._pending_rng)
            self._pending_rng = None
        bar = tqdm(
            total=s.episodes,
            initial=self.episodes,
            desc=f"train {self.problem.name}",
            unit="ep",
            disable=not s.progress,
        )
        t0 = time.time()
        last_save = time.monotonic()
        for data in collector:
            data = data.reshape(-1)
            n = data.numel()
            self.replay.extend(data.select(*self.replay_keys).cpu())
            parts = [data]
            if cfg.model_rollouts:  # Dyna: the same balls, other actions, in the agent's model
                parts.append(self._imagined(data))
                self.replay.extend(parts[-1].select(*self.replay_keys).cpu())
            if cfg.relabel_targets:  # hindsight: the same outcomes, other targets
                for more in self._relabelled(parts):
                    self.replay.extend(more.select(*self.replay_keys).cpu())
            self._window.append(episode_arrays(data))
            self.explore[1].step(n)
            self.episodes += n
            self.batches += 1
            ready = self.episodes >= max(cfg.init_random_episodes, cfg.learning_starts)
            if ready:
                self.update_credit += n * cfg.updates_per_episode
                k = int(math.floor(self.update_credit + 1e-9))
                self.update_credit -= k
                for _ in range(k):
                    self.updates += 1
                    batch = self.replay.sample().clone()
                    self._losses.append(
                        td3_update(
                            batch,
                            self.loss,
                            self.actor_opt,
                            self.critic_opt,
                            self.target_update,
                            self.updates % cfg.policy_delay == 0,
                            cfg.actor_reg,
                        )
                    )
            bar.update(n)
            if self.episodes % s.log_every == 0:
                self._log(time.time() - t0)
            if s.val_every and self.episodes % s.val_every == 0:
                self._validate()
            if stop:
                collector.shutdown()
                bar.close()
                if self._val_env is not None:
                    self._val_env.close()
                    self._val_env = None
                raise TrainingInterrupted(stop[0], self.episodes, self.save())
            due = self.episodes % s.checkpoint_every == 0 or (
                s.checkpoint_minutes is not None
                and time.monotonic() - last_save >= 60.0 * s.checkpoint_minutes
            )
            if due and self.episodes < s.episodes:
                self.save()
                last_save = time.monotonic()
        collector.shutdown()
        bar.close()
        if self._val_env is not None:
            self._val_env.close()
            self._val_env = None
        self.save(final=True)

    def _replay_hook(self, method: str, option: str, lacks: str) -> tuple[Any, torch.Generator]:
        """The problem's ``method`` that ``td3.<option>`` needs (a ValueError naming the option
        where the problem ``lacks`` it) and a generator seeded by the option, the run's seed
        and the batch index, so a resumed run draws as an uninterrupted one."""
        fn = getattr(self.problem, method, None)
        if fn is None:
            raise ValueError(f"agent.td3.{option}: problem {self.problem.name!r} has {lacks}")
        salt = {"model_rollouts": 1_000_003, "relabel_targets": 2_000_003}[option]
        return fn, torch.Generator().manual_seed(salt * self.seed + self.batches)

    def _imagined(self, data: TensorDictBase) -> TensorDictBase:
        """``td3.model_rollouts`` imagined transitions per ball of the batch ``data``
        (:meth:`TableTennisProblem.imagine`)."""
        imagine, gen = self._replay_hook(
            "imagine", "model_rollouts", "no model to imagine balls in"
        )
        cfg = self.cfg
        return imagine(self.env, data, cfg.model_rollouts, cfg.model_rollout_std, gen)

    def _relabelled(self, parts: list[TensorDictBase]) -> list[TensorDictBase]:
        """``td3.relabel_targets`` copies of each transition of ``parts`` with other targets
        (:meth:`TableTennisProblem.relabel`), the non-empty ones."""
        relabel, gen = self._replay_hook("relabel", "relabel_targets", "no targets to relabel")
        out = [relabel(part, self.cfg.relabel_targets, gen) for part in parts]
        return [td for td in out if td.numel()]

    def _validate(self) -> None:
        """The deterministic actor on the validation balls (same balls every time): one point
        of the learning curve, logged as ``val/*`` and written to ``validation.json``. The
        global RNG is restored afterwards, so validating does not change the training."""
        s = self.settings
        if s.val_episodes < 1:
            return
        state = rng_state()
        if self._val_env is None:
            self._val_env = self.problem.make_env(
                min(s.eval_batch, s.val_episodes), s.val_seed, evaluation=True
            )
        arrays = rollout_batches(
            self._val_env, self.actor, s.val_episodes, s.val_seed, stream="validation"
        )
        set_rng_state(state)
        r = summarise(arrays)
        point = {
            "episodes": self.episodes,
            "hit_rate": r.hit_rate,
            "return_rate": r.return_rate,
            "distance_mean": r.distance_mean if math.isfinite(r.distance_mean) else None,
        }
        self.validation.append(point)
        write_validation(self.run_dir / VALIDATION_FILE, self.validation, s)
        if self.logger is not None:
            for key in ("hit_rate", "return_rate", "distance_mean"):
                v = point[key]
                if v is not None and math.isfinite(v):
                    name = "distance" if key == "distance_mean" else key
                    self.logger.log_scalar(f"val/{name}", v, step=self.episodes)

    def _log(self, elapsed: float) -> None:
        window = {k: np.concatenate([w[k] for w in self._window]) for k in self._window[0]}
        self._window.clear()
        losses = self._losses
        self._losses = []
        if self.logger is None:
            return
        step = self.episodes
        m: dict[str, float] = {
            "train/reward": float(window["reward"].mean()),
            "train/explore_sigma": float(self.explore[1].sigma),
            "train/updates": float(self.updates),
            "train/episodes_per_s": self.episodes / max(elapsed, 1e-9),
        }
        if "hit" in window:
            ret = window["returned"].astype(bool)
            m["train/hit_rate"] = float(window["hit"].mean())
            m["train/return_rate"] = float(ret.mean())
            if ret.any():
                m["train/distance"] = float(window["distance"][ret].mean())
            m["train/feasible_rate"] = float(window["feasible"].mean())
            m["train/sigma"] = float(window["sigma"].mean())
            for k in ("r_hit", "r_net", "r_height", "r_land", "r_distance"):
                if k in window:
                    m[f"train/{k}"] = float(window[k].mean())
            if hasattr(self.logger, "log_histogram"):
                self.logger.log_histogram(
                    "train/sigma_hist", torch.as_tensor(window["sigma"]), step=step, bins="auto"
                )
        for key in ("loss_qvalue", "loss_actor", "actor_reg", "pred_value", "target_value"):
            vals = [d[key] for d in losses if key in d]
            if vals:
                m[f"train/{key}"] = float(np.mean(vals))
        for k, v in m.items():
            self.logger.log_scalar(k, v, step=step)

    # ------------------------------------------------------------------ evaluation
    def evaluate(self, episodes: int, seed: int, batch: int, progress: bool = False) -> EvalResult:
        """The deterministic actor on the evaluation env (fixed centre target)."""
        env = self.problem.make_env(min(batch, episodes), seed, evaluation=True)
        arrays = rollout_batches(env, self.actor, episodes, seed, progress=progress)
        env.close()
        return summarise(
            arrays,
            meta={
                "agent": self.problem.name,
                "train_episodes": self.episodes,
                "train_seed": self.seed,
                "eval_seed": seed,
            },
        )


def _catch_stop_signals(stop: list[int]) -> dict[int, Any]:
    """Record SIGTERM/SIGINT in ``stop`` instead of dying (the loop checkpoints and stops
    after the batch in progress); returns the previous handlers. Only the main thread can
    set handlers: elsewhere nothing changes."""
    import threading

    if threading.current_thread() is not threading.main_thread():
        return {}

    def handler(signum: int, frame: Any) -> None:
        stop.append(signum)

    return {sig: signal.signal(sig, handler) for sig in (signal.SIGTERM, signal.SIGINT)}


def _restore_signals(previous: dict[int, Any]) -> None:
    for sig, h in previous.items():
        signal.signal(sig, h)
