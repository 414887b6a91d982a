"""Suite-wide test settings and fixtures.

torch runs single-threaded: the tests use small batches, and on a loaded 2-core CI machine
intra-op threading makes them several times slower, not faster. The structured configs that
conf/ selects are registered in Hydra's ConfigStore (as every entry point does, with
``ttrl.training.store.register``), so tests may compose ``conf/`` by path.
"""

from __future__ import annotations

import pytest
import torch

from ttrl.training.store import register

torch.set_num_threads(1)
register()


@pytest.fixture(params=["torch", "numpy"])
def backend(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> str:
    """Run the test once on each array backend of ``ttrl.numerics.xp`` (the IK
    and eq. (5) solvers), whatever its batch sizes (by default a CPU batch of up to
    NUMPY_MAX_BATCH rows runs on numpy)."""
    from ttrl.numerics import xp as array_ops

    limit = -1 if request.param == "torch" else 10**9
    monkeypatch.setattr(array_ops, "NUMPY_MAX_BATCH", limit)
    return request.param
