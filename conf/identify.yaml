# experiments/identify.py: the model-based agent's ball model from observed simulated balls.
defaults:
  - agent: model_based_paper   # plays the identification hits (the paper's agent)
  - env: default         # the world observed (backend, contact, vision noise)
  - robot: paper_arm
  - _self_
  - override hydra/job_logging: stdout
  - override hydra/hydra_logging: disabled

balls: 300          # incoming flights observed (launch to after_bounce past the bounce)
after_bounce: 0.3   # s
hit_batches: 2      # env steps of racket contacts for K_r ...
hit_batch: 250      # ... of this many balls each
seed: 11            # identification balls: neither the evaluation (2024) nor the validation (7) seed
name: identified    # conf/world_model/<name>.yaml
out: null           # or an explicit path
prior:              # BallModel fields: the fit's start; gravity, radius, mass are kept
  gravity: 9.81     # standard gravity (the simulator's is Koc et al.'s 9.802)
  drag: 0.1         # 1/m, a round start
  k_table: [0.7, 0.7, -0.9]
  k_racket: [1.0, 1.0, -0.8]
  radius: 0.02      # ITTF 40 mm ball
  mass: 0.0027

hydra:
  output_subdir: null
  run:
    dir: .
  job:
    chdir: false
