# Slurm sweeps with submitit (needs the plugin: pip install hydra-submitit-launcher):
#   python experiments/train.py -m hydra/launcher=slurm hydra.launcher.partition=<p> \
#       agent=hybrid_rl,pure_rl seed=range(5)
# One job per run; a killed or pre-empted job continues with resume=<its run dir>.
defaults:
  - submitit_slurm
  - _self_
timeout_min: 120
cpus_per_task: 4
mem_gb: 8
nodes: 1
tasks_per_node: 1
gpus_per_node: 0
partition: null
