# Hybrid RL agent (section III-C-2; ttrl.agents.hybrid_rl), trained with TD3.
# State: the model-based prediction (p_h [m], T_h [s], bdot_h [m/s]) and, when training with
# random targets (env.target: random), the target b_tgt [m]: R^9 (R^7 without the target).
# Action: policy output in [-1, 1]^10 = [Delta p_h (3), |phi_h| (3), v_h (3), Delta T_h (1)],
# mapped to the world HitAction [p_h + Delta p_h, phi_h, v_h, T_h + Delta T_h].
# Every key, its default and documentation: ttrl/agents/config.py (HybridRLSettings,
# registered as agent/base_hybrid_rl); e.g. agent.action.dtime_range=[0.05,0.15].
# td3: ttrl.training.td3.TD3Config holds every default (chosen for this agent on validation
# runs, experiments/tune_rl.py); agent.td3.<key>=<value> overrides one.
defaults:
  - base_hybrid_rl
  # The ball model of its hitting-point prediction (the state p_h, T_h, bdot_h): identified
  # from observed simulated balls (conf/world_model/identified.yaml), as the model-based
  # agent's, not the simulator's constants; `agent.world_model=null`: the env's predictor.
  - /world_model@world_model: identified
  - _self_

name: hybrid_rl
description: learned offsets on the model-based hit, learned racket velocity and orientation
