# The idealised world, for ablations (env=ideal): the execution before issue 11. The joints
# follow the 200 Hz stream through the closed-form first-order lag and a speed limiter
# (no acceleration limit: a lagging joint catches up for free), the arm passes through the
# table, and the stroke starts at the last camera frame (no camera or decision latency).
defaults:
  - default
  - _self_

vision:
  latency: 0.0
actuator:
  enabled: false
crash:
  enabled: false
