# The torch backend's noise model calibrated to the vision pipeline
# (env.observation=vision on rendered frames), written by: python experiments/calibrate_vision.py --balls 200 --out conf/env/vision_noise.yaml --json results/vision/noise_calibration.json
# (ttrl 2ee3cbe; 200 balls, seed 11, 1400 samples).
# Error per axis: bias [-0.108, 0.014, -0.064] mm, std 0.535/0.191/0.239 mm,
# lag-1 correlation [0.2, 0.23, 0.25] (the model's noise is independent);
# frames without an accepted sample: 0.5 %.
defaults:
  - default
  - _self_

vision:
  noise_std_xyz: [5.34768e-04, 1.91072e-04, 2.38612e-04]  # m
  dropout: 0.0050
