"""The PyBullet world of section V-A: ITTF table and net, the arm from ``Arm.urdf()`` with its
racket disc, a 40 mm 2.7 g ball. One PyBullet client per simulator; the episodes of a batch
are played one after the other. Settings and measured facts: shared reference pybullet.md.

Ball flight: PyBullet integrates gravity; the drag of eq. (1) is applied every step with
``applyExternalForce`` (forces clear after each step); damping off; step ``sim.dt`` (1 ms
holds a 20 m/s racket contact without tunnelling). A spinning ball (a launch with ``spin``,
beyond the paper) keeps its spin as PyBullet's angular velocity of the ball; the Magnus
force of ``model.lift`` (:func:`ttrl.physics.dynamics.magnus_acceleration`) joins the drag
in the same external force, the spin decay (:func:`~ttrl.physics.dynamics.spin_rate`) is
an external torque ``I dw/dt``, and the analytic contacts are the friction contacts
(:func:`~ttrl.physics.dynamics.table_bounce_state`,
:func:`~ttrl.physics.dynamics.racket_bounce_spin`). A serve's bounces on the opponent's
half (``launch.pre_bounces``) do not count towards the end of play.

Contacts, ``contact`` setting:
- ``analytic`` (default): the ball's collisions are filtered out and contacts are found with
  ``getClosestPoints`` against the table, the racket link and the net; at a contact the
  instant is interpolated inside the step from the signed distances, the response is eq. (2)
  (table: ``diag(k_table)``; racket: ``racket_bounce`` with ``k_racket`` and the racket
  link's pose and velocity from PyBullet at that instant) and the ball's state is reset, as
  MPI's pam_mujoco does in MuJoCo. Later racket contacts are ignored.
- ``engine``: PyBullet's own response (restitution = product of the two bodies' values, the
  ball's is 1; ``contactERP = 0`` and ``contactProcessingThreshold = 0`` so the configured
  restitution holds; Coulomb friction instead of eq. (2)'s tangential factors).

The arm is driven kinematically along the motion of :mod:`ttrl.envs.tracking`
(``resetJointStatesMultiDof`` with positions and velocities; motors off).

Measurement hook: after :meth:`PyBulletSimulator.run`, ``contacts`` maps each hit row to its
:class:`RacketContact` (the ball's state before and after, the racket's frame and contact
point velocity), in both contact modes; ``experiments/fit_contact.py`` fits the torch
backend's racket law to the engine's contacts with it (:mod:`ttrl.envs.contact_fit`).
"""

from __future__ import annotations

import math
import os
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from functools import partial

import numpy as np
import pybullet as pb
import torch
from pybullet_utils.bullet_client import BulletClient

from ttrl.envs.config import EnvConfig
from ttrl.envs.launch import Launch
from ttrl.envs.outcome import Outcome, Termination
from ttrl.envs.tracking import ArmMotion
from ttrl.kinematics import Arm
from ttrl.physics import BallModel, dynamics, racket_bounce

_TABLE_THICKNESS = 0.04  # m, collision box of the table top
_CENTRE_PERIOD = 0.005  # s, racket centres kept for the proximity test
_MAX_SPIN = 1e4  # rad/s, PyBullet's cap on the ball's spin (a ball spins at most ~150 rad/s)
StepHook = Callable[[float], None]


def _quat_from_matrix(rot: np.ndarray) -> list[float]:
    """``[3, 3]`` -> PyBullet quaternion (x, y, z, w)."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(rot).as_quat().tolist()


@dataclass(frozen=True)
class RacketContact:
    """One racket-ball contact as the simulator resolved it (world frame, SI units, float64).

    ``analytic`` mode: the state at the interpolated contact instant and eq. (2)'s response.
    ``engine`` mode: the step boundaries around PyBullet's response, ``dt`` apart (the
    flight inside the step changes the velocity by at most ``(g + C_d |v|^2) dt``, 0.04 m/s
    at 15 m/s and 1 ms); ``time``/``pos`` are the end of the first step with a racket
    contact point, ``time_out``/``pos_out``/``vel_out``/``spin_out`` the end of the last one
    (``steps`` of them, so ``time_out = time + (steps - 1) dt``), ``centre``/``rot``/
    ``racket_vel``/``racket_ang_vel`` are the racket's as the solver saw it at the start of
    the first step. The ball flies on from ``(pos_out, vel_out)`` at ``time_out``.

    Attributes:
        time: contact instant since the launch [s] (engine: the end of the first step).
        pos: ball centre at the contact [m] (engine: at ``time``; where it met the racket).
        time_out, pos_out: when and where ``vel_out`` holds [s], [m] (analytic: ``time``,
            ``pos``; engine: the end of the last step with a racket contact point).
        vel_in, vel_out: ball velocity before and after [m/s].
        spin_in, spin_out: ball angular velocity before and after [rad/s] (the engine's
            own spin; analytic mode: the carried spin, zeros for a spinless ball).
        centre: racket centre [m]; rot: racket frame ``[3, 3]`` (z: the face normal).
        racket_vel: velocity of the racket point under the ball [m/s] (``v + w x r``).
        racket_ang_vel: racket angular velocity [rad/s].
        steps: physics steps with a racket contact point (engine), 1 (analytic).
    """

    time: float
    pos: np.ndarray
    vel_in: np.ndarray
    vel_out: np.ndarray
    spin_in: np.ndarray
    spin_out: np.ndarray
    centre: np.ndarray
    rot: np.ndarray
    racket_vel: np.ndarray
    racket_ang_vel: np.ndarray
    time_out: float
    pos_out: np.ndarray
    steps: int = 1


@dataclass
class _Result:
    """One episode's outcome as Python numbers (filled while simulating)."""

    hit: bool = False
    hit_time: float = 0.0
    hit_pos: tuple = (0.0, 0.0, 0.0)
    vel_in: tuple = (0.0, 0.0, 0.0)
    vel_out: tuple = (0.0, 0.0, 0.0)
    racket_vel: tuple = (0.0, 0.0, 0.0)
    passed_net: bool = False
    net_hit: bool = False
    net_height: float = 0.0
    landing: tuple = (0.0, 0.0)
    end_time: float = 0.0
    termination: int = int(Termination.MISSED)
    path: list = field(default_factory=list)
    states: list = field(default_factory=list)
    contact: RacketContact | None = None


