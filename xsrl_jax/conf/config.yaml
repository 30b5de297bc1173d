# python -m xsrl_jax.train env=cheetah algo=xsrl seed=0 [key=value ...]
defaults:
  - env: pendulum
  - algo: xsrl
  - _self_
  - optional preset: null   # preset=quick: a few minutes on 2 CPU cores
  - override hydra/job_logging: none   # the run's log lines go to <run_dir>/train.log (xsrl_jax/cli/command.py)

seed: 0
compile_cache: '${oc.env:JAX_COMPILATION_CACHE_DIR,"~/.cache/xsrl_jax/jax"}'   # persistent XLA compilation cache (null: off)
num_envs: 32               # agents (the original: 32)
devices: 1                 # data-parallel over the agents: 1, N (first N devices) or all
run_dir: runs/${env.name}_${algo.name}_s${seed}
resume: false              # true: continue run_dir's last checkpoint (bit-for-bit), refused if none; auto: continue or start
max_steps: 0               # step budget (training steps = env steps of all agents); 0: none
max_epochs: 1000000        # the original: n_epochs=1e6 with early stopping
max_time_s: 0              # wall-clock budget in seconds from the start (compiles included): stops after the epoch that reaches it; 0: none
early_stopping:            # spec 3.7
  enabled: true
  window: 40               # lossNextObs_avg = mean of the last 40 epoch means
  patience: 40
  min_epochs: 80
  rel_tol: 1.0e-4
eval_every: 1              # test-set next-frame error every N epochs
probe_every: 1             # test-set probes of the representation (ridge R^2, GTC, KNN-MSE) every N epochs (0: never)
recon_every: 1             # reconstruction image every N epochs
video_every: 10            # video of the discovery policy every N epochs (0: never)
video_steps: 100
visit_every: 1             # maze: map of visited positions every N epochs (image + visits/*.npy)
stop_at_end: false         # maze: stop once an agent crossed the end-of-maze line (the original's --evalExplor)
tensorboard: true
progress: true
checkpoint_keep: 2         # checkpoints kept (the last ones; each holds the whole state: ~190 MB for the quick preset)
testset_dir: runs/testsets

hydra:   # Hydra writes nothing into run_dir (a refused command leaves it as it was): no .hydra/, no job log
  run:
    dir: .
  output_subdir: null
  sweep:
    dir: runs/multirun
    subdir: ${env.name}_${algo.name}_s${seed}
  job:
    name: train
    chdir: false
