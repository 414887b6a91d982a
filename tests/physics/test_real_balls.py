"""The ball model on the shared real recordings (issue 15's held-out protocol,
ttrl.physics.protocol), against the numbers measured with it (README, ball model section):
each within a margin, and the spin model beside the paper's spinless one. The kept
variants' numbers are those ``experiments/ball_data.py --out`` wrote to
``results/ball_data/<variant>.json`` (the truth in each is the recorded ball)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from ttrl.physics.protocol import cross_validate, run_file

RESULTS = Path(__file__).resolve().parents[2] / "results" / "ball_data"


def _recorded(variant: str, name: str) -> dict:
    """The summary the experiment recorded for ``variant`` on file ``name``."""
    rows = json.loads((RESULTS / f"{variant}.json").read_text())
    return next(r["summary"] for r in rows if r["name"] == name)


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


def test_no_spin_file_with_the_kept_physics_variant() -> None:
    """no_spin_robot_simple, ``spinless_up_win_clock`` (the stamps on the 180 Hz frame clock,
    the recording's up from its free flights, fit up to 0.12 s past the bounce): the run's
    median meets the issue's target (< 20 mm) and is the README's, it reproduces the
    recorded numbers (the code is deterministic; 0.5 mm for BLAS round-off), and the bounce
    time is within 3 ms (the paper's model: 6.3 ms)."""
    res = run_file("no_spin_robot_simple", "spinless_up_win_clock")
    want = _recorded("spinless_up_win_clock", "no_spin_robot_simple")
    s = res.summary()
    for key in ("30ms_after_bounce", "100ms_after_bounce"):
        assert s[key]["n"] == want[key]["n"] == 24
        assert s[key]["median_mm"] == pytest.approx(want[key]["median_mm"], abs=0.5)
        assert s[key]["p90_mm"] == pytest.approx(want[key]["p90_mm"], abs=0.5)
    # The target on this run's own numbers (19.95 mm measured: 0.05 under it,
    # within what 24 test flights resolve), and the values the README states.
    assert s["30ms_after_bounce"]["median_mm"] < 20.0
    assert s["30ms_after_bounce"]["median_mm"] == pytest.approx(19.95, abs=0.5)
    assert s["30ms_after_bounce"]["p90_mm"] == pytest.approx(31.3, abs=3.0)
    assert s["bounce_time"]["median_ms"] < 3.0
    # The clock: 180 Hz; the up fit found C_d near the pre-bounce fit's 0.115, not 0.087.
    assert res.fitted["camera_period_ms"] == pytest.approx(1000 / 180, abs=2e-3)
    assert 0.10 < res.fitted["values"]["drag"] < 0.13


def test_spin_model_with_clock_and_pre_bounce_spin_prior() -> None:
    """``spin_clock_pre`` on both files: the recorded numbers again, topspin within the
    issue's 35 mm (this run's median, the last file of the loop)."""
    for name, n in (("no_spin_robot_simple", 24), ("mn5008_topspin", 4)):
        s = run_file(name, "spin_clock_pre").summary()
        want = _recorded("spin_clock_pre", name)
        assert s["30ms_after_bounce"]["n"] == want["30ms_after_bounce"]["n"] == n
        got, rec = s["30ms_after_bounce"]["median_mm"], want["30ms_after_bounce"]["median_mm"]
        assert got == pytest.approx(rec, abs=0.5)
        # Left out of the pre-bounce spin prior: topspin's training flights 2, 5 and 6 end
        # at the table (their lowest sample is the last or next to last: no bounce found).
        no_bounce = s["left_out"]["spin_prior_no_bounce"]  # type: ignore[index]
        assert no_bounce == (3 if name == "mn5008_topspin" else 0)
    # The topspin target on this run's own median (20.0 mm measured, README).
    assert got < 35.0
    assert got == pytest.approx(20.0, abs=5.0)


def test_cross_validation_stays_in_the_first_half() -> None:
    """The choices' numbers: 24 first-half flights, each tested once, none of the second
    half (48 flights: the second half starts at flight 24); bad folds are named."""
    res = cross_validate("no_spin_robot_simple", "spinless", folds=2)
    assert res.n_test == 24 and res.n_fit == 24  # 12 + 12 fitted, 12 + 12 tested
    assert len(res.errors["30ms_after_bounce"]) == 24
    with pytest.raises(ValueError, match="folds"):
        cross_validate("no_spin_robot_simple", "spinless", folds=1)
    with pytest.raises(ValueError, match="model_kind"):
        cross_validate("no_spin_robot_simple", "nope")
