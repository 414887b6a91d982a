"""The agent configs (schemas of the ``agent`` config group, one per kind): every key of
``conf/agent/*.yaml``, its default, unit and type. A kind's YAML files select its schema
(``defaults: [base_<kind>, _self_]``, registered by :mod:`ttrl.training.store` from
:mod:`ttrl.agents.registry`) and override values; the kind's builder
(``ModelBasedConfig.from_mapping``, ``PureRLConfig.from_mapping``,
``HybridRLConfig.from_mapping``) turns one into its settings (degrees to radians, the
arm's home orientation). Angles in deg where a key says ``_deg``, else SI units.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any


@dataclass
class PredictionSettings:
    """The model-based agent's hitting-point search (III-B)."""

    horizon: float = 1.5  # s, T_pred
    dt: float = 0.005  # s, sample period: the resolution of T_h


@dataclass
class TimingSettings:
    """``ttrl.agents.model_based.TimingConfig`` (chosen on validation balls, seed 7)."""

    aware: bool = True  # false: the paper's agent (closest point whatever the time scaling)
    candidates: int = 1  # hitting times planned per ball (more: no gain on validation) ...
    window: list[float] = field(default_factory=lambda: [0.0, 0.0])  # ... over this range of
    # the paper's T_h (fraction)
    flight_times: list[float] = field(default_factory=lambda: [0.6, 0.5, 0.4])  # s, T_tgt
    # tried per hitting time, the preferred first
    aim_offsets: list[Any] = field(  # m, landing points tried (target first)
        default_factory=lambda: [[0.0, 0.0], [0.0, 0.3], [0.0, -0.3]]
    )
    tangential_speed: float = 2.0  # m/s, largest racket velocity along the face added to eq. 3's
    tangential_levels: int = 4  # refinements of its 5 x 5 grid search
    bisect_steps: int = 14  # resolution of a shortened T_h: T_h / 2^14 (~0.03 ms)


@dataclass
class RacketSettings:
    """Eq. (3)'s bounds (the paper's are not published; ours). Orientation as facing angles
    (elevation, azimuth, spin) relative to R_face (ttrl/agents/racket.py); ``face_rpy_deg:
    home``: the arm's home racket frame (normal towards +x), else 3 angles [deg]."""

    face_rpy_deg: Any = "home"
    angle_low_deg: list[float] = field(default_factory=lambda: [-30.0, -60.0, -30.0])  # phi_m
    angle_high_deg: list[float] = field(default_factory=lambda: [60.0, 60.0, 30.0])  # phi_M
    vel_low: list[float] = field(default_factory=lambda: [-1.0, -1.5, -1.0])  # v_m, world frame
    vel_high: list[float] = field(default_factory=lambda: [3.0, 1.5, 2.0])  # v_M
    vel_reg: float = 1.0e-4  # weight of |v|^2: the slowest racket among eq. 3's equal minimisers
    spin_reg: float = 1.0e-4  # weight of spin^2 (rad^2)
    max_iter: int = 30  # Levenberg-Marquardt iterations


@dataclass
class ModelBasedSettings:
    """The model-based agent (section III-B; :mod:`ttrl.agents.model_based`): the schema of
    ``conf/agent/model_based*.yaml``.

    Attributes:
        name, kind, description: the agent's name (its runs' folder), ``model_based``, a line.
        target_flight_time: T_tgt of phi_bvp [s] (the paper gives none): 0.55-0.65 return
            most balls on the paper arm (0.45 and 0.75 clearly fewer).
        spin_candidates_deg: blade spins about the normal tried after eq. (3) (beyond the
            paper): eq. (3) cannot see the spin of a frictionless racket, the agent keeps the
            one needing the shortest swing [deg].
        world_model: the agent's internal ball model (prediction, phi_bvp, K_r), a
            conf/world_model/ file composed by the YAML's defaults (identified from observed
            simulated balls by experiments/identify.py); None: the env's predictor (the
            simulator's own ball, an idealised agent).
        ball_model: BallModel overrides on top of the world model.
        prediction, timing, racket: see their classes.
        env_overrides: merged into the env config for this agent (e.g. the no-safety planner).
    """

    name: str = "model_based"
    kind: str = "model_based"
    description: str = ""
    target_flight_time: float = 0.6
    spin_candidates_deg: list[float] = field(
        default_factory=lambda: [float(v) for v in range(-90, 91, 15)]
    )
    world_model: dict[str, Any] | None = None
    ball_model: dict[str, Any] | None = None
    prediction: PredictionSettings = field(default_factory=PredictionSettings)
    timing: TimingSettings = field(default_factory=TimingSettings)
    racket: RacketSettings = field(default_factory=RacketSettings)
    env_overrides: dict[str, Any] = field(default_factory=dict)


