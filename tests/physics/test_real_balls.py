"""The ball model on the shared real recordings (issue 15's held-out protocol,
ttrl.physics.protocol), against the numbers measured with it (README, ball model section):
each within a margin, and the spin model beside the paper's spinless one."""

from __future__ import annotations

import numpy as np
import pytest

from ttrl.physics.protocol import run_file


def _median(res, key: str = "30ms_after_bounce") -> float:
    return float(np.median(res.errors[key]))


def test_topspin_needs_the_spin_model() -> None:
    """mn5008_topspin: the spinless fit is refused (its bounce would create energy); the
    spin model predicts 30 ms after the bounce within the issue's 35 mm (24.6 mm measured)
    and the bounce time within 10 ms (3.5 ms; the spinless model before: 51 ms)."""
    paper = run_file("mn5008_topspin", "paper")
    assert paper.fit_error is not None and "creates energy" in paper.fit_error
    spin = run_file("mn5008_topspin", "spin")
    assert spin.fit_error is None and len(spin.errors["30ms_after_bounce"]) == 4
    assert _median(spin) < 35.0
    assert _median(spin) == pytest.approx(24.6, abs=5.0)
    assert float(np.median(np.abs(spin.bounce_time_error))) < 10.0
    # Topspin: the fitted flights' mean spin is topspin for a ball flying to -x (w_y < 0).
    assert spin.fitted["spin_prior"][0][1] < -50.0


def test_no_spin_file_with_the_paper_model() -> None:
    """no_spin_robot_simple with the paper's model: 21.7 / 54.0 mm (median / p90) 30 ms
    after the bounce (the issue's 21.4 / 49.9 with the earlier fitter)."""
    paper = run_file("no_spin_robot_simple", "paper")
    e = np.asarray(paper.errors["30ms_after_bounce"])
    assert len(e) == 24
    assert np.median(e) == pytest.approx(21.7, abs=4.0)
    assert np.percentile(e, 90) == pytest.approx(54.0, abs=10.0)
    assert paper.fitted["n_bounces"] == 24
