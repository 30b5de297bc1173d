"""XSRL networks (alpha, beta, gamma, omega, inverse model, discovery policy) in Flax linen, and their initialisers.

Layer shapes, activations and initialisation follow the original PyTorch code (spec section 3.2):
LeakyReLU(0.2), no normalisation, every layer has a bias, PyTorch-default initialisation (``init="torch"``).
The convolutional layers take their formulation (``impl``) from :mod:`xsrl_jax.nets.formulations`.
"""

from __future__ import annotations

import functools
import math
from typing import Any, NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from xsrl_jax.nets.formulations import (KSIZE, conv_gap_lax, conv_gap_linear, conv_s2_im2col, conv_s2_lax,
                                conv_transpose_lax, conv_transpose_subpixel, conv_transpose_subpixel_im2col,
                                resolve_impl)

LEAKY = 0.2

Initializer = Any



def lrelu(x: jax.Array) -> jax.Array:
    return nn.leaky_relu(x, negative_slope=LEAKY)


# ----------------------------------------------------------------------------------------------------------------
# Initialisers
# ----------------------------------------------------------------------------------------------------------------


def _uniform(bound: float) -> Initializer:
    def init(key, shape, dtype=jnp.float32):
        return jax.random.uniform(key, shape, dtype, minval=-bound, maxval=bound)

    return init


def torch_kernel_fan_in(shape: tuple[int, ...]) -> int:
    """PyTorch's fan_in for a Flax-layout kernel: every axis but the last.

    Dense (in, out) -> in; Conv (k, k, in, out) -> in*k*k; ConvTranspose in this module's layout (k, k, out, in)
    -> out*k*k, which is exactly PyTorch's ConvTranspose2d quirk (weight (in, out, k, k), fan_in from dim 1).
    """
    return int(np.prod(shape[:-1]))


def torch_kernel_init(key, shape, dtype=jnp.float32):
    """kaiming_uniform(a=sqrt(5)) == U(-1/sqrt(fan_in), 1/sqrt(fan_in)) with PyTorch's fan_in."""
    return _uniform(1.0 / math.sqrt(torch_kernel_fan_in(shape)))(key, shape, dtype)


# Named aliases (all the same rule once the kernel is in this module's layout).
torch_dense_init = torch_kernel_init  # (in, out)
torch_conv_init = torch_kernel_init  # (k, k, in, out): fan_in = in*k*k
torch_conv_transpose_init = torch_kernel_init  # (k, k, out, in): fan_in = out*k*k (PyTorch's quirk)


def torch_bias_init(fan_in: int) -> Initializer:
    """PyTorch's default bias: U(-1/sqrt(fan_in), 1/sqrt(fan_in))."""
    return _uniform(1.0 / math.sqrt(fan_in) if fan_in > 0 else 0.0)


def _inits(init: str, kernel_shape: tuple[int, ...]) -> tuple[Initializer, Initializer]:
    if init == "torch":
        return torch_kernel_init, torch_bias_init(torch_kernel_fan_in(kernel_shape))
    if init == "flax":
        # what nn.Dense / nn.Conv / nn.ConvTranspose(transpose_kernel=True) use on these kernel shapes
        return nn.initializers.lecun_normal(), nn.initializers.zeros_init()
    raise ValueError(f"init must be 'torch' or 'flax', got {init!r}")


# ----------------------------------------------------------------------------------------------------------------
# Modules
# ----------------------------------------------------------------------------------------------------------------


def _accept_init_keyword(cls):
    """Let the constructor take ``init="torch" | "flax"`` for the ``init_scheme`` field.

    A Flax module field cannot be called ``init``: it would shadow ``nn.Module.init(key, x)``. So the field is
    ``init_scheme`` (and positional use is unchanged) and the generated ``__init__`` is wrapped to map ``init=``
    onto it: ``Alpha(30, init="flax").init(key, x)`` works as expected.
    """
    dataclass_init = cls.__init__

    @functools.wraps(dataclass_init)
    def __init__(self, *args, init: str | None = None, **kwargs):
        if init is not None:
            if "init_scheme" in kwargs:
                raise TypeError("pass init= or init_scheme=, not both")
            kwargs["init_scheme"] = init
        dataclass_init(self, *args, **kwargs)

    cls.__init__ = __init__
    return cls


