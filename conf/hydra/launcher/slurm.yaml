# Slurm sweeps with submitit (hydra-submitit-launcher, the `sweep` extra of scripts/setup.sh):
#   python experiments/reproduce.py +experiment=table3 hydra/launcher=slurm \
#       hydra.launcher.partition=<partition>
#   python experiments/train.py -m hydra/launcher=slurm hydra.launcher.partition=<p> \
#       agent=hybrid_rl,pure_rl seed=range(5)
# One job per run (single-threaded: train.threads=1); the command waits for all of them and
# then writes the table. A killed or pre-empted run continues with
#   python experiments/train.py resume=<its run dir>
# and `python experiments/aggregate.py <sweep dir>` rewrites the table afterwards.
# hydra/launcher=submitit_slurm (the plugin's own defaults) works too; submitit_local runs
# the same submission path on this machine (tests/experiments/test_reproduce.py).
defaults:
  - submitit_slurm
  - _self_
timeout_min: 180   # the longest row (Pure RL 8k) with room to spare
cpus_per_task: 1   # one torch thread per run
mem_gb: 4
nodes: 1
tasks_per_node: 1
gpus_per_node: 0
partition: null
