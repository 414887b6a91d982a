"""Kinematics tests run torch single-threaded: IK batches are small tensors, and on a
loaded 2-core CI machine intra-op threading makes them ~10x slower, not faster."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
import torch


@pytest.fixture(autouse=True)
def _single_thread() -> Iterator[None]:
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(params=["torch", "numpy"])
def backend(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> str:
    """Run the test once on each array backend of ``ttrl.kinematics.array_ops``, whatever its
    batch sizes (by default a CPU batch of up to NUMPY_MAX_BATCH rows runs on numpy)."""
    from ttrl.kinematics import array_ops

    limit = -1 if request.param == "torch" else 10**9
    monkeypatch.setattr(array_ops, "NUMPY_MAX_BATCH", limit)
    return request.param
