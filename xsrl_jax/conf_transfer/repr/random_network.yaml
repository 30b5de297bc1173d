# alpha's architecture with frozen random weights (spec 7); the seed gives the weights
name: random_network
state_dim: null            # null: XSRL's default state_dim (paper: 30 for the cheetah)
init: torch                # torch: PyTorch defaults (the code) | normal: N(0, 0.02) weights, zero biases (the paper)
impl: auto
tag: ""
