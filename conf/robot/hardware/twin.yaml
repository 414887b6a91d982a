# The digital twin (robot/twin.py): the same robot/ code on the PyBullet world, the motors on
# the simulated bus (robot/drivers/loopback.py), the ball from the simulator with the vision
# noise model. Every key: robot/config.py (HardwareConfig).
defaults:
  - base_hardware
  - _self_

name: twin
driver:
  kind: twin
cameras: []
