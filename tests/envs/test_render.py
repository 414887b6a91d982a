"""Fig. 5 picture and mp4 video of an episode."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from _predicting import predicting

from ttrl.agents.scripted import scripted_action
from ttrl.envs.render import episode_paths, plot_episode, record_video


@pytest.fixture(scope="module")
def env():
    cfg = {"target": "center", "pybullet": {"camera": {"width": 160, "height": 120, "fps": 50}}}
    e = predicting(cfg, batch_size=6, seed=3)
    td = e.reset()
    td["action"] = scripted_action(td, e.arm, e.ball_model)
    e.step(td)
    return e


def _hit_row(env) -> int:
    hit = env.last_step.outcome.hit.nonzero().squeeze(-1)
    assert hit.numel(), "the scripted stroke should hit one of six balls"
    return int(hit[0])


def test_paths_start_and_end_where_the_episode_does(env) -> None:
    i = _hit_row(env)
    c = episode_paths(env, i)
    rec = env.last_step
    assert np.allclose(c["ball"][0], rec.episode.launch.pos[i].numpy())
    assert np.allclose(
        c["racket"][0], env.arm.fk_world(env.arm.home.unsqueeze(0))[0][0].numpy(), atol=1e-9
    )
    # The simulated path passes through the contact point.
    d = np.linalg.norm(c["ball"] - rec.outcome.hit_pos[i].numpy(), axis=-1)
    assert d.min() < 1e-9
    assert np.allclose(c["estimated"][0], rec.episode.obs.est_pos[i].numpy())
    # Times since the launch: from 0 to the episode's end, in order; the contact at the hit.
    t = c["ball_t"]
    assert t.shape == (len(c["ball"]),) and t[0] == 0.0 and bool((np.diff(t) >= 0).all())
    assert t[-1] == pytest.approx(float(rec.outcome.end_time[i]), abs=0.006)
    assert t[int(np.argmin(d))] == pytest.approx(float(rec.outcome.hit_time[i]), abs=1e-12)
    # The landing point ends the flight after the hit, on the table plane.
    assert c["landing"].shape == (1, 3) and c["landing"][0, 2] == env.ball_model.table.height
    assert np.linalg.norm(c["ball"][-1, :2] - c["landing"][0, :2]) < 0.05


def test_plot_episode_draws_fig5(env, tmp_path) -> None:
    i = _hit_row(env)
    fig = plot_episode(env, i, tmp_path / "fig5.png")
    assert (tmp_path / "fig5.png").stat().st_size > 10_000
    labels = {line.get_label() for line in fig.axes[0].get_lines()}
    assert {
        "ball (simulated)",
        "ball (estimated)",
        "racket (planned)",
        "hitting point",
    } <= labels
    for ax in fig.axes[:2]:  # both panels: a legend with the landing point and time marks
        legend = {t.get_text() for t in ax.get_legend().get_texts()}
        assert {"ball (simulated)", "landing point", "ball every 0.1 s"} <= legend
    (marks,) = [ln for ln in fig.axes[0].get_lines() if ln.get_label() == "ball every 0.1 s"]
    c = episode_paths(env, i)
    want = np.arange(0.1, c["ball_t"][-1], 0.1)
    k = np.searchsorted(c["ball_t"], want)  # the path's samples are 5 ms apart
    assert len(marks.get_xdata()) == len(want)
    assert np.abs(np.asarray(marks.get_xdata()) - c["ball"][k, 0]).max() < 0.05
    with pytest.raises(ValueError, match="index"):
        plot_episode(env, 99)


def test_record_video_writes_readable_mp4(env, tmp_path) -> None:
    import cv2

    i = _hit_row(env)
    n = record_video(env, tmp_path / "ep.mp4", i)
    duration = float(env.last_step.outcome.end_time[i])
    assert abs(n - duration * 50) <= 2
    cap = cv2.VideoCapture(str(tmp_path / "ep.mp4"))
    frames = []
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        frames.append(frame)
    assert len(frames) == n and frames[0].shape == (120, 160, 3)
    assert (
        float(np.abs(frames[-1].astype(float) - frames[0].astype(float)).mean()) > 0.1
    )  # things moved
    assert torch.is_tensor(env.last_step.action)
