# XSRL as the original README runs it: --autoEntropyTuning True --weightLPB 1 --weightInverse 0.5 --resetPi True
name: xsrl
state_dim: 20
alpha_dim: 30
n_policies: 2
w_inverse: 0.5
w_lpb: 1.0
w_entropy: 0.0
auto_entropy: true
temp_init: 0.1
lr: 1.0e-4
lr_explor: 1.0e-4
lr_temp: 1.0e-4
pi_batch_size: 128
min_pi_update: 512
epoch_steps: 2048
state_noise: 0.02
state_init: phi          # paper: noise
beta_hidden: [128, 256, 32]   # paper: [128, 512, 32]
reset_margin: 0.05
reset_patience: 2
keep_first_after: 5
init: torch              # torch | flax
impl: auto               # auto | lax | fast
