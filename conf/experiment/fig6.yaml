# @package _global_
# Fig. 6: hit and return rate against the plan's time-scaling factor sigma (III-D-2) for
# Hybrid RL and Model-based, in the nominal world. The evaluation balls are binned by their
# plan's sigma; to fill the bins at large sigma the arm's velocity limits are swept
# (robot.velocity_scale: the planner and the motors both slower), so that each bin holds
# >= 100 balls. Every run evaluates 1,000 balls of its own evaluation stream (eval seed =
# run seed: the 5 seeds see different balls, the velocity scales the same ones); the
# Hybrid RL agent is the nominal one (hybrid_rl_1500, trained at velocity_scale 1: from
# nominal.sweep or trained here), evaluated as it is. Writes fig6.png and fig6.csv.
#   python experiments/reproduce.py +experiment=fig6 nominal.sweep=multirun/table3/<date>
defaults:
  - table3
  - _self_

train:
  eval_episodes: 1000
  eval_seed: ${seed}
  val_every: 0
nominal:
  sweep: null
  env: default
  agent: {}
  train: {}

hydra:
  sweeper:
    params:
      seed: range(5)
      robot.velocity_scale: 1.0,0.8,0.6,0.5
      +experiment@_global_: fig6_hybrid,fig6_model_based
  sweep:
    dir: multirun/fig6/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra:runtime.choices.experiment@_global_}_vs${robot.velocity_scale}_seed${seed}

table: null
curves: null
# Paper, Fig. 6: model-based return rate below 10 % from sigma = 1.1; Hybrid RL hit rate
# above 80 % up to sigma = 1.6. Bins of feasible plans (an infeasible plan has no sigma);
# the first bin is sigma = 1 exactly (no scaling).
sigma_bins:
  name: fig6
  title: "Fig. 6: hit and return rate against the time-scaling factor sigma (nominal world)"
  edges: [1.0, 1.000001, 1.1, 1.2, 1.3, 1.4, 1.5, 1.6, 1.8, 2.0, 2.5, 4.0]
  min_balls: 100
  rows:
    fig6_hybrid: Hybrid RL
    fig6_model_based: Model-based
