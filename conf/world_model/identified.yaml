# The model-based agent's internal ball model, identified from observed simulated
# balls by experiments/identify.py (ttrl/training/identification.py): C_d and K_table
# with ttrl.physics.fit_parameters on noisy vision samples of whole incoming flights,
# K_r by least squares on simulated racket contacts (velocities with the vision
# estimate's noise, the executed racket pose). Gravity is the prior's (standard g).
# Selected by `world_model:` in conf/agent/model_based*.yaml. Regenerate, don't edit.
ball:
  gravity: 9.81
  drag: 0.14135525261034798
  k_table:
  - 0.6776245914521083
  - 0.7139529870749081
  - -0.874345662232911
  k_racket:
  - 1.0014030850931992
  - 1.0014030850931992
  - -0.7808540287604575
identification:
  command: 'python experiments/identify.py '
  observed_world:
    backend: torch
    contact: analytic
    vision_noise_std_m: 0.002
    vision_rate_hz: 63.0
  balls: 300
  samples: 15120
  hits: 446
  seed: 11
  prior:
    gravity: 9.81
    drag: 0.1
    k_table:
    - 0.7
    - 0.7
    - -0.9
    k_racket:
    - 1.0
    - 1.0
    - -0.8
    radius: 0.02
    mass: 0.0027
  racket_residual_std_m_s:
  - 0.03320814722230748
  - 0.03328795326450956
  - 0.030168020078493472
  simulator_values_for_comparison:
    gravity: 9.802
    drag: 0.1414
    k_table:
    - 0.68
    - 0.72
    - -0.88
    k_racket:
    - 1.0
    - 1.0
    - -0.78