class PyBulletSimulator:
    """The PyBullet backend (section V-A), CPU, one client per instance.

    Args:
        arm: the robot (its URDF is loaded).
        model: the true ball model.
        cfg: environment settings (``sim``, ``contact``, ``pybullet``).
        gui: open the GUI (default ``cfg.pybullet.gui``); one GUI per process.
    """

    name = "pybullet"

    def __init__(self, arm: Arm, model: BallModel, cfg: EnvConfig, gui: bool | None = None) -> None:
        self.arm = arm
        self.model = model
        self.cfg = cfg
        self.dt = cfg.sim.dt
        self.analytic = cfg.contact == "analytic"
        gui = cfg.pybullet.gui if gui is None else gui
        self.client = BulletClient(connection_mode=pb.GUI if gui else pb.DIRECT)
        self.kin: BulletClient | None = None
        self.visual_robot: int | None = None
        self._scenery = False
        self._reach = arm.reach()
        self._touch = arm.racket_radius + 0.5 * arm.racket_thickness + model.radius
        self._build()
        self._bind()
        if gui:
            self.client.configureDebugVisualizer(pb.COV_ENABLE_GUI, 0)
            self.enable_rendering()

    # ------------------------------------------------------------------ world
    def _load_arm(self, client: BulletClient) -> tuple[int, int, list[int]]:
        """Load ``arm.urdf()`` (fixed base at the arm's base pose, implicit cylinders) into
        ``client``; returns (body, racket link, revolute joints), motors off."""
        fd, path = tempfile.mkstemp(suffix=".urdf", prefix="ttrl_arm_")
        try:
            with os.fdopen(fd, "w") as f:
                f.write(self.arm.urdf())
            base_pos, base_rot = self.arm.base_pose
            body = client.loadURDF(
                path,
                base_pos.tolist(),
                _quat_from_matrix(base_rot.numpy()),
                useFixedBase=True,
                flags=pb.URDF_USE_IMPLICIT_CYLINDER,
            )
        finally:
            os.remove(path)
        info = [client.getJointInfo(body, j) for j in range(client.getNumJoints(body))]
        racket = [x[12].decode() for x in info].index("racket")
        joints = [x[0] for x in info if x[2] == pb.JOINT_REVOLUTE]
        if len(joints) != self.arm.n_joints:
            raise RuntimeError(f"URDF has {len(joints)} revolute joints, arm {self.arm.n_joints}")
        client.changeVisualShape(body, racket, rgbaColor=[0.8, 0.1, 0.1, 1.0])
        client.setJointMotorControlArray(
            body, joints, pb.VELOCITY_CONTROL, forces=[0.0] * len(joints)
        )
        return body, racket, joints

    def _build(self) -> None:
        """The physics world: table, net, ball; the arm (engine mode) or a kinematic racket.

        In ``analytic`` mode the ball never collides through the engine, so the arm's
        dynamics (most of a step's cost: 42k steps/s with it, 180k without, measured) are not
        needed: the URDF arm lives in a second, never-stepped client used for forward
        kinematics only, and the physics world holds a static copy of its racket disc that is
        moved onto the racket link's pose before each contact query.
        """
        c, m, table = self.client, self.model, self.model.table
        pcfg = self.cfg.pybullet
        c.resetSimulation()
        c.setGravity(0.0, 0.0, -m.gravity)
        c.setTimeStep(self.dt)
        # contactERP = 0: the default error reduction adds energy at impacts (pybullet.md).
        c.setPhysicsEngineParameter(
            numSolverIterations=pcfg.solver_iterations,
            contactERP=0.0,
            restitutionVelocityThreshold=0.0,
        )
        top = table.height
        half = [table.half_length, table.half_width, 0.5 * _TABLE_THICKNESS]
        self.table = c.createMultiBody(
            0.0,
            c.createCollisionShape(pb.GEOM_BOX, halfExtents=half),
            c.createVisualShape(pb.GEOM_BOX, halfExtents=half, rgbaColor=[0.05, 0.2, 0.45, 1]),
            [0.0, 0.0, top - 0.5 * _TABLE_THICKNESS],
        )
        net_half = [
            0.5 * self.cfg.sim.net_thickness,
            table.half_width + self.cfg.sim.net_overhang,
            0.5 * table.net_height,
        ]
        self.net = c.createMultiBody(
            0.0,
            c.createCollisionShape(pb.GEOM_BOX, halfExtents=net_half),
            c.createVisualShape(pb.GEOM_BOX, halfExtents=net_half, rgbaColor=[0.9, 0.9, 0.9, 0.6]),
            [0.0, 0.0, top + 0.5 * table.net_height],
        )
        # The ball: ITTF 40 mm, 2.7 g, hollow shell inertia 2/3 m r^2.
        r = m.radius
        self.ball = c.createMultiBody(
            m.mass,
            c.createCollisionShape(pb.GEOM_SPHERE, radius=r),
            c.createVisualShape(pb.GEOM_SPHERE, radius=r, rgbaColor=[1.0, 0.55, 0.0, 1]),
            [0.0, 0.0, 2.0],
        )
        inertia = 2.0 / 3.0 * m.mass * r * r
        c.changeDynamics(
            self.ball,
            -1,
            linearDamping=0.0,
            angularDamping=0.0,
            restitution=1.0,
            lateralFriction=1.0,
            rollingFriction=0.0,
            spinningFriction=0.0,
            localInertiaDiagonal=[inertia] * 3,
            contactProcessingThreshold=0.0,
        )
        if m.spinning or self.cfg.launch.spinning:
            # PyBullet caps a body's angular velocity at maxJointVelocity (100 rad/s by
            # default, measured: a 131 rad/s spin after a bounce came back as 100).
            c.changeDynamics(self.ball, -1, maxJointVelocity=_MAX_SPIN)
        if self.analytic:
            self.kin = BulletClient(connection_mode=pb.DIRECT)
            self.robot, self.racket, self.joints = self._load_arm(self.kin)
            rad, thick = self.arm.racket_radius, self.arm.racket_thickness
            self.racket_body = c.createMultiBody(
                0.0,
                c.createCollisionShape(pb.GEOM_CYLINDER, radius=rad, height=thick),
                c.createVisualShape(
                    pb.GEOM_CYLINDER, radius=rad, length=thick, rgbaColor=[0.8, 0.1, 0.1, 1.0]
                ),
                [0.0, 0.0, -1.0],
            )
            self.racket_link = -1
            for body in (self.table, self.net, self.racket_body):
                c.setCollisionFilterPair(self.ball, body, -1, -1, 0)
        else:
            self.robot, self.racket, self.joints = self._load_arm(c)
            self.racket_body, self.racket_link = self.robot, self.racket
            for link in [-1, *range(c.getNumJoints(self.robot))]:
                # The kinematic arm never pushes the table or the net.
                c.setCollisionFilterPair(self.robot, self.table, link, -1, 0)
                c.setCollisionFilterPair(self.robot, self.net, link, -1, 0)
            # Restitution is the product of both bodies' values; the ball's is 1 (pybullet.md).
            c.changeDynamics(
                self.table,
                -1,
                restitution=abs(m.k_table[2]),
                lateralFriction=pcfg.table_friction,
                contactProcessingThreshold=0.0,
            )
            c.changeDynamics(
                self.robot,
                self.racket,
                restitution=abs(m.k_racket[2]),
                lateralFriction=pcfg.racket_friction,
                contactProcessingThreshold=0.0,
            )
            c.changeDynamics(self.net, -1, restitution=0.1, contactProcessingThreshold=0.0)

    def enable_rendering(self) -> None:
        """Add what only a picture needs: table lines and legs, the floor, and (analytic
        mode) a visible copy of the arm that follows the motion; none of it touches the ball.
        Stepping gets slower (every body costs), so plain simulations leave it out."""
        if self._scenery:
            return
        self._scenery = True
        c, table = self.client, self.model.table
        top, line = table.height, 0.01
        for pos, ext in (
            ([0.0, table.half_width - line, top + 1e-3], [table.half_length, line, 1e-3]),
            ([0.0, -table.half_width + line, top + 1e-3], [table.half_length, line, 1e-3]),
            ([table.half_length - line, 0.0, top + 1e-3], [line, table.half_width, 1e-3]),
            ([-table.half_length + line, 0.0, top + 1e-3], [line, table.half_width, 1e-3]),
            ([0.0, 0.0, top + 1e-3], [table.half_length, 0.0015, 1e-3]),
        ):
            shape = c.createVisualShape(pb.GEOM_BOX, halfExtents=ext, rgbaColor=[1, 1, 1, 1])
            c.createMultiBody(0.0, -1, shape, pos)
        for sx in (-1, 1):
            for sy in (-1, 1):
                leg = [0.03, 0.03, 0.5 * (top - _TABLE_THICKNESS)]
                shape = c.createVisualShape(
                    pb.GEOM_BOX, halfExtents=leg, rgbaColor=[0.2, 0.2, 0.2, 1]
                )
                pos = [sx * (table.half_length - 0.2), sy * (table.half_width - 0.15), leg[2]]
                c.createMultiBody(0.0, -1, shape, pos)
        floor = c.createVisualShape(
            pb.GEOM_BOX, halfExtents=[4.0, 3.0, 0.001], rgbaColor=[0.55, 0.5, 0.45, 1]
        )
        c.createMultiBody(0.0, -1, floor, [0.0, 0.0, -0.001])
        if self.analytic:
            body, _, _ = self._load_arm(c)
            for link in [-1, *range(c.getNumJoints(body))]:
                for other in (self.ball, self.table, self.net, self.racket_body):
                    c.setCollisionFilterPair(body, other, link, -1, 0)
            self.visual_robot = body
            self._set_visual = partial(
                pb.resetJointStatesMultiDof, body, self.joints, physicsClientId=c._client
            )

    def close(self) -> None:
        """Disconnect the PyBullet clients."""
        for name in ("client", "kin"):
            client = getattr(self, name, None)
            if client is not None:
                try:
                    client.disconnect()
                except pb.error:  # already disconnected
                    pass
                setattr(self, name, None)

    def __del__(self) -> None:  # pragma: no cover - best effort
        try:
            self.close()
        except Exception:
            pass

    # ------------------------------------------------------------------ helpers
    def _bind(self) -> None:
        """Raw PyBullet calls bound to this client: BulletClient's attribute lookup costs more
        than a physics step of this small world."""
        cid = self.client._client
        self._step = partial(pb.stepSimulation, physicsClientId=cid)
        self._get_pose = partial(pb.getBasePositionAndOrientation, self.ball, physicsClientId=cid)
        self._get_vel = partial(pb.getBaseVelocity, self.ball, physicsClientId=cid)
        self._force = partial(pb.applyExternalForce, self.ball, -1, physicsClientId=cid)
        self._torque = partial(
            pb.applyExternalTorque, self.ball, -1, flags=pb.WORLD_FRAME, physicsClientId=cid
        )
        self._query = partial(pb.getClosestPoints, self.ball, physicsClientId=cid)
        self._contacts = partial(pb.getContactPoints, self.ball, physicsClientId=cid)
        arm_cid = self.kin._client if self.kin is not None else cid
        self._set_joints = partial(
            pb.resetJointStatesMultiDof, self.robot, self.joints, physicsClientId=arm_cid
        )
        self._link_pose = partial(
            pb.getLinkState,
            self.robot,
            self.racket,
            computeForwardKinematics=1,
            physicsClientId=arm_cid,
        )
        self._set_racket = partial(
            pb.resetBasePositionAndOrientation, self.racket_body, physicsClientId=cid
        )
        self._set_pose = partial(pb.resetBasePositionAndOrientation, self.ball, physicsClientId=cid)
        self._set_vel = partial(pb.resetBaseVelocity, self.ball, physicsClientId=cid)

    def _set_arm(self, q, qd) -> None:
        """Joint positions ``q`` and velocities ``qd`` [6] of the arm (and, analytic mode, the
        racket disc of the physics world moved onto the racket link)."""
        qs, qds = [[float(v)] for v in q], [[float(v)] for v in qd]
        self._set_joints(qs, targetVelocities=qds)
        if self.analytic:
            ls = self._link_pose()
            self._set_racket(ls[4], ls[5])
            if self.visual_robot is not None:
                self._set_visual(qs, targetVelocities=qds)

    def _acc(self, v: tuple[float, ...], w: tuple[float, ...] | None = None) -> tuple[float, ...]:
        """Eq. (1) acceleration at velocity ``v`` [m/s^2] (with the Magnus term of spin ``w``)."""
        m = self.model
        if w is None:
            return dynamics.acceleration(v[0], v[1], v[2], m.gravity, m.drag)
        return dynamics.spin_acceleration(*v, *w, m.gravity, m.drag, m.lift)

    def _reset_ball(self, pos, vel, spin=None) -> None:
        """Put the ball at state (pos, vel[, spin]) of the current time.

        PyBullet's integrator is semi-implicit Euler, whose velocity is best read as the
        velocity half a step earlier (leapfrog): we store ``v - a dt / 2`` and read back
        ``v_pb + a dt / 2``, which makes the flight second order (about 1e-5 m from RK4 over
        0.5 s instead of the 3.5 mm of plain use, pybullet.md); the spin likewise with its
        decay rate.
        """
        v = tuple(float(x) for x in vel)
        w = None if spin is None else tuple(float(x) for x in spin)
        a = self._acc(v, w)
        h = 0.5 * self.dt
        self._set_pose([float(x) for x in pos], (0.0, 0.0, 0.0, 1.0))
        omega = (0.0, 0.0, 0.0)
        if w is not None:
            dw = dynamics.spin_rate(*w, self.model.spin_decay)
            omega = (w[0] - h * dw[0], w[1] - h * dw[1], w[2] - h * dw[2])
        self._set_vel((v[0] - h * a[0], v[1] - h * a[1], v[2] - h * a[2]), omega)

    def _ball_state(self, spinning: bool = False) -> tuple[tuple[float, ...], ...]:
        """(position, velocity) of the ball at the current time (see :meth:`_reset_ball`),
        and its spin when ``spinning``."""
        pos = self._get_pose()[0]
        v, w = self._get_vel()
        h = 0.5 * self.dt
        if not spinning:
            a = self._acc(v)
            return pos, (v[0] + h * a[0], v[1] + h * a[1], v[2] + h * a[2])
        dw = dynamics.spin_rate(*w, self.model.spin_decay)
        w = (w[0] + h * dw[0], w[1] + h * dw[1], w[2] + h * dw[2])
        a = self._acc(v, w)
        return pos, (v[0] + h * a[0], v[1] + h * a[1], v[2] + h * a[2]), w

    def _closest(self, body: int, link: int, max_dist: float) -> float:
        """Signed ball-to-body distance [m] (negative: penetrating), ``inf`` beyond ``max_dist``."""
        pts = self._query(body, max_dist, -1, link)
        return min((p[8] for p in pts), default=math.inf)

    def racket_state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Racket link (centre [3], rotation [3, 3], linear velocity [3], angular velocity [3])
        in the world frame, from PyBullet's forward kinematics of the current joint state."""
        arm_client = self.kin if self.kin is not None else self.client
        ls = arm_client.getLinkState(
            self.robot, self.racket, computeLinkVelocity=1, computeForwardKinematics=1
        )
        rot = np.asarray(pb.getMatrixFromQuaternion(ls[5]), dtype=np.float64).reshape(3, 3)
        return (
            np.asarray(ls[4], dtype=np.float64),
            rot,
            np.asarray(ls[6], dtype=np.float64),
            np.asarray(ls[7], dtype=np.float64),
        )

    # ------------------------------------------------------------------ backend API
    def arm_until(self, launch: Launch) -> float:
        """Latest time since launch [s] at which :meth:`run` reads the arm motion: the
        incoming play's longest, ``sim.horizon``."""
        return self.cfg.sim.horizon

    def observe(self, launch: Launch, times: torch.Tensor) -> torch.Tensor:
        """True ball positions ``[N, M, 3]`` at ``times [N, M]`` since launch, from PyBullet."""
        n, m = times.shape
        out = np.zeros((n, m, 3))
        t_np = times.detach().cpu().double().numpy()
        q_rest = self.arm.home.numpy()
        self._resume = {}
        for i in range(n):
            pos0, vel0 = launch.pos[i].tolist(), launch.vel[i].tolist()
            res = self._simulate(
                pos0,
                vel0,
                None,
                q_rest,
                stop_time=float(t_np[i].max()) + self.dt,
                record=True,
                **_ball_extras(launch, i),
            )
            path = np.asarray(res.path)  # [K, 4] (t, x, y, z)
            for d in range(3):
                out[i, :, d] = np.interp(t_np[i], path[:, 0], path[:, 1 + d])
            # The stroke starts after the last frame: run() continues from the last step
            # before it instead of replaying the launch (PyBullet is deterministic here).
            k = int(math.floor(float(t_np[i].max()) / self.dt + 1e-9))
            if 0 < k < len(res.path) and res.states:
                self._resume[(tuple(pos0), tuple(vel0))] = (k, res.states[k])
        return torch.as_tensor(out, dtype=launch.pos.dtype, device=launch.pos.device)

    def run(
        self,
        launch: Launch,
        motion: ArmMotion,
        active: torch.Tensor,
        on_step: StepHook | None = None,
        record: bool = False,
    ) -> Outcome:
        """Play the episodes of ``active [N]`` rows one by one; the rest are MISSED.

        ``on_step(t)`` is called after every physics step (for video capture); with
        ``record`` the ball paths ``[K, 4]`` (t, x, y, z) are kept in ``self.paths``. Each hit
        row's :class:`RacketContact` is kept in ``self.contacts`` (row -> contact).
        """
        n = launch.pos.shape[0]
        dev = launch.pos.device
        out = Outcome.empty(n, device=dev)
        self.paths: dict[int, np.ndarray] = {}
        self.contacts: dict[int, RacketContact] = {}
        resume = getattr(self, "_resume", {})
        for i in active.nonzero().squeeze(-1).tolist():
            pos0, vel0 = launch.pos[i].tolist(), launch.vel[i].tolist()
            replay = record or on_step is not None  # recordings start at the launch
            start = None if replay else resume.get((tuple(pos0), tuple(vel0)))
            res = self._simulate(
                pos0,
                vel0,
                (motion, i),
                motion.q_rest[i].cpu().numpy(),
                stop_time=None,
                record=record,
                on_step=on_step,
                start=start,
                **_ball_extras(launch, i),
            )
            if record:
                self.paths[i] = np.asarray(res.path)
            if res.contact is not None:
                self.contacts[i] = res.contact
            out.hit[i] = res.hit
            out.hit_time[i] = res.hit_time
            out.hit_pos[i] = torch.tensor(res.hit_pos)
            out.ball_vel_in[i] = torch.tensor(res.vel_in)
            out.ball_vel_out[i] = torch.tensor(res.vel_out)
            out.racket_vel[i] = torch.tensor(res.racket_vel)
            out.passed_net[i] = res.passed_net
            out.net_hit[i] = res.net_hit
            out.net_height[i] = res.net_height
            out.landing_pos[i] = torch.tensor(res.landing)
            out.end_time[i] = res.end_time
            out.termination[i] = res.termination
            out.returned[i] = res.termination == int(Termination.RETURNED)
        return out

    # ------------------------------------------------------------------ one episode
    def _arm_track(self, motion: ArmMotion, row: int) -> _ArmGrid:
        """The motion of ``row`` on the step grid, plus racket centres every 5 ms for the
        cheap proximity test."""
        dt = self.dt
        t0 = max(0.0, math.floor((float(motion.start[row]) - dt) / dt) * dt)
        t1 = float(motion.end[row]) + dt
        k = max(1, int(math.ceil((t1 - t0) / dt)) + 1)
        dev = motion.start.device
        t = t0 + dt * torch.arange(k, dtype=torch.float64, device=dev)
        q, qd = motion.state_of(torch.full((k,), row, dtype=torch.long, device=dev), t)
        stride = max(1, int(round(_CENTRE_PERIOD / dt)))
        centres, _ = self.arm.fk_world(q[::stride])
        lev = self.arm.racket_levers().to(motion.max_speed)
        v_racket = float(motion.max_speed[row] @ lev)
        return _ArmGrid(
            t0, q.cpu().numpy(), qd.cpu().numpy(), stride, centres.cpu().numpy().tolist(), v_racket
        )

    def _arm_at(self, grid: _ArmGrid | None, t: float, q_rest: np.ndarray) -> None:
        """Put the arm at its state at time ``t`` (at rest outside the motion). Always reset:
        the unpowered arm would sag under gravity between steps."""
        if grid is not None:
            i = int(round((t - grid.t0) / self.dt))
            if 0 <= i < grid.q.shape[0]:
                self._set_arm(grid.q[i], grid.qd[i])
                return
        self._set_arm(q_rest, np.zeros_like(q_rest))

    def _racket_near(
        self,
        grid: _ArmGrid | None,
        rest_centre: list[float],
        t: float,
        pos: tuple[float, ...],
        speed: float,
    ) -> bool:
        """Whether the ball may touch the racket within this step (conservative)."""
        reach_ = self._touch + speed * self.dt + 0.005
        c = rest_centre
        if grid is not None:
            i = int(round((t - grid.t0) / self.dt))
            if 0 <= i < grid.q.shape[0]:
                j = min(int(round(i / grid.stride)), len(grid.centres) - 1)
                c = grid.centres[j]
                reach_ += grid.v_racket * (abs(i - j * grid.stride) + 1) * self.dt
        dx, dy, dz = pos[0] - c[0], pos[1] - c[1], pos[2] - c[2]
        return dx * dx + dy * dy + dz * dz <= reach_ * reach_

    def _simulate(
        self,
        pos0,
        vel0,
        motion_row,
        q_rest: np.ndarray,
        stop_time: float | None,
        record: bool = False,
        on_step: StepHook | None = None,
        start: tuple[int, tuple] | None = None,
        spin0=None,
        pre_bounces: int = 0,
    ) -> _Result:
        """One episode from the launch state; ``motion_row`` = (motion, row) or None (no
        stroke: observation only, until ``stop_time``, keeping the states on the path).
        ``start = (k, (pos, vel[, spin]))`` continues a flight recorded by :meth:`observe`
        at step k (free flight before the stroke, so nothing else is needed). ``spin0``:
        the launch spin [rad/s] (None: spinless); ``pre_bounces``: bounces on the
        opponent's half before the robot's (a serve's own-side bounce)."""
        m, dt = self.model, self.dt
        table, sim = m.table, self.cfg.sim
        r, zc = m.radius, m.contact_height
        hl, hw = table.half_length, table.half_width
        net_top = table.height + table.net_height
        net_reach = 0.5 * sim.net_thickness + r
        kx, ky, kz = m.k_table
        mass, drag = m.mass, m.drag
        grid = None
        rest_centre = self.arm.fk_world(torch.as_tensor(q_rest).unsqueeze(0))[0][0].tolist()
        if motion_row is not None:
            motion, row = motion_row
            if float(motion.end[row]) > float(motion.start[row]):
                grid = self._arm_track(motion, row)
        res = _Result()
        k = 0
        pos = tuple(float(x) for x in pos0)
        vel = tuple(float(x) for x in vel0)
        spinning = spin0 is not None
        spin = tuple(float(x) for x in spin0) if spinning else None
        lift, decay = m.lift, m.spin_decay
        torque_k = m.inertia * mass * r * r  # I = inertia m r^2
        if start is not None:
            k, state = start
            pos, vel = state[0], state[1]
            if spinning:
                spin = state[2]
        self._reset_ball(pos, vel, spin)
        self._arm_at(grid, k * dt, q_rest)
        keep_states = motion_row is None
        if record:
            res.path.append((k * dt, *pos))
            if keep_states:
                res.states.append((pos, vel, spin) if spinning else (pos, vel))
        n_bounce = 0
        table_contact_prev = racket_open = False
        spin_pre: tuple | None = None
        d_racket_prev = d_table_prev = math.inf
        horizon = sim.horizon if stop_time is None else stop_time
        engine_arm = not self.analytic and motion_row is not None
        t = k * dt
        while True:
            k += 1
            t = k * dt
            prev_pos, prev_vel = pos, vel
            if engine_arm:
                self._arm_at(grid, t - dt, q_rest)  # the solver sees the arm's velocities
                if not res.hit:  # the spin before a contact, for its record
                    spin_pre = spin if spinning else self._get_vel()[1]
            speed = math.sqrt(vel[0] * vel[0] + vel[1] * vel[1] + vel[2] * vel[2])
            # Eq. (1) without gravity (PyBullet's own), at the centre of mass.
            fx, fy, fz = dynamics.force_acceleration(vel[0], vel[1], vel[2], drag)
            if spinning:  # + the Magnus force; the spin decay as a torque
                mx, my, mz = dynamics.magnus_acceleration(*vel, *spin, lift)
                fx, fy, fz = fx + mx, fy + my, fz + mz
                if decay:
                    dw = dynamics.spin_rate(*spin, decay)
                    self._torque((torque_k * dw[0], torque_k * dw[1], torque_k * dw[2]))
            self._force((mass * fx, mass * fy, mass * fz), pos, pb.WORLD_FRAME)
            self._step()
            if spinning:
                pos, vel, spin = self._ball_state(True)
            else:
                pos, vel = self._ball_state()
            x, y, z = pos
            if self.analytic:
                # ---- table: eq. (2) with K_table at the interpolated instant
                if abs(x) <= hl + r and abs(y) <= hw + r and z - zc < 0.005 + abs(vel[2]) * dt:
                    d = self._closest(self.table, -1, 0.05)
                    if d <= 0.0 and vel[2] < 0:
                        frac = _fraction(d_table_prev, d, prev_pos[2] - zc)
                        p_c = _lerp(prev_pos, pos, frac)
                        v_c = _lerp(prev_vel, vel, frac)
                        t_c = t - (1.0 - frac) * dt
                        if res.hit:
                            self._land(res, p_c, t_c)
                            break
                        n_bounce += 1
                        if n_bounce >= 2 + pre_bounces:  # bounced twice on the robot's half
                            res.end_time = t_c
                            break
                        if spinning:
                            out = dynamics.table_bounce_state(*v_c, *spin, m)
                            vel, spin = out[:3], out[3:]
                        else:
                            vel = dynamics.table_bounce(v_c[0], v_c[1], v_c[2], kx, ky, kz)
                        rest = (1.0 - frac) * dt
                        pos = (
                            p_c[0] + rest * vel[0],
                            p_c[1] + rest * vel[1],
                            p_c[2] + rest * vel[2],
                        )
                        self._reset_ball(pos, vel, spin)
                        d = math.inf
                    d_table_prev = d
                else:
                    d_table_prev = math.inf
                # ---- racket: eq. (2) with the racket's pose and velocity at the instant
                if not res.hit and motion_row is not None:
                    if self._racket_near(grid, rest_centre, t, pos, speed):
                        self._arm_at(grid, t, q_rest)
                        d = self._closest(self.racket_body, self.racket_link, 0.1)
                        if d <= 0.0:
                            frac = _fraction(d_racket_prev, d, None)
                            pos, vel, spin = self._racket_hit(
                                res, motion_row, t, frac, prev_pos, pos, prev_vel, vel, spin
                            )
                            self._arm_at(grid, t, q_rest)
                            d = math.inf
                        d_racket_prev = d
                    else:
                        d_racket_prev = math.inf
                # ---- net, after the hit
                if res.hit and abs(pos[0]) <= net_reach + abs(vel[0]) * dt + 0.005:
                    if self._closest(self.net, -1, 0.02) <= 0.0:
                        self._net(res, pos, t, net_top)
                        break
            else:
                table_contact = touching = False
                first = not res.hit
                for cp in self._contacts():
                    body, link = cp[2], cp[4]
                    if body == self.table:
                        table_contact = True
                    elif body == self.robot and link == self.racket:
                        if not res.hit:
                            pre = partial(self._arm_at, grid, t - dt, q_rest)
                            self._engine_hit(res, t, prev_vel, pos, vel, spin_pre, pre)
                        touching = True
                    elif body == self.net and res.hit:
                        res.net_hit = True
                if touching and racket_open and not first:  # the contact goes on
                    self._engine_contact_goes_on(res, t, pos, vel, spin if spinning else None)
                racket_open = touching and (first or racket_open)
                if res.net_hit:
                    self._net(res, pos, t, net_top)
                    break
                if table_contact and not table_contact_prev:  # a new bounce
                    if res.hit:
                        self._land(res, pos, t)
                        break
                    n_bounce += 1
                    if n_bounce >= 2 + pre_bounces:
                        res.end_time = t
                        break
                table_contact_prev = table_contact
            if on_step is not None:
                if self.analytic:
                    self._arm_at(grid, t, q_rest)
                on_step(t)
            if record:
                res.path.append((t, *pos))
                if keep_states:
                    res.states.append((pos, vel, spin) if spinning else (pos, vel))
            x, y, z = pos
            # ---- crossing the net plane towards the opponent, after the hit
            if res.hit and prev_pos[0] < 0 <= x and not res.passed_net:
                frac = -prev_pos[0] / max(x - prev_pos[0], 1e-12)
                res.passed_net = True
                res.net_height = prev_pos[2] + frac * (z - prev_pos[2]) - net_top
            # ---- leaving through the table plane outside the footprint
            if z < zc and not (abs(x) <= hl and abs(y) <= hw):
                frac = (
                    (prev_pos[2] - zc) / max(prev_pos[2] - z, 1e-12) if prev_pos[2] >= zc else 1.0
                )
                p_x = _lerp(prev_pos, pos, frac)
                res.end_time = t - (1.0 - frac) * dt
                if res.hit:
                    res.landing = (p_x[0], p_x[1])
                    res.termination = int(Termination.OUT)
                break
            if stop_time is not None and t >= stop_time:
                break
            if res.hit and t - res.hit_time >= sim.post_hit_horizon:
                res.end_time = t
                res.termination = int(Termination.TIMEOUT)
                break
            if not res.hit and t >= horizon:
                res.end_time = t
                break
        if record and res.path[-1][0] != t:
            res.path.append((t, *pos))
        return res

    def _land(self, res: _Result, p, t: float) -> None:
        """The first bounce after the hit ends the episode (V-A)."""
        res.landing = (float(p[0]), float(p[1]))
        res.end_time = t
        res.termination = int(Termination.RETURNED if p[0] > 0 else Termination.ROBOT_SIDE)

    def _net(self, res: _Result, pos, t: float, net_top: float) -> None:
        """The ball touched the net after the hit: the episode ends (V-A)."""
        res.net_hit = True
        res.passed_net = False
        res.net_height = float(pos[2] - net_top)
        res.landing = (0.0, float(pos[1]))
        res.end_time = t
        res.termination = int(Termination.NET)

    def _racket_hit(
        self,
        res: _Result,
        motion_row,
        t: float,
        frac: float,
        prev_pos,
        pos,
        prev_vel,
        vel,
        spin=None,
    ) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...] | None]:
        """Eq. (2) at the interpolated contact instant (with ``spin``: the friction contact
        :func:`ttrl.physics.dynamics.racket_bounce_spin`); resets the ball, returns its new
        (position, velocity, spin or None) at the end of the step."""
        dt = self.dt
        t_c = t - (1.0 - frac) * dt
        p_c = np.asarray(_lerp(prev_pos, pos, frac))
        v_c = np.asarray(_lerp(prev_vel, vel, frac))
        motion, row = motion_row
        q, qd = motion.state_of(
            torch.tensor([row], device=motion.start.device),
            torch.tensor([t_c], dtype=torch.float64, device=motion.start.device),
        )
        self._set_arm(q[0].cpu().numpy(), qd[0].cpu().numpy())
        centre, rot, v_lin, w = self.racket_state()
        v_point = v_lin + np.cross(w, self._contact_point(p_c, centre, rot) - centre)
        spin_out = None
        if spin is None:
            out = racket_bounce(
                torch.tensor(v_c).unsqueeze(0),
                torch.tensor(v_point).unsqueeze(0),
                torch.tensor(rot).unsqueeze(0),
                self.model.k_racket,
            )[0].numpy()
        else:
            m = self.model
            vel_t, spin_t = dynamics.racket_bounce_spin(
                torch.tensor(v_c).unsqueeze(0),
                torch.tensor(spin, dtype=torch.float64).unsqueeze(0),
                torch.tensor(v_point).unsqueeze(0),
                torch.tensor(rot).unsqueeze(0),
                torch.tensor(m.k_racket, dtype=torch.float64),
                m.friction_inv("racket"),
                m.radius,
                m.inertia,
            )
            out, spin_out = vel_t[0].numpy(), tuple(spin_t[0].tolist())
        new_pos = p_c + (1.0 - frac) * dt * out
        self._reset_ball(new_pos, out, spin_out)
        res.hit, res.hit_time = True, t_c
        res.hit_pos, res.vel_in = tuple(p_c.tolist()), tuple(v_c.tolist())
        res.vel_out, res.racket_vel = tuple(out.tolist()), tuple(v_point.tolist())
        zero = np.zeros(3)
        res.contact = RacketContact(
            time=t_c,
            pos=p_c,
            vel_in=v_c,
            vel_out=np.asarray(out, dtype=np.float64),
            spin_in=zero if spin is None else np.asarray(spin, dtype=np.float64),
            spin_out=zero if spin_out is None else np.asarray(spin_out, dtype=np.float64),
            centre=centre,
            rot=rot,
            racket_vel=v_point,
            racket_ang_vel=w,
            time_out=t_c,
            pos_out=p_c,
        )
        return tuple(new_pos.tolist()), tuple(out.tolist()), spin_out

    def _engine_hit(
        self, res: _Result, t: float, prev_vel, pos, vel, spin_pre, arm_before: Callable[[], None]
    ) -> None:
        """Record PyBullet's own racket contact (engine mode) and its :class:`RacketContact`
        (``spin_pre``: the ball's spin before the step; ``arm_before()`` puts the arm back in
        its state at the start of the step, as the solver saw it)."""
        centre, rot, v_lin, w = self.racket_state()
        res.hit, res.hit_time = True, t
        res.hit_pos, res.vel_in = tuple(pos), tuple(prev_vel)
        res.vel_out = tuple(vel)
        res.racket_vel = tuple((v_lin + np.cross(w, np.asarray(pos) - centre)).tolist())
        arm_before()
        centre, rot, v_lin, w = self.racket_state()
        p = np.asarray(pos, dtype=np.float64)
        res.contact = RacketContact(
            time=t,
            pos=p,
            vel_in=np.asarray(prev_vel, dtype=np.float64),
            vel_out=np.asarray(vel, dtype=np.float64),
            spin_in=np.asarray(spin_pre if spin_pre is not None else (0.0,) * 3, dtype=np.float64),
            spin_out=np.asarray(self._get_vel()[1], dtype=np.float64),
            centre=centre,
            rot=rot,
            racket_vel=v_lin + np.cross(w, self._contact_point(p, centre, rot) - centre),
            racket_ang_vel=w,
            time_out=t,
            pos_out=p,
        )

    def _engine_contact_goes_on(self, res: _Result, t: float, pos, vel, spin) -> None:
        """A racket contact point in the step after the first one: the response is the
        state after this step (time ``t``, ball ``pos``, ``vel``, ``spin``)."""
        c = res.contact
        assert c is not None
        w = spin if spin is not None else self._get_vel()[1]
        res.contact = replace(
            c,
            time_out=t,
            pos_out=np.asarray(pos, dtype=np.float64),
            vel_out=np.asarray(vel, dtype=np.float64),
            spin_out=np.asarray(w, dtype=np.float64),
            steps=c.steps + 1,
        )

    def _contact_point(self, p: np.ndarray, centre: np.ndarray, rot: np.ndarray) -> np.ndarray:
        """The racket point under the ball centre ``p`` [m]: its projection on the face plane,
        clamped to the disc."""
        xy = (rot.T @ (p - centre))[:2]
        rho = float(np.linalg.norm(xy))
        if rho > self.arm.racket_radius:
            xy = xy * (self.arm.racket_radius / rho)
        return centre + rot[:, :2] @ xy


