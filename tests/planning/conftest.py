"""Planning test fixtures: ``backend`` runs a test on each array backend of the IK and
eq. (5) solvers (``ttrl.kinematics.array_ops``)."""

from __future__ import annotations

import pytest


@pytest.fixture(params=["torch", "numpy"])
def backend(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> str:
    """Run the test once on each array backend of ``ttrl.kinematics.array_ops``, whatever its
    batch sizes (by default a CPU batch of up to NUMPY_MAX_BATCH rows runs on numpy)."""
    from ttrl.kinematics import array_ops

    limit = -1 if request.param == "torch" else 10**9
    monkeypatch.setattr(array_ops, "NUMPY_MAX_BATCH", limit)
    return request.param
