name: maze_bullet          # the PyBullet original (envs_bullet), stepped on the host; same jitted updates
options: {}                # distractor, srl_horizon, workers (VecMaze worker processes; 0: in this process)
