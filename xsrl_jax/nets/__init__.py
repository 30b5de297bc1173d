"""XSRL's networks: the convolutional layers' formulations (:mod:`.formulations`, custom VJPs, per backend and for
vmapped members) and the Flax modules built from them (:mod:`.modules`); their public names, re-exported once."""

from xsrl_jax.nets.formulations import (  # noqa: F401
    KSIZE, AUTO_CPU, AUTO_CPU_LARGE_B, AUTO_CPU_LARGE, MEMBERS_CPU_IMPL, MEMBERS_GPU_IMPL, members_impl, resolve_impl,
    conv, conv_canonical_vjp, conv_s2_lax, conv_s2_im2col, conv_gap_lax, conv_gap_weight, conv_gap_linear_weff,
    conv_gap_linear, CONVT_PADDING, conv_transpose_lax, conv_transpose_subpixel_weight, conv_transpose_subpixel,
    conv_transpose_subpixel_im2col,
)
from xsrl_jax.nets.modules import (  # noqa: F401
    LEAKY, lrelu, torch_kernel_fan_in, torch_kernel_init, torch_dense_init, torch_conv_init,
    torch_conv_transpose_init, torch_bias_init, Conv5, ConvT5, MLP, Alpha, Omega, Policy, tanh_gaussian, Networks,
)
