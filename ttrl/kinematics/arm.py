"""The robot arm: one DH table -> URDF, float64 pytorch-kinematics chain, FK, Jacobian.

Frames: the arm's BASE frame is DH frame 0 (origin at the base, z along joint 1's
axis); :attr:`Arm.base_pose` places it in the world frame of :mod:`ttrl.frames`.
The RACKET frame has its origin at the racket centre and z along the racket normal
(DH frame n times ``racket_offset``). Angles in rad, lengths in m, in code.

FK and Jacobian have one reference (pytorch-kinematics) and one fast path (the numba kernel
of :mod:`ttrl.kinematics._fast`, CPU without autograd); IK is :mod:`ttrl.kinematics.ik`.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import pytorch_kinematics as pk
import torch

from ttrl.config import structured
from ttrl.frames import rpy_to_matrix
from ttrl.kinematics import _fast
from ttrl.kinematics.config import RobotConfig
from ttrl.kinematics.dh import DHRow, dh_lever_bounds, positive, row_tail
from ttrl.kinematics.urdf import build_urdf, joint_origins
from ttrl.numerics import fast_paths_enabled, use_fast
from ttrl.numerics.xp import TORCH

_ConstKey = tuple[torch.dtype, str]
_TWO_PI = 2.0 * math.pi


def _pose_fields(cfg: Any, field: str) -> tuple[list[float], list[float]]:
    """``{position: [3], rpy_deg: [3]}`` (a PoseConfig's fields) -> (position [m], rpy [rad])."""
    pos = _floats(cfg["position"], f"{field}.position", 3)
    rpy = _floats(cfg["rpy_deg"], f"{field}.rpy_deg", 3)
    return pos, [math.radians(v) for v in rpy]


def _floats(value: Any, field: str, n: int | None = None) -> list[float]:
    if isinstance(value, str | bytes) or not isinstance(value, Sequence):
        raise ValueError(f"config field {field!r} must be a list of numbers, got {value!r}")
    try:
        out = [float(v) for v in value]
    except (TypeError, ValueError) as err:
        raise ValueError(
            f"config field {field!r} must be a list of numbers, got {value!r}"
        ) from err
    if n is not None and len(out) != n:
        raise ValueError(f"config field {field!r} must have {n} entries, got {len(out)}")
    if not all(math.isfinite(v) for v in out):
        raise ValueError(f"config field {field!r} must be finite, got {out}")
    return out


def _as_tensor_1d(value: Any, name: str, n: int) -> torch.Tensor:
    try:
        t = torch.as_tensor(value, dtype=torch.float64).detach().clone().cpu()
    except (TypeError, ValueError, RuntimeError) as err:
        raise ValueError(f"{name} must be {n} numbers, got {value!r}") from err
    if t.shape != (n,):
        raise ValueError(f"{name} must have shape [{n}], got {list(t.shape)}")
    if not torch.isfinite(t).all():
        raise ValueError(f"{name} must be finite, got {t.tolist()}")
    return t


def _transform(position: torch.Tensor, rpy: torch.Tensor) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = rpy_to_matrix(rpy).numpy()
    t[:3, 3] = position.numpy()
    return t


class Arm:
    """A serial revolute arm described by one standard DH table (the paper's: Table II).

    Everything is derived from the table: the URDF (:meth:`urdf`, for PyBullet), the
    float64 pytorch-kinematics chain (:meth:`chain`, for :meth:`fk` / :meth:`jacobian`)
    and the closed-form kernel that :meth:`ik` iterates on.

    Args:
        dh: n :class:`DHRow` (m, rad).
        position_limits: ``[n, 2]`` lower/upper joint limits [rad]; default +-pi. A joint
            whose range spans a full turn (``upper - lower >= 2 pi``) is treated as
            wrapping by IK (it may pass from the upper to the lower limit).
        velocity_limits: ``[n]`` joint speed limits [rad/s]; default pi.
        acceleration_limits: ``[n]`` the motors' acceleration limits [rad/s^2]; None:
            unknown (the planner then scales for speed alone, as the paper's).
        home: ``[n]`` rest configuration between strokes [rad]; default zeros.
        base_position: ``[3]`` base-frame origin in the world frame [m].
        base_rpy: ``[3]`` base-frame orientation in the world frame [rad] (R = Rz Ry Rx).
        racket_position: ``[3]`` racket centre in DH frame n [m].
        racket_rpy: ``[3]`` racket frame orientation in DH frame n [rad]; z is the normal.
        racket_radius, racket_thickness: the racket disc [m].
        link_radius: radius of the URDF link cylinders [m].
        joint_names: n names; default ``joint_1 .. joint_n``.
        name: robot name in the URDF.
    """

    def __init__(
        self,
        dh: Sequence[DHRow],
        position_limits: Any = None,
        velocity_limits: Any = None,
        acceleration_limits: Any = None,
        home: Any = None,
        base_position: Any = (0.0, 0.0, 0.0),
        base_rpy: Any = (0.0, 0.0, 0.0),
        racket_position: Any = (0.0, 0.0, 0.0),
        racket_rpy: Any = (0.0, 0.0, 0.0),
        racket_radius: float = 0.075,
        racket_thickness: float = 0.01,
        link_radius: float = 0.04,
        joint_names: Sequence[str] | None = None,
        name: str = "ttrl_arm",
    ) -> None:
        dh = tuple(dh)
        if not dh or not all(isinstance(r, DHRow) for r in dh):
            raise ValueError("dh must be a non-empty sequence of DHRow")
        n = len(dh)
        self._dh = dh
        self._n = n
        if position_limits is None:
            position_limits = [[-math.pi, math.pi]] * n
        try:
            lim = torch.as_tensor(position_limits, dtype=torch.float64).detach().clone().cpu()
        except (TypeError, ValueError, RuntimeError) as err:
            raise ValueError(f"position_limits must be [{n}, 2] numbers") from err
        if lim.shape != (n, 2):
            raise ValueError(f"position_limits must have shape [{n}, 2], got {list(lim.shape)}")
        if not torch.isfinite(lim).all() or not (lim[:, 0] < lim[:, 1]).all():
            raise ValueError(
                f"position_limits must be finite with lower < upper, got {lim.tolist()}"
            )
        self._position_limits = lim
        vel = _as_tensor_1d(
            [math.pi] * n if velocity_limits is None else velocity_limits, "velocity_limits", n
        )
        if not (vel > 0).all():
            raise ValueError(f"velocity_limits must be positive, got {vel.tolist()}")
        self._velocity_limits = vel
        acc = None
        if acceleration_limits is not None:
            acc = _as_tensor_1d(acceleration_limits, "acceleration_limits", n)
            if not (acc.isfinite() & (acc > 0)).all():
                raise ValueError(
                    f"acceleration_limits must be finite and positive, got {acc.tolist()}"
                )
        self._acceleration_limits = acc
        home_t = _as_tensor_1d([0.0] * n if home is None else home, "home", n)
        if not ((home_t >= lim[:, 0]) & (home_t <= lim[:, 1])).all():
            raise ValueError(f"home {home_t.tolist()} is outside position_limits {lim.tolist()}")
        self._home = home_t
        self._base_position = _as_tensor_1d(base_position, "base_position", 3)
        self._base_rotation = rpy_to_matrix(_as_tensor_1d(base_rpy, "base_rpy", 3))
        racket_pos = _as_tensor_1d(racket_position, "racket_position", 3)
        self._tool = _transform(racket_pos, _as_tensor_1d(racket_rpy, "racket_rpy", 3))
        self._racket_radius = positive(racket_radius, "racket_radius")
        self._racket_thickness = positive(racket_thickness, "racket_thickness")
        self._link_radius = positive(link_radius, "link_radius")
        names = [f"joint_{i + 1}" for i in range(n)] if joint_names is None else list(joint_names)
        if (
            len(names) != n
            or not all(isinstance(s, str) and s for s in names)
            or len(set(names)) != n
        ):
            raise ValueError(f"joint_names must be {n} distinct non-empty strings, got {names!r}")
        self._joint_names = tuple(names)
        self._name = str(name)
        self._wrap = (lim[:, 1] - lim[:, 0]) >= _TWO_PI - 1e-9
        self._any_wrap = bool(self._wrap.any())
        self._lever_bounds = dh_lever_bounds(dh, float(racket_pos.norm()))
        self._last_tail = row_tail(dh[-1])
        self._chains: dict[_ConstKey, pk.SerialChain] = {}
        self._limits: dict[tuple[Any, ...], tuple[Any, ...]] = {}
        eye = np.eye(3)
        self._fast_consts = {
            "base": _fast.chain_constants(dh, self._tool, np.zeros(3), eye),
            "world": _fast.chain_constants(
                dh, self._tool, self._base_position.numpy(), self._base_rotation.numpy()
            ),
        }

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_config(cls, cfg: RobotConfig | Mapping[str, Any] | None) -> Arm:
        """An arm from the ``robot`` config (:class:`ttrl.kinematics.config.RobotConfig`, or
        a partial mapping / ``DictConfig`` of its keys on top of its defaults, the paper's
        arm; degrees where the key says ``_deg``).

        ``dh`` rows ``[d m, theta_offset deg, a m, alpha deg]``, ``position_limits_deg``
        ``[n, 2]``, ``velocity_limits_deg_s`` ``[n]`` times ``velocity_scale`` (> 0, e.g. a
        slower arm for Fig. 6's sweep), ``home_deg``, ``base``/``racket_offset``
        (``{position, rpy_deg}``), ``racket`` (``{radius, thickness}``), ``link_radius``,
        ``joint_names``, ``name``; ``workspace`` is documentation, not used here.
        Errors are ``ValueError`` naming the config field.
        """
        robot = structured(RobotConfig, cfg, "robot")
        cfg = dataclasses.asdict(robot)
        rows = cfg["dh"]
        if isinstance(rows, str) or not isinstance(rows, Sequence) or not rows:
            raise ValueError("config field 'dh' must be a non-empty list of rows")
        dh = [DHRow.from_deg(*_floats(r, f"dh[{i}]", 4)) for i, r in enumerate(rows)]
        n = len(dh)
        lims = cfg["position_limits_deg"]
        if isinstance(lims, str) or not isinstance(lims, Sequence) or len(lims) != n:
            raise ValueError(
                f"config field 'position_limits_deg' must have {n} rows [lower, upper]"
            )
        limits = []
        for i, r in enumerate(lims):
            lo, hi = _floats(r, f"position_limits_deg[{i}]", 2)
            if not lo < hi:
                raise ValueError(
                    f"config field 'position_limits_deg[{i}]' needs lower < upper, got {r}"
                )
            limits.append([math.radians(lo), math.radians(hi)])
        vel_deg = _floats(cfg["velocity_limits_deg_s"], "velocity_limits_deg_s", n)
        if not all(v > 0 for v in vel_deg):
            raise ValueError(
                f"config field 'velocity_limits_deg_s' must be positive, got {vel_deg}"
            )
        scale = positive(cfg["velocity_scale"], "config field 'velocity_scale'")
        vel_deg = [v * scale for v in vel_deg]
        acc_rad = None
        if cfg["acceleration_limits_deg_s2"] is not None:
            field_ = "acceleration_limits_deg_s2"
            acc_deg = _floats(cfg["acceleration_limits_deg_s2"], field_, n)
            if not all(math.isfinite(a) and a > 0 for a in acc_deg):
                raise ValueError(f"config field '{field_}' must be positive, got {acc_deg}")
            acc_rad = [math.radians(a * scale) for a in acc_deg]
        home = [math.radians(v) for v in _floats(cfg["home_deg"], "home_deg", n)]
        if not all(lo <= h <= hi for h, (lo, hi) in zip(home, limits, strict=True)):
            raise ValueError("config field 'home_deg' lies outside 'position_limits_deg'")
        base_pos, base_rpy = _pose_fields(cfg["base"], "base")
        rk_pos, rk_rpy = _pose_fields(cfg["racket_offset"], "racket_offset")
        racket = cfg["racket"]
        names = cfg["joint_names"]
        try:
            return cls(
                dh,
                position_limits=limits,
                velocity_limits=[math.radians(v) for v in vel_deg],
                acceleration_limits=acc_rad,
                home=home,
                base_position=base_pos,
                base_rpy=base_rpy,
                racket_position=rk_pos,
                racket_rpy=rk_rpy,
                racket_radius=racket["radius"],
                racket_thickness=racket["thickness"],
                link_radius=cfg["link_radius"],
                joint_names=names,
                name=cfg["name"],
            )
        except ValueError as err:
            raise ValueError(f"invalid robot config: {err}") from err

    @classmethod
    def default(cls) -> Arm:
        """The paper's arm: :class:`~ttrl.kinematics.config.RobotConfig`'s defaults."""
        return cls.from_config(RobotConfig())

    # ------------------------------------------------------------------ description
    @property
    def n_joints(self) -> int:
        """Number of joints n."""
        return self._n

    @property
    def dh(self) -> tuple[DHRow, ...]:
        """The n DH rows (m, rad)."""
        return self._dh

    @property
    def joint_names(self) -> tuple[str, ...]:
        """The n joint names, as in the URDF."""
        return self._joint_names

    @property
    def racket_radius(self) -> float:
        """Racket disc radius [m]."""
        return self._racket_radius

    @property
    def racket_thickness(self) -> float:
        """Racket disc thickness [m]."""
        return self._racket_thickness

    @property
    def link_radius(self) -> float:
        """Radius of the links around their centre lines (the URDF's cylinders) [m]."""
        return self._link_radius

    @property
    def position_limits(self) -> torch.Tensor:
        """``[n, 2]`` float64 lower/upper joint limits [rad]."""
        return self._position_limits.clone()

    @property
    def acceleration_limits(self) -> torch.Tensor | None:
        """``[n]`` the motors' acceleration limits [rad/s^2], or None (unknown)."""
        return None if self._acceleration_limits is None else self._acceleration_limits.clone()

    @property
    def velocity_limits(self) -> torch.Tensor:
        """``[n]`` float64 joint speed limits [rad/s] (symmetric: |qd_i| <= v_i)."""
        return self._velocity_limits.clone()

    @property
    def home(self) -> torch.Tensor:
        """``[n]`` float64 rest configuration between strokes [rad]."""
        return self._home.clone()

    @property
    def racket_offset(self) -> torch.Tensor:
        """``[4, 4]`` float64 racket frame in DH frame n."""
        return torch.from_numpy(self._tool.copy())

    @property
    def base_pose(self) -> tuple[torch.Tensor, torch.Tensor]:
        """(position ``[3]`` [m], rotation ``[3, 3]``) of the base frame in the world frame,
        float64."""
        return self._base_position.clone(), self._base_rotation.clone()

    def urdf(self) -> str:
        """The URDF text: ``base_link`` (= base frame), ``link_1..n``, revolute joints with
        position/velocity limits, and a ``racket`` link (origin = racket centre, z = normal)
        on a fixed joint. Simple cylinders as visual and collision geometry."""
        return build_urdf(
            self._dh,
            self._position_limits.numpy(),
            self._velocity_limits.numpy(),
            self._tool,
            self._joint_names,
            self._racket_radius,
            self._racket_thickness,
            self._link_radius,
            self._name,
        )

    # ------------------------------------------------------------------ caches
    def chain(
        self, dtype: torch.dtype = torch.float64, device: torch.device | str = "cpu"
    ) -> pk.SerialChain:
        """The pytorch-kinematics chain ``base_link -> racket``, cached per (dtype, device).

        Built by hand from the same joint origins the URDF is written from, because
        pytorch-kinematics parses URDF origins in float32 (~1e-8 m off in float64).
        """
        key = (dtype, str(torch.device(device)))
        if key not in self._chains:
            with torch.inference_mode(False):  # a cache: must serve autograd callers too
                self._chains[key] = self._make_chain(dtype, device)
        return self._chains[key]

    def _make_chain(self, dtype: torch.dtype, device: torch.device | str) -> pk.SerialChain:
        """:meth:`chain`, uncached."""

        def offset(m: np.ndarray) -> pk.Transform3d:
            mat = torch.tensor(m, dtype=dtype, device=device).unsqueeze(0)
            return pk.Transform3d(matrix=mat, dtype=dtype, device=device)

        origins = joint_origins(self._dh, self._tool)
        root = pk.Frame(
            "base_link",
            link=pk.Link("base_link"),
            joint=pk.Joint("base_fixed", dtype=dtype, device=device),
        )
        frame = root
        for i, name in enumerate(self._joint_names):
            lo, hi = self._position_limits[i].tolist()
            v = float(self._velocity_limits[i])
            joint = pk.Joint(
                name,
                offset=offset(origins[i]),
                joint_type="revolute",
                axis=(0.0, 0.0, 1.0),
                dtype=dtype,
                device=device,
                limits=(lo, hi),
                velocity_limits=(-v, v),
            )
            child = pk.Frame(f"link_{i + 1}", link=pk.Link(f"link_{i + 1}"), joint=joint)
            frame.children = [child]
            frame = child
        frame.children = [
            pk.Frame(
                "racket",
                link=pk.Link("racket"),
                joint=pk.Joint(
                    "racket_joint", offset=offset(origins[-1]), dtype=dtype, device=device
                ),
            )
        ]
        chain = pk.Chain(root, dtype=dtype, device=device)
        return pk.SerialChain(chain, "racket", dtype=dtype, device=device)

    def chain_constants(self, frame: str) -> _fast.ChainConstants:
        """The compiled FK kernel's constants with frame 0 placed in the ``"base"`` or
        ``"world"`` frame (for compiled code that runs the arm's DH chain,
        :func:`ttrl.kinematics._fast.joint_frame`: the IK loop, the crash check)."""
        return self._fast_consts[frame]

    def _limit_tensors(
        self, dtype: torch.dtype, device: torch.device | str, xp: Any = TORCH
    ) -> tuple[Any, Any, Any, Any]:
        """(lower [n], upper [n], home [n], wrap [n] bool), cached; read-only float64 numpy
        arrays for ``xp = NUMPY`` (then ``dtype`` and ``device`` are ignored)."""
        key = ("numpy", "cpu") if xp.is_numpy else (dtype, str(torch.device(device)))
        if key not in self._limits:
            # Built outside inference mode: cached tensors must serve autograd callers too.
            with torch.inference_mode(False):
                consts = (
                    self._position_limits[:, 0].to(dtype=dtype, device=device),
                    self._position_limits[:, 1].to(dtype=dtype, device=device),
                    self._home.to(dtype=dtype, device=device),
                    self._wrap.to(device=device),
                )
                if xp.is_numpy:
                    consts = tuple(_frozen_array(t) for t in consts)
                self._limits[key] = consts
        return self._limits[key]

    # ------------------------------------------------------------------ checks
    def _check_q(self, q: Any, name: str, finite: bool = True) -> torch.Tensor:
        if not isinstance(q, torch.Tensor):
            raise ValueError(f"{name} must be a torch.Tensor, got {type(q).__name__}")
        if not q.is_floating_point():
            raise ValueError(f"{name} must be a floating-point tensor, got {q.dtype}")
        if q.ndim == 0 or q.shape[-1] != self._n:
            raise ValueError(f"{name} must have shape [..., {self._n}], got {list(q.shape)}")
        if finite and not bool(torch.isfinite(q).all()):
            raise ValueError(f"{name} contains NaN or inf")
        return q

    @staticmethod
    def _check_vec(x: Any, name: str, last: int) -> torch.Tensor:
        if not isinstance(x, torch.Tensor):
            raise ValueError(f"{name} must be a torch.Tensor, got {type(x).__name__}")
        if not x.is_floating_point():
            raise ValueError(f"{name} must be a floating-point tensor, got {x.dtype}")
        if x.ndim == 0 or x.shape[-1] != last:
            raise ValueError(f"{name} must have shape [..., {last}], got {list(x.shape)}")
        return x

    def within_limits(self, q: torch.Tensor, atol: float = 1e-9) -> torch.Tensor:
        """``q [..., n]`` -> bool ``[...]``: every joint inside its position limits (+- atol
        rad)."""
        q = self._check_vec(q, "q", self._n)
        lo, hi, _, _ = self._limit_tensors(q.dtype, q.device)
        return ((q >= lo - atol) & (q <= hi + atol)).all(-1)

    def clamp(self, q: torch.Tensor) -> torch.Tensor:
        """``q [..., n]`` clamped into the position limits [rad]."""
        q = self._check_vec(q, "q", self._n)
        lo, hi, _, _ = self._limit_tensors(q.dtype, q.device)
        return torch.clamp(q, lo, hi)

    # ------------------------------------------------------------------ kinematics
    # Every FK/Jacobian below takes one of two paths: the fast kernel (:mod:`._fast`) for CPU
    # tensors without autograd (the dispatch rule :func:`ttrl.numerics.use_fast`), the
    # reference (pytorch-kinematics, float64-exact chain) otherwise or inside
    # :func:`ttrl.numerics.reference_path`. Tests hold the two together at 1e-12.
    @staticmethod
    def fast_path_enabled() -> bool:
        """Whether the fast FK kernel may be used at all (the switch of :mod:`ttrl.numerics`)."""
        return fast_paths_enabled()

    def _use_fast(self, q: torch.Tensor) -> bool:
        return use_fast(q, dtypes=None)

    def _fast(
        self, q: torch.Tensor, frame: str, jacobian: bool = False, links: bool = False
    ) -> tuple[Any, ...]:
        """:func:`_fast.chain` of ``q [B, n]`` (CPU, no autograd) as coordinate-major torch
        tensors in ``q``'s dtype."""
        q_np = q.detach().numpy().astype(np.float64, copy=False).T
        out = _fast.chain(q_np, self._fast_consts[frame], jacobian, links)
        return tuple(None if a is None else torch.from_numpy(a).to(q.dtype) for a in out)

    def reference_fk(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Racket pose in the BASE frame by pytorch-kinematics (the reference path):
        ``q [B, n]`` -> ``pos [B, 3]``, ``rot [B, 3, 3]``."""
        mat = self.chain(q.dtype, q.device).forward_kinematics(q).get_matrix()
        return mat[:, :3, 3], mat[:, :3, :3]

    def reference_jacobian(self, q: torch.Tensor) -> torch.Tensor:
        """Geometric Jacobian ``[B, 6, n]`` by pytorch-kinematics (the reference path)."""
        return self.chain(q.dtype, q.device).jacobian(q)

    def fk(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Racket pose in the BASE frame.

        Args:
            q: ``[..., n]`` joint angles [rad], finite; dtype/device of the outputs follow it.

        Returns:
            ``pos [..., 3]`` racket centre [m] and ``rot [..., 3, 3]`` racket frame
            (column 2 = racket normal), both in the base frame.
        """
        return self._pose(q, "base")

    def _pose(self, q: torch.Tensor, frame: str) -> tuple[torch.Tensor, torch.Tensor]:
        q = self._check_q(q, "q")
        batch = q.shape[:-1]
        if q.numel() == 0:
            return q.new_zeros(*batch, 3), q.new_zeros(*batch, 3, 3)
        flat = q.reshape(-1, self._n)
        if self._use_fast(q):
            p, r, _, _ = self._fast(flat, frame)
            pos, rot = p.T, r.permute(2, 1, 0)
        else:
            pos, rot = self.reference_fk(flat)
            if frame == "world":
                pos, rot = self.base_to_world(pos), self.rot_base_to_world(rot)
        return pos.reshape(*batch, 3), rot.reshape(*batch, 3, 3)

    def jacobian(self, q: torch.Tensor) -> torch.Tensor:
        """Geometric Jacobian ``[..., 6, n]`` at the racket centre, base frame, linear rows first:
        ``[v; w] = J qd`` with v [m/s], w [rad/s] in the base frame. ``q [..., n]`` [rad],
        finite."""
        return self.fk_jacobian(q)[2]

    def fk_jacobian(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Racket pose and Jacobian in one pass: ``q [..., n]`` [rad] -> ``pos [..., 3]`` [m],
        ``rot [..., 3, 3]``, ``jac [..., 6, n]`` (base frame, linear rows first)."""
        q = self._check_q(q, "q")
        batch, n = q.shape[:-1], self._n
        if q.numel() == 0:
            return q.new_zeros(*batch, 3), q.new_zeros(*batch, 3, 3), q.new_zeros(*batch, 6, n)
        flat = q.reshape(-1, n)
        if self._use_fast(q):
            p, r, j, _ = self._fast(flat, "base", jacobian=True)
            pos, rot, jac = p.T, r.permute(2, 1, 0), j.permute(2, 1, 0)
        else:
            (pos, rot), jac = self.reference_fk(flat), self.reference_jacobian(flat)
        return pos.reshape(*batch, 3), rot.reshape(*batch, 3, 3), jac.reshape(*batch, 6, n)

    def link_points(self, q: torch.Tensor) -> torch.Tensor:
        """Points along the arm for swept-volume checks, in the BASE frame.

        Args:
            q: ``[..., n]`` joint angles [rad], finite.

        Returns:
            ``[..., n + 1, 3]`` [m]: the origins of DH frames 1..n (index i-1 = frame i;
            for Table II: shoulder, elbow, elbow offset, wrist, wrist offset, flange),
            then the racket centre (the last entry equals ``fk(q)[0]``). Consecutive
            points are joined by straight links (the URDF's cylinders).
        """
        q = self._check_q(q, "q")
        batch = q.shape[:-1]
        flat = q.reshape(-1, self._n)
        return self._link_coords(flat).permute(2, 0, 1).reshape(*batch, self._n + 1, 3)

    def link_coords(self, q: torch.Tensor) -> torch.Tensor:
        """:meth:`link_points` of a batch in coordinate-major layout, the swept checks' input.

        Args:
            q: ``[B, n]`` joint angles [rad], finite.

        Returns:
            ``[n + 1, 3, B]`` [m], base frame: ``link_coords(q)[k, :, b] ==
            link_points(q)[b, k]``.
        """
        q = self._check_q(q, "q")
        if q.ndim != 2:
            raise ValueError(f"q must have shape [B, {self._n}], got {list(q.shape)}")
        return self._link_coords(q)

    def _link_coords(self, q: torch.Tensor) -> torch.Tensor:
        if q.shape[0] == 0:
            return q.new_zeros(self._n + 1, 3, 0)
        if self._use_fast(q):
            return self._fast(q, "base", links=True)[3]
        # Reference: link_{i+1}'s frame has DH frame i's origin; frame n's origin is link_n's
        # frame times the last row's Tz(d) Tx(a) Rx(alpha).
        frames = self.chain(q.dtype, q.device).forward_kinematics(q, end_only=False)
        mats = [frames[f"link_{i + 1}"].get_matrix() for i in range(1, self._n)]
        tail = self._last_tail.to(dtype=q.dtype, device=q.device)
        mats.append(frames[f"link_{self._n}"].get_matrix() @ tail)
        mats.append(frames["racket"].get_matrix())
        return torch.stack([m[:, :3, 3] for m in mats], 0).permute(0, 2, 1)

    def lever_bounds(self) -> torch.Tensor:
        """``[n + 1, n]`` float64 [m]: for each point of :meth:`link_points` (rows) and joint j
        (columns), an upper bound, valid for every q, on the distance from the point to joint
        j's axis; 0 where joint j does not move the point. Hence, for any motion,
        ``|d point / dt| <= sum_j lever[p, j] |qd_j|`` [m/s]: the arm's one travel bound.

        The bound is the length of the DH chain from joint j's axis to the point, summed in
        orthogonal pairs ``hypot(a_i, d_{i+1})`` (see :func:`ttrl.kinematics.dh_lever_bounds`),
        plus the racket offset length for the racket centre. For Table II it is exact for
        most entries and at most ~30 % above the true maximum.
        """
        return self._lever_bounds.clone()

    def racket_levers(self) -> torch.Tensor:
        """``[n]`` float64 [m]: for each joint, an upper bound on the distance from its axis to
        any point of the racket disc (the racket centre's :meth:`lever_bounds` plus the disc
        radius). A racket point moves at most ``sum_j |qd_j| racket_levers()_j`` [m/s]."""
        return self._lever_bounds[-1] + self._racket_radius

    def reach(self) -> float:
        """Upper bound on the distance from the base origin to any racket point [m]: joint 1's
        offset ``|d_1|`` along its axis, then :meth:`racket_levers` of joint 1."""
        return abs(self._dh[0].d) + float(self.racket_levers()[0])

    # ------------------------------------------------------------------ frames
    def _base(self, like: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return (
            self._base_position.to(dtype=like.dtype, device=like.device),
            self._base_rotation.to(dtype=like.dtype, device=like.device),
        )

    def world_to_base(self, pos: torch.Tensor) -> torch.Tensor:
        """Points ``[..., 3]`` from the world frame to the base frame [m]."""
        pos = self._check_vec(pos, "pos", 3)
        t, r = self._base(pos)
        return (pos - t) @ r

    def base_to_world(self, pos: torch.Tensor) -> torch.Tensor:
        """Points ``[..., 3]`` from the base frame to the world frame [m]."""
        pos = self._check_vec(pos, "pos", 3)
        t, r = self._base(pos)
        return pos @ r.T + t

    def rot_world_to_base(self, rot: torch.Tensor) -> torch.Tensor:
        """Orientations ``[..., 3, 3]`` expressed in the world frame -> in the base frame."""
        if not isinstance(rot, torch.Tensor) or rot.ndim < 2 or rot.shape[-2:] != (3, 3):
            raise ValueError("rot must be a tensor of shape [..., 3, 3]")
        _, r = self._base(rot)
        return r.T @ rot

    def rot_base_to_world(self, rot: torch.Tensor) -> torch.Tensor:
        """Orientations ``[..., 3, 3]`` expressed in the base frame -> in the world frame."""
        if not isinstance(rot, torch.Tensor) or rot.ndim < 2 or rot.shape[-2:] != (3, 3):
            raise ValueError("rot must be a tensor of shape [..., 3, 3]")
        _, r = self._base(rot)
        return r @ rot

    def fk_world(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Racket pose in the WORLD frame: ``q [..., n]`` -> ``pos [..., 3]`` [m],
        ``rot [..., 3, 3]`` (the fast path starts the chain at the base pose directly)."""
        return self._pose(q, "world")

    # ------------------------------------------------------------------ inverse kinematics
    def ik(
        self, pos: torch.Tensor, rpy: torch.Tensor, q_seed: torch.Tensor, **kwargs: Any
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """:func:`ttrl.kinematics.ik.ik` of this arm (racket target in the BASE frame)."""
        from ttrl.kinematics.ik import ik

        return ik(self, pos, rpy, q_seed, **kwargs)

    def ik_world(
        self, pos: torch.Tensor, rpy: torch.Tensor, q_seed: torch.Tensor, **kwargs: Any
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """:func:`ttrl.kinematics.ik.ik_world` of this arm (racket target in the WORLD frame)."""
        from ttrl.kinematics.ik import ik_world

        return ik_world(self, pos, rpy, q_seed, **kwargs)


def _frozen_array(t: torch.Tensor) -> np.ndarray:
    """A read-only numpy copy of a cached tensor (the NUMPY path's constants)."""
    a = t.detach().cpu().numpy().copy()
    a.setflags(write=False)
    return a
