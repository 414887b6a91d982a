"""The robot arm: one DH table -> URDF, float64 pytorch-kinematics chain, FK, Jacobian, IK.

Frames: the arm's BASE frame is DH frame 0 (origin at the base, z along joint 1's
axis); :attr:`Arm.base_pose` places it in the world frame of :mod:`ttrl.frames`.
The RACKET frame has its origin at the racket centre and z along the racket normal
(DH frame n times ``racket_offset``). Angles in rad, lengths in m, in code.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import pytorch_kinematics as pk
import torch

from ttrl.config import load_config
from ttrl.frames import rpy_to_matrix
from ttrl.kinematics.dh import DHRow, dh_fk_jacobian, dh_params, so3_log
from ttrl.kinematics.urdf import build_urdf, joint_origins

_CONFIG_KEYS = {
    "name",
    "dh",
    "position_limits_deg",
    "velocity_limits_deg_s",
    "home_deg",
    "base",
    "racket_offset",
    "racket",
    "link_radius",
    "joint_names",
    "workspace",
}
_ConstKey = tuple[torch.dtype, str]


def _pose_fields(cfg: Any, field: str) -> tuple[list[float], list[float]]:
    """``{position: [3], rpy_deg: [3]}`` -> (position [m], rpy [rad])."""
    if not isinstance(cfg, Mapping) or set(cfg) - {"position", "rpy_deg"}:
        raise ValueError(f"config field {field!r} must be a mapping with keys position, rpy_deg")
    pos = _floats(cfg.get("position", [0.0, 0.0, 0.0]), f"{field}.position", 3)
    rpy = _floats(cfg.get("rpy_deg", [0.0, 0.0, 0.0]), f"{field}.rpy_deg", 3)
    return pos, [math.radians(v) for v in rpy]


def _floats(value: Any, field: str, n: int | None = None) -> list[float]:
    try:
        out = [float(v) for v in value]
    except (TypeError, ValueError) as err:
        raise ValueError(f"{field} must be a list of numbers, got {value!r}") from err
    if n is not None and len(out) != n:
        raise ValueError(f"{field} must have {n} entries, got {len(out)}")
    if not all(math.isfinite(v) for v in out):
        raise ValueError(f"{field} must be finite, got {out}")
    return out


def _as_tensor_1d(value: Any, name: str, n: int) -> torch.Tensor:
    t = torch.as_tensor(value, dtype=torch.float64).detach().clone().cpu()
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

    Args:
        dh: n :class:`DHRow` (m, rad).
        position_limits: ``[n, 2]`` lower/upper joint limits [rad]; default +-pi.
        velocity_limits: ``[n]`` joint speed limits [rad/s]; default pi.
        home: ``[n]`` rest configuration between strokes [rad]; default zeros.
        base_position: ``[3]`` base-frame origin in the world frame [m].
        base_rpy: ``[3]`` base-frame orientation in the world frame [rad] (R = Rz Ry Rx).
        racket_position: ``[3]`` racket centre in DH frame n [m].
        racket_rpy: ``[3]`` racket frame orientation in DH frame n [rad]; z must be the normal.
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
        lim = torch.as_tensor(position_limits, dtype=torch.float64).detach().clone().cpu()
        if lim.shape != (n, 2):
            raise ValueError(f"position_limits must have shape [{n}, 2], got {list(lim.shape)}")
        if not torch.isfinite(lim).all() or not (lim[:, 0] < lim[:, 1]).all():
            raise ValueError(f"position_limits must be finite with lower < upper, got {lim.tolist()}")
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
        self._tool = _transform(
            _as_tensor_1d(racket_position, "racket_position", 3),
            _as_tensor_1d(racket_rpy, "racket_rpy", 3),
        )
        for field, value in (
            ("racket_radius", racket_radius),
            ("racket_thickness", racket_thickness),
            ("link_radius", link_radius),
        ):
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"{field} must be a positive number, got {value!r}")
        self._racket_radius = float(racket_radius)
        self._racket_thickness = float(racket_thickness)
        self._link_radius = float(link_radius)
        names = [f"joint_{i + 1}" for i in range(n)] if joint_names is None else list(joint_names)
        if len(names) != n or len(set(names)) != n or not all(isinstance(s, str) for s in names):
            raise ValueError(f"joint_names must be {n} distinct strings, got {names!r}")
        self._joint_names = tuple(names)
        self._name = str(name)
        self._chains: dict[_ConstKey, pk.SerialChain] = {}
        self._consts: dict[_ConstKey, tuple[torch.Tensor, ...]] = {}

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_config(cls, cfg: Mapping[str, Any]) -> Arm:
        """An arm from a ``conf/robot/*.yaml`` dict (degrees where the YAML says ``_deg``).

        Required: ``dh`` (rows ``[d m, theta_offset deg, a m, alpha deg]``),
        ``position_limits_deg`` (``[n, 2]``), ``velocity_limits_deg_s`` (``[n]``), ``home_deg``.
        Optional: ``base``/``racket_offset`` (``{position, rpy_deg}``), ``racket``
        (``{radius, thickness}``), ``link_radius``, ``joint_names``, ``name``, ``workspace``
        (documentation for the planner; not used here).
        """
        if not isinstance(cfg, Mapping):
            raise ValueError(f"robot config must be a mapping, got {type(cfg).__name__}")
        unknown = set(cfg) - _CONFIG_KEYS
        if unknown:
            raise ValueError(f"unknown robot config fields {sorted(unknown)}; known: {sorted(_CONFIG_KEYS)}")
        for key in ("dh", "position_limits_deg", "velocity_limits_deg_s", "home_deg"):
            if key not in cfg:
                raise ValueError(f"robot config is missing field {key!r}")
        if not isinstance(cfg["dh"], Sequence) or not cfg["dh"]:
            raise ValueError("config field 'dh' must be a non-empty list of rows")
        dh = [DHRow.from_deg(*_floats(r, f"dh[{i}]", 4)) for i, r in enumerate(cfg["dh"])]
        n = len(dh)
        lims = cfg["position_limits_deg"]
        if not isinstance(lims, Sequence) or len(lims) != n:
            raise ValueError(f"config field 'position_limits_deg' must have {n} rows [lower, upper]")
        limits = [[math.radians(v) for v in _floats(r, f"position_limits_deg[{i}]", 2)]
                  for i, r in enumerate(lims)]
        vel = [math.radians(v) for v in _floats(cfg["velocity_limits_deg_s"], "velocity_limits_deg_s", n)]
        home = [math.radians(v) for v in _floats(cfg["home_deg"], "home_deg", n)]
        base_pos, base_rpy = _pose_fields(cfg.get("base", {}), "base")
        rk_pos, rk_rpy = _pose_fields(cfg.get("racket_offset", {}), "racket_offset")
        racket = cfg.get("racket", {})
        if not isinstance(racket, Mapping) or set(racket) - {"radius", "thickness"}:
            raise ValueError("config field 'racket' must be a mapping with keys radius, thickness")
        try:
            return cls(
                dh,
                position_limits=limits,
                velocity_limits=vel,
                home=home,
                base_position=base_pos,
                base_rpy=base_rpy,
                racket_position=rk_pos,
                racket_rpy=rk_rpy,
                racket_radius=float(racket.get("radius", 0.075)),
                racket_thickness=float(racket.get("thickness", 0.01)),
                link_radius=float(cfg.get("link_radius", 0.04)),
                joint_names=cfg.get("joint_names"),
                name=str(cfg.get("name", "ttrl_arm")),
            )
        except (TypeError, ValueError) as err:
            raise ValueError(f"invalid robot config: {err}") from err

    @classmethod
    def default(cls) -> Arm:
        """The paper's arm: ``conf/robot/paper_arm.yaml``."""
        return cls.from_config(load_config("robot", "paper_arm"))

    # ------------------------------------------------------------------ description
    @property
    def n_joints(self) -> int:
        return self._n

    @property
    def dh(self) -> tuple[DHRow, ...]:
        return self._dh

    @property
    def joint_names(self) -> tuple[str, ...]:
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
        """(position ``[3]`` [m], rotation ``[3, 3]``) of the base frame in the world frame, float64."""
        return self._base_position.clone(), self._base_rotation.clone()

    def urdf(self) -> str:
        """The URDF text: ``base_link`` (= base frame), ``link_1..n``, revolute joints with
        position/velocity limits, and a ``racket`` link (origin = racket centre, z = normal)."""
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
        """The pytorch-kinematics chain ``base_link -> racket`` built by hand from the DH table
        (URDF parsing would round origins to float32), cached per (dtype, device)."""
        key = (dtype, str(torch.device(device)))
        if key not in self._chains:
            def offset(m: np.ndarray) -> pk.Transform3d:
                mat = torch.tensor(m, dtype=dtype, device=device).unsqueeze(0)
                return pk.Transform3d(matrix=mat, dtype=dtype, device=device)

            origins = joint_origins(self._dh, self._tool)
            root = pk.Frame("base_link", link=pk.Link("base_link"),
                            joint=pk.Joint("base_fixed", dtype=dtype, device=device))
            frame = root
            for i, name in enumerate(self._joint_names):
                lo, hi = self._position_limits[i].tolist()
                v = float(self._velocity_limits[i])
                joint = pk.Joint(name, offset=offset(origins[i]), joint_type="revolute",
                                 axis=(0.0, 0.0, 1.0), dtype=dtype, device=device,
                                 limits=(lo, hi), velocity_limits=(-v, v))
                child = pk.Frame(f"link_{i + 1}", link=pk.Link(f"link_{i + 1}"), joint=joint)
                frame.children = [child]
                frame = child
            frame.children = [pk.Frame("racket", link=pk.Link("racket"),
                                       joint=pk.Joint("racket_joint", offset=offset(origins[-1]),
                                                      dtype=dtype, device=device))]
            chain = pk.Chain(root, dtype=dtype, device=device)
            self._chains[key] = pk.SerialChain(chain, "racket", dtype=dtype, device=device)
        return self._chains[key]

    def _constants(self, dtype: torch.dtype, device: torch.device) -> tuple[torch.Tensor, ...]:
        """(dh params, tool [4,4], lower [n], upper [n], home [n]) in dtype/device, cached."""
        key = (dtype, str(device))
        if key not in self._consts:
            self._consts[key] = (
                dh_params(self._dh, dtype, device),
                torch.tensor(self._tool, dtype=dtype, device=device),
                self._position_limits[:, 0].to(dtype=dtype, device=device),
                self._position_limits[:, 1].to(dtype=dtype, device=device),
                self._home.to(dtype=dtype, device=device),
            )
        return self._consts[key]

    # ------------------------------------------------------------------ checks
    def _check_q(self, q: Any, name: str) -> torch.Tensor:
        if not isinstance(q, torch.Tensor):
            raise ValueError(f"{name} must be a torch.Tensor, got {type(q).__name__}")
        if not q.is_floating_point():
            raise ValueError(f"{name} must be a floating-point tensor, got {q.dtype}")
        if q.ndim == 0 or q.shape[-1] != self._n:
            raise ValueError(f"{name} must have shape [..., {self._n}], got {list(q.shape)}")
        if not bool(torch.isfinite(q).all()):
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
        """``q [..., n]`` -> bool ``[...]``: every joint inside its position limits (+- atol rad)."""
        q = self._check_vec(q, "q", self._n)
        _, _, lo, hi, _ = self._constants(q.dtype, q.device)
        return ((q >= lo - atol) & (q <= hi + atol)).all(-1)

    def clamp(self, q: torch.Tensor) -> torch.Tensor:
        """``q [..., n]`` clamped into the position limits [rad]."""
        q = self._check_vec(q, "q", self._n)
        _, _, lo, hi, _ = self._constants(q.dtype, q.device)
        return torch.clamp(q, lo, hi)

    # ------------------------------------------------------------------ kinematics
    def fk(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Racket pose in the BASE frame (pytorch-kinematics, float64-exact chain).

        Args:
            q: ``[..., n]`` joint angles [rad]; dtype/device of the outputs follow it.

        Returns:
            ``pos [..., 3]`` racket centre [m] and ``rot [..., 3, 3]`` racket frame
            (column 2 = racket normal), both in the base frame.
        """
        q = self._check_q(q, "q")
        batch = q.shape[:-1]
        mat = self.chain(q.dtype, q.device).forward_kinematics(q.reshape(-1, self._n)).get_matrix()
        return mat[:, :3, 3].reshape(*batch, 3), mat[:, :3, :3].reshape(*batch, 3, 3)

    def jacobian(self, q: torch.Tensor) -> torch.Tensor:
        """Geometric Jacobian ``[..., 6, n]`` at the racket centre, base frame, linear rows first:
        ``[v; w] = J qd`` with v [m/s], w [rad/s] in the base frame. ``q [..., n]`` [rad]."""
        q = self._check_q(q, "q")
        batch = q.shape[:-1]
        jac = self.chain(q.dtype, q.device).jacobian(q.reshape(-1, self._n))
        return jac.reshape(*batch, 6, self._n)

    def fk_jacobian(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Racket pose and Jacobian in one pass of the closed-form DH product (what :meth:`ik`
        iterates on; same numbers as :meth:`fk`/:meth:`jacobian` to 1e-12, ~3x cheaper at B=1).

        ``q [..., n]`` [rad] -> ``pos [..., 3]``, ``rot [..., 3, 3]``, ``jac [..., 6, n]`` (base frame).
        """
        q = self._check_q(q, "q")
        batch = q.shape[:-1]
        params, tool, *_ = self._constants(q.dtype, q.device)
        pos, rot, jac = dh_fk_jacobian(q.reshape(-1, self._n), params, tool)
        return pos.reshape(*batch, 3), rot.reshape(*batch, 3, 3), jac.reshape(*batch, 6, self._n)

    # ------------------------------------------------------------------ frames
    def _base(self, like: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return (self._base_position.to(dtype=like.dtype, device=like.device),
                self._base_rotation.to(dtype=like.dtype, device=like.device))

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
        """Racket pose in the WORLD frame: ``q [..., n]`` -> ``pos [..., 3]`` [m], ``rot [..., 3, 3]``."""
        pos, rot = self.fk(q)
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
        seed: int = 0,
        damping: float = 1e-4,
        max_step: float = 0.5,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Joint angles that put the racket frame at a target pose in the BASE frame (eq. 4).

        Batched damped least squares (Levenberg-Marquardt with Sugihara's damping
        ``lambda = E + damping``, ``E = |e|^2 / 2``) on the 6-D error
        ``e = [p* - p; log(R* R^T)]``, warm-started from ``q_seed``, clamped to the joint
        limits every iteration; converged rows freeze and the loop stops once all have.
        Our own loop rather than ``pk.PseudoInverseIK``: that solver has a large fixed cost per
        call (retry bookkeeping, Transform3d goals, several FK passes per iteration), tens of
        ms for one goal, while the planner solves one goal per ball in a few ms.

        Args:
            pos: ``[B, 3]`` (or ``[..., 3]``) racket-centre target in the base frame [m].
            rpy: ``[B, 3]`` racket orientation target, R = Rz Ry Rx [rad].
            q_seed: ``[B, n]`` warm start [rad] (or ``[n]``, broadcast); must be finite.
            max_iters: LM updates per start.
            pos_tol: convergence threshold on ``|p* - p|`` [m].
            rot_tol: convergence threshold on the rotation angle of ``R* R^T`` [rad].
            restarts: if > 0, rows that failed from ``q_seed`` are retried from ``home`` and
                ``restarts - 1`` uniform random configurations; among converged starts the one
                closest to ``q_seed`` wins.
            seed: seed of the random restarts (reproducible).
            damping: constant part of the LM damping [dimensionless, error units squared].
            max_step: largest joint change per iteration [rad] (trust region).

        Returns:
            ``q [B, n]`` inside the limits, finite (for failed rows the best iterate; for rows
            with a NaN/inf target the clamped seed) and ``converged [B]`` bool. Dtype/device
            follow ``pos``. Never raises for unreachable or invalid targets.
        """
        pos = self._check_vec(pos, "pos", 3)
        rpy = self._check_vec(rpy, "rpy", 3)
        if rpy.shape != pos.shape:
            raise ValueError(f"rpy must have the shape of pos {list(pos.shape)}, got {list(rpy.shape)}")
        q_seed = self._check_q(q_seed, "q_seed")
        batch = pos.shape[:-1]
        if q_seed.shape[:-1] != batch and q_seed.ndim != 1:
            raise ValueError(f"q_seed must have shape {[*batch, self._n]} or [{self._n}], "
                             f"got {list(q_seed.shape)}")
        if not (isinstance(max_iters, int) and max_iters >= 0):
            raise ValueError(f"max_iters must be an int >= 0, got {max_iters!r}")
        if not isinstance(restarts, int) or restarts < 0:
            raise ValueError(f"restarts must be an int >= 0, got {restarts!r}")
        for field, value in (("pos_tol", pos_tol), ("rot_tol", rot_tol), ("damping", damping),
                             ("max_step", max_step)):
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"{field} must be a positive number, got {value!r}")
        dtype, device = pos.dtype, pos.device
        n = self._n
        with torch.no_grad():
            p_t = pos.reshape(-1, 3)
            rpy_t = rpy.to(dtype=dtype, device=device).reshape(-1, 3)
            B = p_t.shape[0]
            q0 = q_seed.to(dtype=dtype, device=device).expand(*batch, n).reshape(B, n)
            params, tool, lo, hi, home = self._constants(dtype, device)
            q0 = torch.clamp(q0, lo, hi)
            valid = torch.isfinite(p_t).all(-1) & torch.isfinite(rpy_t).all(-1)
            p_t = torch.where(valid.unsqueeze(-1), p_t, torch.zeros_like(p_t))
            r_t = rpy_to_matrix(torch.where(valid.unsqueeze(-1), rpy_t, torch.zeros_like(rpy_t)))
            consts = (params, tool, lo, hi)
            opts = (max_iters, pos_tol, rot_tol, damping, max_step)
            q, ok = _lm_solve(p_t, r_t, q0, valid, consts, opts)
            if restarts > 0 and B > 0:
                fail = (valid & ~ok).nonzero().squeeze(-1)
                if fail.numel() > 0:
                    F = fail.numel()
                    gen = torch.Generator().manual_seed(seed)
                    rand = torch.rand(restarts - 1, F, n, generator=gen, dtype=torch.float64)
                    rand = rand.to(dtype=dtype, device=device) * (hi - lo) + lo
                    seeds = torch.cat([home.expand(1, F, n), rand], 0)  # [R, F, n]
                    R = seeds.shape[0]
                    qs, oks = _lm_solve(p_t[fail].repeat(R, 1), r_t[fail].repeat(R, 1, 1),
                                        seeds.reshape(R * F, n), valid.new_ones(R * F),
                                        consts, opts)
                    qs, oks = qs.view(R, F, n), oks.view(R, F)
                    dist = ((qs - q0[fail]) ** 2).sum(-1).masked_fill(~oks, math.inf)
                    pick = dist.argmin(0)
                    found = oks.any(0)
                    best = qs[pick, torch.arange(F, device=device)]
                    q[fail] = torch.where(found.unsqueeze(-1), best, q[fail])
                    ok[fail] = found
            q = torch.where(valid.unsqueeze(-1), q, q0)
        return q.reshape(*batch, n), (ok & valid).reshape(batch)

    def ik_world(
        self, pos: torch.Tensor, rpy: torch.Tensor, q_seed: torch.Tensor, **kwargs: Any
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`ik` for a racket target given in the WORLD frame (``pos [B, 3]`` m, ``rpy [B, 3]``
        rad); keyword arguments as :meth:`ik`. Returns ``(q [B, n], converged [B])``."""
        from ttrl.frames import matrix_to_rpy

        pos = self._check_vec(pos, "pos", 3)
        rpy = self._check_vec(rpy, "rpy", 3)
        rot_b = self.rot_world_to_base(rpy_to_matrix(rpy))
        return self.ik(self.world_to_base(pos), matrix_to_rpy(rot_b), q_seed, **kwargs)


def _lm_solve(
    p_t: torch.Tensor,
    r_t: torch.Tensor,
    q: torch.Tensor,
    active: torch.Tensor,
    consts: tuple[torch.Tensor, ...],
    opts: tuple[Any, ...],
) -> tuple[torch.Tensor, torch.Tensor]:
    """Batched LM from ``q [B, n]`` towards (``p_t [B, 3]``, ``r_t [B, 3, 3]``); rows with
    ``active`` False are left alone. Returns (q [B, n], converged [B])."""
    params, tool, lo, hi = consts
    max_iters, pos_tol, rot_tol, damping, max_step = opts
    B, n = q.shape
    eye = torch.eye(n, dtype=q.dtype, device=q.device)
    best_q = q.clone()
    best_e = torch.full((B,), math.inf, dtype=q.dtype, device=q.device)
    conv = torch.zeros(B, dtype=torch.bool, device=q.device)
    for k in range(max_iters + 1):
        p, r, jac = dh_fk_jacobian(q, params, tool)
        err = torch.cat([p_t - p, so3_log(r_t @ r.transpose(1, 2))], -1)
        conv = (err[:, :3].norm(dim=-1) <= pos_tol) & (err[:, 3:].norm(dim=-1) <= rot_tol)
        e2 = 0.5 * (err * err).sum(-1)
        better = e2 < best_e
        best_e = torch.where(better, e2, best_e)
        best_q = torch.where(better.unsqueeze(-1), q, best_q)
        done = conv | ~active
        if k == max_iters or bool(done.all()):
            break
        jt = jac.transpose(1, 2)
        a = jt @ jac + (e2 + damping).view(B, 1, 1) * eye
        dq = torch.linalg.solve(a, jt @ err.unsqueeze(-1)).squeeze(-1)
        scale = (max_step / dq.abs().amax(-1).clamp_min(1e-12)).clamp(max=1.0)
        q_new = torch.clamp(q + dq * scale.unsqueeze(-1), lo, hi)
        q = torch.where(done.unsqueeze(-1), q, q_new)
    return torch.where(conv.unsqueeze(-1), q, best_q), conv & active
