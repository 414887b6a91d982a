# Parallel local sweeps with joblib (needs the plugin: pip install hydra-joblib-launcher):
#   python experiments/train.py -m hydra/launcher=joblib_local seed=0,1,2,3
# Each job trains single-threaded (train.threads=1 is a good companion). Hydra's default
# launcher (no override) runs the same sweep sequentially and needs nothing extra.
defaults:
  - joblib
  - _self_
n_jobs: 2
backend: loky
