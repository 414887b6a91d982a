"""experiments/fit_contact.py on a few engine contacts: it writes its report, and the engine's
face contacts come out as the friction law with the hand values of PyBullet's contact (the
hollow shell's rolling factor 1 - 1 / (1 + m r^2 / I) = 0.6; the restitution 0.78 less the
arm's finite mass, within 2 %)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from _entry import run_entry


def test_fit_contact_small_run(tmp_path: Path) -> None:
    out = tmp_path / "fit"
    args = [
        "agents=[model_based]", "batches=2", "batch=16", "replay_batches=1", f"out={out}",
        "world=null",
    ]  # fmt: skip
    proc = run_entry("fit_contact", args, tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    rep = json.loads((out / "contact_fit.json").read_text())
    assert (out / "contact_fit.md").read_text().startswith("# Torch racket law")
    assert rep["fit_half"] + rep["held_out"] == rep["contacts"] >= 10
    face = rep["fits"]["friction_spin_face"]["fit"]
    assert face["params"]["k_tangential"] == pytest.approx(0.6, abs=0.02)
    assert face["params"]["k_normal"] == pytest.approx(-0.78, rel=0.02)
    # Its held-out face contacts are predicted to a few cm/s; eq. 2 without spin is far off.
    held = rep["fits"]["friction_spin_face"]["held_out"]["face"]["racket_frame"]["rms"]
    spinless = rep["default_held_out"]["face"]["racket_frame"]["rms"]
    assert max(held) < 0.05 and max(spinless[:2]) > 3 * max(held)
    e2e = rep["end_to_end"]["model_based"]
    assert e2e["episodes"] == 16 and set(e2e) >= {"torch_default", "torch_fitted", "contact_only"}
    assert 0.0 <= e2e["torch_default"]["returned"]["agree"] <= 1.0
