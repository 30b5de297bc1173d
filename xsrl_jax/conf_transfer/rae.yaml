# python -m xsrl_jax.rae env=pendulum seed=0
# RAE-explor: python -m xsrl_jax.rae env=pendulum rae.explor=true rae.explor_policy=runs/transfer/pendulum/ground_truth_s0
defaults:
  - env: pendulum
  - rae_defaults@rae        # xsrl_jax.config.RAEConfig: state_dim, lr, latent_lambda, weight_decay, epoch_steps,
                            # explor, explor_policy, explor_prob, init, impl
  - _self_
  - optional rae_preset: null   # rae_preset=quick: a few minutes on 2 CPU cores

seed: 0
compile_cache: '${oc.env:JAX_COMPILATION_CACHE_DIR,"~/.cache/xsrl_jax/jax"}'   # persistent XLA compilation cache (null: off)
num_envs: 32               # agents (the original: 32)
run_dir: runs/${env.name}_${rae_name:${rae.explor}}_s${seed}
resume: false
max_steps: 0               # 0: no step budget (early stopping)
max_epochs: 1000000
# rae.explor=true: RAE-explor (random starts, 250..281-step episodes, half the steps from rae.explor_policy, a
# transfer run dir of repr=ground_truth for pendulum/cheetah)
early_stopping:            # as XSRL (spec 3.7)
  enabled: true
  window: 40
  patience: 40
  min_epochs: 80
  rel_tol: 1.0e-4
eval_every: 1              # test-set reconstruction error every N epochs
recon_every: 1
tensorboard: true
progress: true
checkpoint_keep: 2
testset_dir: runs/testsets

hydra:
  run:
    dir: ${run_dir}
  sweep:
    dir: runs/multirun
    subdir: ${env.name}_${rae_name:${rae.explor}}_s${seed}
  job:
    chdir: false
