"""Evaluation statistics against known values and scipy."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from ttrl.training.evaluation import summarise, t_interval, wilson_interval


def test_wilson_known_values() -> None:
    # Newcombe (1998), Table I: 81/263 -> (0.2553, 0.3662); 15/148 -> (0.0624, 0.1605).
    lo, hi = wilson_interval(81, 263)
    assert lo == pytest.approx(0.2553, abs=1e-4) and hi == pytest.approx(0.3662, abs=1e-4)
    lo, hi = wilson_interval(15, 148)
    assert lo == pytest.approx(0.0624, abs=1e-4) and hi == pytest.approx(0.1605, abs=1e-4)
    lo, hi = wilson_interval(0, 20)  # never below 0, and not degenerate at p = 0
    assert lo == 0.0 and 0.1 < hi < 0.2
    assert all(math.isnan(v) for v in wilson_interval(0, 0))


def test_t_interval_matches_scipy() -> None:
    x = np.random.default_rng(0).normal(0.3, 0.1, 37)
    ref = stats.t.interval(0.95, len(x) - 1, loc=x.mean(), scale=stats.sem(x))
    np.testing.assert_allclose(t_interval(x), ref, rtol=1e-12)
    assert all(math.isnan(v) for v in t_interval(np.array([1.0])))


def test_summarise_counts_only_returned_distances() -> None:
    info = {
        "hit": np.array([1, 1, 1, 0], float),
        "returned": np.array([1, 0, 1, 0], float),
        "distance": np.array([0.2, 0.0, 0.4, 0.0]),
        "sigma": np.array([1.0, 1.2, 1.0, 1.0]),
        "feasible": np.array([1, 1, 1, 0], float),
        "reward": np.array([3.0, 1.0, 2.0, 0.0]),
        "r_hit": np.array([1.0, 1.0, 1.0, 0.0]),
    }
    r = summarise(info)
    assert (r.episodes, r.hits, r.returns) == (4, 3, 2)
    assert r.hit_rate == 0.75 and r.return_rate == 0.5
    assert r.distance_mean == pytest.approx(0.3)
    assert r.hit_ci == pytest.approx(wilson_interval(3, 4))
    assert r.rewards == {"reward": 1.5, "r_hit": 0.75}
    d = r.to_dict()
    assert d["distance_ci"][0] == pytest.approx(t_interval(np.array([0.2, 0.4]))[0])
    assert "mean distance" in r.table()
