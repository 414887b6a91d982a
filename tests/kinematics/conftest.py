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


@pytest.fixture(params=["fast", "reference"])
def path(request: pytest.FixtureRequest) -> Iterator[str]:
    """Run the test on each FK path of :class:`ttrl.kinematics.Arm`: the fast kernel and the
    pytorch-kinematics reference (:func:`ttrl.kinematics.reference_path`)."""
    from ttrl.kinematics import reference_path

    if request.param == "fast":
        yield "fast"
    else:
        with reference_path():
            yield "reference"
