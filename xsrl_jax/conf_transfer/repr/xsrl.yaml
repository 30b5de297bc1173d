# phi of an XSRL run directory (python -m xsrl_jax.train), recurrent, one observation behind (spec 6.3)
name: xsrl
run_dir: null              # required: the XSRL run directory
epoch: null                # checkpoint epoch (null: the latest)
state_dim: null            # if set, must equal the run's
impl: auto                 # phi's convolutions (xsrl_jax/nets/formulations.py): auto | lax | fast | matmul; any for any run
tag: _${basename:${repr.run_dir}}
