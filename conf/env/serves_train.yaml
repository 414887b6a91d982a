# conf/env/serves.yaml on the serves.json's first half (records 0..1351): train here,
# evaluate on serves.yaml's second half, so no evaluation serve is seen in training.
defaults:
  - serves
  - _self_

launch:
  file_rows: [0.0, 0.5]
