# Pure RL agent (section III-C-1; ttrl.agents.pure_rl), trained with TD3.
# State: b_init [m], bdot_init [m/s] (estimated from the 7 observations), b_tgt [m]: R^8.
# Action: policy output in [-1, 1]^10 = [p_h (3), |phi_h| (3), v_h (3), T_h (1)], each mapped
# affinely onto its box, the Euler angles as magnitudes with forced signs.
# Every key, its default and documentation: ttrl/agents/config.py (PureRLSettings, registered
# as agent/base_pure_rl); e.g. agent.action.time_range=[0.3,1.0].
defaults:
  - base_pure_rl
  - _self_

name: pure_rl
description: model-free TD3 on the estimated ball state

td3:   # overrides of ttrl.training.td3.TD3Config (the defaults); others: agent.td3.<key>=<value>
  # Pure RL keeps its earlier settings: the box centre is no prior here (a = 0 returns 7 %),
  # and the defaults chosen for the hybrid agent measured worse on validation balls (4k,
  # seed 100: 31.4 % return; README "Training the learning agents").
  actor_final_init: null          # torch's default initialisation of the output layer
  actor_reg: 0.0
  init_random_episodes: 200       # uniformly random warm-up balls
  learning_starts: 256            # first update once the buffer holds one batch
  explore_anneal_episodes: 4000   # noise scale 1.0 -> 0.5 over the Pure RL 4k budget
