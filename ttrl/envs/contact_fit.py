"""The torch backend's racket law fitted to a simulator's own racket contacts (issue 11).

The torch backend applies eq. (2) at the racket (``BallModel.k_racket``), or, for a spinning
ball, the friction contact of :func:`ttrl.physics.dynamics.racket_bounce_spin` (``k_racket``
and ``racket_friction``); PyBullet's ``contact: engine`` resolves the contact with its own
solver (restitution and Coulomb friction). This module measures the second and fits the
first to it:

- :func:`collect_contacts`: the racket contacts of env steps played by a policy on the
  env's own launches, from :attr:`ttrl.envs.pybullet_sim.PyBulletSimulator.contacts` (the
  incoming ball velocity and spin, the racket's frame and contact-point velocity, the
  outgoing ball velocity);
- :class:`ContactLaw`: the torch law with given parameters, its predicted outgoing
  velocities (the maths of :mod:`ttrl.physics.dynamics`, called, not copied);
- :func:`fit_contact_law`: its parameters by nonlinear least squares on the outgoing
  velocities (``scipy.optimize.least_squares``), with standard errors from the Jacobian at
  the solution and the residuals;
- :func:`compare`: residuals of a law on held-out contacts, per-component bias with a
  confidence interval (Student t) and a paired test of the velocity error against zero.

``experiments/fit_contact.py`` runs them on PyBullet's engine contacts.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from ttrl.physics import BallModel
from ttrl.physics._checks import check_tensor
from ttrl.physics.dynamics import racket_bounce_spin, racket_bounce_velocity

MAX_STEPS = 1000  # env steps of one seed's study: seed + 1's start where seed's would end


def step_seed(seed: int, step: int) -> int:
    """The env seed of step ``step`` (0 to ``MAX_STEPS - 1``) of a study of env steps seeded
    ``seed`` (:func:`collect_contacts`, ``ttrl.training.identification.observe_hits``):
    ``seed * MAX_STEPS + step``, so no two (seed, step) pairs play the same balls."""
    if not 0 <= int(step) < MAX_STEPS:
        raise ValueError(f"step: expected 0 to {MAX_STEPS - 1}, got {step!r}")
    return int(seed) * MAX_STEPS + int(step)


# The fitted parameters, in the order of the least-squares vector.
RESTITUTION = ("k_tangential", "k_normal")
FRICTION = ("k_tangential", "k_normal", "friction_inv")
LAWS = {"restitution": RESTITUTION, "friction": FRICTION}


def _array(name: str, x: Any, shape: tuple[int | None, ...]) -> np.ndarray:
    """``x`` as a finite float64 array of ``shape`` (None: any length), else ValueError
    naming ``name`` (:func:`ttrl.physics._checks.check_tensor`)."""
    try:
        a = np.asarray(x.detach().cpu() if isinstance(x, torch.Tensor) else x, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name}: expected an array of numbers, got {type(x).__name__}") from err
    return check_tensor(name, torch.from_numpy(a), shape).numpy()


@dataclass(frozen=True)
class Contacts:
    """``M`` racket contacts, world frame, SI units (float64 arrays).

    Attributes:
        vel_in, vel_out: ``[M, 3]`` ball velocity before and after the contact [m/s].
        spin_in: ``[M, 3]`` ball angular velocity before the contact [rad/s].
        racket_vel: ``[M, 3]`` velocity of the racket point under the ball [m/s].
        rot: ``[M, 3, 3]`` racket frame (racket -> world; z the face normal).
        spin_out: ``[M, 3]`` ball angular velocity after [rad/s] (reported, not fitted).
        offset: ``[M, 3]`` ball centre in the racket frame at the contact [m] (where on the
            racket it met: face or rim; reported, not fitted).
    """

    vel_in: np.ndarray
    vel_out: np.ndarray
    spin_in: np.ndarray
    racket_vel: np.ndarray
    rot: np.ndarray
    spin_out: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    offset: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))

    def __post_init__(self) -> None:
        vel_in = _array("vel_in", self.vel_in, (None, 3))
        m = vel_in.shape[0]
        if m == 0:
            raise ValueError("vel_in: no contacts (M = 0)")
        arrays = {"vel_in": vel_in}
        for name in ("vel_out", "spin_in", "racket_vel"):
            arrays[name] = _array(name, getattr(self, name), (m, 3))
        rot = _array("rot", self.rot, (m, 3, 3))
        ortho = np.abs(np.swapaxes(rot, -1, -2) @ rot - np.eye(3)).max(axis=(-1, -2))
        if (ortho > 1e-6).any() or (np.linalg.det(rot) <= 0).any():
            raise ValueError("rot: not rotation matrices (R^T R != I or det R <= 0)")
        arrays["rot"] = rot
        for name in ("spin_out", "offset"):
            a = np.asarray(getattr(self, name), dtype=np.float64)
            arrays[name] = np.zeros((m, 3)) if a.size == 0 else _array(name, a, (m, 3))
        for name, a in arrays.items():
            object.__setattr__(self, name, a)

    def __len__(self) -> int:
        return int(self.vel_in.shape[0])

    def index(self, rows: np.ndarray | Sequence[int] | slice) -> Contacts:
        """The contacts ``rows``."""
        return Contacts(
            self.vel_in[rows], self.vel_out[rows], self.spin_in[rows], self.racket_vel[rows],
            self.rot[rows], self.spin_out[rows], self.offset[rows],
        )  # fmt: skip

    @classmethod
    def cat(cls, parts: Sequence[Contacts]) -> Contacts:
        """The contacts of ``parts`` one after the other."""
        if not parts:
            raise ValueError("parts: nothing to concatenate")
        names = ("vel_in", "vel_out", "spin_in", "racket_vel", "rot", "spin_out", "offset")
        return cls(*(np.concatenate([getattr(p, k) for p in parts]) for k in names))

    def on_face(self, racket_radius: float) -> np.ndarray:
        """``[M]`` bool: the ball centre over the face disc (``racket_radius`` [m]), so the
        contact normal is the face normal; the others met the rim."""
        return np.hypot(self.offset[:, 0], self.offset[:, 1]) <= racket_radius

    def relative(self) -> tuple[np.ndarray, np.ndarray]:
        """The ball's velocity relative to the racket point in the racket frame, before and
        after: ``R^T (b - v)`` ``[M, 3]`` each (z: along the face normal)."""
        rt = np.swapaxes(self.rot, -1, -2)
        rel_in = np.einsum("mij,mj->mi", rt, self.vel_in - self.racket_vel)
        rel_out = np.einsum("mij,mj->mi", rt, self.vel_out - self.racket_vel)
        return rel_in, rel_out

    def impulse_ratio(self) -> np.ndarray:
        """``[M]`` tangential over normal impulse, ``|dv_t| / |dv_n|`` of the relative
        velocity in the racket frame: the least Coulomb friction each contact needs (a
        contact at the cap has exactly ``mu``)."""
        rel_in, rel_out = self.relative()
        d = rel_out - rel_in
        return np.linalg.norm(d[:, :2], axis=-1) / np.maximum(np.abs(d[:, 2]), 1e-12)


@dataclass(frozen=True)
class ContactLaw:
    """The torch backend's racket law with given parameters.

    ``friction_inv = 1 / racket_friction``: 0 (no Coulomb cap) with zero spin is eq. (2),
    ``b_o - v = R K R^T (b_i - v)`` (:func:`~ttrl.physics.dynamics.racket_bounce_velocity`);
    otherwise the friction contact (:func:`~ttrl.physics.dynamics.racket_bounce_spin`),
    whose tangential impulse is capped at ``mu (1 - k_n) |v_n|`` and which reads the ball's
    spin (``use_spin``; False: the ball taken as spinless, what the torch backend knows of a
    ball launched without spin). The torch backend applies the friction contact to spinning
    balls only: a spinless ball there bounces by eq. (2) whatever ``racket_friction`` is.

    Attributes:
        k_tangential: tangential factor of ``K`` (both face axes; a round racket's rubber
            has no direction).
        k_normal: normal factor of ``K`` (< 0).
        friction_inv: ``1 / mu`` (>= 0; 0: no cap).
        use_spin: pass the contacts' incoming spin to the friction contact.
    """

    k_tangential: float = 1.0
    k_normal: float = -0.78
    friction_inv: float = 0.0
    use_spin: bool = True

    def __post_init__(self) -> None:
        for name in ("k_tangential", "k_normal", "friction_inv"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise ValueError(f"{name}: expected a finite number, got {v!r}")
        if self.k_normal >= 0:
            raise ValueError(
                f"k_normal: must be < 0 (it flips the normal velocity), got {self.k_normal}"
            )
        if self.k_tangential < 0:
            raise ValueError(f"k_tangential: must be >= 0, got {self.k_tangential}")
        if self.friction_inv < 0:
            raise ValueError(f"friction_inv: must be >= 0 (0: no cap), got {self.friction_inv}")

    @property
    def k_racket(self) -> tuple[float, float, float]:
        """``BallModel.k_racket`` of this law."""
        return (self.k_tangential, self.k_tangential, self.k_normal)

    @property
    def racket_friction(self) -> float:
        """``BallModel.racket_friction`` of this law (``inf``: no cap)."""
        return math.inf if self.friction_inv == 0 else 1.0 / self.friction_inv

    @classmethod
    def of(cls, model: BallModel, use_spin: bool = True) -> ContactLaw:
        """The law the torch backend applies with ``model`` (``k_racket`` with equal
        tangentials): to a spinning ball (``use_spin``) the friction contact with
        ``racket_friction``; to a spinless one (``use_spin=False``) eq. (2), no Coulomb cap,
        whatever ``racket_friction`` is (the torch backend's spinless balls never meet it)."""
        if not isinstance(model, BallModel):
            raise ValueError(f"model: expected a BallModel, got {type(model).__name__}")
        kx, ky, kz = model.k_racket
        if kx != ky:
            raise ValueError(f"model: k_racket's tangentials differ ({kx} != {ky})")
        return cls(kx, kz, model.friction_inv("racket") if use_spin else 0.0, use_spin)

    def predict(self, contacts: Contacts, model: BallModel | None = None) -> np.ndarray:
        """Outgoing ball velocities ``[M, 3]`` [m/s] of ``contacts`` by this law (``model``:
        the ball's radius and inertia for the friction contact; default ``BallModel()``)."""
        model = BallModel() if model is None else model
        t = lambda a: torch.from_numpy(np.ascontiguousarray(a))  # noqa: E731
        k = torch.tensor(self.k_racket, dtype=torch.float64)
        vel_in, racket_vel, rot = t(contacts.vel_in), t(contacts.racket_vel), t(contacts.rot)
        spin = t(contacts.spin_in) if self.use_spin else torch.zeros_like(vel_in)
        if self.friction_inv == 0.0 and not bool(spin.any()):
            return racket_bounce_velocity(vel_in, racket_vel, rot, k).numpy()
        vel, _ = racket_bounce_spin(
            vel_in, spin, racket_vel, rot, k, self.friction_inv, model.radius, model.inertia
        )
        return vel.numpy()


@dataclass(frozen=True)
class Fit:
    """A least-squares fit of a :class:`ContactLaw` (see :func:`fit_contact_law`).

    Attributes:
        law: the fitted law.
        names: the fitted parameters' names; ``values``, ``std``: their values and standard
            errors (``s^2 (J^T J)^-1``, ``s^2`` the residual variance; ``inf`` where a
            parameter is not identified by the contacts, e.g. a friction cap no contact
            reaches).
        rms: residual rms of the outgoing velocity per world component [m/s] [3].
        n: contacts fitted; ``cost``: ``0.5 sum r^2``; ``success``, ``message``: scipy's.
    """

    law: ContactLaw
    names: tuple[str, ...]
    values: tuple[float, ...]
    std: tuple[float, ...]
    rms: tuple[float, float, float]
    n: int
    cost: float
    success: bool
    message: str

    def to_dict(self) -> dict[str, Any]:
        """Plain numbers (for JSON); ``racket_friction`` and its standard error by the delta
        method (``std(1/f) = std(f) / f^2``) when friction is fitted, and whether the
        contacts identify it (``racket_friction_identified``: False when no contact reaches
        the cap, so ``racket_friction`` is only a value that fits as well as any larger)."""
        out: dict[str, Any] = {
            "n": self.n,
            "params": {k: v for k, v in zip(self.names, self.values, strict=True)},
            "std": {k: _num(s) for k, s in zip(self.names, self.std, strict=True)},
            "k_racket": list(self.law.k_racket),
            "racket_friction": _num(self.law.racket_friction),
            "residual_rms_m_s": list(self.rms),
            "success": self.success,
            "message": self.message,
        }
        if "friction_inv" in self.names:
            f = self.law.friction_inv
            s = self.std[self.names.index("friction_inv")]
            # Not identified (no contact at the cap): any larger mu fits as well.
            out["racket_friction_identified"] = math.isfinite(s)
            out["racket_friction_std"] = _num(s / f**2) if f > 0 else None
        return out


def _num(x: float) -> float | None:
    """``x`` for JSON (None for inf/NaN)."""
    return float(x) if math.isfinite(x) else None


def fit_contact_law(
    contacts: Contacts,
    law: str = "restitution",
    use_spin: bool = True,
    start: ContactLaw | None = None,
    model: BallModel | None = None,
) -> Fit:
    """Fit the torch racket law to ``contacts``' outgoing velocities by least squares.

    Args:
        contacts: the measured contacts.
        law: ``restitution`` (eq. 2: ``k_tangential``, ``k_normal``) or ``friction`` (the
            friction contact: also ``friction_inv = 1 / racket_friction``, >= 0).
        use_spin: the friction contact reads the contacts' incoming spin (False: the ball
            taken as spinless, as the torch backend sees a ball launched without spin).
        start: the starting point (default: the linear least-squares tangential and normal
            factors of the relative velocities); the friction law also starts from caps at
            quantiles of the measured tangential-over-normal impulse and keeps the best.
        model: ball radius and inertia of the friction contact (default ``BallModel()``).

    Returns:
        :class:`Fit`. Residuals are the outgoing velocity's three world components per
        contact; the standard errors treat them as independent with one variance.
    """
    from scipy.optimize import least_squares

    if not isinstance(contacts, Contacts):
        raise ValueError(f"contacts: expected Contacts, got {type(contacts).__name__}")
    if law not in LAWS:
        raise ValueError(f"law: expected one of {sorted(LAWS)}, got {law!r}")
    names = LAWS[law]
    if len(contacts) * 3 <= len(names):
        raise ValueError(f"contacts: {len(contacts)} are too few to fit {len(names)} parameters")
    rel_in, rel_out = contacts.relative()
    if start is None:
        kt = float((rel_in[:, :2] * rel_out[:, :2]).sum() / max((rel_in[:, :2] ** 2).sum(), 1e-12))
        kn = float((rel_in[:, 2] * rel_out[:, 2]).sum() / max((rel_in[:, 2] ** 2).sum(), 1e-12))
        start = ContactLaw(min(max(kt, 0.0), 2.0), min(max(kn, -2.0), -1e-3))
    elif not isinstance(start, ContactLaw):
        raise ValueError(f"start: expected a ContactLaw, got {type(start).__name__}")
    lo = [0.0, -2.0] + ([0.0] if law == "friction" else [])
    hi = [2.0, -1e-6] + ([1e3] if law == "friction" else [])
    x0 = [start.k_tangential, start.k_normal]
    starts = [np.asarray(x0, dtype=np.float64)]
    if law == "friction":
        # The cap is flat where no contact reaches it (zero gradient), so several starts:
        # the given one and caps at quantiles of the measured tangential-over-normal
        # impulse (a capped contact's is mu itself), keeping the lowest cost.
        ratio = contacts.impulse_ratio()
        cands = [start.friction_inv] + [
            1.0 / max(float(np.quantile(ratio, q)), 1e-3) for q in (0.5, 0.8, 0.95, 1.0)
        ]
        starts = [np.asarray([*x0, f], dtype=np.float64) for f in cands]

    def make(x: np.ndarray) -> ContactLaw:
        f = float(x[2]) if law == "friction" else 0.0
        return ContactLaw(float(x[0]), float(x[1]), f, use_spin)

    def residual(x: np.ndarray) -> np.ndarray:
        return (make(x).predict(contacts, model) - contacts.vel_out).reshape(-1)

    sol = min(
        (
            least_squares(
                residual, np.clip(x, lo, hi), bounds=(lo, hi), method="trf", x_scale="jac"
            )
            for x in starts
        ),
        key=lambda r: float(r.cost),
    )
    r = sol.fun.reshape(-1, 3)
    dof = max(r.size - len(names), 1)
    s2 = float((sol.fun**2).sum()) / dof
    jtj = sol.jac.T @ sol.jac
    std = np.full(len(names), math.inf)
    ok = np.abs(sol.jac).sum(0) > 0  # a parameter the residuals do not move is not identified
    if ok.any():
        cov = np.linalg.pinv(jtj[np.ix_(ok, ok)]) * s2
        std[ok] = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    rms = np.sqrt((r**2).mean(0))
    return Fit(
        law=make(sol.x),
        names=names,
        values=tuple(float(v) for v in sol.x),
        std=tuple(float(v) for v in std),
        rms=(float(rms[0]), float(rms[1]), float(rms[2])),
        n=len(contacts),
        cost=float(sol.cost),
        success=bool(sol.success),
        message=str(sol.message),
    )


def compare(
    law: ContactLaw, contacts: Contacts, model: BallModel | None = None, level: float = 0.95
) -> dict[str, Any]:
    """``law``'s outgoing velocities against ``contacts``' measured ones.

    Returns (plain numbers): ``rms`` per world component and of the error's norm [m/s],
    ``bias`` per component with its ``level`` confidence interval (Student t over the
    contacts), a paired Student t test and a Wilcoxon signed-rank test per component of
    predicted minus measured against zero (their p-values), and the same in the racket frame
    (tangential x, y, normal z of the relative velocity), where the law's parameters act.
    """
    from scipy import stats

    if not isinstance(law, ContactLaw):
        raise ValueError(f"law: expected a ContactLaw, got {type(law).__name__}")
    if not isinstance(contacts, Contacts):
        raise ValueError(f"contacts: expected Contacts, got {type(contacts).__name__}")
    if not 0.0 < level < 1.0:
        raise ValueError(f"level: expected a number in (0, 1), got {level!r}")
    pred = law.predict(contacts, model)
    err = pred - contacts.vel_out
    rt = np.swapaxes(contacts.rot, -1, -2)
    err_racket = np.einsum("mij,mj->mi", rt, err)
    n = len(contacts)

    def summary(e: np.ndarray) -> dict[str, Any]:
        mean = e.mean(0)
        sem = e.std(0, ddof=1) / math.sqrt(n) if n > 1 else np.full(3, math.inf)
        half = stats.t.ppf(0.5 + 0.5 * level, max(n - 1, 1)) * sem
        t_p = [
            float(stats.ttest_1samp(e[:, i], 0.0).pvalue) if n > 1 else math.nan for i in range(3)
        ]
        w_p = [
            float(stats.wilcoxon(e[:, i]).pvalue) if n > 1 and np.any(e[:, i] != 0) else 1.0
            for i in range(3)
        ]
        return {
            "rms": [float(v) for v in np.sqrt((e**2).mean(0))],
            "bias": [float(v) for v in mean],
            "bias_ci": [
                [float(a), float(b)] for a, b in zip(mean - half, mean + half, strict=True)
            ],
            "t_test_p": t_p,
            "wilcoxon_p": w_p,
        }

    out = {"n": n, "level": level, "rms_norm": float(np.sqrt((err**2).sum(-1).mean()))}
    out["world"] = summary(err)
    out["racket_frame"] = summary(err_racket)
    return out


def collect_contacts(
    env: Any,
    policy: Callable[[Any], Any],
    batches: int,
    seed: int,
    on_batch: Callable[[int, Any], None] | None = None,
) -> tuple[Contacts, list[np.ndarray]]:
    """The racket contacts of ``batches`` env steps of ``policy`` on ``env``'s balls.

    Args:
        env: a ``TableTennisEnv`` of the PyBullet backend (or one in transforms; its
            ``simulator`` keeps each step's :class:`~ttrl.envs.pybullet_sim.RacketContact`).
        policy: maps the reset observation to one with ``action`` (e.g. the model-based
            agent).
        batches: env steps (at most ``MAX_STEPS``); step ``b`` is seeded
            ``step_seed(seed, b)``.
        seed: the balls' seed.
        on_batch: called as ``on_batch(b, td)`` with each step's result (e.g. to keep the
            actions for a replay in another backend).

    Returns:
        ``(contacts, rows)``: the contacts and, per batch, the rows that were hit.
    """
    if not (isinstance(batches, int) and 1 <= batches <= MAX_STEPS):  # see step_seed
        raise ValueError(f"batches: expected an int in [1, {MAX_STEPS}], got {batches!r}")
    base = env.base_env if hasattr(env, "base_env") else env
    sim = base.simulator
    if not hasattr(sim, "contacts") and getattr(sim, "name", "") != "pybullet":
        raise ValueError(f"env: needs the pybullet backend, got {getattr(sim, 'name', sim)!r}")
    parts, rows_of = [], []
    for b in range(batches):
        env.set_seed(step_seed(seed, b))
        td = policy(env.reset())
        out = env.step(td)
        if on_batch is not None:
            on_batch(b, out)
        recs = sim.contacts
        rows = np.asarray(sorted(recs), dtype=np.int64)
        rows_of.append(rows)
        if rows.size == 0:
            continue
        c = [recs[int(i)] for i in rows]
        parts.append(
            Contacts(
                np.stack([x.vel_in for x in c]),
                np.stack([x.vel_out for x in c]),
                np.stack([x.spin_in for x in c]),
                np.stack([x.racket_vel for x in c]),
                np.stack([x.rot for x in c]),
                np.stack([x.spin_out for x in c]),
                np.stack([x.rot.T @ (x.pos - x.centre) for x in c]),
            )
        )
    if not parts:
        raise ValueError("policy: hit no ball in the collected steps")
    return Contacts.cat(parts), rows_of
