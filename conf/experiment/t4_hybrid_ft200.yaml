# @package _global_
# Table IV (sim) row: Hybrid RL trained 1,500 balls in the nominal world, fine-tuned with
# TD3 for 200 balls of the perturbed world (ttrl.training.finetune: its actor, critics,
# optimisers and noise scale continue; not its replay buffer), evaluated there.
defaults:
  - override /agent: hybrid_rl   # the parent's (the job fine-tunes the parent's own agent)
  - override /env: perturbed
train:
  env_batch: 10   # 10 balls per update round (a real arm plays one at a time)
job:
  kind: finetune
  parent: hybrid_rl_1500
  episodes: 200
