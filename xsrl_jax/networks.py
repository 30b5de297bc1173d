"""XSRL networks (alpha, beta, gamma, omega, inverse model, discovery policy) in Flax linen.

Layer shapes, activations and initialisation follow the original PyTorch code (spec section 3.2):
LeakyReLU(0.2), no normalisation, every layer has a bias, PyTorch-default initialisation (``init="torch"``).

Layout: images are NHWC. Conv kernels are HWIO ``(5, 5, in, out)`` (as ``nn.Conv``); transposed-conv kernels use
``nn.ConvTranspose(transpose_kernel=True)``'s layout ``(5, 5, out, in)``, i.e. the kernel of the forward conv whose
input-gradient the transposed conv is. A PyTorch ``ConvTranspose2d.weight`` of shape ``(in, out, k, k)`` maps onto it
as ``weight.transpose(2, 3, 1, 0)`` (no spatial flip); a ``Conv2d.weight`` ``(out, in, k, k)`` also as
``transpose(2, 3, 1, 0)``; a ``Linear.weight`` ``(out, in)`` as ``weight.T``.

Three exact formulations of the convolutional layers share the same parameters (``impl``):
- ``"lax"``: the direct ``lax.conv_general_dilated`` / ``lax.conv_transpose`` (what nn.Conv / nn.ConvTranspose do);
- ``"fast"``: reformulations that avoid XLA:CPU's slow convolution paths (spec section 13):
  conv5 + global average pool as one linear map, stride-2 convs as im2col + one matmul, stride-2 transposed convs as
  sub-pixel convolutions (a stride-1 3x3 conv to 4x channels + depth-to-space);
- ``"matmul"``: no convolution op at all: as "fast", with the sub-pixel conv done as im2col + one matmul too. Under
  ``jax.vmap`` over population members (each with its own kernels) a convolution becomes a grouped one, which XLA
  CPU runs 5-10x slower than the members' convolutions one after the other; a matmul batches at the solo cost
  (``members_impl``).
``"auto"`` resolves per layer and backend at trace time (``AUTO_CPU``, ``resolve_impl``): on CPU the fastest measured
formulation of each layer, on GPU "lax".
"""

from __future__ import annotations

import functools
import math
from typing import Any, NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from xsrl_jax.config import IMPLS  # what resolve_impl returns

LEAKY = 0.2
KSIZE = 5
_DN = ("NHWC", "HWIO", "NHWC")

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


# What impl="auto" uses on CPU, per layer (min fwd+bwd times, scripts/bench_networks.py --layers, 2-core CPU, B=32):
# XLA's own stride-2 conv is fastest for alpha's first three convs; its backward is pathological for the 8x8x128->256
# one (~200-370 ms vs ~23 ms as im2col); conv5+GAP is 5 s forward with XLA's conv (~10 ms as one linear map); the
# transposed convs' backward costs 170-490 ms per layer with lax.conv_transpose (~35-45 ms as sub-pixel convs).
AUTO_CPU: dict[str, str] = {
    "alpha_conv1": "lax",
    "alpha_conv2": "lax",
    "alpha_conv3": "lax",
    "alpha_conv4": "fast",
    "alpha_conv5_gap": "fast",
    "omega_convt1": "fast",
    "omega_convt2": "fast",
    "omega_convt3": "fast",
    "omega_convt4": "fast",
}


# ... and from AUTO_CPU_LARGE_B images per call on (same script, B=256, 2026-12-16): XLA's conv scales worse than the
# im2col matmul on the first two layers (fwd+bwd ms, lax vs fast: conv1 829 vs 512, conv2 1336 vs 719; conv3 434 vs
# 556 stays lax). B between 32 and 256 is not measured; the switch sits at 128.
AUTO_CPU_LARGE_B = 128
AUTO_CPU_LARGE: dict[str, str] = {"alpha_conv1": "fast", "alpha_conv2": "fast"}


# Under jax.vmap over population members (xsrl_jax.population), each member's convolution has its own kernel, so
# XLA sees one grouped convolution (feature_group_count = members). On CPU that was 5-10x slower than the members'
# convolutions one after the other, forward + backward, for every layer with a convolution op (XLA's stride-2 convs,
# the sub-pixel convs of "fast"), while the matmul formulations batch over members at the solo cost
# (scripts/bench_networks.py --layers --members 2, BENCHMARKS.md "Networks under vmap": alpha conv1-3 with XLA conv
# 7-9x, omega's sub-pixel convs 7-10x slower vmapped than as 2 solo calls; as matmuls equal).
# On the GPU too (H200, maze, 32 agents a member, a profile of the vmapped epoch): 16 members with every convolution
# as a matmul stepped at 854 member-steps/s (GPU busy 90 %), against 399 for cuDNN's grouped convolutions (impl=lax,
# H100; BENCHMARKS.md "Populations").
MEMBERS_CPU_IMPL = "matmul"
MEMBERS_GPU_IMPL = "matmul"


