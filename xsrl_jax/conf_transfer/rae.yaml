# python -m xsrl_jax.rae env=pendulum seed=0
# RAE-explor: python -m xsrl_jax.rae env=pendulum rae.explor=true rae.explor_policy=runs/transfer/pendulum/ground_truth_s0
defaults:
  - env: pendulum
  - _self_
  - optional rae_preset: null   # rae_preset=quick: a few minutes on 2 CPU cores

seed: 0
compile_cache: '${oc.env:JAX_COMPILATION_CACHE_DIR,"~/.cache/xsrl_jax/jax"}'   # persistent XLA compilation cache (null: off)
num_envs: 32               # agents (the original: 32)
run_dir: runs/${env.name}_${rae_name:${rae.explor}}_s${seed}
resume: false
max_steps: 0               # 0: no step budget (early stopping)
max_epochs: 1000000
rae:                       # xsrl_jax.rae.RAEConfig (spec 5)
  state_dim: 20
  lr: 1.0e-4
  latent_lambda: 1.0e-6    # x pp = 3*64*64 / state_dim
  weight_decay: 1.0e-7     # decoder only (Adam's coupled L2)
  epoch_steps: 2048
  explor: false            # RAE-explor: random starts, 250..281-step episodes, half the steps from explor_policy
  explor_policy: null      # pendulum/cheetah RAE-explor: a transfer run dir of repr=ground_truth
  explor_prob: 0.5
  init: torch
  impl: auto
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
