# Training run settings (ttrl.training.trainer.TrainSettings).
episodes: 1500         # training episodes (balls); the paper's Hybrid RL 1.5k (Table III)
env_batch: 50          # balls per env step; the torch backend is ~4x faster per ball at 50
                       # than at 10, and TD3 still updates every 50 balls
checkpoint_every: 500  # episodes; the final checkpoint is always written
checkpoint_minutes: 5  # and at least this often (null: by episodes only); SIGTERM/SIGINT
                       # write one before the run stops
keep_checkpoints: false  # also keep checkpoints/ep<N>.pt for every periodic checkpoint
log_every: 100         # episodes between TensorBoard points
eval_episodes: 1000    # evaluation after training (Table III protocol); 0 to skip
eval_batch: 250        # balls per evaluation env step
eval_seed: 2024        # evaluation balls (equal to evaluate.yaml's seed)
val_every: 0           # episodes between validations (learning curves, Fig. 4); 0: none
val_episodes: 200      # validation balls per validation (a fixed set, its own stream)
val_seed: 7            # validation balls: never training or evaluation balls
threads: 1             # torch CPU threads: fixed, so a seed gives the same numbers on every
                       # machine (null: torch's default, which depends on the machine)
progress: true         # tqdm bars
