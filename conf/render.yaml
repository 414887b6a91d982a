# experiments/render.py: one episode of the evaluation protocol as the paper's Fig. 5
# picture (.png/.pdf/.svg) or as an mp4 replayed in the PyBullet world (.mp4).
#   python experiments/render.py checkpoint=outputs/train/hybrid_rl/<run> out=episode.png
#   python experiments/render.py agent=model_based index=3 out=episode.mp4
# Episode `index` of the first evaluation batch (`batch` balls of stream seed `seed`): with
# batch = evaluate.py's batch it is that command's episode `index`.
defaults:
  - agent: model_based   # with a checkpoint the agent comes from the checkpoint
  - env: default         # its target is forced to the centre (the evaluation protocol)
  - robot: paper_arm     # conf/robot/
  - _self_
  - override hydra/job_logging: stdout
  - override hydra/hydra_logging: disabled

checkpoint: null   # run directory or .pt file of experiments/train.py
out: episode.png   # .png / .pdf / .svg: Fig. 5 picture; .mp4: PyBullet video
index: 0           # which episode of the batch
batch: 250         # balls in the batch (as evaluate.py's batch)
seed: 2024         # evaluation balls (as evaluate.py's seed)
device: cpu
threads: null      # torch CPU threads (null: the checkpoint's train.threads, else 1)

hydra:
  output_subdir: null   # render writes only its picture
  run:
    dir: .
  job:
    chdir: false
