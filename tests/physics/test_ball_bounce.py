"""racket_bounce against eq. (2) written out by hand (numpy float64)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from _ball_reference import eq2
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.transform import Rotation

from ttrl.physics import BallModel, racket_bounce

vec = arrays(np.float64, 3, elements=st.floats(-20, 20))
quat = arrays(np.float64, 4, elements=st.floats(-1, 1)).filter(lambda q: np.linalg.norm(q) > 0.1)
kvec = st.tuples(st.floats(0, 1), st.floats(0, 1), st.floats(-1, -0.05))


@settings(max_examples=60, deadline=None)
@given(b=vec, v=vec, q=quat, k=kvec)
def test_matches_hand_written_eq2(b, v, q, k) -> None:
    rot = Rotation.from_quat(q).as_matrix()
    expected = eq2(b, v, rot, np.array(k))
    for dtype, tol in ((torch.float64, 1e-10), (torch.float32, 2e-4)):
        out = racket_bounce(
            torch.tensor(b[None], dtype=dtype),
            torch.tensor(v[None], dtype=dtype),
            torch.tensor(rot[None], dtype=dtype),
            k,
        )
        assert out.dtype == dtype and out.shape == (1, 3)
        np.testing.assert_allclose(out[0].double().numpy(), expected, atol=tol * 40, rtol=tol)


def test_batched_with_per_row_k() -> None:
    rng = np.random.default_rng(0)
    n = 64
    b, v = rng.normal(0, 5, (n, 3)), rng.normal(0, 3, (n, 3))
    rot = Rotation.random(n, random_state=1).as_matrix()
    k = np.stack([rng.uniform(0, 1, n), rng.uniform(0, 1, n), rng.uniform(-1, -0.1, n)], 1)
    out = racket_bounce(torch.tensor(b), torch.tensor(v), torch.tensor(rot), torch.tensor(k))
    expected = np.stack([eq2(b[i], v[i], rot[i], k[i]) for i in range(n)])
    np.testing.assert_allclose(out.numpy(), expected, atol=1e-12)


def test_static_flat_racket_is_the_table_case() -> None:
    """R = I, v = 0: b_o = K b_i (the paper's table bounce)."""
    k = BallModel().k_racket
    b = torch.tensor([[1.0, -2.0, -3.0]], dtype=torch.float64)
    out = racket_bounce(b, torch.zeros(1, 3, dtype=torch.float64), torch.eye(3)[None].double(), k)
    np.testing.assert_allclose(out[0].numpy(), np.array(k) * b[0].numpy(), atol=1e-15)


def test_normal_is_the_racket_z_axis() -> None:
    """A racket facing +x (its z axis = world x) flips and scales the ball's x velocity
    relative to the moving racket, and keeps the tangential (y, z) components."""
    rot = torch.tensor(Rotation.from_euler("y", 90, degrees=True).as_matrix())[None]
    b = torch.tensor([[-5.0, 0.3, 1.0]], dtype=torch.float64)
    v = torch.tensor([[2.0, 0.0, 0.0]], dtype=torch.float64)
    out = racket_bounce(b, v, rot, (1.0, 1.0, -0.8))
    np.testing.assert_allclose(out[0].numpy(), [2.0 + 0.8 * 7.0, 0.3, 1.0], atol=1e-12)


@pytest.mark.parametrize(
    "kwargs, name",
    [
        (dict(ball_vel=torch.full((1, 3), float("nan"), dtype=torch.float64)), "ball_vel"),
        (dict(racket_vel=torch.ones(1, 2, dtype=torch.float64)), "racket_vel"),
        (dict(racket_vel=torch.ones(2, 3, dtype=torch.float64)), "racket_vel"),
        (dict(racket_rot=2 * torch.eye(3, dtype=torch.float64)[None]), "racket_rot"),
        (dict(racket_rot=torch.diag(torch.tensor([1.0, 1.0, -1.0])).double()[None]), "racket_rot"),
        (dict(racket_rot=torch.eye(3)[None]), "racket_rot"),  # float32 vs float64
        (dict(k=(1.0, 1.0)), "k"),
        (dict(k=(1.0, float("inf"), -0.8)), "k"),
        (dict(k="abc"), "k"),
    ],
)
def test_bad_input_raises_value_error_naming_the_argument(kwargs, name) -> None:
    args = dict(
        ball_vel=torch.ones(1, 3, dtype=torch.float64),
        racket_vel=torch.zeros(1, 3, dtype=torch.float64),
        racket_rot=torch.eye(3, dtype=torch.float64)[None],
        k=(1.0, 1.0, -0.8),
    )
    args.update(kwargs)
    with pytest.raises(ValueError, match=rf"^{name}\b"):
        racket_bounce(**args)
