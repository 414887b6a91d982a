"""Real-data tools (ttrl.physics.data): the loaders against the files read by hand, the
frame fit on flights moved by a known rigid transform, the bounce finder against the
predicted bounce."""

from __future__ import annotations

import json
import math

import h5py
import numpy as np
import pytest
import torch

from ttrl.physics import BallModel
from ttrl.physics.data import (
    FrameTransform,
    data_dir,
    find_bounce,
    fit_frame,
    load_ball_states,
    load_recordings,
    recording_path,
)
from ttrl.physics.fitting import ObservedTrajectory, synthetic_trajectories


def test_recordings_load_in_h5_key_order() -> None:
    path = recording_path("no_spin_robot_simple")
    trs = load_recordings(path)
    with h5py.File(path, "r") as f:
        keys = list(f["originals"])
        assert len(trs) == len(keys) == 48 and keys[:3] == ["0", "1", "10"]
        raw = np.asarray(f["originals"]["10"]["positions"])
        t = np.asarray(f["originals"]["10"]["time_stamps"])
    np.testing.assert_allclose(trs[2].pos.numpy(), raw)
    np.testing.assert_allclose(trs[2].t.numpy(), t - t[0])
    assert len(load_recordings(recording_path("mn5008_topspin"))) == 15
    with pytest.raises(ValueError, match=r"^name\b"):
        recording_path("nope")


def test_ball_states_are_in_our_frame() -> None:
    path = data_dir() / "human-ball-states" / "serves.json"
    states = load_ball_states(path)
    with open(path) as f:
        rec = json.load(f)
    assert states.pos.shape == (2704, 3) and len(rec) == 2704
    r = rec[5]
    np.testing.assert_allclose(states.pos[5], [r["pos_y"], -r["pos_x"], r["pos_z"] + 0.76])
    np.testing.assert_allclose(states.vel[5], [r["vel_y"], -r["vel_x"], r["vel_z"]])
    np.testing.assert_allclose(states.spin[5], [r["w_vel_y"], -r["w_vel_x"], r["w_vel_z"]])
    # Served from the opponent's end towards the robot (-x): README's frame note.
    assert float(states.vel[:, 0].mean()) < -3.0 and float(states.pos[:, 0].mean()) > 1.0


def test_fit_frame_undoes_a_known_placement() -> None:
    model = BallModel()
    ours = synthetic_trajectories(8, model, rate=180.0, noise=0.0, seed=3)
    # With their mirror images in y, the mean launch direction is exactly -x and the mean
    # lateral bounce point 0: the transform is then determined.
    flip = torch.tensor([1.0, -1.0, 1.0], dtype=torch.float64)
    ours += [ObservedTrajectory(o.t, o.pos * flip) for o in ours]
    # A data frame: balls along +x from near 0, table top 0.74 m (like the recordings).
    to_data = FrameTransform.about_z(math.pi + 0.05, (1.5, 0.2, -0.02))
    data = [ObservedTrajectory(o.t, to_data.point(o.pos)) for o in ours]
    launch_x = float(torch.stack([o.pos[0, 0] for o in ours]).mean())
    frame = fit_frame(data, model, launch_x=launch_x)
    back = torch.cat([frame.point(d.pos) for d in data])
    truth = torch.cat([o.pos for o in ours])
    # Bounce heights from the quadratic fits: sub-mm off the contact height.
    assert float((back - truth).norm(dim=-1).max()) < 1e-3
    with pytest.raises(ValueError, match=r"^up\b"):
        fit_frame(data, model, up=(0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match=r"^trajectories\b"):
        fit_frame([ObservedTrajectory(d.t[:10], d.pos[:10]) for d in data], model)


def test_find_bounce_finds_the_contact() -> None:
    model = BallModel()
    data = synthetic_trajectories(6, model, rate=180.0, noise=0.0, seed=4)
    for d in data:
        b = find_bounce(d.t.numpy(), d.pos.numpy())
        assert b is not None
        # Noise-free samples of the model: the meeting point is the contact (height, time
        # bracketed by the samples around the lowest one).
        lo = int(d.pos[:, 2].argmin())
        assert float(d.t[lo - 1]) <= b.t <= float(d.t[lo + 1])
        assert b.pos[2] == pytest.approx(model.contact_height, abs=2e-3)
