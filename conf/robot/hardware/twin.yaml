# The digital twin (robot/twin.py): the same robot/ code on the PyBullet world, the motors on
# the simulated bus (robot/drivers/loopback.py). Its cameras (twin.vision): render = frames of
# the env.stereo rig rendered from the PyBullet ball and run through robot/vision.py's
# StereoSampler, the real cameras' path; noise = true positions with the vision noise model
# (faster). Every key: robot/config.py (HardwareConfig).
defaults:
  - base_hardware
  - _self_

name: twin
driver:
  kind: twin
cameras: []
twin:
  vision: render    # or noise: hardware_overrides.twin.vision=noise
