"""The world frame and the table geometry, defined once for the whole project.

World frame
-----------
- origin on the floor, under the centre of the table;
- x along the long side of the table, pointing towards the opponent
  (the robot stands at negative x);
- z up, y completes a right-handed frame (y = z x x);
- the table top is the plane z = 0.76 m, 2.74 m long (x) and 1.525 m wide (y);
- the net is the plane x = 0, 0.1525 m high above the table top.

Units are SI (m, s, m/s, kg) and angles are radians in code; configs may use
degrees where the paper does, and say so.

Orientation convention (used everywhere): roll-pitch-yaw ``rpy = (r, p, y)``
means ``R = Rz(y) @ Ry(p) @ Rx(r)`` (extrinsic x-y-z, like scipy's
``Rotation.from_euler("xyz", rpy)``).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

# ITTF dimensions (shared/reference/constants.md).
TABLE_HEIGHT = 0.76
TABLE_LENGTH = 2.74
TABLE_WIDTH = 1.525
NET_HEIGHT = 0.1525


@dataclass(frozen=True)
class Table:
    """Table geometry in the world frame.

    Attributes:
        height: z of the table top [m].
        length: extent along x [m], centred on x = 0.
        width: extent along y [m], centred on y = 0.
        net_height: height of the net above the table top [m].
    """

    height: float = TABLE_HEIGHT
    length: float = TABLE_LENGTH
    width: float = TABLE_WIDTH
    net_height: float = NET_HEIGHT

    @property
    def half_length(self) -> float:
        return 0.5 * self.length

    @property
    def half_width(self) -> float:
        return 0.5 * self.width

    def over_table(self, pos: torch.Tensor) -> torch.Tensor:
        """``pos [..., 3]`` -> bool ``[...]``: True where (x, y) lies inside the table footprint."""
        return (pos[..., 0].abs() <= self.half_length) & (pos[..., 1].abs() <= self.half_width)

    def robot_half(self, pos: torch.Tensor) -> torch.Tensor:
        """``pos [..., 3]`` -> bool ``[...]``: inside the footprint on the robot's side (x < 0)."""
        return self.over_table(pos) & (pos[..., 0] < 0)

    def opponent_half(self, pos: torch.Tensor) -> torch.Tensor:
        """``pos [..., 3]`` -> bool ``[...]``: inside the footprint, opponent's side (x > 0)."""
        return self.over_table(pos) & (pos[..., 0] > 0)


def rpy_to_matrix(rpy: torch.Tensor) -> torch.Tensor:
    """Roll-pitch-yaw ``[..., 3]`` (rad) -> rotations ``[..., 3, 3]``, R = Rz(y) Ry(p) Rx(r)."""
    # One cos and one sin call and one stack: at B = 1 the cost is the number of torch ops.
    cr, cp, cy = rpy.cos().unbind(-1)
    sr, sp, sy = rpy.sin().unbind(-1)
    spr, spc = sp * sr, sp * cr
    entries = [
        cy * cp, cy * spr - sy * cr, cy * spc + sy * sr,
        sy * cp, sy * spr + cy * cr, sy * spc - cy * sr,
        -sp, cp * sr, cp * cr,
    ]  # fmt: skip
    return torch.stack(entries, -1).unflatten(-1, (3, 3))


def matrix_to_rpy(rot: torch.Tensor) -> torch.Tensor:
    """Rotations ``[..., 3, 3]`` -> roll-pitch-yaw ``[..., 3]`` (rad), pitch in [-pi/2, pi/2].

    At gimbal lock (pitch = +-pi/2, only roll -+ yaw is defined) roll is set to 0 and
    the yaw carries the whole rotation about z, so ``rpy_to_matrix`` gives ``rot`` back.
    """
    r = rot
    cos_p = torch.hypot(r[..., 0, 0], r[..., 1, 0])
    pitch = torch.atan2(-r[..., 2, 0], cos_p)
    locked = cos_p < 1e-9
    roll = torch.where(locked, torch.zeros_like(cos_p), torch.atan2(r[..., 2, 1], r[..., 2, 2]))
    yaw = torch.where(
        locked, torch.atan2(-r[..., 0, 1], r[..., 1, 1]), torch.atan2(r[..., 1, 0], r[..., 0, 0])
    )
    return torch.stack([roll, pitch, yaw], -1)
