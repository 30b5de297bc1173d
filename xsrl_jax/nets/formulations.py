"""The convolutional layers of XSRL's networks as pure functions: several exact formulations with one set of
parameters (``impl``), some with custom VJPs; the Flax modules that use them are in :mod:`xsrl_jax.nets.modules`.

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

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from xsrl_jax.config import IMPLS  # what resolve_impl returns

KSIZE = 5
_DN = ("NHWC", "HWIO", "NHWC")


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
