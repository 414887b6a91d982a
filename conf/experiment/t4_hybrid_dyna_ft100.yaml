# @package _global_
# Table IV (sim) row beyond the paper: the Dyna Hybrid of t4_hybrid_dyna_sim fine-tuned with
# TD3 for 100 balls of the perturbed world (without Dyna: its internal world keeps the
# nominal ball; ttrl.training.finetune.FINETUNE_TD3), with Table IV's fine-tune recipe
# (t4_hybrid_ft100), evaluated there.
defaults:
  - override /agent: hybrid_rl   # the parent's (the job fine-tunes the parent's own agent)
  - override /env: perturbed
train:
  env_batch: 10   # 10 balls per update round (a real arm plays one at a time)
job:
  kind: finetune
  parent: hybrid_rl_dyna_1500
  episodes: 100
  # The recipe chosen for t4_hybrid_ft100, checked on these parents (validation balls of
  # the perturbed world, fine-tune seeds 100-104, RESULTS.md "Tried in session 9"): 72.2 %
  # after 100 balls against 63.2 % without it (the parents: 70.4 %).
  keep_replay: true
  td3:
    actor_reg: 10.0
