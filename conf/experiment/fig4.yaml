# @package _global_
# Fig. 4: learning curves (hit rate, return rate, distance of returned balls on a fixed set
# of validation balls every 100 training balls) of Hybrid RL and Pure RL over 5 seeds, mean
# and 95 % band across seeds; writes fig4.png and fig4.csv into the sweep directory.
#   python experiments/reproduce.py +experiment=fig4     # its own sweep: the two curves' rows
# The Table III sweep (+experiment=table3) writes the same figure from its own runs.
defaults:
  - table3
  - _self_
hydra:
  sweeper:
    params:
      +experiment@_global_: hybrid_rl_1500,pure_rl_8k
  sweep:
    dir: multirun/fig4/${now:%Y-%m-%d_%H-%M-%S}
table: null   # only the figure
