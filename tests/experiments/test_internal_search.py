"""experiments/internal_search.py: with nothing searched the study returns the agent's own
balls; the chosen candidate is among the candidates the true world judged, the agent's own
action among them (the internal world itself: tests/experiments/test_imagine.py)."""

from __future__ import annotations

import importlib.util
import sys

import numpy as np
from _entry import EXPERIMENTS


def _script():  # type: ignore[no-untyped-def]
    sys.path.insert(0, str(EXPERIMENTS))
    path = EXPERIMENTS / "internal_search.py"
    spec = importlib.util.spec_from_file_location("internal_search", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules["internal_search"] = mod
    spec.loader.exec_module(mod)
    return mod


def test_nothing_searched_returns_the_agents_own_balls() -> None:
    mod = _script()
    a = mod.run(balls=20, batch=20, seed=7, k=2, rounds=0, outcomes=(), timed=0)
    assert not a["searched"].any()
    np.testing.assert_array_equal(a["returned"], a["mb_returned"])
    b = mod.run(balls=20, batch=20, seed=7, k=4, rounds=1, outcomes=(1, 2, 3), timed=0)
    np.testing.assert_array_equal(b["mb_returned"], a["mb_returned"])  # the same balls
    s = b["searched"]
    assert s.any() and not s[b["outcome"] == 0].any()
    assert (b["oracle"] >= b["returned"]).all()  # the chosen one is among the candidates
    assert (b["oracle"] >= b["mb_returned"]).all()  # and so is the agent's own action
