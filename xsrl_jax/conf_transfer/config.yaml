# python -m xsrl_jax.transfer env=pendulum repr=xsrl repr.run_dir=runs/pendulum_xsrl_s0 seed=0
# multirun: python -m xsrl_jax.transfer -m env=pendulum repr=ground_truth,position,open_loop,random_network seed=0,1
defaults:
  - env: pendulum
  - repr: ground_truth
  - sac_defaults@sac        # xsrl_jax.config.SACConfig (spec 6.2 where Brax allows)
  - _self_
  - optional preset: null   # preset=quick: tiny budgets for a CPU smoke run
  - override hydra/job_logging: none   # the run's log lines go to <run_dir>/transfer.log (xsrl_jax/cli/command.py)

seed: 0
compile_cache: '${oc.env:JAX_COMPILATION_CACHE_DIR,"~/.cache/xsrl_jax/jax"}'   # persistent XLA compilation cache (null: off)
run_dir: runs/transfer/${env.name}/${repr.name}${repr.tag}_s${seed}
overwrite: false           # refuse a run_dir that already holds result.json unless true
final_episodes: 100        # spec 6.6: the final score over 100 deterministic episodes
tensorboard: true
progress: true
sac:
  num_timesteps: ${env.sac_timesteps}   # env steps (decisions) in all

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