def members_impl(impl: str) -> str:
    """The ``impl`` of a program that vmaps over population members: ``"auto"`` is ``MEMBERS_CPU_IMPL`` on CPU and
    ``MEMBERS_GPU_IMPL`` elsewhere (see above); otherwise ``impl`` unchanged. Same parameters for every impl, so a
    member's checkpoint is a solo run's."""
    if impl == "auto":
        return MEMBERS_CPU_IMPL if jax.default_backend() == "cpu" else MEMBERS_GPU_IMPL
    return impl


def resolve_impl(impl: str, layer: str = "", batch: int | None = None) -> str:
    """The formulation (one of ``IMPLS``) that ``impl`` means for ``layer`` (a key of ``AUTO_CPU``) on the backend.

    ``"auto"``: on CPU the per-layer choice of ``AUTO_CPU`` ("fast" for a layer not listed), overridden by
    ``AUTO_CPU_LARGE`` when the call's ``batch`` (leading dimension) is at least ``AUTO_CPU_LARGE_B``; on GPU/TPU
    ``"lax"``.
    GPU has not been measured for this choice: cuDNN handles these convolutions well, so "lax" is kept there until
    there is evidence (the conv5+GAP rewrite needs 16x fewer FLOPs than the conv on any device and is the first
    candidate to try there).
    """
    if impl == "auto":
        if jax.default_backend() != "cpu":
            return "lax"
        if batch is not None and batch >= AUTO_CPU_LARGE_B and layer in AUTO_CPU_LARGE:
            return AUTO_CPU_LARGE[layer]
        return AUTO_CPU.get(layer, "fast")
    if impl not in IMPLS:
        raise ValueError(f"impl must be 'auto', {', '.join(map(repr, IMPLS))}, got {impl!r}")
    return impl


# ----------------------------------------------------------------------------------------------------------------
# The layer formulations (pure functions; tested against lax in tests/test_networks.py)
# ----------------------------------------------------------------------------------------------------------------


def _dilate(n: int, d: int) -> int:
    return 0 if n == 0 else 1 + d * (n - 1)


def _conv_raw(x, k, strides, padding, lhs_dilation=(1, 1), rhs_dilation=(1, 1)):
    return lax.conv_general_dilated(x, k, strides, padding, lhs_dilation=lhs_dilation, rhs_dilation=rhs_dilation,
                                    dimension_numbers=_DN)


def conv(x: jax.Array, kernel: jax.Array, strides: tuple, padding: tuple, lhs_dilation: tuple = (1, 1)) -> jax.Array:
    """``lax.conv_general_dilated`` in NHWC / HWIO / NHWC; on CPU through :func:`conv_canonical_vjp` (same values and
    gradients), elsewhere JAX's own rules (GPU compilers canonicalise convolutions in every computation)."""
    if jax.default_backend() == "cpu":
        return conv_canonical_vjp(x, kernel, tuple(strides), tuple(map(tuple, padding)), tuple(lhs_dilation))
    return _conv_raw(x, kernel, strides, padding, lhs_dilation)


@functools.partial(jax.custom_vjp, nondiff_argnums=(2, 3, 4))
def conv_canonical_vjp(x: jax.Array, kernel: jax.Array, strides: tuple, padding: tuple,
                       lhs_dilation: tuple = (1, 1)) -> jax.Array:
    """``lax.conv_general_dilated`` in NHWC / HWIO / NHWC, whose backward convolutions are NHWC / HWIO / NHWC too.

    JAX's own transpose rules emit the gradient convolutions with permuted dimension labels (``b01f_01oi`` for the
    input gradient, ``f01b_i01o->01bf`` for the kernel gradient) and leave it to XLA to canonicalise them. XLA:CPU's
    ``convolution-canonicalization`` pass only visits the entry computation, so inside a ``lax.scan`` (a training
    epoch) those convolutions stay non-canonical and run in XLA's naive loop emitter: the (phi, omega) Adam step
    takes 7.9 s per step in a scan against 0.21 s jitted alone (B=32, 2-core CPU). Here the transposes are explicit,
    so every convolution reaches the fast (Eigen / YNNPACK) path wherever it is. Same values as JAX's rules."""
    return _conv_raw(x, kernel, strides, padding, lhs_dilation)


def _conv_fwd(x, kernel, strides, padding, lhs_dilation):
    return _conv_raw(x, kernel, strides, padding, lhs_dilation), (x, kernel)


