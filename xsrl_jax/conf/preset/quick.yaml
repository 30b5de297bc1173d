# @package _global_
# A few minutes on 2 CPU cores: 4 agents, short epochs and policy windows, 3 epochs.
num_envs: 4
max_epochs: 3
video_every: 3
video_steps: 40
algo:
  pi_batch_size: 16
  min_pi_update: 128
  epoch_steps: 256
early_stopping:
  enabled: false
