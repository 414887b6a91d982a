# The paper's custom-built 6-DoF arm (Sec. IV-B, Fig. 3, Table II): the `robot` config group
# of conf/config.yaml, conf/evaluate.yaml, ... (override keys as robot.<key>=..., e.g.
# `python experiments/train.py robot.velocity_scale=0.8`, the Fig. 6 sweep).
# Every key, its default (this arm) and its documentation: ttrl/kinematics/config.py
# (RobotConfig, registered as robot/base_robot). Another arm: a file like this one that
# overrides what differs (dh, limits, home, base, ...). Lengths in m, angles in deg, speeds
# in deg/s.
defaults:
  - base_robot
  - _self_

name: paper_arm
