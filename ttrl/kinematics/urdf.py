"""One URDF string from a standard-DH table: the file PyBullet and pytorch-kinematics load.

Link i's frame is DH frame i-1 turned by ``Rz(q_i + theta_offset_i)``; joint i's
origin in link i-1 is ``Tz(d_{i-1}) Tx(a_{i-1}) Rx(alpha_{i-1}) Rz(theta_offset_i)``
(identity row for i = 1), axis z. The ``racket`` link hangs on a fixed joint
``Tz(d_n) Tx(a_n) Rx(alpha_n) @ racket_offset``: origin at the racket centre, z = racket normal.
Geometry is deliberately simple: a cylinder along each DH segment (d along z, then
a along x), a motor housing at each joint, a thin disc for the racket.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from ttrl.kinematics.dh import DHRow, row_tail

# Not from the paper: PyBullet drives the arm kinematically (resetJointState), so
# masses and efforts only have to be plausible (aluminium links, Eyoubot-class motors).
_EFFORT_NM = 50.0
_LINK_DENSITY_KG_M = 2.0  # mass per metre of link tube
_MIN_MASS_KG = 0.3


def rz(theta: float) -> np.ndarray:
    """``[4, 4]`` rotation about z by ``theta`` [rad]."""
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])


def joint_origins(dh: Sequence[DHRow], tool: np.ndarray) -> list[np.ndarray]:
    """The n revolute-joint origins (each in its parent link's frame), then the racket
    joint's, ``[4, 4]`` each."""
    out = []
    prev = np.eye(4)
    for row in dh:
        out.append(prev @ rz(row.theta_offset))
        prev = row_tail(row).numpy()
    out.append(prev @ tool)
    return out


def matrix_to_rpy_np(rot: np.ndarray) -> tuple[float, float, float]:
    """``[3, 3]`` -> URDF rpy (R = Rz(y) Ry(p) Rx(r)); at pitch = +-pi/2 roll is set to 0."""
    cp = math.hypot(rot[0, 0], rot[1, 0])
    pitch = math.atan2(-rot[2, 0], cp)
    if cp < 1e-12:
        return 0.0, pitch, math.atan2(-rot[0, 1], rot[1, 1])
    return math.atan2(rot[2, 1], rot[2, 2]), pitch, math.atan2(rot[1, 0], rot[0, 0])


def _num(x: float) -> str:
    return "0" if abs(x) < 1e-15 else repr(float(x))


def _vec(v: Sequence[float]) -> str:
    return " ".join(_num(x) for x in v)


def _origin(t: np.ndarray) -> str:
    return f'<origin xyz="{_vec(t[:3, 3])}" rpy="{_vec(matrix_to_rpy_np(t[:3, :3]))}"/>'


def _cylinder(xyz: Sequence[float], rpy: Sequence[float], radius: float, length: float) -> str:
    geom = f'<geometry><cylinder radius="{_num(radius)}" length="{_num(length)}"/></geometry>'
    o = f'<origin xyz="{_vec(xyz)}" rpy="{_vec(rpy)}"/>'
    return f"<visual>{o}{geom}</visual><collision>{o}{geom}</collision>"


def _inertial(mass: float, com: Sequence[float], radius: float, length: float) -> str:
    # Solid cylinder about its own axes; good enough for a kinematically driven arm.
    ixx = mass * (3 * radius**2 + length**2) / 12.0
    izz = 0.5 * mass * radius**2
    return (
        f'<inertial><origin xyz="{_vec(com)}" rpy="0 0 0"/><mass value="{_num(mass)}"/>'
        f'<inertia ixx="{_num(ixx)}" ixy="0" ixz="0" iyy="{_num(ixx)}" iyz="0" izz="{_num(izz)}"/>'
        "</inertial>"
    )


def build_urdf(
    dh: Sequence[DHRow],
    position_limits: np.ndarray,
    velocity_limits: np.ndarray,
    tool: np.ndarray,
    joint_names: Sequence[str],
    racket_radius: float,
    racket_thickness: float,
    link_radius: float,
    name: str = "ttrl_arm",
) -> str:
    """URDF text of the arm.

    Args:
        dh: the n DH rows (rad, m).
        position_limits: ``[n, 2]`` lower/upper joint limits [rad].
        velocity_limits: ``[n]`` [rad/s].
        tool: ``[4, 4]`` racket frame in DH frame n.
        joint_names: n names; links are ``link_1 .. link_n``, root ``base_link``, tip ``racket``.
        racket_radius, racket_thickness: the racket disc [m].
        link_radius: radius of the link cylinders [m].
    """
    origins = joint_origins(dh, tool)
    r = link_radius
    parts = [f'<robot name="{name}">']
    base_geom = _cylinder((0, 0, -0.05), (0, 0, 0), 1.6 * r, 0.1)
    parts.append(
        f'<link name="base_link">{base_geom}{_inertial(5.0, (0, 0, -0.05), 1.6 * r, 0.1)}</link>'
    )
    parent = "base_link"
    for i, row in enumerate(dh):
        link = f"link_{i + 1}"
        geoms = [_cylinder((0, 0, 0), (0, 0, 0), 1.25 * r, 2.5 * r)]  # motor housing on the axis
        length = abs(row.d) + abs(row.a)
        if abs(row.d) > 1e-9:
            geoms.append(_cylinder((0, 0, row.d / 2), (0, 0, 0), r, abs(row.d)))
        if abs(row.a) > 1e-9:
            geoms.append(_cylinder((row.a / 2, 0, row.d), (0, math.pi / 2, 0), r, abs(row.a)))
        mass = max(_MIN_MASS_KG, _LINK_DENSITY_KG_M * length)
        com = (row.a / 2, 0.0, row.d / 2)
        inertial = _inertial(mass, com, r, max(length, 2.5 * r))
        parts.append(f'<link name="{link}">{"".join(geoms)}{inertial}</link>')
        lo, hi = (float(v) for v in position_limits[i])
        parts.append(
            f'<joint name="{joint_names[i]}" type="revolute"><parent link="{parent}"/>'
            f'<child link="{link}"/>{_origin(origins[i])}<axis xyz="0 0 1"/>'
            f'<limit lower="{_num(lo)}" upper="{_num(hi)}" '
            f'velocity="{_num(float(velocity_limits[i]))}" effort="{_num(_EFFORT_NM)}"/></joint>'
        )
        parent = link
    disc = _cylinder((0, 0, 0), (0, 0, 0), racket_radius, racket_thickness)
    inertial = _inertial(0.15, (0, 0, 0), racket_radius, racket_thickness)
    parts.append(f'<link name="racket">{disc}{inertial}</link>')
    parts.append(
        f'<joint name="racket_joint" type="fixed"><parent link="{parent}"/>'
        f'<child link="racket"/>{_origin(origins[-1])}</joint>'
    )
    parts.append("</robot>")
    return "\n".join(parts) + "\n"
