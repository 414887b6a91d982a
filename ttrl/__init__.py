"""ttrl: safe table-tennis swing strokes for a low-cost 6-DoF arm.

The pipeline, one sub-package per stage (imports point down only): ``frames``, ``config``
and ``numerics`` on the ground floor; ``physics`` (ball) and ``kinematics`` (arm);
``planning`` (safe swing) and ``vision`` (how the ball is seen); ``agents`` and ``envs``
side by side, neither importing the other; ``training`` above both. ``robot/`` (outside
this package) deploys the same pipeline on hardware.

The world frame used everywhere is documented in :mod:`ttrl.frames`. Importing ``ttrl``
registers the gymnasium id ``ttrl/TableTennis-v0`` (:mod:`ttrl.envs.gym`).
"""

from __future__ import annotations

__version__ = "0.1.0"

GYM_ENV_ID = "ttrl/TableTennis-v0"


def register_gym(env_id: str = GYM_ENV_ID) -> None:
    """Register ``env_id`` (``ttrl.envs.gym.TableTennisGymEnv``) with gymnasium once; the
    env's module is imported only by ``gymnasium.make``. ``import ttrl`` calls it."""
    import gymnasium

    if env_id not in gymnasium.registry:
        gymnasium.register(id=env_id, entry_point="ttrl.envs.gym:TableTennisGymEnv")


register_gym()
