# python -m robot.play: cooperative play on the robot (hardware=serial) or its twin
# (hardware=twin); the model-based agent, or a trained one with checkpoint=<run>.
# Writes episodes.jsonl (every stroke), stops.jsonl (every stop and refusal) and
# robot_summary.json (counts, loop timing) into the run directory.
defaults:
  - agent: model_based              # with a checkpoint the agent comes from the checkpoint
  - env: default                    # the world: vision, reward, target (centre), planner
  - robot: paper_arm                # the arm (conf/robot/)
  - _self_
  - override hydra/job_logging: ttrl

hardware: serial    # conf/robot/hardware/<name>.yaml: serial (your robot) | twin
hardware_overrides: {}  # e.g. +hardware_overrides.supervisor.vision_timeout=0.04
checkpoint: null
episodes: 20
seed: 0
dry_run: false      # plan and check every stroke, never enable the motors
auto_rearm: false   # twin only: a simulated person re-arms after a stop
device: cpu
threads: 1

hydra:
  run:
    dir: outputs/robot/play/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