@dataclass
class _ArmGrid:
    """An episode's arm motion sampled on the physics steps (``q``, ``qd`` [K, 6] from ``t0``)
    and its racket centres every ``stride`` steps with a bound on the racket's speed."""

    t0: float
    q: np.ndarray
    qd: np.ndarray
    stride: int
    centres: list
    v_racket: float


def _ball_extras(launch: Launch, i: int) -> dict:
    """``_simulate``'s spin and pre-bounce arguments for launch row ``i``."""
    out: dict = {}
    if launch.spin is not None:
        out["spin0"] = launch.spin[i].tolist()
    if launch.pre_bounces is not None:
        out["pre_bounces"] = int(launch.pre_bounces[i])
    return out


def _lerp(a, b, s: float) -> tuple[float, float, float]:
    return a[0] + s * (b[0] - a[0]), a[1] + s * (b[1] - a[1]), a[2] + s * (b[2] - a[2])


def _fraction(d_prev: float, d_now: float, fallback_prev: float | None) -> float:
    """Fraction of the last step at which a signed distance crossed 0 (linear in time)."""
    if not math.isfinite(d_prev) and fallback_prev is not None:
        d_prev = fallback_prev
    if not math.isfinite(d_prev) or d_prev <= 0.0:
        return 0.0 if math.isfinite(d_prev) else 1.0
    return min(1.0, max(0.0, d_prev / (d_prev - d_now)))
