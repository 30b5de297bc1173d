name: maze                 # envs_mjx/maze.py (the goal in the observation is appended to the representation)
options: {}
sac_timesteps: 3000000     # the original's curves stop at 2.7M gradient steps
