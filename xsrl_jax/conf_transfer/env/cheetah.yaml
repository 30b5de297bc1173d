name: cheetah
options: {}
sac_timesteps: 5000000     # the original's curves stop at 2.2M gradient steps