@dataclass
class OrientationSettings:
    """The learning agents' racket orientation: facing angles relative to R_face
    (ttrl/agents/racket.py), magnitudes learned, signs forced (III-C-1)."""

    face_rpy_deg: Any = "home"
    magnitude_low_deg: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])  # elevation,
    magnitude_high_deg: list[float] = field(default_factory=lambda: [40.0, 30.0, 45.0])  # azimuth,
    # spin; III-C-1: signs forced to face the target
    signs: list[str] = field(default_factory=lambda: ["positive", "target_y", "-target_y"])


@dataclass
class ObservationSettings:
    """``(x - center) / scale`` of the policy's state."""

    center: list[float] = field(default_factory=list)
    scale: list[float] = field(default_factory=list)


def _pure_rl_observation() -> ObservationSettings:
    # Mean and spread of 500 launches of the default world:
    #   b_init x, y, z, bdot_init x, y, z, b_tgt x, y
    return ObservationSettings(
        center=[0.93, 0.0, 1.12, -4.5, 0.0, 1.0, 0.69, 0.0],
        scale=[0.10, 0.20, 0.06, 0.65, 0.85, 0.40, 0.23, 0.32],
    )


@dataclass
class PureRLAction:
    """Pure RL's action boxes, world frame: each policy output mapped affinely onto its box."""

    pos_low: list[float] = field(default_factory=lambda: [-1.30, -0.75, 0.92])  # m, p_h box;
    pos_high: list[float] = field(default_factory=lambda: [-0.80, 0.75, 1.20])  # covers the
    # predicted hits of the launch distribution, >= 15 cm above the table (III-D)
    time_range: list[float] = field(default_factory=lambda: [0.35, 0.95])  # s, T_h (predicted
    # hits: 0.39-0.89)
    vel_low: list[float] = field(default_factory=lambda: [0.0, -1.0, -0.5])  # m/s, v_h box
    vel_high: list[float] = field(default_factory=lambda: [2.5, 1.0, 1.5])
    orientation: OrientationSettings = field(default_factory=OrientationSettings)


@dataclass
class PureRLSettings:
    """The Pure RL agent (section III-C-1; :mod:`ttrl.agents.pure_rl`), trained with TD3: the
    schema of ``conf/agent/pure_rl.yaml``. State b_init [m], bdot_init [m/s] (estimated from
    the 7 observations), b_tgt [m]: R^8. Action: policy output in [-1, 1]^10 = [p_h (3),
    |phi_h| (3), v_h (3), T_h (1)].

    Attributes:
        td3: overrides of ``ttrl.training.td3.TD3Config`` (which holds every default).
        env_overrides: merged into the env config for this agent.
    """

    name: str = "pure_rl"
    kind: str = "pure_rl"
    description: str = ""
    observation: ObservationSettings = field(default_factory=_pure_rl_observation)
    action: PureRLAction = field(default_factory=PureRLAction)
    td3: dict[str, Any] = field(default_factory=dict)
    env_overrides: dict[str, Any] = field(default_factory=dict)


@dataclass
class HybridObservationSettings(ObservationSettings):
    """The hybrid's state normalisation and, beyond the paper, what it sees of the model-based
    action (residual policy learning conditions the residual on the base action).

    Attributes:
        prior: the state also holds the model-based action (the one it offsets with
            ``action.prior.kind: model_based``; with ``box`` the config must compose the
            model-based agent as ``action.prior.agent``): its roll-pitch-yaw [rad], v_h [m/s]
            and T_h minus the predicted T_h [s] (7 entries, ``(x - prior_center) /
            prior_scale``), and its swing's timing outcome one-hot
            (``ttrl.agents.model_based.OUTCOMES`` full_speed, slowed, slowed_eq3, late): R^20
            with the target. False (the default): the paper's state.
        prior_center, prior_scale: normalisation of the 7 prior entries.
    """

    prior: bool = False
    # Mean and spread of the model-based action on 500 launches of the default world
    # (random targets): rpy x, y, z, v_h x, y, z, T_h - predicted T_h.
    prior_center: list[float] = field(
        default_factory=lambda: [1.12, 0.10, 1.48, 1.36, -0.47, 0.37, -0.02]
    )
    prior_scale: list[float] = field(
        default_factory=lambda: [0.29, 0.64, 0.34, 0.38, 0.68, 0.88, 0.08]
    )


