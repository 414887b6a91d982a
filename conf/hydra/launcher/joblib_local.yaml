# Parallel local sweeps with joblib (hydra-joblib-launcher, installed by scripts/setup.sh
# as the `sweep` extra); the default launcher of experiments/reproduce.py's tables:
#   python experiments/reproduce.py +experiment=table3
#   python experiments/train.py -m hydra/launcher=joblib_local seed=0,1,2,3
# Each job trains single-threaded (train.threads=1, as table3 sets): 2 jobs on 2 cores.
# Hydra's default launcher (no override) runs the same sweep sequentially.
defaults:
  - joblib
  - _self_
n_jobs: 2
backend: loky
