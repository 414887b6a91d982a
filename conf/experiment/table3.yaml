# @package _global_
# Table III (simulation, V-A) over 5 seeds: every row trained (where it learns) and evaluated
# on 1,000 balls with the target fixed at the centre; then ttrl.training.aggregate writes
# table3.md and table3.csv into the sweep directory.
#   python experiments/reproduce.py +experiment=table3                      # 2 local jobs
#   python experiments/reproduce.py +experiment=table3 hydra/launcher=slurm \
#       hydra.launcher.partition=<partition>                                # on Slurm
#   python experiments/reproduce.py +experiment=table3 seed=0,1 \
#       '+experiment@_global_=hybrid_rl_300,model_based'                    # a subset
#   tensorboard --logdir multirun/table3/<date>                             # every run
# A row is a second selection of the experiment group (conf/experiment/<row>.yaml).
defaults:
  - override /hydra/launcher: joblib_local

train:
  threads: 1          # one torch thread per job (2 jobs on 2 cores)
  progress: false
  eval_episodes: 1000 # the paper's 1,000 evaluation balls per run
  eval_seed: 2024     # the evaluation stream (ttrl.training.evaluation.batch_seed)
  val_every: 100      # learning curves on the validation balls (Fig. 4, the `curves` node)
  val_episodes: 200

hydra:
  mode: MULTIRUN
  sweeper:
    params:  # seed-major: a sweep stopped early has whole rows for its first seeds
      seed: range(5)
      +experiment@_global_: model_based,model_based_no_safety,pure_rl_4k,pure_rl_8k,hybrid_rl_300,hybrid_rl_1500,hybrid_rl_mb_300,hybrid_rl_mb_1500,hybrid_rl_dyna_300,hybrid_rl_dyna_1500,hybrid_rl_mb_dyna_300,hybrid_rl_mb_dyna_1500
  sweep:
    dir: multirun/table3/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra:runtime.choices.experiment@_global_}_seed${seed}
  callbacks:
    table:
      _target_: ttrl.training.aggregate.TableCallback

# What ttrl.training.aggregate makes of the sweep: one row per experiment, in this order.
# Paper: Cursi et al., "Safe Table Tennis Swing Stroke with Low-Cost Hardware", Table III
# ("Simulation test results (average over 1,000 episodes)"): hit %, return %, d-bar cm.
table:
  name: table3
  title: "Table III: simulation, 1,000 evaluation balls per run, target at the centre"
  source: "Cursi et al., Safe Table Tennis Swing Stroke with Low-Cost Hardware, Table III"
  rows:
    model_based: {label: Model-based, episodes: N.A., paper: {hit: 85.8, return: 71.8, distance: 24}}
    model_based_no_safety: {label: Model-based (no safety), episodes: N.A., paper: {hit: 52.9, return: 45.5, distance: 21}}
    pure_rl_4k: {label: Pure RL, episodes: "4,000", paper: {hit: 90.8, return: 83.4, distance: 27}}
    pure_rl_8k: {label: Pure RL, episodes: "8,000", paper: {hit: 98.4, return: 93.1, distance: 27}}
    hybrid_rl_300: {label: Hybrid RL, episodes: "300", paper: {hit: 96.9, return: 80.4, distance: 33}}
    hybrid_rl_1500: {label: Hybrid RL, episodes: "1,500", paper: {hit: 98.4, return: 93.6, distance: 20}}
    # beyond the paper: offsets on the whole model-based action (conf/agent/hybrid_rl_mb.yaml)
    hybrid_rl_mb_300: {label: Hybrid RL (model-based prior), episodes: "300"}
    hybrid_rl_mb_1500: {label: Hybrid RL (model-based prior), episodes: "1,500"}
    # beyond the paper: the paper's Hybrid RL with Dyna (rollouts in its own model)
    hybrid_rl_dyna_300: {label: Hybrid RL (Dyna), episodes: "300"}
    hybrid_rl_dyna_1500: {label: Hybrid RL (Dyna), episodes: "1,500"}
    # beyond the paper: the model-based-prior Hybrid with Dyna
    hybrid_rl_mb_dyna_300: {label: "Hybrid RL (model-based prior, Dyna)", episodes: "300"}
    hybrid_rl_mb_dyna_1500: {label: "Hybrid RL (model-based prior, Dyna)", episodes: "1,500"}
  # Issue 11's targets, checked on the 5-seed means: "<row>.<metric> <op> <row>.<metric>|number"
  # (metrics: hit, return [%], distance [cm]).
  targets:
    - model_based_no_safety.hit < model_based.hit
    - model_based_no_safety.return < model_based.return
    - model_based.return >= 71.8
    - hybrid_rl_300.return >= 80.4
    - hybrid_rl_1500.return >= 93.6
    - hybrid_rl_1500.distance <= 20
    - pure_rl_4k.return >= 83.4
    - pure_rl_8k.return >= 93.1
    - hybrid_rl_300.return > pure_rl_4k.return
    - hybrid_rl_1500.return > pure_rl_8k.return
    # the same targets for the Hybrid agent with Dyna (beyond the paper's TD3)
    - hybrid_rl_dyna_300.return >= 80.4
    - hybrid_rl_dyna_1500.return >= 93.6
    - hybrid_rl_dyna_1500.distance <= 20
    - hybrid_rl_dyna_300.return > pure_rl_4k.return
    - hybrid_rl_dyna_1500.return > pure_rl_8k.return

# Fig. 4 from the same runs: validation curves (train.val_every) of these rows, mean and
# 95 % band over seeds -> fig4.png / fig4.csv (paper: Fig. 4, "Training performance over 5
# runs for the Hybrid RL agent and the Pure RL agent in simulation").
curves:
  name: fig4
  title: "Fig. 4: validation performance during training (mean and 95 % band over seeds)"
  rows:
    hybrid_rl_1500: Hybrid RL
    pure_rl_8k: Pure RL