def _hybrid_rl_observation() -> HybridObservationSettings:
    # Mean and spread of 500 launches of the default world:
    #   p_h x, y, z, T_h, bdot_h x, y, z, b_tgt x, y
    return HybridObservationSettings(
        center=[-1.05, 0.0, 1.0, 0.57, -2.3, 0.0, 0.5, 0.69, 0.0],
        scale=[0.06, 0.35, 0.05, 0.10, 0.35, 0.45, 0.63, 0.23, 0.32],
    )


@dataclass
class PriorSettings:
    """What the hybrid's action is an offset on: ``box`` (the paper) or ``model_based`` (the
    whole model-based action, beyond the paper; ``agent`` is that agent's config)."""

    kind: str = "box"
    vel_offset: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])  # m/s, half-widths
    rpy_offset_deg: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])  # deg
    agent: Any = None


@dataclass
class HybridRLAction:
    """Hybrid RL's action: ``[Delta p_h (3), |phi_h| (3), v_h (3), Delta T_h (1)]`` mapped to
    the world HitAction ``[p_h + Delta p_h, phi_h, v_h, T_h + Delta T_h]``."""

    dpos_limit: list[float] = field(default_factory=lambda: [0.10, 0.10, 0.10])  # m, Delta p_h
    # in +-10 cm per axis (III-C-2)
    # s, Delta T_h. The paper writes "[50, 150] ms"; taken literally (always 50-150 ms late) the
    # racket would reach the predicted point after the ball has passed it in our simulator,
    # where the predicted T_h is already the time the ball is there, so the default is a
    # window of the same 100 ms width centred on the prediction. [0.05, 0.15] is the literal
    # paper range (+experiment=hybrid_rl_paper_dt).
    dtime_range: list[float] = field(default_factory=lambda: [-0.05, 0.05])
    vel_low: list[float] = field(default_factory=lambda: [0.0, -1.0, -0.5])  # m/s, v_h box,
    vel_high: list[float] = field(default_factory=lambda: [2.5, 1.0, 1.5])  # world frame
    # (model-based hits: x 1.0-1.9, |y| < 0.6, z 0.2-1.5)
    orientation: OrientationSettings = field(default_factory=OrientationSettings)
    prior: PriorSettings = field(default_factory=PriorSettings)


@dataclass
class HybridRLSettings:
    """The Hybrid RL agent (section III-C-2; :mod:`ttrl.agents.hybrid_rl`), trained with TD3:
    the schema of ``conf/agent/hybrid_rl*.yaml``. State: the model-based prediction (p_h [m],
    T_h [s], bdot_h [m/s]) and, with random targets, b_tgt [m]: R^9 (R^7 without it).

    Attributes:
        td3: overrides of ``ttrl.training.td3.TD3Config`` (which holds every default, chosen
            for this agent on validation runs, experiments/tune_rl.py).
        world_model: the ball model of the agent's hitting-point prediction (``pred_*``), a
            conf/world_model/ file composed by the YAML's defaults (``- /world_model@world_model:
            identified``, which conf/agent/hybrid_rl.yaml selects); None: the env's predictor
            (``env.predictor_ball``, the simulator's own ball: an idealised agent).
        env_overrides: merged into the env config for this agent.
    """

    name: str = "hybrid_rl"
    kind: str = "hybrid_rl"
    description: str = ""
    world_model: dict[str, Any] | None = None
    observation: HybridObservationSettings = field(default_factory=_hybrid_rl_observation)
    action: HybridRLAction = field(default_factory=HybridRLAction)
    td3: dict[str, Any] = field(default_factory=dict)
    env_overrides: dict[str, Any] = field(default_factory=dict)
