# @package _global_
# Tiny budgets for a CPU smoke run (a few minutes on 2 cores): 20-decision episodes, 4 envs, a few hundred steps.
final_episodes: 4
env:
  options:
    task_horizon: 20
sac:
  num_timesteps: 320
  num_envs: 4
  grad_updates_per_step: 1
  batch_size: 32
  min_replay_size: 80
  max_replay_size: 320
  num_evals: 2
  num_eval_envs: 4
