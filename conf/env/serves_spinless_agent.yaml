# conf/env/serves.yaml with the agents' prediction spinless (predictor_ball lift 0): the
# paper's prediction in the spinning world, beside which serves.yaml's spin-aware agents
# are measured. The model-based agent and the hybrid's pred_* use the env's predictor.
defaults:
  - serves
  - _self_

predictor_ball:
  lift: 0.0
