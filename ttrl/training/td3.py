"""TD3 (section III-C-3) from TorchRL parts, laid out like TorchRL's sota-implementations/td3.

Every factory builds one piece from the agent's ``td3`` config (``conf/agent/*.yaml``):
actor and twin critics, Gaussian exploration, ``TD3Loss`` + ``SoftUpdate``, Adam optimisers,
the replay buffer and the ``Collector``; :func:`td3_update` is one gradient step.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import torch
import torch.nn.functional as F
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import Bounded, LazyMemmapStorage, LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import MLP, AdditiveGaussianModule, TanhModule, ValueOperator
from torchrl.objectives import SoftUpdate, TD3Loss

from ttrl.config import structured

_ACTIVATIONS: dict[str, type[nn.Module]] = {
    "relu": nn.ReLU,
    "tanh": nn.Tanh,
    "elu": nn.ELU,
    "leaky_relu": nn.LeakyReLU,
}
# The critics' normalisation layer after each hidden layer (``td3.critic_norm``).
_NORMS: dict[str | None, type[nn.Module] | None] = {None: None, "layer": nn.LayerNorm}

CRITIC_HEADS = ("scalar", "hl_gauss", "terms")
ACTOR_CRITICS = ("first", "mean")

# What the TD3 loss reads; the replay buffer stores only these (and so do checkpoints), and
# with ``critic_head: terms`` the reward's terms (:func:`replay_keys`).
REPLAY_KEYS = (
    "observation",
    "action",
    ("next", "observation"),
    ("next", "reward"),
    ("next", "done"),
    ("next", "terminated"),
)


def replay_keys(critic: nn.Module) -> tuple:
    """The keys the replay buffer keeps for the loss of ``critic`` (``make_critic``'s):
    :data:`REPLAY_KEYS`, and ``next/info/<term>`` for each head of a per-term critic."""
    head = getattr(critic, "module", None)
    if isinstance(head, TermValue):
        return (*REPLAY_KEYS, *(("next", "info", name) for name in head.terms.names))
    return REPLAY_KEYS


@dataclass(frozen=True)
class TD3Config:
    """TD3 hyper-parameters: the one source of their defaults. The ``td3:`` section of
    ``conf/agent/{pure_rl,hybrid_rl}.yaml`` lists only what an agent overrides; set any other
    field from the command line with ``++agent.td3.<field>=<value>``. The defaults were chosen
    on validation runs (training seeds 100-102, validation balls; ``experiments/tune_rl.py``).

    Attributes:
        hidden: hidden layer sizes of actor and critics (MLP).
        activation: relu | tanh | elu | leaky_relu.
        critic_norm: null | layer: a LayerNorm after each hidden layer of the critics
            (``MLP(norm_class=nn.LayerNorm)``), as in RLPD (Ball et al. 2023) and DroQ
            (Hiraoka et al. 2022): it keeps a critic fitted to few noisy rewards from
            extrapolating wildly where the actor climbs it. Validation return with / without
            (seeds 100-102): Pure RL 4k 61.9 / 44.6 %, Hybrid 300 75.1 / 73.2 %, Hybrid 1.5k
            82.4 / 81.0 % (RESULTS.md).
        critic_dropout: dropout probability in the critics' hidden layers (DroQ), 0: none.
        actor_lr, critic_lr: Adam learning rates.
        weight_decay: Adam weight decay.
        batch_size: replay samples per update.
        buffer_size: replay capacity [transitions].
        memmap_dir: if set, the replay buffer lives on disk there (``LazyMemmapStorage``).
        gamma: discount; single-step episodes end in a terminal state, so the TD target is
            the reward alone and gamma has no effect (kept for completeness).
        tau: soft target update rate (``SoftUpdate(tau=...)``).
        policy_delay: critic updates per actor (and target) update.
        policy_noise, noise_clip: target policy smoothing, in normalised action units.
        loss_function: l2 | l1 | smooth_l1 (critic regression; ``critic_head: scalar``).
        critics: number of critics (TD3's twin: 2); the TD target takes their minimum.
        actor_critic: first | mean: the actor climbs the first critic (TD3) or the mean of
            all ``critics`` (an ensemble, as in REDQ, Chen et al. 2021; beyond the paper).
        critic_head: scalar | hl_gauss | terms. ``scalar``: each critic outputs Q and
            regresses the TD target (``loss_function``). ``hl_gauss`` (beyond the paper's
            TD3): each critic outputs a histogram over ``value_bins`` equal bins of
            ``value_range``, Q is its mean, and it is trained by cross-entropy against the TD
            target smoothed by a Gaussian (HL-Gauss: Imani & White 2018; Farebrother et al.
            2024, "Stop regressing"): a classification loss for a value whose targets are
            multimodal (here the sum of the reward's event terms: miss, hit, net, landing).
            ``terms`` (beyond the paper's TD3; one-step episodes only): each critic has one
            head per reward term (``problem.value_terms``: name -> its bounds [lo, hi];
            ``ttrl.envs.reward.term_bounds``), head k predicts ``lo + (hi - lo) p_k`` with
            ``p_k = sigmoid(logit_k)``, trained by the cross-entropy of ``p_k`` against the
            term's observed value scaled to [0, 1] (the hit, net and landing terms are
            events: a logistic classifier each), and Q is the sum of the heads (a
            decomposed value, as in van Seijen et al. 2017, "Hybrid Reward Architecture").
        value_bins: histogram bins of ``critic_head: hl_gauss`` (>= 2).
        value_range: ``[low, high]`` of the histogram; null: the task's reward bounds
            (``problem.value_range``: one-step episodes, so Q lies within them).
        value_sigma: std of the smoothing Gaussian in bin widths (0.75, Farebrother et al.).
        updates_per_episode: gradient steps per collected episode (UTD ratio).
        init_random_episodes: episodes with uniformly random actions before learning.
        learning_starts: episodes collected before the first gradient step (and at least
            ``init_random_episodes``); replay samples with replacement, so a batch may be
            larger than the buffer.
        actor_final_init: half-width of the uniform initialisation of the actor's output
            layer weights, its bias zero (DDPG's 3e-3, Lillicrap et al. 2016): the untrained
            policy outputs ~0, the centre of the action box (for the hybrid agent: the
            model-based hit point and time). None keeps torch's default initialisation.
        actor_reg: weight of the mean squared pre-tanh actor output added to the actor loss,
            a pull towards the box centre that keeps the actor out of the tanh corners,
            where the critic extrapolates from few balls and the gradient vanishes.
        explore_std: exploration noise std (normalised units) at sigma = 1.
        explore_sigma_init, explore_sigma_end, explore_anneal_episodes: linear annealing of
            the noise scale by ``AdditiveGaussianModule``.
        model_rollouts: imagined transitions per real ball (Dyna, Sutton 1990; beyond the
            paper): after each batch, ``model_rollouts`` actions per ball (the played one
            plus Gaussian noise of std ``model_rollout_std``, policy units, clipped to the
            box) are played in the agent's own simulation of that ball (its world model,
            launched from its state estimate: ``TableTennisProblem.imagine``) and their
            predicted rewards join the replay buffer beside the real one. 0: none (the
            paper's TD3). Size ``buffer_size`` for them (``(1 + model_rollouts)`` x balls).
        model_rollout_std: std of those actions around the played one [policy units].
        relabel_targets: hindsight target relabelling (HER, Andrychowicz et al. 2017, for a
            one-step task; beyond the paper): every collected transition (real and imagined)
            joins the buffer again with this many other targets drawn from the training
            region, its reward's distance term recomputed for the new target (the other
            four terms do not depend on it) and its observation remapped; a copy whose action
            would be another world action under the new target (the learned orientation's
            signs follow the target's side) is dropped. Model-free: the reward is the
            task's. 0: none. Agents whose state or action depends on the target beyond
            that (a model-based prior) refuse it.
    """

    hidden: tuple[int, ...] = (256, 256)
    activation: str = "relu"
    critic_norm: str | None = "layer"
    critic_dropout: float = 0.0
    actor_lr: float = 1e-3
    critic_lr: float = 1e-3
    weight_decay: float = 0.0
    batch_size: int = 256
    buffer_size: int = 20_000
    memmap_dir: str | None = None
    gamma: float = 0.99
    tau: float = 0.005
    policy_delay: int = 2
    policy_noise: float = 0.2
    noise_clip: float = 0.5
    loss_function: str = "l2"
    critics: int = 2
    actor_critic: str = "first"
    critic_head: str = "scalar"
    value_bins: int = 101
    value_range: list[float] | None = None
    value_sigma: float = 0.75
    updates_per_episode: float = 1.0
    init_random_episodes: int = 0
    learning_starts: int = 0
    actor_final_init: float | None = 3e-3
    actor_reg: float = 1.0
    explore_std: float = 0.35
    explore_sigma_init: float = 1.0
    explore_sigma_end: float = 0.5
    explore_anneal_episodes: int = 1500
    model_rollouts: int = 0
    model_rollout_std: float = 0.3
    relabel_targets: int = 0

    def __post_init__(self) -> None:
        try:
            hidden = tuple(int(h) for h in self.hidden)
        except (TypeError, ValueError) as err:
            raise ValueError(f"td3.hidden: expected layer widths, got {self.hidden!r}") from err
        if not hidden or min(hidden) < 1:
            raise ValueError(f"td3.hidden: expected layer widths >= 1, got {self.hidden!r}")
        object.__setattr__(self, "hidden", hidden)
        if self.activation not in _ACTIVATIONS:
            raise ValueError(
                f"td3.activation: expected one of {list(_ACTIVATIONS)}, got {self.activation!r}"
            )
        if self.critic_norm not in _NORMS:
            raise ValueError(
                f"td3.critic_norm: expected one of {list(_NORMS)}, got {self.critic_norm!r}"
            )
        if not (math.isfinite(self.critic_dropout) and 0.0 <= self.critic_dropout < 1.0):
            raise ValueError(
                f"td3.critic_dropout: expected a number in [0, 1), got {self.critic_dropout!r}"
            )
        if self.loss_function not in ("l2", "l1", "smooth_l1"):
            raise ValueError(
                f"td3.loss_function: expected l2 | l1 | smooth_l1, got {self.loss_function!r}"
            )
        if self.actor_critic not in ACTOR_CRITICS:
            raise ValueError(
                f"td3.actor_critic: expected one of {list(ACTOR_CRITICS)}, "
                f"got {self.actor_critic!r}"
            )
        if self.critic_head not in CRITIC_HEADS:
            raise ValueError(
                f"td3.critic_head: expected one of {list(CRITIC_HEADS)}, got {self.critic_head!r}"
            )
        if not (isinstance(self.value_bins, int) and self.value_bins >= 2):
            raise ValueError(f"td3.value_bins: expected an int >= 2, got {self.value_bins!r}")
        if self.value_range is not None:
            object.__setattr__(self, "value_range", _checked_range(self.value_range))
        for name in (
            "actor_lr",
            "critic_lr",
            "tau",
            "explore_std",
            "updates_per_episode",
            "value_sigma",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"td3.{name}: expected a number > 0, got {v!r}")
        for name in (
            "batch_size",
            "buffer_size",
            "policy_delay",
            "explore_anneal_episodes",
            "critics",
        ):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 1):
                raise ValueError(f"td3.{name}: expected an int >= 1, got {v!r}")
        if not (math.isfinite(self.model_rollout_std) and self.model_rollout_std >= 0):
            raise ValueError(
                f"td3.model_rollout_std: expected a number >= 0, got {self.model_rollout_std!r}"
            )
        for name in (
            "init_random_episodes",
            "learning_starts",
            "model_rollouts",
            "relabel_targets",
        ):
            v = getattr(self, name)
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= 0):
                raise ValueError(f"td3.{name}: expected an int >= 0, got {v!r}")
        if self.actor_final_init is not None and not (
            math.isfinite(self.actor_final_init) and self.actor_final_init >= 0
        ):
            raise ValueError(
                f"td3.actor_final_init: expected null or a number >= 0, "
                f"got {self.actor_final_init!r}"
            )
        if not (math.isfinite(self.actor_reg) and self.actor_reg >= 0):
            raise ValueError(f"td3.actor_reg: expected a number >= 0, got {self.actor_reg!r}")
        if not self.tau <= 1:
            raise ValueError(f"td3.tau: expected <= 1, got {self.tau}")

    @classmethod
    def from_mapping(cls, cfg: Mapping[str, Any] | None) -> TD3Config:
        """From ``agent.td3`` (the keys it overrides; :func:`ttrl.config.structured`)."""
        return structured(cls, cfg, "agent.td3")


def unit_action_spec(act_dim: int, device: torch.device | str = "cpu") -> Bounded:
    """The policies' normalised action box [-1, 1]^act_dim (unbatched)."""
    return Bounded(low=-1.0, high=1.0, shape=(act_dim,), dtype=torch.float32, device=device)


def make_actor(
    obs_dim: int, act_dim: int, cfg: TD3Config, device: torch.device | str = "cpu"
) -> TensorDictSequential:
    """Deterministic actor: ``observation -> MLP -> tanh -> action`` in [-1, 1] (the
    pre-tanh output is kept as ``param``); ``cfg.actor_final_init`` sets its output layer."""
    net = MLP(
        in_features=obs_dim,
        out_features=act_dim,
        num_cells=list(cfg.hidden),
        activation_class=_ACTIVATIONS[cfg.activation],
        device=device,
    )
    if cfg.actor_final_init is not None:
        last = [m for m in net.modules() if isinstance(m, nn.Linear)][-1]
        with torch.no_grad():
            last.weight.uniform_(-cfg.actor_final_init, cfg.actor_final_init)
            last.bias.zero_()
    return TensorDictSequential(
        TensorDictModule(net, in_keys=["observation"], out_keys=["param"]),
        TanhModule(in_keys=["param"], out_keys=["action"], spec=unit_action_spec(act_dim, device)),
    )


def _checked_range(value: Any, name: str = "td3.value_range") -> list[float]:
    """A checked ``[low, high]`` (finite, low < high)."""
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name}: expected [low, high], got {value!r}") from err
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise ValueError(f"{name}: expected finite low < high, got {value!r}")
    return [lo, hi]


class RewardTerms:
    """The heads of a per-term critic (``critic_head: terms``): the reward's terms, their
    bounds and the map between a head's logit and the term's value.

    Args:
        bounds: ``{name: (low, high)}``, the terms' keys in ``next/info`` (e.g. ``r_hit``)
            in the heads' order (``ttrl.envs.reward.term_bounds``).
    """

    def __init__(self, bounds: Mapping[str, tuple[float, float]]) -> None:
        if not bounds:
            raise ValueError("td3.critic_head: terms needs at least one reward term")
        self.names = tuple(bounds)
        self.low = torch.tensor([float(bounds[k][0]) for k in self.names])
        self.high = torch.tensor([float(bounds[k][1]) for k in self.names])
        if not bool((self.high > self.low).all()):
            raise ValueError(f"td3.critic_head: terms: expected low < high per term, got {bounds}")

    def values(self, logits: torch.Tensor) -> torch.Tensor:
        """Each term's value ``low + (high - low) sigmoid(logit)`` ``[..., terms]``."""
        low, high = self.low.to(logits), self.high.to(logits)
        return low + (high - low) * logits.sigmoid()

    def targets(self, info: TensorDictBase) -> torch.Tensor:
        """The observed terms of ``info`` (``[B]``, each ``[B, 1]``) scaled to [0, 1]:
        ``[B, terms]``, the heads' cross-entropy targets."""
        missing = [k for k in self.names if k not in info.keys()]
        if missing:
            raise ValueError(
                f"td3.critic_head: terms: the transitions lack next/info {missing} (the "
                "world's step must report each reward term)"
            )
        r = torch.cat([info.get(k).reshape(-1, 1) for k in self.names], -1)
        low, high = self.low.to(r), self.high.to(r)
        return ((r - low) / (high - low)).clamp(0.0, 1.0)


class TermValue(nn.Module):
    """``net``'s logits, one per reward term of ``terms`` -> ``(value, logits)``: the value
    is the sum of the terms' values (:meth:`RewardTerms.values`)."""

    def __init__(self, net: nn.Module, terms: RewardTerms) -> None:
        super().__init__()
        self.net = net
        self.terms = terms

    def forward(
        self, action: torch.Tensor, observation: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        logits = self.net(action, observation)
        return self.terms.values(logits).sum(-1, keepdim=True), logits


class HistogramValue(nn.Module):
    """``net``'s logits over ``len(edges) - 1`` bins -> ``(value, logits)``: the value is the
    mean of the histogram ``softmax(logits)`` at the bin centres (``critic_head: hl_gauss``).

    Attributes:
        edges: ``[bins + 1]`` bin edges (a plain tensor, not a buffer: TD3Loss turns the
            critic's buffers into functional state, and the edges are no learned state).
    """

    def __init__(self, net: nn.Module, edges: torch.Tensor) -> None:
        super().__init__()
        self.net = net
        self.edges = edges
        self.centres = 0.5 * (edges[1:] + edges[:-1])

    def forward(
        self, action: torch.Tensor, observation: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        logits = self.net(action, observation)
        centres = self.centres.to(logits)
        return (logits.softmax(-1) * centres).sum(-1, keepdim=True), logits


def hl_gauss_probs(target: torch.Tensor, edges: torch.Tensor, sigma: float) -> torch.Tensor:
    """The HL-Gauss histogram ``[..., bins]`` of targets ``[...]``: the mass of a Gaussian of
    mean ``target`` and std ``sigma`` in each bin of ``edges [bins + 1]``, renormalised to the
    histogram's range (Imani & White 2018)."""
    edges = edges.to(target)
    cdf = torch.special.ndtr((edges - target.unsqueeze(-1)) / sigma)
    mass = cdf[..., 1:] - cdf[..., :-1]
    return mass / (cdf[..., -1:] - cdf[..., :1]).clamp_min(1e-12)


def make_critic(
    obs_dim: int,
    act_dim: int,
    cfg: TD3Config,
    device: torch.device | str = "cpu",
    value_range: list[float] | None = None,
    value_terms: Mapping[str, tuple[float, float]] | None = None,
) -> ValueOperator:
    """Q-network ``(action, observation) -> state_action_value``; TD3Loss makes the twin.
    ``cfg.critic_norm`` / ``cfg.critic_dropout`` add LayerNorm / dropout to its hidden layers.
    With ``cfg.critic_head: hl_gauss`` it also outputs ``state_action_logits`` over the bins
    of ``cfg.value_range`` (or, if that is null, of ``value_range``: the task's bounds); with
    ``terms``, one logit per reward term of ``value_terms`` (name -> bounds: the task's)."""
    hist = cfg.critic_head == "hl_gauss"
    bins = _value_edges(cfg, value_range) if hist else None
    if cfg.critic_head == "terms" and not value_terms:
        raise ValueError(
            "td3.critic_head: terms needs the task's reward terms and their bounds (this "
            "problem gives none); use scalar or hl_gauss"
        )
    outputs = {"scalar": 1, "hl_gauss": cfg.value_bins, "terms": len(value_terms or ())}
    norm = _NORMS[cfg.critic_norm]
    net = MLP(
        in_features=obs_dim + act_dim,
        out_features=outputs[cfg.critic_head],
        num_cells=list(cfg.hidden),
        activation_class=_ACTIVATIONS[cfg.activation],
        norm_class=norm,
        norm_kwargs=None if norm is None else [{"normalized_shape": h} for h in cfg.hidden],
        dropout=cfg.critic_dropout or None,
        device=device,
    )
    if cfg.critic_head == "terms":
        assert value_terms is not None
        return ValueOperator(
            module=TermValue(net, RewardTerms(value_terms)),
            in_keys=["action", "observation"],
            out_keys=["state_action_value", "state_action_logits"],
        )
    if bins is None:
        return ValueOperator(module=net, in_keys=["action", "observation"])
    return ValueOperator(
        module=HistogramValue(net, bins.to(device)),
        in_keys=["action", "observation"],
        out_keys=["state_action_value", "state_action_logits"],
    )


def _value_edges(cfg: TD3Config, fallback: list[float] | None) -> torch.Tensor:
    """The ``cfg.value_bins + 1`` bin edges of ``cfg.value_range`` (else ``fallback``)."""
    rng = cfg.value_range if cfg.value_range is not None else fallback
    if rng is None:
        raise ValueError(
            "td3.value_range: critic_head hl_gauss needs [low, high] (this problem gives no "
            "reward bounds)"
        )
    lo, hi = _checked_range(rng)
    return torch.linspace(lo, hi, cfg.value_bins + 1)


def value_scale(critic: nn.Module) -> dict[str, Any] | None:
    """What ``critic``'s (``make_critic``'s) outputs mean beyond its parameters: the bin
    edges of a histogram critic, the term bounds of a per-term critic (both set by the task's
    reward weights when ``td3.value_range`` is null); None for a scalar critic. A checkpoint
    keeps it, so a run started from it can refuse heads that would mean other values."""
    head = getattr(critic, "module", None)
    if isinstance(head, HistogramValue):
        return {"edges": [float(e) for e in head.edges]}
    if isinstance(head, TermValue):
        t = head.terms
        bounds = zip(t.low.tolist(), t.high.tolist(), strict=True)
        return {"terms": {k: [lo, hi] for k, (lo, hi) in zip(t.names, bounds, strict=True)}}
    return None


def make_exploration(
    actor: TensorDictSequential, act_dim: int, cfg: TD3Config, device: torch.device | str = "cpu"
) -> TensorDictSequential:
    """Actor plus additive Gaussian noise, clipped to the action box and annealed per episode."""
    noise = AdditiveGaussianModule(
        spec=unit_action_spec(act_dim, device),
        sigma_init=cfg.explore_sigma_init,
        sigma_end=cfg.explore_sigma_end,
        annealing_num_steps=cfg.explore_anneal_episodes,
        mean=0.0,
        std=cfg.explore_std,
        device=device,
    )
    return TensorDictSequential(actor, noise)


class EnsembleTD3Loss(TD3Loss):
    """TorchRL's ``TD3Loss`` with three options beyond the paper's TD3 (with none it is
    ``TD3Loss`` itself):

    - histogram critics (``edges`` given; ``td3.critic_head: hl_gauss``): the same TD target
      (reward plus the smoothed, delayed, clipped-double-Q next value), but each critic is
      trained by the cross-entropy of its logits against :func:`hl_gauss_probs` of it;
    - per-term critics (``terms`` given; ``td3.critic_head: terms``): each critic's heads
      (:class:`TermValue`) are trained by the cross-entropy against the observed reward
      terms of one-step episodes (no bootstrapped next value: a transition that is not
      terminal is refused);
    - ``actor_on="mean"`` (``td3.actor_critic: mean``): the actor climbs the mean of all
      ``num_qvalue_nets`` critics instead of the first one's value (an ensemble's mean, as in
      REDQ, Chen et al. 2021: an error of one critic is less of a ridge to climb).

    Args:
        edges: ``[bins + 1]`` bin edges of the critics' histogram; None: scalar critics.
        terms: the per-term critics' heads (names, bounds, targets); None: none.
        sigma: std of the smoothing Gaussian in bin widths.
        actor_on: first | mean.
        **kwargs: ``TD3Loss``'s.
    """

    def __init__(
        self,
        *args: Any,
        edges: torch.Tensor | None = None,
        sigma: float = 0.75,
        actor_on: str = "first",
        terms: RewardTerms | None = None,
        **kwargs: Any,
    ) -> None:
        super().__init__(*args, **kwargs)
        if edges is not None and terms is not None:
            raise ValueError("EnsembleTD3Loss: edges (hl_gauss) and terms are exclusive")
        if actor_on not in ACTOR_CRITICS:
            raise ValueError(
                f"td3.actor_critic: expected one of {list(ACTOR_CRITICS)}, got {actor_on!r}"
            )
        self.edges = edges
        self.sigma = None if edges is None else float(sigma) * float(edges[1] - edges[0])
        self.actor_on = actor_on
        self.terms = terms

    def _critics(self, tensordict: TensorDictBase, params: Any, key: str) -> torch.Tensor:
        """Every critic's ``key`` on ``tensordict``: ``[num_qvalue_nets, B, ...]``."""
        td = tensordict.select(*self.qvalue_network.in_keys, strict=False).expand(
            self.num_qvalue_nets, *tensordict.batch_size
        )
        return self._vmap_qvalue_network00(td, params).get(key)

    def _terms_loss(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, dict]:
        """The per-term critics' cross-entropy (``critic_head: terms``), summed over terms
        and critics, averaged over the batch."""
        terms = self.terms
        assert terms is not None
        done = tensordict.get(("next", "terminated"))
        if not bool(done.all()):
            raise ValueError(
                "td3.critic_head: terms needs one-step episodes (every transition terminal): "
                "its heads learn the reward's terms, with no bootstrapped next value"
            )
        target = terms.targets(tensordict.get(("next", "info")))  # [B, terms]
        logits = self._critics(tensordict, self.qvalue_network_params, "state_action_logits")
        ce = F.binary_cross_entropy_with_logits(
            logits, target.expand_as(logits), reduction="none"
        ).sum(-1)  # [nets, B]
        pred = terms.values(logits.detach()).sum(-1)  # [nets, B]
        reward = tensordict.get(("next", "reward")).reshape(-1).to(pred)
        meta = {
            "td_error": (pred - reward).abs().max(0).values,
            "pred_value": pred,
            "target_value": reward,
        }
        return ce.sum(0).mean(), meta

    def value_loss(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, dict]:
        if self.terms is not None:
            return self._terms_loss(tensordict)
        if self.edges is None:
            return super().value_loss(tensordict)
        # TD3Loss computes the target and runs the critics (with gradients) on the batch for
        # a regression loss that is not used here. That pass's output also holds the
        # histogram's logits: keep it instead of running the critics once more.
        critics = self._vmap_qvalue_network00
        kept: list[TensorDictBase] = []

        def keep(td: TensorDictBase, params: Any) -> TensorDictBase:
            out = critics(td, params)
            if params is self.qvalue_network_params:
                kept.append(out)
            return out

        self._vmap_qvalue_network00 = keep
        try:
            _, meta = super().value_loss(tensordict)
        finally:
            self._vmap_qvalue_network00 = critics
        if len(kept) != 1:  # a TorchRL whose TD3Loss.value_loss no longer makes that pass
            raise RuntimeError(
                f"EnsembleTD3Loss: expected TD3Loss.value_loss to run the critics once on "
                f"the batch, saw {len(kept)} passes"
            )
        logits = kept[0].get("state_action_logits")
        probs = hl_gauss_probs(meta["target_value"], self.edges, self.sigma)  # [B, bins]
        ce = -(probs * logits.log_softmax(-1)).sum(-1)  # [nets, B]
        return ce.sum(0).mean(), meta

    def actor_loss(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, dict]:
        if self.actor_on == "first":
            return super().actor_loss(tensordict)
        td = tensordict.select(*self.actor_network.in_keys, strict=False)
        with self.actor_network_params.to_module(self.actor_network, preserve_module_state=False):
            td = self.actor_network(td)
        q = self._critics(
            td, self._cached_detach_qvalue_network_params, self.tensor_keys.state_action_value
        ).squeeze(-1)  # [nets, B]
        return -q.mean(0).mean(), {"state_action_value_actor": q.detach()}


def make_loss(
    actor: TensorDictSequential, critic: ValueOperator, act_dim: int, cfg: TD3Config
) -> tuple[TD3Loss, SoftUpdate]:
    """:class:`EnsembleTD3Loss` (TorchRL's ``TD3Loss``: ``cfg.critics`` critics, target
    smoothing, delayed targets; the histogram critic of ``critic_head: hl_gauss``, the actor
    on ``cfg.actor_critic``) and its ``SoftUpdate``."""
    edges, terms = None, None
    head = critic.module
    if cfg.critic_head == "hl_gauss":
        if not isinstance(head, HistogramValue):
            raise ValueError("td3.critic_head: hl_gauss needs make_critic's histogram critic")
        edges = head.edges
    if cfg.critic_head == "terms":
        if not isinstance(head, TermValue):
            raise ValueError("td3.critic_head: terms needs make_critic's per-term critic")
        terms = head.terms
    loss = EnsembleTD3Loss(
        actor_network=actor,
        qvalue_network=critic,
        num_qvalue_nets=cfg.critics,
        loss_function=cfg.loss_function,
        delay_actor=True,
        delay_qvalue=True,
        action_spec=unit_action_spec(act_dim),
        policy_noise=cfg.policy_noise,
        noise_clip=cfg.noise_clip,
        edges=edges,
        sigma=cfg.value_sigma,
        actor_on=cfg.actor_critic,
        terms=terms,
    )
    loss.make_value_estimator(gamma=cfg.gamma)
    return loss, SoftUpdate(loss, tau=cfg.tau)


def make_optimizers(loss: TD3Loss, cfg: TD3Config) -> tuple[torch.optim.Adam, torch.optim.Adam]:
    """Adam for the actor and for the critics (targets are not optimised)."""
    actor_params = list(loss.actor_network_params.flatten_keys().values())
    critic_params = list(loss.qvalue_network_params.flatten_keys().values())
    return (
        torch.optim.Adam(actor_params, lr=cfg.actor_lr, weight_decay=cfg.weight_decay),
        torch.optim.Adam(critic_params, lr=cfg.critic_lr, weight_decay=cfg.weight_decay),
    )


def make_replay_buffer(cfg: TD3Config) -> TensorDictReplayBuffer:
    """Uniform replay in RAM (``LazyTensorStorage``) or on disk (``LazyMemmapStorage``)."""
    if cfg.memmap_dir:
        storage: Any = LazyMemmapStorage(cfg.buffer_size, scratch_dir=cfg.memmap_dir)
    else:
        storage = LazyTensorStorage(cfg.buffer_size)
    return TensorDictReplayBuffer(storage=storage, batch_size=cfg.batch_size)


def make_collector(
    env: EnvBase,
    policy: Callable,
    episodes: int,
    random_episodes: int,
    reset_each_batch: bool = False,
) -> Collector:
    """One env step (= ``env.batch_size`` single-step episodes) per batch; the first
    ``random_episodes`` episodes use uniformly random actions. ``reset_each_batch``: the
    batch's balls are drawn at its start (after the previous batch's update round) instead of
    right after the previous step, as a real world needs (``robot.world.RobotEnv``: the next
    ball is awaited after the updates, not observed before them)."""
    n = env.batch_size.numel()
    return Collector(
        env,
        policy,
        frames_per_batch=n,
        total_frames=episodes,
        init_random_frames=random_episodes,
        exploration_type=ExplorationType.RANDOM,
        auto_register_policy_transforms=False,
        reset_at_each_iter=reset_each_batch,
    )


def init_lazy(modules: list[nn.Module], td: TensorDictBase) -> None:
    """Run each module once on a fake TensorDict (materialises shapes, checks keys)."""
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        for m in modules:
            m(td.clone())


def td3_update(
    batch: TensorDictBase,
    loss: TD3Loss,
    actor_opt: torch.optim.Optimizer,
    critic_opt: torch.optim.Optimizer,
    target_update: SoftUpdate,
    update_actor: bool,
    actor_reg: float = 0.0,
) -> dict[str, float]:
    """One TD3 step: critic regression, and every ``policy_delay`` steps the actor and targets
    (the actor loss plus ``actor_reg`` times the mean squared pre-tanh output)."""
    q_loss, q_info = loss.value_loss(batch)
    critic_opt.zero_grad(set_to_none=True)
    q_loss.backward()
    critic_opt.step()
    out = {"loss_qvalue": float(q_loss.detach())}
    for key in ("pred_value", "target_value"):
        if key in q_info:
            out[key] = float(q_info[key].detach().float().mean())
    if update_actor:
        a_loss, _ = loss.actor_loss(batch)
        if actor_reg > 0:
            actor = loss.actor_network
            obs = batch.select(*actor.in_keys, strict=False)
            with loss.actor_network_params.to_module(actor):
                param = actor(obs).get("param")
            out["actor_reg"] = float(param.detach().pow(2).mean())
            a_loss = a_loss + actor_reg * param.pow(2).mean()
        actor_opt.zero_grad(set_to_none=True)
        a_loss.backward()
        actor_opt.step()
        target_update.step()
        out["loss_actor"] = float(a_loss.detach())
    return out
