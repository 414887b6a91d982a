# python -m robot.finetune checkpoint=<training run> episodes=200: fine-tune on the robot
# (Table IV) with ttrl.training.finetune (the simulator's TD3 fine-tuning), one ball per
# update round and a checkpoint after every stroke. After a crash run the same command with
# run_dir=<its directory>: it resumes (strokes logged beyond the checkpoint come from the log).
defaults:
  - env: default
  - robot: paper_arm
  - _self_
  - override hydra/job_logging: ttrl

hardware: serial    # conf/robot/hardware/<name>.yaml: serial (your robot) | twin
hardware_overrides: {}
checkpoint: ???
episodes: 200
eval_episodes: 0    # strokes of the evaluation after fine-tuning (target at the centre)
seed: 0
td3: {}             # overrides of the parent's TD3 settings (+td3.<key>=...)
# Start from the parent's replay buffer (its simulated balls). Table IV in simulation
# fine-tunes with keep_replay=true +td3.actor_reg=10, chosen on a perturbed simulated
# world's validation balls (RESULTS.md, "Tried in session 9"); not validated on a real arm,
# so not the default here.
keep_replay: false
dry_run: false
auto_rearm: false
progress: false
run_dir: outputs/robot/finetune/${now:%Y-%m-%d_%H-%M-%S}

hydra:
  run:
    dir: ${run_dir}
  job:
    chdir: false
