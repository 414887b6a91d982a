# experiments/evaluate.py: the paper's evaluation protocol (V-A-2): the training launch
# randomisation, the target fixed at the centre of the opponent's half; hit rate, return
# rate and mean landing distance of returned balls with 95 % confidence intervals.
#   python experiments/evaluate.py checkpoint=outputs/train/hybrid_rl/<run> episodes=1000
#   python experiments/evaluate.py agent=model_based            # no checkpoint needed
#   python experiments/evaluate.py agent=model_based env.backend=pybullet
# The JSON goes next to the checkpoint (or to outputs/evaluate/, or to `out`).
defaults:
  - agent: model_based   # with a checkpoint the agent comes from the checkpoint
  - env: default         # the evaluation env; its target is forced to the centre
  - robot: paper_arm     # conf/robot/; robot.velocity_scale=0.8 etc.
  - _self_
  - override hydra/job_logging: stdout
  - override hydra/hydra_logging: disabled

checkpoint: null   # run directory or .pt file of experiments/train.py
episodes: 1000
batch: 250         # episodes per env step
seed: 2024         # evaluation balls; equal to train.eval_seed so numbers compare
device: cpu
threads: null      # torch CPU threads (null: the checkpoint's train.threads, else 1)
progress: true
out: null          # JSON path (default: next to the checkpoint)

hydra:
  output_subdir: null   # evaluation writes only its JSON
  run:
    dir: .
  job:
    chdir: false
