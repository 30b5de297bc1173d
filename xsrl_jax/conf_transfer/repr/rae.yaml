# the encoder of an RAE run directory (python -m xsrl_jax.rae) on the current stacked observation (spec 5)
name: rae
run_dir: null              # required: the RAE run directory
epoch: null
state_dim: null            # if set, must equal the run's
impl: auto                 # the encoder's convolutions (as repr=xsrl's)
tag: _${basename:${repr.run_dir}}
