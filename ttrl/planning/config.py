"""Planner settings (section III-D). The defaults are the paper's values."""

from __future__ import annotations

from dataclasses import dataclass, field

from ttrl.frames import Table


@dataclass
class PlannerConfig:
    """Settings of :func:`ttrl.planning.plan_swing`.

    Attributes:
        min_hit_height: minimum height of the hitting position p_h above the
            table top [m]; the paper's 15 cm (III-D), applied everywhere, not
            only over the table.
        max_reach: maximum distance of p_h from the base origin [m]; the
            paper's 95 cm (III-D), which leaves room for the deceleration after
            the hit.
        weights: diagonal of W in eq. (5), linear rows first. The paper gives
            no values; the linear velocity is what hits the ball, so the
            angular rows (target 0) are weighted less.
        min_hit_time: smallest accepted T_h [s]; shorter swings are refused
            (a 1 s^-1 quintic scale keeps accelerations finite).
        max_hit_time: largest accepted T_h [s].
        max_sigma: plans needing a larger time-scaling factor are refused
            (``inf``: never refused for that reason, as in the paper).
        table_clearance: the racket centre stays this far above the table
            top while over the table footprint grown by the racket radius [m];
            10 cm = the racket radius (a tilted disc's rim is up to one radius
            below its centre) plus 2.5 cm.
        link_clearance: the wrist centre stays this far above the table top
            while over the footprint [m].
        base_radius: radius of the keep-out cylinder around joint 1's axis
            (the base column and shoulder motor) for the racket and wrist [m];
            the racket radius is added for the racket centre.
        base_height: height of that cylinder above the base origin [m].
        check_rate: rate of the Cartesian swept-trajectory checks [Hz]; the
            checks add a margin equal to the largest distance the racket can
            travel between two checks, so they hold for the continuous motion.
        ik_max_iters: iteration cap of the hit-pose IK (eq. 4).
        ik_retries: IK starts tried (home, then random ones) when the warm start fails.
        ik_restart_iters: LM updates per retry start; on hitting actions 15 rescues as many
            rows as 50 at three quarters of the IK time (``benchmarks/bench_planning.py``).
        table: the table the clearance checks use (world frame).
        safe: False gives the paper's "Model-based (no safety)" planner: no
            hit-position checks, no velocity time scaling, and none of the checks beyond
            the paper (joint position limits over the motion, table and base clearance):
            the plan is executed as it is. NEVER use it on hardware; ``robot/`` refuses
            such plans.
    """

    min_hit_height: float = 0.15
    max_reach: float = 0.95
    weights: tuple[float, ...] = field(default=(1.0, 1.0, 1.0, 0.1, 0.1, 0.1))
    min_hit_time: float = 0.05
    max_hit_time: float = 3.0
    max_sigma: float = float("inf")
    table_clearance: float = 0.10
    link_clearance: float = 0.05
    base_radius: float = 0.12
    base_height: float = 0.30
    check_rate: float = 500.0
    ik_max_iters: int = 50
    ik_retries: int = 8
    ik_restart_iters: int = 15
    safe: bool = True
    table: Table = field(default_factory=Table)

    def __post_init__(self) -> None:
        if len(self.weights) != 6 or any(w <= 0 for w in self.weights):
            raise ValueError(f"weights must be 6 positive numbers, got {self.weights}")
        for name in ("max_reach", "min_hit_time", "max_hit_time", "check_rate", "max_sigma"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.max_sigma < 1:
            raise ValueError(f"max_sigma must be >= 1, got {self.max_sigma}")
        if self.min_hit_time >= self.max_hit_time:
            raise ValueError("min_hit_time must be < max_hit_time")
        for name in ("table_clearance", "link_clearance", "base_radius", "base_height"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        for name in ("ik_max_iters", "ik_retries", "ik_restart_iters"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ValueError(f"{name} must be an int >= 0, got {value!r}")