def _conv_bwd(strides, padding, lhs_dilation, res, g):
    x, kernel = res
    kh_kw = kernel.shape[:2]
    in_sp, out_sp = x.shape[1:3], g.shape[1:3]
    # input gradient (JAX's _conv_general_vjp_lhs_padding, rhs_dilation 1): flipped kernel with in/out swapped
    pad_lhs = []
    for n, k, s, o, (lo, _), ld in zip(in_sp, kh_kw, strides, out_sp, padding, lhs_dilation):
        before = k - lo - 1
        pad_lhs.append((before, _dilate(n, ld) + k - 1 - _dilate(o, s) - before))
    k_t = jnp.flip(kernel, (0, 1)).swapaxes(2, 3)
    dx = _conv_raw(g, k_t, lhs_dilation, pad_lhs, lhs_dilation=strides)
    # kernel gradient (_conv_general_vjp_rhs_padding): batch and feature swapped on x, g as the kernel
    pad_rhs = []
    for n, k, s, o, (lo, _), ld in zip(in_sp, kh_kw, strides, out_sp, padding, lhs_dilation):
        pad_rhs.append((lo, _dilate(o, s) - _dilate(n, ld) + k - lo - 1))
    dk = _conv_raw(x.transpose(3, 1, 2, 0), g.transpose(1, 2, 0, 3), (1, 1), pad_rhs, lhs_dilation=lhs_dilation,
                   rhs_dilation=strides)  # [in, kh, kw, out]
    return dx, dk.transpose(1, 2, 0, 3)


conv_canonical_vjp.defvjp(_conv_fwd, _conv_bwd)


def conv_s2_lax(x: jax.Array, kernel: jax.Array) -> jax.Array:
    """PyTorch Conv2d(k=5, stride=2, padding=2), no bias. x NHWC, kernel (5, 5, in, out)."""
    return conv(x, kernel, (2, 2), ((2, 2), (2, 2)))


def conv_s2_im2col(x: jax.Array, kernel: jax.Array) -> jax.Array:
    """Same as ``conv_s2_lax``: 25 strided slices of the padded input, concatenated, one matmul."""
    b, h, w, c = x.shape
    k = kernel.shape[0]
    p = k // 2
    ho, wo = (h + 2 * p - k) // 2 + 1, (w + 2 * p - k) // 2 + 1
    xp = jnp.pad(x, ((0, 0), (p, p), (p, p), (0, 0)))
    cols = [
        lax.slice(xp, (0, u, v, 0), (b, u + 2 * (ho - 1) + 1, v + 2 * (wo - 1) + 1, c), (1, 2, 2, 1))
        for u in range(k)
        for v in range(k)
    ]
    patches = jnp.concatenate(cols, axis=-1)  # (b, ho, wo, k*k*c) in (u, v, c) order
    return patches @ kernel.reshape(k * k * c, kernel.shape[-1])


def conv_gap_lax(x: jax.Array, kernel: jax.Array) -> jax.Array:
    """Conv2d(k=5, stride=1, padding=2) followed by the mean over H, W; no bias. -> (B, out)."""
    y = conv(x, kernel, (1, 1), ((2, 2), (2, 2)))
    return jnp.mean(y, axis=(1, 2))


