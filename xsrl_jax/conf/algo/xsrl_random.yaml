# XSRL-random (spec 4): uniform actions, only phi and omega trained
name: xsrl_random
state_dim: 20
alpha_dim: 30
n_policies: 1
w_inverse: 0.0
w_lpb: 0.0
w_entropy: 0.0
auto_entropy: false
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
