"""experiments/fit_contact.py on a few engine contacts: it writes its report, and the engine's
face contacts come out as the friction law with the hand values of PyBullet's contact (the
hollow shell's rolling factor 1 - 1 / (1 + m r^2 / I) = 0.6; the restitution 0.78 less the
arm's finite mass, within 2 %)."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest
from _entry import EXPERIMENTS, run_entry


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
    # The torch default world returns what the engine returns (results/contact_fit/: 98.5 and
    # 96.5 % agreement over 200 episodes per agent; at 3.5 % discordance, 5 or more of 16
    # disagree with probability ~1e-4).
    assert e2e["torch_default"]["returned"]["agree"] >= 0.75
    # The engine's own outgoing velocity flown on by the torch flight (the same eq. 1) from
    # where and when the contact ends lands where the engine's ball did, to the two
    # integrators' difference (results/contact_fit/: median 0.2, p90 0.3 cm over 360
    # contacts; flown from the end of the contact's first step instead, p90 ~1 cm here).
    own = e2e["contact_only"]["engine_out"]["landing"]["distance_m"]
    assert own["median"] < 0.005 and own["p90"] < 0.005


@pytest.mark.parametrize(
    ("batches", "replay", "field"),
    [(1, 1, "batches"), (4, 0, "replay_batches"), (4, 3, "replay_batches"), (5, 3, "replay")],
)
def test_fit_contact_bad_settings_raise_before_collecting(
    batches: int, replay: int, field: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Too few batches, no replayed batch, or more replayed batches than odd (held-out) ones:
    a ValueError naming the field before any PyBullet work."""
    import ttrl.envs.contact_fit as contact_fit

    spec = importlib.util.spec_from_file_location("fit_contact", EXPERIMENTS / "fit_contact.py")
    assert spec is not None and spec.loader is not None
    fit = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(fit)

    def collect(*args: object, **kwargs: object) -> None:
        raise AssertionError("collected before checking the settings")

    monkeypatch.setattr(contact_fit, "collect_contacts", collect)
    cfg = {
        "agents": ["model_based"], "batches": batches, "batch": 2, "seed": 5,
        "replay_batches": replay, "overrides": [],
    }  # fmt: skip
    with pytest.raises(ValueError, match=field):
        fit.run(cfg)
