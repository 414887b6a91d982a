"""The digital twin runs the robot code path end to end; every injected fault ends in a safe
stop with the right reason within one control period, no command beyond a limit reaches the
motors, and the latch holds until re-armed. Dry run never moves a motor."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from test_supervisor_properties import _violations

from robot.config import ControllerConfig, HardwareConfig, SupervisorConfig, TwinConfig
from robot.drivers import protocol as wire
from robot.episode_log import EpisodeLog
from robot.twin import Twin
from ttrl.training.problem import TableTennisProblem
from ttrl.training.store import load_config

SEED = 1  # its first balls give feasible model-based swings
PERIOD = SupervisorConfig().period


def _twin(**hw) -> Twin:
    tw = Twin(seed=SEED, hardware=HardwareConfig(name="twin", **hw))
    return tw


def _play(tw: Twin, env, n: int = 1):
    pol = TableTennisProblem(load_config("agent", "model_based"), tw.env_cfg).make_model_based(env)
    outs = []
    for _ in range(n):
        td = pol(env.reset())
        outs.append(env.step(td))
    return outs


def _no_command_beyond_a_limit(tw: Twin) -> None:
    q = np.array([w[1] for w in tw.bus.waypoints])
    qd = np.array([w[2] for w in tw.bus.waypoints])
    assert len(q) > 0
    vlim = tw.arm.velocity_limits.double().numpy()
    assert (np.abs(qd) <= vlim + 1e-4).all()  # wire rounding: 1e-4 rad/s
    assert not _violations(q).any()


@pytest.mark.parametrize(
    ("kind", "kw", "reason"),
    [
        ("camera_dropout", {}, "STALE_VISION"),
        ("latency_spike", {"delay": 0.08}, "STALE_VISION"),
        ("motor_mute", {}, "STALE_FEEDBACK"),
        ("joint_stick", {"joint": 4}, "TRACKING_ERROR"),
        ("joint_lag", {"joint": 4, "factor": 0.05}, "TRACKING_ERROR"),
        ("corrupt_frame", {}, "DRIVER_FAULT"),
        ("estop", {}, "ESTOP"),
        ("loop_freeze", {"delay": 0.3}, "HEARTBEAT"),
    ],
)
def test_a_fault_mid_stroke_stops_the_arm(kind: str, kw: dict, reason: str) -> None:
    _fault_stops_the_arm(_twin(), kind, kw, reason)


@pytest.mark.parametrize(("kind", "reason"), [("camera_dropout", "STALE_VISION")])
def test_a_fault_stops_the_arm_with_rendered_vision(kind: str, reason: str) -> None:
    _fault_stops_the_arm(_twin(twin=TwinConfig(vision="render")), kind, {}, reason)


def _fault_stops_the_arm(tw: Twin, kind: str, kw: dict, reason: str) -> None:
    assert tw.controller.start()
    env = tw.env(auto_rearm=False)
    fault = tw.inject(kind, at=0.05, **kw)
    with pytest.raises(RuntimeError, match="stopped the arm"):
        _play(tw, env)
    sup = tw.supervisor
    ev = sup.latched
    assert ev is not None and ev.reason == reason, (ev, fault)
    assert fault.fired_at is not None
    cfg = sup.cfg
    # Within one control period of the condition: the timers from their last input, the
    # others from the fault itself.
    if reason == "STALE_VISION":
        assert cfg.vision_timeout - 1e-9 < ev.t - sup._last_ball <= cfg.vision_timeout + PERIOD
    elif reason == "STALE_FEEDBACK":
        since = ev.t - sup._last_feedback
        assert cfg.feedback_timeout - 1e-9 < since <= cfg.feedback_timeout + PERIOD
    elif reason in ("DRIVER_FAULT", "ESTOP"):
        assert 0.0 <= ev.t - fault.fired_at <= PERIOD + 1e-9
    elif reason == "HEARTBEAT":
        # The host sent nothing while frozen; the motors' own watchdog braked the arm one
        # motor step (a control period) after its time ran out since the last heartbeat,
        # the joints only slowed from then on, and the host latched as it woke.
        bus = tw.bus
        beats = [t for t, k in bus.received if k == wire.FrameType.HEARTBEAT]
        last = max(t for t in beats if t <= fault.fired_at)
        assert not [t for t, _ in bus.received if fault.fired_at < t < ev.t]
        wd = tw.hw.driver.watchdog
        assert bus.watchdog_tripped is not None
        assert last + wd < bus.watchdog_tripped <= last + wd + PERIOD + 1e-9
        speed = [np.abs(v).max() for t, _, v in tw.trace if t >= bus.watchdog_tripped]
        assert len(speed) > 10 and (np.diff(speed) <= 1e-12).all()
        assert speed[-1] < speed[0] or speed[0] == 0.0
        assert abs(ev.t - (fault.fired_at + fault.delay)) <= PERIOD + 1e-9
        assert "watchdog" in ev.detail
    else:  # the joint's error passed the threshold in the period of the stop, not before
        assert "joint 5" in ev.detail  # the wrist, which moves most in this swing
    # The motors got the emergency stop at that instant.
    stops = [t for t, k in tw.bus.received if k == wire.FrameType.ESTOP]
    assert stops and abs(stops[0] - ev.t) <= 1e-9
    _no_command_beyond_a_limit(tw)
    # The latch holds: nothing moves until a person re-arms, even with the fault gone.
    tw.clear_faults()
    n_motion = len(tw.bus.motion_commands())
    tw.controller.hold(0.3)
    assert not sup.enable() and not tw.controller.start()
    assert len(tw.bus.motion_commands()) == n_motion
    assert sup.rearm("test") and tw.controller.start()
    assert tw.bus.motion_commands()[-1][1] == wire.FrameType.ENABLE
    tw.close()


def test_dry_run_never_sends_a_motion_command() -> None:
    tw = _twin(controller=ControllerConfig(dry_run=True))
    assert tw.controller.start()
    env = tw.env(auto_rearm=False)
    outs = _play(tw, env, 2)
    assert env.strokes == 2  # planned and checked
    assert tw.bus.motion_commands() == [] and tw.bus.waypoints == []
    assert all(not bool(o["next", "info", "hit"]) for o in outs)
    assert not tw.supervisor.events or all(not e.latched for e in tw.supervisor.events)
    tw.close()


def test_the_twin_plays_and_logs_every_stroke(tmp_path) -> None:
    tw = _twin()
    assert tw.controller.start()
    log = EpisodeLog(tmp_path / "episodes.jsonl")
    env = tw.env(log)
    outs = _play(tw, env, 3)
    # The model-based agent hits on the twin (its first balls).
    assert sum(bool(o["next", "info", "hit"]) for o in outs) >= 2
    again = EpisodeLog(tmp_path / "episodes.jsonl")
    assert [r["index"] for r in again.records] == [0, 1, 2]
    for rec, out in zip(again.records, outs, strict=True):
        assert math.isclose(rec["reward"], float(out["next", "reward"]), abs_tol=1e-6)
        assert rec["outcome"]["hit"] == bool(out["next", "info", "hit"])
        assert len(rec["action"]) == 10 and len(rec["observation"]["pos"]) == 7
    _no_command_beyond_a_limit(tw)
    timing = tw.controller.timing.summary()
    assert timing["periods"] > 300 and timing["overruns"] >= 0
    # A torn last line (power cut mid-write) is dropped, the rest kept.
    with open(tmp_path / "episodes.jsonl", "a") as f:
        f.write('{"index": 3, "observ')
    assert len(EpisodeLog(tmp_path / "episodes.jsonl")) == 3
    assert EpisodeLog(tmp_path / "episodes.jsonl").append({"reward": 0.0})["index"] == 3
    tw.close()


def test_the_twin_sees_through_rendered_frames() -> None:
    # twin.vision = render: the rig's frames of the PyBullet ball through robot.vision's
    # StereoSampler (the real cameras' path). The samples the agent got lie on the ball's
    # true PyBullet flight, and the model-based agent still hits.
    tw = _twin(twin=TwinConfig(vision="render"))
    assert tw.controller.start()
    env = tw.env(auto_rearm=False)
    pol = TableTennisProblem(load_config("agent", "model_based"), tw.env_cfg).make_model_based(env)
    hits = 0
    for _ in range(2):
        out = env.step(pol(env.reset()))
        hits += bool(out["next", "info", "hit"])
        ball, b = env._ball, tw.ball
        assert ball is not None and b is not None and len(ball.times) == 7
        rel = torch.as_tensor(ball.times - b.t0).unsqueeze(0)
        true = tw.sim.observe(b.launch, rel)[0].numpy()
        assert np.linalg.norm(ball.pos - true, axis=-1).max() < 0.01
    assert hits >= 1
    assert len(tw.cameras.sampler.detect_wall) > 100  # both cameras' frames were detected
    _no_command_beyond_a_limit(tw)
    tw.close()
