"""Quintic joint polynomials (eq. 6, Table I) and their exact extrema.

A phase is stored in normalised time eta = t / T in [0, 1] so that time
scaling (section III-D-2) only rescales derivatives: with the phase stretched
by sigma, dq/dt = (dq/deta) / (sigma T) and d2q/dt2 = (d2q/deta2) / (sigma T)^2.
"""

from __future__ import annotations

import torch


def quintic_coefficients(
    q0: torch.Tensor,
    qd0: torch.Tensor,
    qdd0: torch.Tensor,
    q1: torch.Tensor,
    qd1: torch.Tensor,
    qdd1: torch.Tensor,
    T: torch.Tensor,
) -> torch.Tensor:
    """Coefficients ``c [..., 6]`` of ``q(eta) = sum_n c_n eta^n`` meeting eq. (6).

    Boundary values are in physical time units (rad, rad/s, rad/s^2) over a
    phase of duration ``T [...]`` (s, broadcast against the others); the
    returned polynomial is in normalised time eta = t / T.
    """
    T = T.to(q0)
    # Derivatives with respect to eta.
    v0, v1 = qd0 * T, qd1 * T
    a0, a1 = qdd0 * T * T, qdd1 * T * T
    h = q1 - q0
    c0, c1, c2 = q0, v0, 0.5 * a0
    # Closed-form solution of the 3x3 system for c3, c4, c5 at eta = 1.
    c3 = 10.0 * h - 6.0 * v0 - 4.0 * v1 - 1.5 * a0 + 0.5 * a1
    c4 = -15.0 * h + 8.0 * v0 + 7.0 * v1 + 1.5 * a0 - a1
    c5 = 6.0 * h - 3.0 * v0 - 3.0 * v1 - 0.5 * a0 + 0.5 * a1
    return torch.stack([c0, c1, c2, c3, c4, c5], -1)