@_accept_init_keyword
class Conv5(nn.Module):
    """Conv2d(k=5, padding=2, bias) with stride 2 (``gap=False``) or stride 1 + global average pool (``gap=True``).

    Params ``kernel`` (5, 5, in, out) and ``bias`` (out,), identical for every ``impl``.
    """

    features: int
    gap: bool = False
    init_scheme: str = "torch"  # constructor keyword: init= (see _accept_init_keyword)
    impl: str = "auto"
    layer: str = ""  # key of AUTO_CPU for impl="auto"

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        shape = (KSIZE, KSIZE, x.shape[-1], self.features)
        kinit, binit = _inits(self.init_scheme, shape)
        kernel = self.param("kernel", kinit, shape, jnp.float32)
        bias = self.param("bias", binit, (self.features,), jnp.float32)
        impl = resolve_impl(self.impl, self.layer, math.prod(x.shape[:-3]))
        if self.gap:
            y = conv_gap_lax(x, kernel) if impl == "lax" else conv_gap_linear(x, kernel)
        else:
            y = conv_s2_lax(x, kernel) if impl == "lax" else conv_s2_im2col(x, kernel)
        return y + bias


@_accept_init_keyword
class ConvT5(nn.Module):
    """ConvTranspose2d(k=5, stride=2, padding=2, output_padding=1, bias): H, W -> 2H, 2W.

    Params ``kernel`` (5, 5, out, in) (``nn.ConvTranspose(transpose_kernel=True)`` layout) and ``bias`` (out,).
    """

    features: int
    init_scheme: str = "torch"  # constructor keyword: init= (see _accept_init_keyword)
    impl: str = "auto"
    layer: str = ""  # key of AUTO_CPU for impl="auto"

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        shape = (KSIZE, KSIZE, self.features, x.shape[-1])
        kinit, binit = _inits(self.init_scheme, shape)
        kernel = self.param("kernel", kinit, shape, jnp.float32)
        bias = self.param("bias", binit, (self.features,), jnp.float32)
        impl = resolve_impl(self.impl, self.layer, math.prod(x.shape[:-3]))
        y = {"lax": conv_transpose_lax, "fast": conv_transpose_subpixel,
             "matmul": conv_transpose_subpixel_im2col}[impl](x, kernel)
        return y + bias


def _dense(features: int, in_features: int, init: str, name: str | None = None) -> nn.Dense:
    kinit, binit = _inits(init, (in_features, features))
    return nn.Dense(features, kernel_init=kinit, bias_init=binit, name=name)


@_accept_init_keyword
class MLP(nn.Module):
    """Linear layers (all with bias), LeakyReLU(0.2) after every layer except the last (PyTorch ``MLP_Module``)."""

    hidden: tuple[int, ...]
    out: int
    init_scheme: str = "torch"  # constructor keyword: init= (see _accept_init_keyword)

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        sizes = (*self.hidden, self.out)
        for i, f in enumerate(sizes):
            x = _dense(f, x.shape[-1], self.init_scheme, name=f"Dense_{i}")(x)
            if i < len(sizes) - 1:
                x = lrelu(x)
        return x


@_accept_init_keyword
class Alpha(nn.Module):
    """Encoder: float32[B, 64, 64, C] in [0, 1] -> float32[B, out]."""

    out: int = 30
    init_scheme: str = "torch"  # constructor keyword: init= (see _accept_init_keyword)
    impl: str = "auto"

    @nn.compact
    def __call__(self, o: jax.Array) -> jax.Array:
        x = o
        for i, f in enumerate((32, 64, 128, 256)):  # 64 -> 32 -> 16 -> 8 -> 4 px
            conv = Conv5(f, init=self.init_scheme, impl=self.impl, layer=f"alpha_conv{i + 1}", name=f"Conv_{i}")
            x = lrelu(conv(x))
        conv = Conv5(1024, gap=True, init=self.init_scheme, impl=self.impl, layer="alpha_conv5_gap", name="Conv_4")
        x = conv(x)  # no activation, then GAP
        return MLP((256, 32), self.out, init=self.init_scheme, name="head")(x)


