"""ttrl.frames: roll-pitch-yaw round trips (including gimbal lock) and the table regions."""

from __future__ import annotations

import math

import numpy as np
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from ttrl.frames import Table, matrix_to_rpy, rpy_to_matrix


@settings(max_examples=200, deadline=None)
@given(
    st.tuples(
        st.floats(-math.pi, math.pi),
        st.floats(-math.pi / 2, math.pi / 2),
        st.floats(-math.pi, math.pi),
    )
)
def test_rpy_matches_scipy_and_round_trips(rpy) -> None:
    r = rpy_to_matrix(torch.tensor(rpy, dtype=torch.float64))
    # scipy's intrinsic "ZYX" with angles (yaw, pitch, roll) is R = Rz Ry Rx.
    ref = Rotation.from_euler("ZYX", [rpy[2], rpy[1], rpy[0]]).as_matrix()
    np.testing.assert_allclose(r.numpy(), ref, atol=1e-12)
    back = rpy_to_matrix(matrix_to_rpy(r))
    np.testing.assert_allclose(back.numpy(), ref, atol=1e-7)


def test_gimbal_lock_round_trips() -> None:
    # Racket frame with its x axis vertical: pitch = +-90 deg, roll and yaw mixed.
    for pitch in (math.pi / 2, -math.pi / 2):
        for roll, yaw in ((0.3, -1.1), (2.0, 0.5), (-3.0, 3.0)):
            r = rpy_to_matrix(torch.tensor([roll, pitch, yaw], dtype=torch.float64))
            rpy = matrix_to_rpy(r)
            assert abs(float(rpy[1]) - pitch) < 1e-12
            np.testing.assert_allclose(rpy_to_matrix(rpy).numpy(), r.numpy(), atol=1e-12)
    m = torch.tensor([[0.0, 0.0, 1.0], [0.0, -1.0, 0.0], [1.0, 0.0, 0.0]], dtype=torch.float64)
    np.testing.assert_allclose(rpy_to_matrix(matrix_to_rpy(m)).numpy(), m.numpy(), atol=1e-12)


def test_table_regions() -> None:
    t = Table()
    assert (t.height, t.length, t.width, t.net_height) == (0.76, 2.74, 1.525, 0.1525)
    pts = torch.tensor([[-1.0, 0.0, 0.8], [1.0, 0.7, 0.8], [1.4, 0.0, 0.8], [0.5, -0.77, 0.8]])
    assert t.robot_half(pts).tolist() == [True, False, False, False]
    assert t.opponent_half(pts).tolist() == [False, True, False, False]
