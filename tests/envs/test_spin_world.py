"""Spin in the simulated world (issue 15): the default world unchanged, the Magnus force of
both simulators against scipy's integration of the hand-written flight equation, spinning
launches landing on their aim, and the measured-states launch mode (serves.json)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from ttrl.agents.model_based import ModelBasedAgent
from ttrl.envs import make_env
from ttrl.envs.config import EnvConfig, LaunchConfig
from ttrl.envs.launch import Launch, file_launch, measured_launches, sample_launch
from ttrl.envs.pybullet_sim import PyBulletSimulator
from ttrl.envs.torch_sim import TorchSimulator
from ttrl.kinematics import Arm
from ttrl.physics import BallModel, predict
from ttrl.physics.data import data_dir
from ttrl.physics.model import LIFT_TEBBE

SPIN_BALL = {"lift": LIFT_TEBBE, "table_friction": 0.25}
SERVES = "human-ball-states/serves.json"

# The default world before issue 15's spin (main at 1fe965b, computed there): 6 balls of
# make_env(None, batch_size=6, seed=7) played by ModelBasedAgent with the env's settings,
# with that commit's arm (rest pose robot.home_deg [0, 0, 45, 0, 45, 0]).
OLD_HOME_DEG = [0.0, 0.0, 45.0, 0.0, 45.0, 0.0]
REF_VEL0 = [-4.803187238262509, 1.298788814274967, 2.371770605306368]
REF_HIT = [True, True, True, True, True, False]
REF_RETURNED = [False, False, True, True, False, False]
REF_TERMINATION = [2, 3, 1, 1, 2, 0]
REF_LANDING = [
    [-0.46924435959365235, 0.3124442062609146],
    [0.0, 0.07153267678479501],
    [0.7726633403232218, 0.18110487515403245],
    [0.7305950241775946, 0.3690282658488687],
    [-0.25711732164853324, -0.43304902591602923],
    [0.0, 0.0],
]
REF_HIT_TIME = [0.6377762814707939, 0.6395565406117594, 0.7567482847043566,
                0.7873455911169167, 0.6462144700687031, 0.0]  # fmt: skip


def _play(cfg, n: int, seed: int, arm: Arm | None = None):
    env = make_env(cfg, batch_size=n, seed=seed, arm=arm)
    td = env.reset()
    agent = ModelBasedAgent(
        model=env.predictor_model,
        arm=env.arm,
        planner=env.planner_config,
        start_delay=env.config.vision.latency,
    )
    out = env.step(agent(td))
    return env, out["next", "info"]


def test_default_world_reproduces_the_spinless_numbers() -> None:
    env, info = _play(None, 6, 7, Arm.from_config({"home_deg": OLD_HOME_DEG}))
    launch = env.episode.launch
    assert launch.spin is None and launch.pre_bounces is None and launch.watch_from is None
    assert launch.vel[0].tolist() == REF_VEL0
    assert info["hit"].squeeze(-1).tolist() == REF_HIT
    assert info["returned"].squeeze(-1).tolist() == REF_RETURNED
    assert info["termination"].squeeze(-1).tolist() == REF_TERMINATION
    out = env.last_step.outcome
    assert out.landing_pos.tolist() == REF_LANDING
    assert out.hit_time.tolist() == REF_HIT_TIME


def test_spin_path_with_zero_spin_is_the_spinless_path(arm: Arm, resting) -> None:
    """The same launches given zero spin in a spinless world run the spin code (torch loop,
    spin carried) instead of the compiled spinless kernel: the same flight and end of play."""
    cfg = EnvConfig.default()
    model = cfg.ball_model()
    launch = sample_launch(5, cfg.launch, model, torch.Generator().manual_seed(3))
    zero = Launch(
        launch.pos,
        launch.vel,
        launch.bounce_pos,
        launch.bounce_time,
        spin=torch.zeros_like(launch.pos),
        pre_bounces=torch.zeros(5, dtype=torch.long),
    )
    t = torch.linspace(0.0, 1.2, 25, dtype=torch.float64).expand(5, -1)
    sim = TorchSimulator(arm, model, cfg)
    a, ta = sim.observe(launch, t), sim._incoming(launch)[1]
    b, tb = sim.observe(zero, t), sim._incoming(zero)[1]
    assert float((ta - tb).abs().max()) < 1e-8  # an unresolved bounce: ~1e-9 s (predict)
    live = t <= ta.unsqueeze(-1)  # observe() holds states until each ball's end of play
    assert float((a - b).abs()[live].max()) < 1e-9


def _magnus_flight(p0, v0, w0, model: BallModel, times: np.ndarray) -> np.ndarray:
    """Positions [Q, 3] of dv/dt = g - C_d |v| v + lift w x v (the spin constant), scipy."""

    def rhs(_t, y):
        v = y[3:]
        acc = np.array([0.0, 0.0, -model.gravity]) - model.drag * np.linalg.norm(v) * v
        return np.concatenate([v, acc + model.lift * np.cross(w0, v)])

    y0 = np.concatenate([p0, v0])
    sol = solve_ivp(rhs, (0.0, float(times[-1])), y0, t_eval=times, rtol=1e-11, atol=1e-12)
    return sol.y[:3].T


def _observe_both(
    arm: Arm, model: BallModel, cfg: EnvConfig, launch: Launch, times: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """The ball positions at ``times`` in the torch and the PyBullet simulator."""
    got_t = TorchSimulator(arm, model, cfg).observe(launch, times)
    pb = PyBulletSimulator(arm, model, cfg)
    try:
        return got_t, pb.observe(launch, times)
    finally:
        pb.close()


def test_both_simulators_fly_the_magnus_force(arm: Arm) -> None:
    cfg = EnvConfig.from_mapping({"ball": SPIN_BALL})
    model = cfg.ball_model()
    p0 = torch.tensor([[1.4, 0.1, 1.0], [1.3, -0.2, 0.95]], dtype=torch.float64)
    v0 = torch.tensor([[-5.0, 0.3, 0.5], [-4.5, -0.5, 1.0]], dtype=torch.float64)
    w0 = torch.tensor([[0.0, -60.0, 20.0], [10.0, 40.0, -30.0]], dtype=torch.float64)
    launch = Launch(p0, v0, p0, torch.ones(2, dtype=torch.float64), spin=w0)
    times = torch.linspace(0.0, 0.25, 6, dtype=torch.float64).expand(2, -1)  # before any bounce
    got_t, got_p = _observe_both(arm, model, cfg, launch, times)
    for i in range(2):
        want = _magnus_flight(p0[i].numpy(), v0[i].numpy(), w0[i].numpy(), model, times[i].numpy())
        # the Magnus term moves these balls by ~3-7 cm over 0.25 s
        assert np.abs(got_t[i].numpy() - want).max() < 1e-7
        assert np.abs(got_p[i].numpy() - want).max() < 2e-6
    spinless = _magnus_flight(p0[0].numpy(), v0[0].numpy(), np.zeros(3), model, times[0].numpy())
    assert np.abs(got_t[0].numpy() - spinless).max() > 0.02


def test_simulators_agree_on_a_spinning_bounce(arm: Arm) -> None:
    """Through the friction contact of the table bounce: PyBullet's 1 ms steps against the
    torch simulator's exact instant, within the spinless backends' agreement (~3 mm)."""
    cfg = EnvConfig.from_mapping({"ball": SPIN_BALL})
    model = cfg.ball_model()
    p0 = torch.tensor([[1.4, 0.1, 1.0]], dtype=torch.float64)
    v0 = torch.tensor([[-5.0, 0.3, 0.5]], dtype=torch.float64)
    w0 = torch.tensor([[0.0, -60.0, 20.0]], dtype=torch.float64)
    launch = Launch(p0, v0, p0, torch.ones(1, dtype=torch.float64), spin=w0)
    # bounces at 0.26 s and 0.58 s: the samples up to 0.55 s cover the first one's path
    times = torch.linspace(0.0, 0.55, 12, dtype=torch.float64).unsqueeze(0)
    a, b = _observe_both(arm, model, cfg, launch, times)
    assert float((a - b).abs().max()) < 4e-3
    # the friction contact changed the path: the spinless bounce lands elsewhere
    spinless = predict(p0, v0, 0.55, 0.05, model).pos[0, -1]
    assert float((a[0, -1] - spinless).norm()) > 0.03


@settings(max_examples=8, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    top=st.floats(5.0, 80.0) | st.floats(-80.0, -5.0),
    side=st.floats(-40.0, 40.0),
)
def test_spinning_launches_land_on_their_aim(seed: int, top: float, side: float) -> None:
    cfg = LaunchConfig(spin_top=(min(top, 0.0), max(top, 0.0)), spin_side=(side, side))
    model = BallModel(**SPIN_BALL)
    launch = sample_launch(3, cfg, model, torch.Generator().manual_seed(seed))
    assert launch.spin is not None
    for i in range(3):
        t_b = float(launch.bounce_time[i])
        end = _magnus_flight(launch.pos[i].numpy(), launch.vel[i].numpy(),
                             launch.spin[i].numpy(), model, np.array([0.0, t_b]))[-1]  # fmt: skip
        assert np.abs(end - launch.bounce_pos[i].numpy()).max() < 2e-4
        # topspin about the horizontal axis across the flight, sidespin about z
        d = (launch.bounce_pos[i] - launch.pos[i])[:2]
        d = d / d.norm()
        axis = torch.tensor([-d[1], d[0], 0.0], dtype=torch.float64)
        assert float(launch.spin[i] @ axis) >= min(top, 0.0) - 1e-9
        assert float(launch.spin[i] @ axis) <= max(top, 0.0) + 1e-9
        assert float(launch.spin[i, 2]) == pytest.approx(side)


def test_spinless_launch_config_draws_what_it_always_did() -> None:
    """Zero spin ranges: no spin drawn, the generator consumed as before (same launches)."""
    model = BallModel()
    a = sample_launch(4, LaunchConfig(), model, torch.Generator().manual_seed(5))
    b = sample_launch(4, LaunchConfig(spin_top=(0.0, 0.0)), model, torch.Generator().manual_seed(5))
    assert a.spin is None and torch.equal(a.vel, b.vel)


def _serves() -> list[dict]:
    return json.loads((data_dir() / SERVES).read_text())


def test_serves_launch_as_measured_in_our_frame() -> None:
    cfg = LaunchConfig(source="file", file=SERVES, file_rows=(0.5, 1.0), net_clearance=0.0)
    model = BallModel(**SPIN_BALL)
    table = measured_launches(cfg.file, cfg.file_frame, cfg.file_rows, model, cfg.net_clearance)
    records = _serves()
    assert int(table.rows.min()) >= len(records) // 2
    assert table.rows.numel() + table.dropped == len(records) - len(records) // 2
    # serves touching the net (lets, faults) or never reaching the robot's half: ~22 %
    assert 0.1 * len(records) / 2 < table.dropped < 0.3 * len(records) / 2
    launch = table.launch
    for j in (0, 7, table.rows.numel() - 1):
        r = records[int(table.rows[j])]
        # DeepMind's frame -> ours: X = y, Y = -x, Z = z + table height (data README)
        want = [r["pos_y"], -r["pos_x"], r["pos_z"] + 0.76]
        np.testing.assert_allclose(launch.pos[j].numpy(), want, atol=1e-12)
        np.testing.assert_allclose(launch.vel[j].numpy(), [r["vel_y"], -r["vel_x"], r["vel_z"]])
        np.testing.assert_allclose(
            launch.spin[j].numpy(), [r["w_vel_y"], -r["w_vel_x"], r["w_vel_z"]]
        )
    # Serves bounce on the server's half first; the cameras watch after that bounce.
    assert float((launch.pre_bounces >= 1).double().mean()) > 0.95
    served = launch.pre_bounces >= 1
    assert bool((launch.watch_from[served] > 0).all())
    assert bool((launch.watch_from[~served] == 0).all())
    assert bool((launch.bounce_pos[:, 0] < 0).all())
    assert bool((launch.bounce_time > launch.watch_from).all())
    drawn = file_launch(50, cfg, model, torch.Generator().manual_seed(0))
    assert drawn.pos.shape == (50, 3) and drawn.spin is not None


def test_serve_plays_until_its_second_bounce_on_the_robots_half(arm: Arm) -> None:
    cfg = EnvConfig.from_mapping({"ball": SPIN_BALL, "launch": {"source": "file", "file": SERVES}})
    model = cfg.ball_model()
    launch = sample_launch(6, cfg.launch, model, torch.Generator().manual_seed(1))
    _, t_end = TorchSimulator(arm, model, cfg)._incoming(launch)
    tr = predict(launch.pos, launch.vel, 1.6, 0.001, model, spin=launch.spin)
    for i in range(6):
        bounces = tr.t[tr.bounce[i]]
        k = int(launch.pre_bounces[i]) + 1  # the robot's half's second bounce (0-based)
        if bounces.numel() > k:
            assert float(t_end[i]) == pytest.approx(float(bounces[k]), abs=1.5e-3)


def test_file_launch_errors_name_the_argument(tmp_path) -> None:
    model = BallModel(**SPIN_BALL)
    with pytest.raises(ValueError, match=r"^launch\.file\b"):
        LaunchConfig(source="file")
    with pytest.raises(ValueError, match=r"^launch\.file\b"):
        measured_launches(str(tmp_path / "missing.json"), "deepmind", (0.0, 1.0), model, 0.02)
    bad = tmp_path / "bad.json"
    bad.write_text('[{"pos_x": 1.0}]')
    with pytest.raises(ValueError, match=r"^launch\.file\b"):
        measured_launches(str(bad), "deepmind", (0.0, 1.0), model, 0.02)
    # serves.json read as if it were in our frame: the balls fly away from the robot
    with pytest.raises(ValueError, match=r"^launch\.file\b.*launch\.file_frame"):
        measured_launches(str(data_dir() / SERVES), "world", (0.0, 1.0), model, 0.02)
    with pytest.raises(ValueError, match=r"^launch\.file_frame\b"):
        LaunchConfig(source="file", file=SERVES, file_frame="dm")
    with pytest.raises(ValueError, match=r"^launch\.file_rows\b"):
        LaunchConfig(source="file", file=SERVES, file_rows=(0.5, 1.5))
    with pytest.raises(ValueError, match=r"^launch\.spin_top\b"):
        LaunchConfig(spin_top=(10.0, -10.0))


def test_backends_agree_on_spinning_serves() -> None:
    """Both simulators play the same 32 serves with the same (scripted) strokes: the spin
    through the racket (``racket_bounce_spin``) and the friction contacts of both."""
    from _predicting import predicting

    from ttrl.agents.scripted import scripted_action

    cfg = {"ball": SPIN_BALL, "target": "center",
           "launch": {"source": "file", "file": SERVES, "net_clearance": 0.0}}  # fmt: skip
    envs = {
        b: predicting({**cfg, "backend": b}, batch_size=32, seed=4) for b in ("torch", "pybullet")
    }
    tds = {b: e.reset() for b, e in envs.items()}
    assert envs["torch"].episode.launch.spin is not None
    action = scripted_action(tds["torch"], envs["torch"].arm, envs["torch"].ball_model)
    out = {}
    for b, e in envs.items():
        td = tds[b].clone()
        td["action"] = action
        e.step(td)
        out[b] = e.last_step.outcome
        e.close()
    ot, op = out["torch"], out["pybullet"]
    assert int(ot.hit.sum()) >= 8
    assert float((ot.hit == op.hit).float().mean()) >= 0.9
    h = ot.hit & op.hit
    assert float((ot.hit_time - op.hit_time)[h].abs().max()) < 2e-3
    assert float((ot.ball_vel_out - op.ball_vel_out)[h].norm(dim=-1).median()) < 0.05
    # the flight after the hit keeps its spin (Magnus) in both: the same end points (measured
    # 2 mm median; 2 cm if PyBullet's ball lost its spin at the racket)
    both = h & (ot.termination == op.termination)
    assert int(both.sum()) >= 6
    d = (ot.landing_pos - op.landing_pos)[both].norm(dim=-1)
    assert float(d.median()) < 0.008