def polyval(c: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """Evaluate polynomials ``c [..., K]`` (ascending powers) at ``x [...]`` (Horner)."""
    out = torch.zeros_like(x) + c[..., -1]
    for k in range(c.shape[-1] - 2, -1, -1):
        out = out * x + c[..., k]
    return out


def polyder(c: torch.Tensor) -> torch.Tensor:
    """Derivative coefficients ``[..., K-1]`` of ``c [..., K]`` (ascending powers)."""
    k = torch.arange(1, c.shape[-1], dtype=c.dtype, device=c.device)
    return c[..., 1:] * k


def real_roots_candidates(c: torch.Tensor) -> torch.Tensor:
    """Candidate real roots ``[..., K - 1]`` of polynomials ``c [..., K]`` (ascending powers).

    Returns the real parts of all complex roots (companion-matrix eigenvalues),
    polished by two Newton steps on ``c``. Used only to locate extrema: every real
    root is among the candidates, extra ones are harmless because callers evaluate
    the function there and take a maximum. A (near) vanishing leading coefficient is
    replaced by ``1e-9`` times the largest one: the roots that go to infinity leave
    [0, 1] and the finite ones move by ~1e-9 before the Newton polish, so one
    eigenvalue call covers every degree (no recursion over degenerate cases).
    """
    K = c.shape[-1]
    deg = K - 1
    lead = c[..., -1:]
    floor = 1e-9 * c.abs().amax(-1, keepdim=True).clamp_min(torch.finfo(c.dtype).tiny)
    sign = torch.where(lead < 0, -1.0, 1.0).to(c.dtype)
    safe_lead = torch.where(lead.abs() < floor, sign * floor, lead)
    comp = torch.zeros(*c.shape[:-1], deg, deg, dtype=c.dtype, device=c.device)
    if deg > 1:
        comp[..., 1:, :-1] = torch.eye(deg - 1, dtype=c.dtype, device=c.device)
    comp[..., :, -1] = -c[..., :-1] / safe_lead
    roots = torch.linalg.eigvals(comp).real
    dc = polyder(c)
    cc, dcc = c.unsqueeze(-2), dc.unsqueeze(-2)
    for _ in range(2):
        f, df = polyval(cc, roots), polyval(dcc, roots)
        step = f / torch.where(df == 0, torch.ones_like(df), df)
        ok = step.isfinite() & (df != 0)
        roots = torch.where(ok, roots - step, roots)
    return roots


def _values_at_critical_points(c: torch.Tensor) -> torch.Tensor:
    """``p`` at the end points of [0, 1] and at the candidate roots of ``p'`` inside it."""
    cand = real_roots_candidates(polyder(c)).clamp(0.0, 1.0)
    ends = torch.tensor([0.0, 1.0], dtype=c.dtype, device=c.device).expand(*c.shape[:-1], 2)
    return polyval(c.unsqueeze(-2), torch.cat([cand, ends], -1))


def abs_max_on_unit_interval(c: torch.Tensor) -> torch.Tensor:
    """Exact ``max_{eta in [0, 1]} |p(eta)|`` for polynomials ``c [..., K]``.

    The maximum of |p| lies at an end point or at a root of p'; all of them
    are evaluated.
    """
    return _values_at_critical_points(c).abs().amax(-1)


def range_on_unit_interval(c: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Exact ``(min, max)`` of ``p(eta)`` over ``eta in [0, 1]`` for ``c [..., K]``."""
    vals = _values_at_critical_points(c)
    return vals.amin(-1), vals.amax(-1)


def _unit_quadratic_roots(q: torch.Tensor) -> torch.Tensor:
    """Candidate roots ``[..., 2]`` in [0, 1] of ``q0 + q1 x + q2 x^2`` (``q [..., 3]``).

    Every real root in [0, 1] is among them; where there is none (or the
    polynomial vanishes) the candidates are other points of [0, 1], harmless to
    callers that take a max or min of a function over candidates and end points.
    The root pair is computed as ``qq / q2`` and ``q0 / qq`` with
    ``qq = -(q1 + sign(q1) sqrt(disc)) / 2``, which avoids cancellation and covers the
    linear case ``q2 = 0``.
    """
    return _unit_roots(*q.unbind(-1), dim=-1)


def _unit_roots(a: torch.Tensor, b: torch.Tensor, c: torch.Tensor, dim: int) -> torch.Tensor:
    """:func:`_unit_quadratic_roots` of ``a + b x + c x^2`` given as three tensors of one
    shape; the root pair is stacked at ``dim``."""
    disc = (b * b - 4.0 * a * c).clamp_min_(0.0)
    qq = (b + torch.copysign(disc.sqrt_(), b)).mul_(-0.5)
    roots = torch.stack([qq / c, a / qq], dim)
    return torch.nan_to_num_(roots, nan=0.0, posinf=0.0, neginf=0.0).clamp_(0.0, 1.0)


def accel_limited_time(ddq_max: torch.Tensor, alim: torch.Tensor) -> torch.Tensor:
    """``[...]`` the shortest duration of a phase whose largest ``|F''|`` per joint, in
    phase-time units (eta in [0, 1]), is ``ddq_max [..., n]`` [rad], within the joints'
    acceleration limits ``alim [n]`` [rad/s^2]: stretched to a duration D the accelerations
    are ``F'' / D^2``, so ``D >= sqrt(max_j ddq_max_j / A_j)`` (what an arm with known
    acceleration limits adds to the speed's time scaling, III-D-2)."""
    return (ddq_max / alim).amax(-1).sqrt()


def rest_start_extrema(
    h: torch.Tensor, v: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Exact extrema over eta in [0, 1] of the Table I phase shape, in closed form.

    The phase starting at rest, ``q(0) = q_a``, ``q'(0) = q''(0) = 0``, and ending at
    ``q(1) = q_a + h``, ``q'(1) = v``, ``q''(1) = 0`` (derivatives in eta, so ``v`` is the
    joint velocity times the phase duration) is ``q_a + F`` with
    ``F = c3 eta^3 + c4 eta^4 + c5 eta^5``. Its derivatives factor as
    ``F' = eta^2 Q1``, ``F'' = eta Q2`` and ``F''' = Q3`` with quadratics ``Q1..Q3``,
    so every critical point is a quadratic root: no eigenvalue problem (what
    :func:`abs_max_on_unit_interval` pays for general quintics). The backward phase of
    Table I (from the hit back to rest) is this shape reflected in time with ``v``
    negated, so it has the same extrema for ``(h, -v)``.

    Args:
        h: ``[...]`` joint travel of the phase [rad].
        v: ``[...]`` end velocity in eta units [rad] (broadcast against ``h``).

    Returns:
        ``(max |F'|, min F, max F, max |F''|)``, each ``[...]``.
    """
    # One product with a constant matrix gives (c3, c4, c5) and the three quadratics
    # F' / eta^2 = (3 c3, 4 c4, 5 c5), F'' / eta = (6 c3, 12 c4, 20 c5) and F(3) = (6 c3,
    # 24 c4, 60 c5): at one plan the cost is the number of torch calls, not the arithmetic.
    # Coefficient-major ([polynomial, coefficient, element]), so every operand below is a
    # contiguous block, and x^3, x^2, x by products, not pow: ~3x faster at B = 1024.
    h, v = torch.broadcast_tensors(h, v)
    shape = h.shape
    h, v = h.reshape(-1), v.reshape(-1)
    polys = (_constant(_EXTREMA_ROWS, h).T @ torch.stack([h, v])).view(4, 3, -1)
    x = _unit_roots(*polys[1:].unbind(1), dim=1)  # [3, 2, N]: roots of F', F'', F(3)
    # F at the roots of F', F' at those of F'', F'' at those of F(3) (factored Horner):
    # x^3 (c3 + x (c4 + x c5)), x^2 Q1(x), x Q2(x); the end points are known: F = 0, h;
    # F' = 0, v; F'' = 0, 0 (Table I).
    a0, a1, a2 = (t.unsqueeze(1) for t in polys[:3].unbind(1))  # [3, 1, N]
    vals = torch.addcmul(a0, x, torch.addcmul(a1, x, a2)).mul_(x)
    vals[:2].mul_(x[:2])
    vals[0].mul_(x[0])
    pos, speed, acc = vals.unbind(0)  # [2, N] each
    pos_min = torch.minimum(pos.amin(0), h.clamp_max(0.0))
    pos_max = torch.maximum(pos.amax(0), h.clamp_min(0.0))
    speed_max = torch.maximum(speed.abs().amax(0), v.abs())
    acc_max = acc.abs().amax(0)
    return speed_max.view(shape), pos_min.view(shape), pos_max.view(shape), acc_max.view(shape)


# Rows h and v of the Table I shape's coefficients: (c3, c4, c5), then the quadratics
# F' / eta^2, F'' / eta and F(3) (see rest_start_extrema).
_C345 = ((10.0, -15.0, 6.0), (-4.0, 7.0, -3.0))
_EXTREMA_ROWS = tuple(
    tuple(
        c * f
        for scale in ((1, 1, 1), (3, 4, 5), (6, 12, 20), (6, 24, 60))
        for c, f in zip(row, scale, strict=True)
    )
    for row in _C345
)
# (q_rest, h, v) -> both Table I phases' coefficients (phase, power), see table1_coefficients.
_TABLE1_ROWS = (
    (1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0),
    (0.0, 0.0, 0.0, 10.0, -15.0, 6.0, 1.0, 0.0, 0.0, -10.0, 15.0, -6.0),
    (0.0, 0.0, 0.0, -4.0, 7.0, -3.0, 0.0, 1.0, 0.0, -6.0, 8.0, -3.0),
)
_CONSTANTS: dict[tuple, torch.Tensor] = {}


def _constant(rows: tuple[tuple[float, ...], ...], like: torch.Tensor) -> torch.Tensor:
    """``rows`` as a tensor in the dtype/device of ``like``, cached (built outside inference
    mode, so it serves autograd callers too)."""
    key = (rows, like.dtype, like.device)
    if key not in _CONSTANTS:
        with torch.inference_mode(False):
            _CONSTANTS[key] = torch.tensor(rows, dtype=like.dtype, device=like.device)
    return _CONSTANTS[key]


def table1_coefficients(q_rest: torch.Tensor, h: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Both Table I phases as ``[..., 2, n, 6]`` coefficients in eta (phase, joint, power).

    The forward phase runs from rest at ``q_rest`` to ``q_rest + h`` with velocity ``v``
    (eta units), the backward one back to rest: :func:`quintic_coefficients` with those
    boundary values, written out (two thirds of the coefficients are 0, 1 or shared).

    Args:
        q_rest: ``[..., n]`` rest configuration [rad].
        h: ``[..., n]`` travel to the hit [rad].
        v: ``[..., n]`` hit velocity times the phase duration [rad].
    """
    # One product with a constant matrix (few torch calls); the coefficients are sums of
    # Table I's integer multiples of q_rest, h and v.
    qhv = torch.stack(torch.broadcast_tensors(q_rest, h, v), -1)  # [..., n, 3]
    c = (qhv @ _constant(_TABLE1_ROWS, qhv)).unflatten(-1, (2, 6))  # [..., n, 2, 6]
    return c.transpose(-3, -2).contiguous()


def rest_shape(s: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """The Table I phase shape ``q_a + h A(s) + v B(s)`` (see
    :func:`rest_start_extrema`): ``(A, B, A', B')`` at ``s [...]``.

    ``A = 10 s^3 - 15 s^4 + 6 s^5`` (rest to rest over a unit travel) and
    ``B = -4 s^3 + 7 s^4 - 3 s^5`` (zero travel, unit end velocity).
    """
    s2 = s * s
    s3 = s2 * s
    a = s3 * (10.0 + s * (-15.0 + 6.0 * s))
    b = s3 * (-4.0 + s * (7.0 - 3.0 * s))
    da = 30.0 * s2 * (1.0 - s).square()
    db = s2 * (-12.0 + s * (28.0 - 15.0 * s))
    return a, b, da, db
