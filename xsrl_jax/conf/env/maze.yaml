name: maze
options: {}               # e.g. env.options.distractor=true, env.options.srl_horizon=469 (Figure 6 runs)
