# python -m xsrl_jax.transfer env=pendulum repr=xsrl repr.run_dir=runs/pendulum_xsrl_s0 seed=0
# multirun: python -m xsrl_jax.transfer -m env=pendulum repr=ground_truth,position,open_loop,random_network seed=0,1
defaults:
  - env: pendulum
  - repr: ground_truth
  - _self_
  - optional preset: null   # preset=quick: tiny budgets for a CPU smoke run
  - override hydra/job_logging: none   # the run's log lines go to <run_dir>/transfer.log (xsrl_jax/cli_config.py)

seed: 0
compile_cache: '${oc.env:JAX_COMPILATION_CACHE_DIR,"~/.cache/xsrl_jax/jax"}'   # persistent XLA compilation cache (null: off)
run_dir: runs/transfer/${env.name}/${repr.name}${repr.tag}_s${seed}
overwrite: false           # refuse a run_dir that already holds result.json unless true
final_episodes: 100        # spec 6.6: the final score over 100 deterministic episodes
tensorboard: true
progress: true
sac:                       # Brax SAC (xsrl_jax.transfer.SACConfig); spec 6.2 where Brax allows
  num_timesteps: ${env.sac_timesteps}   # env steps (decisions) in all
  num_envs: 125            # with 16 gradient steps per actor step: the original's 64 per 2 episodes of 250
  grad_updates_per_step: 16
  batch_size: 256
  learning_rate: 5.0e-4
  discounting: null        # null: 0.99 ** action_repeat (0.96059601 pendulum/cheetah, 0.99 maze)
  tau: 0.02
  max_replay_size: 100000
  min_replay_size: 50000   # warm-up transitions before the first update
  hidden: [128, 512, 128]  # LeakyReLU 0.2
  normalize_observations: true
  num_evals: 100           # learning-curve points (each num_eval_envs deterministic episodes)
  num_eval_envs: 10
  reward_scaling: 1.0

hydra:   # Hydra writes nothing into run_dir (a refused command leaves it as it was): no .hydra/, no job log
  run:
    dir: .
  output_subdir: null
  sweep:
    dir: runs/transfer/multirun
    subdir: ${env.name}_${repr.name}${repr.tag}_s${seed}
  job:
    name: transfer
    chdir: false
