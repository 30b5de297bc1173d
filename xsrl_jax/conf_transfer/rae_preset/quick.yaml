# @package _global_
# A few minutes on 2 CPU cores: 4 agents, 256-step epochs, 3 epochs.
num_envs: 4
max_epochs: 3
rae:
  epoch_steps: 256
early_stopping:
  enabled: false
