"""The robot arm: one DH table -> URDF, float64 pytorch-kinematics chain, FK, Jacobian, IK.

Frames: the arm's BASE frame is DH frame 0 (origin at the base, z along joint 1's
axis); :attr:`Arm.base_pose` places it in the world frame of :mod:`ttrl.frames`.
The RACKET frame has its origin at the racket centre and z along the racket normal
(DH frame n times ``racket_offset``). Angles in rad, lengths in m, in code.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import pytorch_kinematics as pk
import torch

from ttrl.config import load_config
from ttrl.frames import rpy_to_matrix
from ttrl.kinematics.dh import (
    DHCoords,
    DHRow,
    DHTensors,
    dh_coords,
    dh_fk_jacobian,
    dh_fk_jacobian_coords,
    dh_frames,
    dh_lever_bounds,
    dh_link_coords,
    dh_link_points,
    dh_params,
    so3_log,
)
from ttrl.kinematics.urdf import build_urdf, joint_origins
from ttrl.numerics import xp as array_ops
from ttrl.numerics.xp import NUMPY, TORCH, use_numpy

_CONFIG_KEYS = {
    "name",
    "dh",
    "position_limits_deg",
    "velocity_limits_deg_s",
    "velocity_scale",
    "home_deg",
    "base",
    "racket_offset",
    "racket",
    "link_radius",
    "joint_names",
    "workspace",
}
_ConstKey = tuple[torch.dtype, str]
_TWO_PI = 2.0 * math.pi
_TINY = float(np.finfo(np.float64).tiny)  # IK runs in float64 on both backends
# Batch size from which Arm.link_coords uses the axis-vector kernel (measured crossover ~300).
_COORDS_MIN_BATCH = 256
_RESTART_CHUNK = 8  # restart starts solved together per failing row (stop once one converges)
_IK_COORDS_MIN_BATCH = 16  # IK rows from which the axis-vector FK kernel is cheaper (measured)
_NP_COORDS_MIN_BATCH = 100  # the same crossover on numpy (measured)
# IK stall test (Arm.ik's stall_after): every _STALL_WINDOW iterations, a row whose best
# error is not below _STALL_RATIO times its value at the previous test stops.
_STALL_WINDOW = 5
_STALL_RATIO = 0.9


def _pose_fields(cfg: Any, field: str) -> tuple[list[float], list[float]]:
    """``{position: [3], rpy_deg: [3]}`` -> (position [m], rpy [rad])."""
    if not isinstance(cfg, Mapping) or set(cfg) - {"position", "rpy_deg"}:
        raise ValueError(f"config field {field!r} must be a mapping with keys position, rpy_deg")
    pos = _floats(cfg.get("position", [0.0, 0.0, 0.0]), f"{field}.position", 3)
    rpy = _floats(cfg.get("rpy_deg", [0.0, 0.0, 0.0]), f"{field}.rpy_deg", 3)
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


def _positive(value: Any, field: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ValueError(f"{field} must be a positive number, got {value!r}")
    if value <= 0:
        raise ValueError(f"{field} must be a positive number, got {value!r}")
    return float(value)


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
        home_t = _as_tensor_1d([0.0] * n if home is None else home, "home", n)
        if not ((home_t >= lim[:, 0]) & (home_t <= lim[:, 1])).all():
            raise ValueError(f"home {home_t.tolist()} is outside position_limits {lim.tolist()}")
        self._home = home_t
        self._base_position = _as_tensor_1d(base_position, "base_position", 3)
        self._base_rotation = rpy_to_matrix(_as_tensor_1d(base_rpy, "base_rpy", 3))
        racket_pos = _as_tensor_1d(racket_position, "racket_position", 3)
        self._tool = _transform(racket_pos, _as_tensor_1d(racket_rpy, "racket_rpy", 3))
        self._racket_radius = _positive(racket_radius, "racket_radius")
        self._racket_thickness = _positive(racket_thickness, "racket_thickness")
        self._link_radius = _positive(link_radius, "link_radius")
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
        self._chains: dict[_ConstKey, pk.SerialChain] = {}
        self._consts: dict[_ConstKey, tuple[Any, ...]] = {}
        self._coords_cache: dict[tuple[Any, ...], DHCoords] = {}

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_config(cls, cfg: Mapping[str, Any]) -> Arm:
        """An arm from a ``conf/robot/*.yaml`` dict (degrees where the key says ``_deg``).

        Required: ``dh`` (rows ``[d m, theta_offset deg, a m, alpha deg]``),
        ``position_limits_deg`` (``[n, 2]``), ``velocity_limits_deg_s`` (``[n]``), ``home_deg``.
        Optional: ``velocity_scale`` (> 0, default 1: multiplies every joint velocity
        limit, e.g. a slower arm for Fig. 6's sweep), ``base``/``racket_offset``
        (``{position, rpy_deg}``), ``racket`` (``{radius, thickness}``), ``link_radius``,
        ``joint_names``, ``name``, ``workspace`` (the hitting workspace the limits are
        chosen for; documentation, not used here).
        Errors are ``ValueError`` naming the config field.
        """
        if not isinstance(cfg, Mapping):
            raise ValueError(f"robot config must be a mapping, got {type(cfg).__name__}")
        unknown = set(cfg) - _CONFIG_KEYS
        if unknown:
            raise ValueError(
                f"unknown robot config fields {sorted(unknown)}; known: {sorted(_CONFIG_KEYS)}"
            )
        for key in ("dh", "position_limits_deg", "velocity_limits_deg_s", "home_deg"):
            if key not in cfg:
                raise ValueError(f"robot config is missing field {key!r}")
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
        scale = _positive(cfg.get("velocity_scale", 1.0), "config field 'velocity_scale'")
        vel_deg = [v * scale for v in vel_deg]
        home = [math.radians(v) for v in _floats(cfg["home_deg"], "home_deg", n)]
        if not all(lo <= h <= hi for h, (lo, hi) in zip(home, limits, strict=True)):
            raise ValueError("config field 'home_deg' lies outside 'position_limits_deg'")
        base_pos, base_rpy = _pose_fields(cfg.get("base", {}), "base")
        rk_pos, rk_rpy = _pose_fields(cfg.get("racket_offset", {}), "racket_offset")
        racket = cfg.get("racket", {})
        if not isinstance(racket, Mapping) or set(racket) - {"radius", "thickness"}:
            raise ValueError("config field 'racket' must be a mapping with keys radius, thickness")
        names = cfg.get("joint_names")
        if names is not None and (isinstance(names, str) or not isinstance(names, Sequence)):
            raise ValueError(f"config field 'joint_names' must be a list of {n} strings")
        try:
            return cls(
                dh,
                position_limits=limits,
                velocity_limits=[math.radians(v) for v in vel_deg],
                home=home,
                base_position=base_pos,
                base_rpy=base_rpy,
                racket_position=rk_pos,
                racket_rpy=rk_rpy,
                racket_radius=racket.get("radius", 0.075),
                racket_thickness=racket.get("thickness", 0.01),
                link_radius=cfg.get("link_radius", 0.04),
                joint_names=names,
                name=str(cfg.get("name", "ttrl_arm")),
            )
        except ValueError as err:
            raise ValueError(f"invalid robot config: {err}") from err

    @classmethod
    def default(cls) -> Arm:
        """The paper's arm: ``conf/robot/paper_arm.yaml``."""
        return cls.from_config(load_config("robot", "paper_arm"))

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

    def _constants(
        self, dtype: torch.dtype, device: torch.device | str, xp: Any = TORCH
    ) -> tuple[DHTensors, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """(DH tensors, tool [4,4], lower [n], upper [n], home [n], wrap [n] bool), cached;
        numpy float64 arrays for ``xp = NUMPY`` (then ``dtype`` and ``device`` are ignored)."""
        key = ("numpy", "cpu") if xp.is_numpy else (dtype, str(torch.device(device)))
        if key not in self._consts:
            # Built outside inference mode: cached tensors must serve autograd callers too.
            with torch.inference_mode(False):
                if xp.is_numpy:
                    consts = self._constants(torch.float64, "cpu")
                    params = DHTensors(*(_frozen_array(t) for t in consts[0]))
                    self._consts[key] = (params, *(_frozen_array(t) for t in consts[1:]))
                else:
                    self._consts[key] = (
                        dh_params(self._dh, dtype, device),
                        torch.tensor(self._tool, dtype=dtype, device=device),
                        self._position_limits[:, 0].to(dtype=dtype, device=device),
                        self._position_limits[:, 1].to(dtype=dtype, device=device),
                        self._home.to(dtype=dtype, device=device),
                        self._wrap.to(device=device),
                    )
        return self._consts[key]

    def _coords(self, dtype: torch.dtype, device: torch.device | str, xp: Any = TORCH) -> DHCoords:
        """:func:`dh_coords` of the arm (racket as the tool), cached like :meth:`_constants`."""
        key = ("numpy",) if xp.is_numpy else (dtype, str(torch.device(device)))
        if key not in self._coords_cache:
            with torch.inference_mode(False):
                tool = self._constants(dtype, device)[1]
                self._coords_cache[key] = dh_coords(self._dh, tool, dtype, device, xp)
        return self._coords_cache[key]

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
        _, _, lo, hi, _, _ = self._constants(q.dtype, q.device)
        return ((q >= lo - atol) & (q <= hi + atol)).all(-1)

    def clamp(self, q: torch.Tensor) -> torch.Tensor:
        """``q [..., n]`` clamped into the position limits [rad]."""
        q = self._check_vec(q, "q", self._n)
        _, _, lo, hi, _, _ = self._constants(q.dtype, q.device)
        return torch.clamp(q, lo, hi)

    # ------------------------------------------------------------------ kinematics
    def fk(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Racket pose in the BASE frame (pytorch-kinematics, float64-exact chain).

        Args:
            q: ``[..., n]`` joint angles [rad], finite; dtype/device of the outputs follow it.

        Returns:
            ``pos [..., 3]`` racket centre [m] and ``rot [..., 3, 3]`` racket frame
            (column 2 = racket normal), both in the base frame.
        """
        q = self._check_q(q, "q")
        batch = q.shape[:-1]
        if q.numel() == 0:
            return q.new_zeros(*batch, 3), q.new_zeros(*batch, 3, 3)
        mat = self.chain(q.dtype, q.device).forward_kinematics(q.reshape(-1, self._n)).get_matrix()
        return mat[:, :3, 3].reshape(*batch, 3), mat[:, :3, :3].reshape(*batch, 3, 3)

    def jacobian(self, q: torch.Tensor) -> torch.Tensor:
        """Geometric Jacobian ``[..., 6, n]`` at the racket centre, base frame, linear rows first
        (pytorch-kinematics): ``[v; w] = J qd`` with v [m/s], w [rad/s] in the base frame.
        ``q [..., n]`` [rad], finite."""
        q = self._check_q(q, "q")
        batch = q.shape[:-1]
        if q.numel() == 0:
            return q.new_zeros(*batch, 6, self._n)
        jac = self.chain(q.dtype, q.device).jacobian(q.reshape(-1, self._n))
        return jac.reshape(*batch, 6, self._n)

    def fk_jacobian(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Racket pose and Jacobian in one pass of the closed-form DH product (what :meth:`ik`
        iterates on; the same numbers as :meth:`fk` / :meth:`jacobian`, several times cheaper).

        ``q [..., n]`` [rad] -> ``pos [..., 3]`` [m], ``rot [..., 3, 3]``, ``jac [..., 6, n]``
        (base frame, linear rows first).
        """
        q = self._check_q(q, "q", finite=False)
        batch = q.shape[:-1]
        flat = q.reshape(-1, self._n)
        if use_numpy(flat.shape[0], q):  # few rows on the CPU: numpy (see _ik), float64
            q_np = flat.detach().numpy().astype(np.float64, copy=False)
            if not np.isfinite(q_np).all():
                raise ValueError("q contains NaN or inf")
            params, tool, *_ = self._constants(q.dtype, q.device, NUMPY)
            if flat.shape[0] >= _NP_COORDS_MIN_BATCH:  # the axis-vector kernel (see _lm_solve)
                coords = self._coords(q.dtype, q.device, NUMPY)
                p, rc, jt = dh_fk_jacobian_coords(q_np.T, coords, NUMPY)
                out = p.T, rc.transpose(2, 1, 0), jt.transpose(2, 1, 0)
            else:
                out = dh_fk_jacobian(q_np, params, tool, NUMPY)
            pos, rot, jac = (torch.from_numpy(x) for x in out)
            if q.dtype != torch.float64:
                pos, rot, jac = pos.to(q.dtype), rot.to(q.dtype), jac.to(q.dtype)
        else:
            if not bool(torch.isfinite(q).all()):
                raise ValueError("q contains NaN or inf")
            params, tool, *_ = self._constants(q.dtype, q.device)
            if flat.shape[0] >= _IK_COORDS_MIN_BATCH:  # the axis-vector kernel (see _lm_solve)
                coords = dh_coords(self._dh, tool, q.dtype, q.device)
                p, rc, jt = dh_fk_jacobian_coords(flat.T, coords)
                pos, rot, jac = p.T, rc.permute(2, 1, 0), jt.permute(2, 1, 0)
            else:
                pos, rot, jac = dh_fk_jacobian(flat, params, tool)
        if q.ndim == 2:
            return pos, rot, jac
        return pos.reshape(*batch, 3), rot.reshape(*batch, 3, 3), jac.reshape(*batch, 6, self._n)

    def fk_dh(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Racket pose in the BASE frame by the closed-form DH product: the numbers of
        :meth:`fk` (to round-off) for a fraction of the cost, for hot loops such as the
        batched simulator. ``q [..., n]`` [rad] -> ``pos [..., 3]`` [m], ``rot [..., 3, 3]``.
        """
        q = self._check_q(q, "q")
        batch = q.shape[:-1]
        if q.numel() == 0:
            return q.new_zeros(*batch, 3), q.new_zeros(*batch, 3, 3)
        params, tool, *_ = self._constants(q.dtype, q.device)
        end = torch.matmul(dh_frames(q.reshape(-1, self._n), params)[:, -1], tool)
        return end[:, :3, 3].reshape(*batch, 3), end[:, :3, :3].reshape(*batch, 3, 3)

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
        params, tool, *_ = self._constants(q.dtype, q.device)
        pts = dh_link_points(q.reshape(-1, self._n), params, tool)
        return pts.reshape(*batch, self._n + 1, 3)

    def link_coords(self, q: torch.Tensor) -> torch.Tensor:
        """:meth:`link_points` of a batch in coordinate-major layout, the swept checks' input.

        Args:
            q: ``[B, n]`` joint angles [rad], finite.

        Returns:
            ``[n + 1, 3, B]`` [m], base frame: ``link_coords(q)[k, :, b] ==
            link_points(q)[b, k]``. Large batches use the axis-vector kernel
            :func:`ttrl.kinematics.dh_link_coords`, small ones the 4x4 chain (fewer ops).
        """
        q = self._check_q(q, "q")
        if q.ndim != 2:
            raise ValueError(f"q must have shape [B, {self._n}], got {list(q.shape)}")
        params, tool, *_ = self._constants(q.dtype, q.device)
        if q.shape[0] < _COORDS_MIN_BATCH:
            return dh_link_points(q, params, tool).permute(1, 2, 0)
        return dh_link_coords(q, dh_coords(self._dh, tool, q.dtype, q.device))

    def lever_bounds(self) -> torch.Tensor:
        """``[n + 1, n]`` float64 [m]: for each point of :meth:`link_points` (rows) and joint j
        (columns), an upper bound, valid for every q, on the distance from the point to joint
        j's axis; 0 where joint j does not move the point. Hence, for any motion,
        ``|d point / dt| <= sum_j lever[p, j] |qd_j|`` [m/s].

        The bound is the length of the DH chain from joint j's axis to the point, summed in
        orthogonal pairs ``hypot(a_i, d_{i+1})`` (see :func:`ttrl.kinematics.dh_lever_bounds`),
        plus the racket offset length for the racket centre. For Table II it is exact for
        most entries and at most ~30 % above the true maximum.
        """
        return self._lever_bounds.clone()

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

    def fk_world(self, q: torch.Tensor, method: str = "pk") -> tuple[torch.Tensor, torch.Tensor]:
        """Racket pose in the WORLD frame: ``q [..., n]`` -> ``pos [..., 3]`` [m],
        ``rot [..., 3, 3]``; ``method`` "pk" (:meth:`fk`, pytorch-kinematics) or "dh"
        (:meth:`fk_dh`, the same numbers, cheaper)."""
        if method == "pk":
            pos, rot = self.fk(q)
        elif method == "dh":
            pos, rot = self.fk_dh(q)
        else:
            raise ValueError(f"method must be 'pk' or 'dh', got {method!r}")
        return self.base_to_world(pos), self.rot_base_to_world(rot)

    # ------------------------------------------------------------------ inverse kinematics
    def ik(
        self,
        pos: torch.Tensor,
        rpy: torch.Tensor,
        q_seed: torch.Tensor,
        max_iters: int = 50,
        pos_tol: float = 1e-4,
        rot_tol: float = 1e-3,
        restarts: int = 0,
        rng_seed: int = 0,
        damping: float = 1e-4,
        max_step: float = 0.5,
        restart_iters: int | None = None,
        stall_after: int | None = 20,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Joint angles that put the racket frame at a target pose in the BASE frame (eq. 4).

        Batched damped least squares (Levenberg-Marquardt with Sugihara's damping
        ``lambda = E + damping``, ``E = |e|^2 / 2``) on the 6-D error
        ``e = [p* - p; log(R* R^T)]`` (m, rad), warm-started from ``q_seed``; every iterate is
        projected into the joint limits (full-turn joints wrap); converged and stalled rows
        (``stall_after``) freeze and the loop stops once all have. Computed in float64
        whatever the input dtype.
        Our own loop rather than ``pk.PseudoInverseIK``: that solver has a large fixed cost
        per call (retry bookkeeping, Transform3d goals, several FK passes per iteration);
        ``benchmarks/bench_kinematics.py`` compares the two.

        Args:
            pos: ``[..., 3]`` racket-centre target in the base frame [m].
            rpy: ``[..., 3]`` racket orientation target, R = Rz(yaw) Ry(pitch) Rx(roll) [rad].
            q_seed: ``[..., n]`` (or ``[n]``, broadcast) warm start [rad]; projected into the
                limits; rows with NaN/inf start from ``home``.
            max_iters: LM updates per start.
            pos_tol: convergence threshold on ``|p* - p|`` [m].
            rot_tol: convergence threshold on the rotation angle of ``R* R^T`` [rad].
            restarts: extra starts for rows that fail from ``q_seed``: ``home`` (unless the
                seed is home) then scrambled-Sobol configurations spread over the limits,
                tried in chunks of 8 until one converges; among the converged starts of a
                chunk the one closest to ``q_seed`` wins.
            rng_seed: scrambling seed of the Sobol starts (reproducible).
            damping: constant part of the LM damping [error units squared].
            max_step: largest joint change per iteration [rad] (trust region).
            restart_iters: LM updates per restart start (None: ``max_iters``); a random start
                that has not converged after a few updates rarely does, so a planner short of
                time can cap them (the swing planner uses 15).
            stall_after: from this update on, every 5 updates, a row whose best error fell by
                less than 10 % stops with its best iterate (unreachable targets, rows pinned at
                a limit); None: only ``max_iters`` stops a row. It halves IK time at B = 1024
                when some targets are unreachable, but gives up a few rows that would have
                converged late: 6 of 1,000 random reachable targets with seeds +-3 rad away
                (none of the hitting targets from home; restarts recover most).

        Returns:
            ``q [..., n]`` inside the limits and finite (for failed rows the best iterate;
            for rows with a NaN/inf target the projected seed) and ``converged [...]`` bool.
            Dtype/device of ``q`` follow ``pos``. Never raises for unreachable or NaN
            targets; raises ``ValueError`` for wrong shapes/dtypes or bad options.
        """
        pos = self._check_vec(pos, "pos", 3)
        rpy = self._check_vec(rpy, "rpy", 3)
        if rpy.shape != pos.shape:
            raise ValueError(
                f"rpy must have the shape of pos {list(pos.shape)}, got {list(rpy.shape)}"
            )
        rot = rpy_to_matrix(rpy.to(device=pos.device, dtype=torch.float64))
        return self._ik(
            pos,
            rot,
            q_seed,
            max_iters,
            pos_tol,
            rot_tol,
            restarts,
            rng_seed,
            damping,
            max_step,
            restart_iters,
            stall_after,
        )

    def ik_world(
        self, pos: torch.Tensor, rpy: torch.Tensor, q_seed: torch.Tensor, **kwargs: Any
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`ik` for a racket target in the WORLD frame (``pos [..., 3]`` m, ``rpy [..., 3]``
        rad); keyword arguments as :meth:`ik`. Returns ``(q [..., n], converged [...])``."""
        pos = self._check_vec(pos, "pos", 3)
        rpy = self._check_vec(rpy, "rpy", 3)
        if rpy.shape != pos.shape:
            raise ValueError(
                f"rpy must have the shape of pos {list(pos.shape)}, got {list(rpy.shape)}"
            )
        # Compose rotations as matrices: going through rpy again would lose the yaw/roll split
        # at pitch = +-pi/2 (a racket frame whose x axis is vertical).
        rot_b = self.rot_world_to_base(
            rpy_to_matrix(rpy.to(device=pos.device, dtype=torch.float64))
        )
        pos_b = self.world_to_base(pos)
        opts = dict(
            max_iters=50,
            pos_tol=1e-4,
            rot_tol=1e-3,
            restarts=0,
            rng_seed=0,
            damping=1e-4,
            max_step=0.5,
            restart_iters=None,
            stall_after=20,
        )
        unknown = set(kwargs) - set(opts)
        if unknown:
            raise ValueError(f"unknown ik_world arguments {sorted(unknown)}; known: {sorted(opts)}")
        opts.update(kwargs)
        return self._ik(pos_b, rot_b, q_seed, **opts)

    def _ik(
        self,
        pos: torch.Tensor,
        rot: torch.Tensor,
        q_seed: Any,
        max_iters: int,
        pos_tol: float,
        rot_tol: float,
        restarts: int,
        rng_seed: int,
        damping: float,
        max_step: float,
        restart_iters: int | None = None,
        stall_after: int | None = 20,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`ik` with the orientation target as rotation matrices ``[..., 3, 3]``."""
        n = self._n
        q_seed = self._check_q(q_seed, "q_seed", finite=False)
        batch = pos.shape[:-1]
        if q_seed.shape[:-1] != batch and q_seed.ndim != 1:
            raise ValueError(
                f"q_seed must have shape {[*batch, n]} or [{n}], got {list(q_seed.shape)}"
            )
        if isinstance(max_iters, bool) or not isinstance(max_iters, int) or max_iters < 0:
            raise ValueError(f"max_iters must be an int >= 0, got {max_iters!r}")
        if isinstance(restarts, bool) or not isinstance(restarts, int) or restarts < 0:
            raise ValueError(f"restarts must be an int >= 0, got {restarts!r}")
        if restart_iters is None:
            restart_iters = max_iters
        if (
            isinstance(restart_iters, bool)
            or not isinstance(restart_iters, int)
            or restart_iters < 0
        ):
            raise ValueError(f"restart_iters must be an int >= 0 or None, got {restart_iters!r}")
        if stall_after is not None and (
            isinstance(stall_after, bool) or not isinstance(stall_after, int) or stall_after < 1
        ):
            raise ValueError(f"stall_after must be an int >= 1 or None, got {stall_after!r}")
        if isinstance(rng_seed, bool) or not isinstance(rng_seed, int):
            raise ValueError(f"rng_seed must be an int, got {rng_seed!r}")
        for field, value in (
            ("pos_tol", pos_tol),
            ("rot_tol", rot_tol),
            ("damping", damping),
            ("max_step", max_step),
        ):
            _positive(value, field)
        out_dtype, device = pos.dtype, pos.device
        dtype = torch.float64
        B = math.prod(batch)
        # Few rows on the CPU: the same loop on numpy arrays (array_ops), ~3x fewer
        # microseconds per call. IK never carries gradients (the inputs are detached).
        xp = NUMPY if use_numpy(B, pos, rot, q_seed) else TORCH
        params, tool, lo, hi, home, wrap = self._constants(dtype, device, xp)
        coords = self._coords(dtype, device, xp)
        wrap = wrap if self._any_wrap else None
        tail = None
        if not xp.is_numpy and device.type == "cpu":
            # A large CPU batch starts on torch and goes on on numpy once rows have left (they
            # converge or stall) down to the numpy batch size: B = 1024 plans, IK 56 -> 42 ms
            # with the limit at 512 (measured before it became 1024).
            params_np, tool_np, lo_np, hi_np, _, wrap_np = self._constants(dtype, device, NUMPY)
            tail = (
                array_ops.NUMPY_MAX_BATCH,
                (params_np, tool_np, self._coords(dtype, device, NUMPY)),
                (lo_np[:, None], hi_np[:, None], None if wrap is None else wrap_np[:, None]),
            )
        # Inference mode: the loop is bound by per-op overhead, ~10 % lower there; the results
        # are copied out of it below (callers get normal tensors). numpy: no warnings for a
        # singular solve (such rows fail, as with torch's solve_ex).
        quiet = np.errstate(all="ignore") if device.type == "cpu" else contextlib.nullcontext()
        with torch.inference_mode(), quiet:
            if xp.is_numpy:
                p_t, r_t, q0 = (
                    t.detach().numpy().astype(np.float64, copy=False) for t in (pos, rot, q_seed)
                )
                p_t, r_t = p_t.reshape(B, 3), r_t.reshape(B, 3, 3)
                if q0.shape != (*batch, n):
                    q0 = np.broadcast_to(q0, (*batch, n))
                q0 = q0.reshape(B, n)
            else:
                p_t = pos.detach().to(dtype).reshape(B, 3)
                r_t = rot.detach().to(device=device, dtype=dtype).reshape(B, 3, 3)
                q0 = q_seed.detach().to(device=device, dtype=dtype).expand(*batch, n)
                q0 = q0.reshape(B, n)
            if not bool(xp.isfinite(q0).all()):
                q0 = xp.where(xp.isfinite(q0).all(-1)[:, None], q0, home)
            q0 = _project(q0, lo, hi, wrap, xp)  # a seed outside the limits: the nearest valid
            valid = xp.isfinite(p_t).all(-1) & xp.isfinite(r_t).reshape(B, 9).all(-1)
            rows = None if bool(valid.all()) else xp.nonzero(valid)
            q, ok = q0, xp.clone(valid)
            if rows is None or xp.numel(rows):
                if rows is not None:
                    p_t, r_t, q = p_t[rows], r_t[rows], q0[rows]
                # Coordinate-major layout [..., B]: one contiguous row per coordinate, so the
                # elementwise kernels cost about the same at B = 1 and B = 1024.
                p_t = xp.clamp(p_t, -1e3, 1e3).T  # km away: unreachable, |e|^2 stays finite
                r_t = xp.permute(r_t, 2, 1, 0)  # [3, 3, B]: r_t[k] = column k
                q_start = q.T
                wrap_c = None if wrap is None else wrap[:, None]
                limits = (lo[:, None], hi[:, None], wrap_c)
                stall = math.inf if stall_after is None else stall_after
                opts = (max_iters, pos_tol, rot_tol, damping, max_step, stall)
                chain = (params, tool, coords)
                q, conv = _lm_solve(p_t, r_t, q_start, chain, limits, opts, xp, tail)
                if restarts > 0:
                    restart_opts = (restart_iters, *opts[1:])
                    self._restart(
                        p_t, r_t, q_start, q, conv, restarts, rng_seed, chain, limits,
                        restart_opts, xp, tail,
                    )
                if rows is None:
                    q, ok = q.T, conv
                else:
                    q_all = xp.clone(q0)
                    q_all[rows] = q.T
                    q = q_all
                    ok[valid] = conv
            if xp.is_numpy:
                q, ok = torch.from_numpy(q), torch.from_numpy(ok)
        q = q.to(out_dtype, copy=True).reshape(*batch, n)
        return q, ok.clone().reshape(batch)

    def _restart(
        self,
        p_t: torch.Tensor,
        r_t: torch.Tensor,
        q0: torch.Tensor,
        q: torch.Tensor,
        ok: torch.Tensor,
        restarts: int,
        rng_seed: int,
        chain: tuple[DHTensors, torch.Tensor, DHCoords | None],
        limits: tuple[torch.Tensor, torch.Tensor, torch.Tensor | None],
        opts: tuple[Any, ...],
        xp: Any = TORCH,
        tail: tuple[int, tuple[Any, ...], tuple[Any, ...]] | None = None,
    ) -> None:
        """Retry the failed rows from other starts (arrays of :func:`_lm_solve`, seeds
        ``q0 [n, B]``; ``tail`` as there); updates ``q`` and ``ok`` in place."""
        if bool(ok.all()):  # the common case: nothing to retry
            return
        lo, hi, _ = limits
        n = self._n
        sobol = torch.quasirandom.SobolEngine(n, scramble=True, seed=rng_seed)
        unit = sobol.draw(restarts, dtype=torch.float64)
        if xp.is_numpy:
            unit, home = unit.numpy(), self._home.numpy()
        else:
            unit = unit.to(device=q.device, dtype=q.dtype)
            home = self._home.to(device=q.device, dtype=q.dtype)
        starts = xp.cat([home[None], lo.T + unit * (hi - lo).T], 0)  # [restarts + 1, n]
        # Rows seeded at home skip the home start.
        skip = (abs(q0 - home[:, None]) <= 1e-12).all(0) * 1  # [B] int
        for first in range(0, restarts, _RESTART_CHUNK):
            rows = xp.nonzero(~ok)
            if xp.numel(rows) == 0:
                return
            k = min(_RESTART_CHUNK, restarts - first)
            F = xp.numel(rows)
            idx = first + xp.arange(k, q)[None] + skip[rows][:, None]
            seeds = starts[idx]  # [F, k, n]
            qs, oks = _lm_solve(
                xp.repeat_interleave(p_t[:, rows], k, -1),
                xp.repeat_interleave(r_t[:, :, rows], k, -1),
                seeds.reshape(F * k, n).T,
                chain,
                limits,
                opts,
                xp,
                tail,
            )
            qs, oks = qs.T.reshape(F, k, n), oks.reshape(F, k)
            dist = xp.where(oks, ((qs - q0[:, rows].T[:, None]) ** 2).sum(-1), math.inf)
            best = qs[xp.arange(F, q), xp.argmin(dist, 1)]
            found = oks.any(1)
            q[:, rows] = xp.where(found[:, None], best, q[:, rows].T).T
            ok[rows] = found


def _frozen_array(t: torch.Tensor) -> np.ndarray:
    """A read-only numpy copy of a cached tensor (the NUMPY path's constants)."""
    a = t.detach().cpu().numpy().copy()
    a.setflags(write=False)
    return a


def _project(
    q: torch.Tensor,
    lo: torch.Tensor,
    hi: torch.Tensor,
    wrap: torch.Tensor | None,
    xp: Any = TORCH,
) -> torch.Tensor:
    """Joint angles into the limits (``lo``, ``hi``, ``wrap`` broadcast against ``q``, either
    layout): full-turn joints (``wrap``; None if there are none) that leave their range wrap
    by 2 pi, the others clamp."""
    if wrap is not None:
        outside = wrap & ((q < lo) | (q > hi))
        q = xp.where(outside, lo + xp.remainder(q - lo, _TWO_PI), q)
    return xp.clamp(q, lo, hi)


def _fk_jacobian_coords(
    q: torch.Tensor, chain: tuple[DHTensors, torch.Tensor, DHCoords | None], xp: Any = TORCH
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Pose and Jacobian in the layout of :func:`dh_fk_jacobian_coords` from ``q [n, B]``, by
    the 4x4 chain for small B (fewer ops) and the axis-vector kernel for large B."""
    params, tool, coords = chain
    if q.shape[1] >= (_NP_COORDS_MIN_BATCH if xp.is_numpy else _IK_COORDS_MIN_BATCH):
        return dh_fk_jacobian_coords(q, coords, xp)
    pos, rot, jac = dh_fk_jacobian(q.T, params, tool, xp)
    return pos.T, xp.permute(rot, 2, 1, 0), xp.permute(jac, 2, 1, 0)


def _rotation_error_near_pi(r_err: Any, xp: Any) -> Any:
    """:func:`so3_log` of ``r_err [3, 3, B]`` (R* R^T) as ``[3, B]``; the rare near-pi branch
    of :func:`_lm_solve`, computed in torch for both backends (one implementation)."""
    if xp.is_numpy:
        return so3_log(torch.from_numpy(np.ascontiguousarray(r_err.transpose(2, 0, 1)))).numpy().T
    return so3_log(r_err.permute(2, 0, 1)).T


def _lm_solve(
    p_t: torch.Tensor,
    r_t: torch.Tensor,
    q: torch.Tensor,
    chain: tuple[DHTensors, torch.Tensor, DHCoords | None],
    limits: tuple[torch.Tensor, torch.Tensor, torch.Tensor | None],
    opts: tuple[Any, ...],
    xp: Any = TORCH,
    tail: tuple[int, tuple[Any, ...], tuple[Any, ...]] | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Batched LM in coordinate-major layout from ``q [n, B]`` (inside the limits) towards
    ``p_t [3, B]`` and ``r_t [3, 3, B]`` (``r_t[k]`` = column k of the target rotation);
    ``limits`` = (lo, hi, wrap) as ``[n, 1]``. Returns ``(q [n, B], converged [B])``.
    ``xp``: the array backend of every argument (:mod:`ttrl.numerics.xp`).
    ``tail``: for CPU torch arrays, ``(rows, numpy chain, numpy limits)``: once at most
    ``rows`` rows are left the loop goes on on numpy views of its arrays (the same
    iteration; results still torch). Call inside ``np.errstate(all="ignore")``.

    Written for few array calls per iteration (one-ball IK is call-overhead bound)."""
    lo, hi, wrap = limits
    max_iters, pos_tol, rot_tol, damping, max_step, stall_after = opts
    n, B = q.shape
    q_out = xp.clone(q)
    conv_out = xp.zeros_bool(B, q)
    result = q_out, conv_out
    # Rows leave the batch once done (a large batch is otherwise paid for until its slowest,
    # often unreachable, row gives up); idx maps the remaining rows to the output.
    idx = xp.arange(B, q)
    best_q = q
    best_e = xp.full((B,), math.inf, q)
    ref_e = best_e
    pos_tol2, tiny = pos_tol**2, _TINY
    for k in range(max_iters + 1):
        if tail is not None and xp.numel(idx) <= tail[0]:
            # numpy views share the torch arrays' memory: q_out and conv_out fill in place.
            q, best_q, best_e, ref_e, idx, p_t, r_t, q_out, conv_out = (
                t.numpy() for t in (q, best_q, best_e, ref_e, idx, p_t, r_t, q_out, conv_out)
            )
            _, chain, (lo, hi, wrap) = tail
            xp, tail = NUMPY, None
        p, rc, jt = _fk_jacobian_coords(q, chain, xp)
        e_p = p_t - p
        sq_p = (e_p * e_p).sum(0)
        # so3_log(R* R^T) without forming it: vee(R* R^T - R R*^T) = sum_k R_k x R*_k over
        # the columns, its norm is 2 sin(angle) and trace(R* R^T) - 1 = 2 cos(angle).
        vee = xp.cross(rc, r_t, 1).sum(0)
        cos2 = (rc * r_t).sum((0, 1)) - 1.0
        sin2 = xp.norm0(vee)
        angle = xp.atan2(sin2, cos2)
        e_r = vee * (angle / xp.clamp_min(sin2, tiny))
        near = cos2 < -1.8  # angle > ~154 deg: vee is ill-conditioned, so3_log has the axis
        if xp.any(near):
            r_err = (xp.unsqueeze(r_t, 2) * xp.unsqueeze(rc, 1)).sum(0)  # [3, 3, B]: R* R^T
            e_r = xp.where(near, _rotation_error_near_pi(r_err, xp), e_r)
        conv = (sq_p <= pos_tol2) & (angle <= rot_tol)
        e2 = 0.5 * xp.addcmul(sq_p, angle, angle)
        better = e2 < best_e
        best_e = xp.where(better, e2, best_e)
        best_q = xp.where(better, q, best_q)
        if k == max_iters:
            break
        done = conv
        if k % _STALL_WINDOW == 0 and k >= stall_after:
            # Stalled (local minimum, unreachable target, pinned at a limit): give up. Not
            # before stall_after: from far starts LM can bounce for a while and converge.
            done = conv | (best_e > _STALL_RATIO * ref_e)
            ref_e = best_e
        if xp.any(done):
            out = idx[done]
            q_out[:, out] = xp.where(conv[done], q[:, done], best_q[:, done])
            conv_out[out] = conv[done]
            keep = xp.nonzero(~done)
            if xp.numel(keep) == 0:
                return result
            idx, best_e, ref_e, e2 = (xp.take(t, keep, 0) for t in (idx, best_e, ref_e, e2))
            q, best_q, p_t, e_p, e_r, r_t, jt = (
                xp.take(t, keep, -1) for t in (q, best_q, p_t, e_p, e_r, r_t, jt)
            )
        # Damped normal equations [J^T J + lambda I | J^T e], lambda = E + damping (Sugihara).
        err = xp.cat([e_p, e_r], 0)
        rhs = xp.cat([jt, xp.unsqueeze(err, 0)], 0)  # [n + 1, 6, B]
        m = (xp.unsqueeze(jt, 1) * xp.unsqueeze(rhs, 0)).sum(2)  # [n, n + 1, B]
        xp.add_diag_(m, n, e2 + damping)
        m = xp.permute(m, 2, 0, 1)
        dq = xp.solve(m[..., :n], m[..., n:])[..., 0].T
        # Trust region: the largest joint step is at most max_step.
        scale = max_step / xp.clamp_min(xp.amax(abs(dq), 0), max_step)
        q = _project(xp.addcmul(q, dq, scale), lo, hi, wrap, xp)
    # Rows still here return their best iterate (or the last one if it converged).
    q_out[:, idx] = xp.where(conv, q, best_q)
    conv_out[idx] = conv
    return result
