"""BallModel: documented defaults, validation, config round trip."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from ttrl.frames import Table
from ttrl.physics import BallModel


def test_defaults_are_the_documented_literature_values() -> None:
    m = BallModel()
    # shared/reference/constants.md: optimpoly (Koc et al.) g, C_d, table K; racket 0.78;
    # ITTF ball and table.
    assert (m.gravity, m.drag) == (9.802, 0.1414)
    assert m.k_table == (0.68, 0.72, -0.88) and m.k_racket == (1.0, 1.0, -0.78)
    assert (m.radius, m.mass) == (0.02, 0.0027)
    assert m.table == Table() and m.table.height == 0.76
    assert m.contact_height == pytest.approx(0.78)


def test_tensors_follow_dtype_and_device() -> None:
    m = BallModel()
    like = torch.zeros(1, dtype=torch.float32)
    g, kt, kr = m.gravity_vector(like), m.k_table_tensor(like), m.k_racket_tensor(like)
    assert g.dtype == kt.dtype == kr.dtype == torch.float32
    assert g.tolist() == pytest.approx([0.0, 0.0, -9.802])
    assert kt.tolist() == pytest.approx([0.68, 0.72, -0.88])


def test_frozen_and_normalised() -> None:
    m = BallModel(gravity=10, k_table=[0.7, 0.7, -0.9])
    assert isinstance(m.gravity, float) and m.k_table == (0.7, 0.7, -0.9)
    with pytest.raises(dataclasses.FrozenInstanceError):
        m.drag = 0.2  # type: ignore[misc]


@pytest.mark.parametrize(
    "kwargs, name",
    [
        (dict(gravity=-9.8), "gravity"),
        (dict(gravity=0.0), "gravity"),
        (dict(gravity=True), "gravity"),
        (dict(gravity="9.8"), "gravity"),
        (dict(drag=-0.1), "drag"),
        (dict(drag=float("nan")), "drag"),
        (dict(radius=0.0), "radius"),
        (dict(mass=float("inf")), "mass"),
        (dict(k_table=(0.7, 0.7, 0.9)), "k_table"),  # normal entry must be negative
        (dict(k_table=(-0.1, 0.7, -0.9)), "k_table"),
        (dict(k_table=(0.7, 0.7)), "k_table"),
        (dict(k_table="abc"), "k_table"),
        (dict(k_racket=(1.0, float("nan"), -0.8)), "k_racket"),
        (dict(table="table"), "table"),
    ],
)
def test_validation_names_the_field(kwargs, name) -> None:
    with pytest.raises(ValueError, match=rf"^{name}\b"):
        BallModel(**kwargs)


def test_from_dict() -> None:
    m = BallModel.from_dict({"drag": 0.15, "k_table": [0.7, 0.7, -0.9], "table": {"height": 0.8}})
    assert m.drag == 0.15 and m.k_table == (0.7, 0.7, -0.9) and m.table.height == 0.8
    assert m.contact_height == pytest.approx(0.82)
    assert BallModel.from_dict({}) == BallModel()
    with pytest.raises(ValueError, match=r"^cfg\b.*dragg"):
        BallModel.from_dict({"dragg": 0.1})
    with pytest.raises(ValueError, match=r"^table\b"):
        BallModel.from_dict({"table": {"hight": 0.8}})
