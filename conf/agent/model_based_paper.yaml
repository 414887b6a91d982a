# The paper's model-based agent (section III-B): the hitting point closest to the racket,
# whatever the time scaling its swing needs (a swing stretched by sigma reaches p_h at
# sigma * T_h, after the ball; Fig. 6's model-based curve). For ablations and Fig. 6; the
# Table III row is the timing-aware `model_based`.
defaults:
  - model_based
  - _self_
name: model_based_paper
description: the paper's model-based agent (closest hitting point, no timing awareness)
timing:
  aware: false
