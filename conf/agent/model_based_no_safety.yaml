# Table III "Model-based (no safety)": the model-based agent with the planner's safety
# checks off (no hit-height/reach checks, no velocity time scaling). Simulation only:
# robot/ refuses plans made with safe: false.
defaults:
  - model_based
  - _self_
name: model_based_no_safety
description: model-based agent, planner safety checks and time scaling off (sim only)
env_overrides:
  planner:
    safe: false
