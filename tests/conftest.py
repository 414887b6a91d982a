"""Suite-wide test settings: torch runs single-threaded.

The tests use small batches, and on a loaded 2-core CI machine intra-op threading makes
them several times slower, not faster.
"""

from __future__ import annotations

import torch

torch.set_num_threads(1)