@_accept_init_keyword
class Omega(nn.Module):
    """Decoder: float32[B, S] -> logits float32[B, 64, 64, out_channels] (NHWC; sigmoid applied by the loss)."""

    out_channels: int
    init_scheme: str = "torch"  # constructor keyword: init= (see _accept_init_keyword)
    impl: str = "auto"

    @nn.compact
    def __call__(self, s: jax.Array) -> jax.Array:
        x = lrelu(_dense(32, s.shape[-1], self.init_scheme, name="Dense_0")(s))
        x = lrelu(_dense(256, 32, self.init_scheme, name="Dense_1")(x))
        x = _dense(1024, 256, self.init_scheme, name="Dense_2")(x)  # no activation
        x = lrelu(_dense(4096, 1024, self.init_scheme, name="Dense_3")(x))
        x = x.reshape(x.shape[0], 256, 4, 4).transpose(0, 2, 3, 1)  # PyTorch view(-1, 256, 4, 4) -> NHWC
        for i, f in enumerate((128, 64, 32)):  # 4 -> 8 -> 16 -> 32
            convt = ConvT5(f, init=self.init_scheme, impl=self.impl, layer=f"omega_convt{i + 1}", name=f"ConvT_{i}")
            x = lrelu(convt(x))
        convt = ConvT5(self.out_channels, init=self.init_scheme, impl=self.impl, layer="omega_convt4", name="ConvT_3")
        return convt(x)  # 64x64, no activation


LOG_STD_MIN, LOG_STD_MAX = -10.0, 2.0


@_accept_init_keyword
class Policy(nn.Module):
    """Discovery policy (PyTorch ``MLP_mdn``): s -> (mu, log_std clamped to [-10, 2])."""

    action_dim: int
    init_scheme: str = "torch"  # constructor keyword: init= (see _accept_init_keyword)

    @nn.compact
    def __call__(self, s: jax.Array) -> tuple[jax.Array, jax.Array]:
        h = lrelu(_dense(128, s.shape[-1], self.init_scheme, name="trunk_0")(s))
        h = lrelu(_dense(512, 128, self.init_scheme, name="trunk_1")(h))
        mu = lrelu(_dense(128, 512, self.init_scheme, name="mu_0")(h))
        mu = _dense(self.action_dim, 128, self.init_scheme, name="mu_1")(mu)
        ls = lrelu(_dense(128, 512, self.init_scheme, name="log_std_0")(h))
        ls = _dense(self.action_dim, 128, self.init_scheme, name="log_std_1")(ls)
        return mu, jnp.clip(ls, LOG_STD_MIN, LOG_STD_MAX)


def tanh_gaussian(mu: jax.Array, log_std: jax.Array, eps: jax.Array) -> tuple[jax.Array, jax.Array]:
    """a = tanh(mu + sigma*eps) for given noise eps, and its log-density (spec 3.3, the original formula including
    the +1e-6 inside the log of the tanh Jacobian)."""
    x = mu + jnp.exp(log_std) * eps
    a = jnp.tanh(x)
    n = mu.shape[-1]
    log_prob = (
        jnp.sum(-0.5 * eps**2 - log_std, axis=-1)
        - 0.5 * n * math.log(2 * math.pi)
        - jnp.sum(jnp.log(1.0 - a**2 + 1e-6), axis=-1)
    )
    return a, log_prob


class Networks(NamedTuple):
    """XSRL's networks (spec 3.2), as :func:`xsrl_jax.xsrl.make_nets` builds them for a config."""

    alpha: Alpha
    beta: MLP
    gamma: MLP
    omega: Omega
    inverse: MLP
    policy: Policy
