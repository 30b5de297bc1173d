# python -m xsrl_jax.rae env=pendulum seed=0
# RAE-explor: python -m xsrl_jax.rae env=pendulum rae.explor=true rae.explor_policy=runs/transfer/pendulum/ground_truth_s0
defaults:
  - env: pendulum
  - rae_defaults@rae        # xsrl_jax.config.RAEConfig: state_dim, lr, latent_lambda, weight_decay, epoch_steps,
                            # explor, explor_policy, explor_prob, init, impl
  - _self_
  - optional rae_preset: null   # rae_preset=quick: a few minutes on 2 CPU cores
  - override hydra/job_logging: none   # the run's log lines go to <run_dir>/rae.log (xsrl_jax/cli/command.py)

seed: 0
compile_cache: '${oc.env:JAX_COMPILATION_CACHE_DIR,"~/.cache/xsrl_jax/jax"}'   # persistent XLA compilation cache (null: off)
num_envs: 32               # agents (the original: 32)
run_dir: runs/${env.name}_${rae_name:${rae.explor}}_s${seed}
resume: false              # true: continue run_dir's last checkpoint (refused if none); auto: continue or start
max_steps: 0               # 0: no step budget (early stopping)
max_epochs: 1000000
max_time_s: 0              # wall-clock budget (s) from the start, compiles included; 0: none
# rae.explor=true: RAE-explor (random starts, 250..281-step episodes, half the steps from rae.explor_policy, a
# transfer run dir of repr=ground_truth for pendulum/cheetah)
early_stopping:            # as XSRL (spec 3.7)
  enabled: true
  window: 40
  patience: 40
  min_epochs: 80
  rel_tol: 1.0e-4
eval_every: 1              # test-set reconstruction error every N epochs
probe_every: 1             # test-set probes of the representation (ridge R^2, GTC, KNN-MSE) every N epochs (0: never)
recon_every: 1
tensorboard: true
progress: true
checkpoint_keep: 2         # checkpoints kept (the last ones; each holds the whole training state)
testset_dir: runs/testsets

hydra:   # Hydra writes nothing into run_dir (a refused command leaves it as it was): no .hydra/, no job log
  run:
    dir: .
  output_subdir: null
  sweep:
    dir: runs/multirun
    subdir: ${env.name}_${rae_name:${rae.explor}}_s${seed}
  job:
    name: rae
    chdir: false