def _tap_table(n: int, k: int) -> np.ndarray:
    """m[p, u] = 1 if kernel tap u meets input pixel p for some output pixel (stride 1, 'same' padding k//2)."""
    p = np.arange(n)[:, None]
    u = np.arange(k)[None, :]
    # output h = p - u + k//2 must lie in [0, n)
    return ((p - u + k // 2 >= 0) & (p - u + k // 2 < n)).astype(np.float32)


def conv_gap_weight(kernel: jax.Array, h: int, w: int) -> jax.Array:
    """W_eff[p, q, i, o] = sum_{u, v} M[p, q, u, v] W[u, v, i, o] with M = m_h[p, u] m_w[q, v] / (h*w)."""
    k = kernel.shape[0]
    mh = jnp.asarray(_tap_table(h, k)) / h
    mw = jnp.asarray(_tap_table(w, k)) / w
    return jnp.einsum("pu,qv,uvio->pqio", mh, mw, kernel)


def conv_gap_linear_weff(x: jax.Array, kernel: jax.Array) -> jax.Array:
    """Same as ``conv_gap_lax``: conv5 has no activation before the pool, so conv+GAP is one linear map,
    ``x.reshape(B, h*w*c) @ W_eff``."""
    b, h, w, c = x.shape
    w_eff = conv_gap_weight(kernel, h, w)
    return x.reshape(b, h * w * c) @ w_eff.reshape(h * w * c, kernel.shape[-1])


def conv_gap_linear(x: jax.Array, kernel: jax.Array) -> jax.Array:
    """Same linear map as ``conv_gap_linear_weff``, contracted in the other order: the tap table meets the input
    first, ``x_tap[b, u, v, i] = sum_{p, q} M[p, q, u, v] x[b, p, q, i]`` (a (B, 5, 5, in) array), then one matmul with
    the kernel as it is. No 5x5xinxout transform of the weights in the forward or backward pass: 3-4x faster than the
    W_eff order on CPU (B=32) at 1.6x its matmul FLOPs."""
    b, h, w, c = x.shape
    k = kernel.shape[0]
    mh = jnp.asarray(_tap_table(h, k)) / h
    mw = jnp.asarray(_tap_table(w, k)) / w
    x_tap = jnp.einsum("pu,qv,bpqi->buvi", mh, mw, x)
    return x_tap.reshape(b, k * k * c) @ kernel.reshape(k * k * c, kernel.shape[-1])


# PyTorch ConvTranspose2d(k=5, stride=2, padding=2, output_padding=1) == lax.conv_transpose with explicit padding
# (k-1-p, k-1-p+output_padding) = (2, 3) on the 2-dilated input and the flipped kernel (transpose_kernel=True).
CONVT_PADDING = ((2, 3), (2, 3))


def conv_transpose_lax(x: jax.Array, kernel: jax.Array) -> jax.Array:
    """PyTorch ConvTranspose2d(k=5, s=2, p=2, output_padding=1), no bias. kernel (5, 5, out, in). H -> 2H."""
    # lax.conv_transpose(x, kernel, (2, 2), CONVT_PADDING, transpose_kernel=True): the flipped kernel with in/out
    # swapped on the 2-dilated input
    return conv(x, jnp.flip(kernel, (0, 1)).swapaxes(2, 3), (1, 1), CONVT_PADDING, (2, 2))


# Sub-pixel form: output row 2m + r receives input rows m + d, d in {-1, 0, 1}, through PyTorch tap
# kh = 2 - 2d + r (valid when 0 <= kh <= 4). Index 5 points at a zero row appended to the kernel.
_SUBPIX_TAP = np.array([[4 - 2 * di + r for r in range(2)] for di in range(3)])  # (3 offsets, 2 phases)


def conv_transpose_subpixel_weight(kernel: jax.Array) -> jax.Array:
    """(5, 5, out, in) -> the (3*3*in, 2*2*out) matrix of the equivalent stride-1 3x3 conv to 4x channels."""
    co, ci = kernel.shape[2], kernel.shape[3]
    kt = jnp.swapaxes(kernel, 2, 3)  # kt[kh, kw, i, o] == PyTorch weight[i, o, kh, kw]
    kt = jnp.pad(kt, ((0, 1), (0, 1), (0, 0), (0, 0)))  # tap 5 = zero
    t = _SUBPIX_TAP
    w = kt[t[:, :, None, None], t[None, None, :, :]]  # (dh, rh, dw, rw, i, o)
    w = jnp.transpose(w, (0, 2, 4, 1, 3, 5))  # (dh, dw, i, rh, rw, o)
    return w.reshape(9 * ci, 4 * co)


def _depth_to_space2(y: jax.Array, co: int) -> jax.Array:
    """(b, h, w, (rh, rw, o)) -> (b, 2h, 2w, o) with output pixel (2m + rh, 2n + rw)."""
    b, h, w, _ = y.shape
    y = y.reshape(b, h, w, 2, 2, co).transpose(0, 1, 3, 2, 4, 5)
    return y.reshape(b, 2 * h, 2 * w, co)


def conv_transpose_subpixel(x: jax.Array, kernel: jax.Array) -> jax.Array:
    """Same as ``conv_transpose_lax``: a stride-1 3x3 conv (pad 1) to (2, 2, out) phase channels + depth-to-space.
    (The stride-1 conv has no dilated input or kernel, in the forward or the backward pass.)"""
    c, co = x.shape[-1], kernel.shape[2]
    w = conv_transpose_subpixel_weight(kernel).reshape(3, 3, c, 4 * co)
    y = conv(x, w, (1, 1), ((1, 1), (1, 1)))
    return _depth_to_space2(y, co)


def conv_transpose_subpixel_im2col(x: jax.Array, kernel: jax.Array) -> jax.Array:
    """Same again, the stride-1 conv done as 9 slices of the 1-padded input + one matmul."""
    b, h, w, c = x.shape
    xp = jnp.pad(x, ((0, 0), (1, 1), (1, 1), (0, 0)))
    patches = jnp.concatenate([xp[:, dh : dh + h, dw : dw + w, :] for dh in range(3) for dw in range(3)], axis=-1)
    return _depth_to_space2(patches @ conv_transpose_subpixel_weight(kernel), kernel.shape[2])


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
