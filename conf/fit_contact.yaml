# experiments/fit_contact.py: the torch backend's racket law fitted to PyBullet's engine
# contacts (issue 11), checked on held-out contacts and end to end.
defaults:
  - _self_
  - override hydra/job_logging: stdout
  - override hydra/hydra_logging: disabled

agents: [model_based, model_based_no_safety]  # whose swings make the contacts (Table III rows)
batches: 4          # env steps per agent (the even ones fitted, the odd ones held out) ...
batch: 100          # ... of this many balls each (training launches)
seed: 5             # balls: neither the evaluation (2024) nor the validation (7) seed
replay_batches: 2   # held-out steps per agent replayed in the torch backend (end to end)
overrides: []       # Hydra overrides of conf/config.yaml for the engine world (e.g. env=ideal)
out: results/contact_fit
world: engine_fitted   # writes conf/env/<world>.yaml with the fitted spinless k_racket; null: none

hydra:
  output_subdir: null
  run:
    dir: .
  job:
    chdir: false
