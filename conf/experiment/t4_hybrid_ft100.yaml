# @package _global_
# Table IV (sim) row: Hybrid RL trained 1,500 balls in the nominal world, fine-tuned with
# TD3 for 100 balls of the perturbed world (ttrl.training.finetune: its actor, critics,
# optimisers, noise scale and replay buffer continue), evaluated there.
defaults:
  - override /agent: hybrid_rl   # the parent's (the job fine-tunes the parent's own agent)
  - override /env: perturbed
train:
  env_batch: 10   # 10 balls per update round (a real arm plays one at a time)
job:
  kind: finetune
  parent: hybrid_rl_1500
  episodes: 100
  # Chosen on the perturbed world's validation balls (fine-tune seeds 100-104 on the Table
  # III Hybrid 1.5k agents, experiments/tune_finetune.py, RESULTS.md "Tried in session 9"):
  # return after 100 / 200 balls 64.6 / 66.7 % with the parent's replay buffer and the
  # actor's pull to the box centre at 10, against 52.7 / 56.6 % without either (the parents:
  # 58.7 %); the buffer alone 59.4 / 60.3, actor_reg 10 alone 56.5 / 62.8.
  keep_replay: true
  td3:
    actor_reg: 10.0
