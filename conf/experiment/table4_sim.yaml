# @package _global_
# Table IV in simulation (V-B with the real world replaced by conf/env/perturbed.yaml), 5
# seeds, 200 evaluation balls per run in the perturbed world, target at the centre:
# Hybrid RL trained in the nominal world evaluated there (sim), fine-tuned there for 100 and
# 200 balls, trained there from scratch for 400; Pure RL (sim) and Model-based evaluated
# there; beyond the paper, the Hybrid trained with Dyna (Table III's hybrid_rl_dyna_1500)
# evaluated there and fine-tuned there for 100 and 200 balls. Columns as Table IV plus the
# longest rally (most consecutive returns in the evaluation order);
# ttrl.training.aggregate writes table4_sim.md / .csv.
#   python experiments/reproduce.py +experiment=table4_sim nominal.sweep=multirun/table3/<date>
#   python experiments/reproduce.py +experiment=table4_sim      # trains the nominal agents too
# The nominal agents (hybrid_rl_1500, pure_rl_8k, hybrid_rl_dyna_1500) come from a finished
# Table III sweep's <row>_seed<k>/checkpoint.pt (nominal.sweep) or are trained once per seed
# into <sweep>/nominal/ (ttrl.training.jobs).
defaults:
  - override /hydra/launcher: joblib_local   # 2 local jobs (hydra/launcher=slurm: a cluster)

train:
  threads: 1           # one torch thread per job
  progress: false
  eval_episodes: 200   # Table IV: "tested for 200 additional episodes"
  eval_seed: 2024      # the evaluation stream (ttrl.training.evaluation.batch_seed)
nominal:
  sweep: null          # a finished Table III sweep directory (multirun/table3/<date>)
  env: default         # the nominal world of fallback training (conf/env/<env>.yaml)
  agent: {}            # overrides of the fallback agents (agent config keys)
  train: {}            # overrides of their train settings (e.g. episodes, for a smoke run)

hydra:
  mode: MULTIRUN
  sweeper:
    params:  # seed-major, as table3
      seed: range(5)
      +experiment@_global_: t4_model_based,t4_pure_rl_sim,t4_hybrid_sim,t4_hybrid_ft100,t4_hybrid_ft200,t4_hybrid_scratch400,t4_hybrid_dyna_sim,t4_hybrid_dyna_ft100,t4_hybrid_dyna_ft200
  sweep:
    dir: multirun/table4_sim/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra:runtime.choices.experiment@_global_}_seed${seed}
  callbacks:
    table:
      _target_: ttrl.training.aggregate.TableCallback

# Paper: Cursi et al., Table IV ("Real-world results from cooperative play between the
# agents and a human player (average over 200 episodes)"): hit %, return %, d-bar cm,
# longest rally. Ours: the perturbed simulated world, not the real one.
table:
  name: table4_sim
  title: "Table IV in simulation: agents in the perturbed world (conf/env/perturbed.yaml), 200 evaluation balls per run, target at the centre"
  source: "Cursi et al., Safe Table Tennis Swing Stroke with Low-Cost Hardware, Table IV (real world)"
  metrics: [hit, return, distance, rally]
  rows:
    t4_model_based: {label: Model-based, episodes: N.A., paper: {hit: 84.5, return: 82.0, distance: 25.5, rally: 18}}
    t4_pure_rl_sim: {label: Pure RL (sim), episodes: "0", paper: {hit: 77.5, return: 58.0, distance: 33.3, rally: 9}}
    t4_hybrid_sim: {label: Hybrid RL (sim), episodes: "0", paper: {hit: 89.5, return: 81.0, distance: 33.1, rally: 16}}
    t4_hybrid_ft100: {label: Hybrid RL (sim + fine-tune), episodes: "100", paper: {hit: 91.0, return: 85.0, distance: 29.2, rally: 18}}
    t4_hybrid_ft200: {label: Hybrid RL (sim + fine-tune), episodes: "200", paper: {hit: 95.5, return: 90.0, distance: 26.3, rally: 15}}
    t4_hybrid_scratch400: {label: Hybrid RL (from scratch), episodes: "400", paper: {hit: 94.0, return: 87.5, distance: 32.2, rally: 30}}
    t4_hybrid_dyna_sim: {label: Hybrid RL (Dyna; sim), episodes: "0"}   # beyond the paper
    t4_hybrid_dyna_ft100: {label: Hybrid RL (Dyna; sim + fine-tune), episodes: "100"}
    t4_hybrid_dyna_ft200: {label: Hybrid RL (Dyna; sim + fine-tune), episodes: "200"}
  # The paper's claims (V-B), checked on the 5-seed means.
  targets:
    - t4_hybrid_ft200.return > t4_hybrid_sim.return
    - t4_hybrid_ft100.return > t4_hybrid_sim.return
    - t4_hybrid_ft200.return >= t4_hybrid_scratch400.return
    - t4_hybrid_sim.return > t4_pure_rl_sim.return
    - t4_hybrid_dyna_ft200.return > t4_hybrid_dyna_sim.return   # beyond the paper
    - t4_hybrid_dyna_ft100.return > t4_hybrid_dyna_sim.return
