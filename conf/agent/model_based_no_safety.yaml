# Table III "Model-based (no safety)": the model-based agent with the planner's safety
# checks off (no hit-height/reach checks, no velocity time scaling, no joint-limit or
# table/base clearance checks: the env's execution model stops joints at their limits and
# ends table contacts as crashes). Simulation only: robot/ refuses plans made with safe: false.
defaults:
  - model_based
  - _self_
name: model_based_no_safety
description: model-based agent, planner safety checks and time scaling off (sim only)
env_overrides:
  planner:
    safe: false
