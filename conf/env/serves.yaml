# Human serves (issue 15): balls launched as measured right after a human served (position,
# velocity and spin where the racket left them), from ../shared/data/human-ball-states/
# serves.json (2,704 serves, D'Ambrosio et al., ICRA 2025; Apache-2.0 / CC-BY-4.0), in a
# world whose ball spins. This file takes the file's second half (records 1352..2703, the
# evaluation half); conf/env/serves_train.yaml the first. Keys: ttrl/envs/config.py
# (LaunchConfig). A serve bounces on the server's half first: the cameras follow it from
# just after that bounce (launch.watch_from), the end of play counts the robot's half only.
#   python experiments/evaluate.py agent=model_based env=serves n_balls=1000
defaults:
  - default
  - _self_

ball:                   # the simulated (true) ball spins
  # Magnus K_M / m of Tebbe et al. (cogsys-tuebingen/tt3d: K_M = 9.726e-6 kg/m over the
  # ITTF 2.7 g; ttrl.physics.model.LIFT_TEBBE), and Coulomb friction 0.25 of the ball on the
  # table (Nakashima et al. 2010; the PyBullet world's engine-mode table friction). The
  # restitutions stay the nominal ones; the friction caps the tangential impulse of a
  # bounce at 0.25 (1 + e) |v_z|, so even a spinless ball bounces faster along the table
  # than in default.yaml (and leaves it spinning).
  lift: 0.0036022
  table_friction: 0.25

launch:
  source: file
  file: human-ball-states/serves.json   # in the shared data folder ($TTRL_DATA_DIR)
  file_frame: deepmind
  file_rows: [0.5, 1.0]
  # Real serves pass low over the net: keep every serve that does not touch it (the
  # 2 cm of default.yaml would drop a third of them; 0 drops ~22 %: lets and faults).
  net_clearance: 0.0
