"""Bit-exact JAX port of ``cv2.resize(img, size, interpolation=cv2.INTER_CUBIC)`` for uint8.

Verified against opencv-python 5.1 (x86-64 wheel: SSE3 baseline, IPP enabled).

Common to both code paths of OpenCV:

* Keys cubic kernel, ``A = -0.75``, no antialiasing (4 taps for any scale factor).
* Source coordinate ``fx = float32((dx + 0.5) * scale - 0.5)`` with the double
  ``scale = 1 / (out / in)``; ``sx = floor(fx)``, ``frac = fx - sx``; taps
  ``sx - 1 .. sx + 2`` clamped to ``[0, n - 1]`` (replicate border).
* Weights are evaluated in float32 (``interpolateCubic``) and converted one by one
  with ``saturate_cast<short>(c * 2048)`` (round half to even). They are *not*
  renormalised: a row of the table may sum to 2047 or 2049.
* Horizontal (width) pass first: ``S = sum_k src[idx_k] * icoef_k`` in int32.

Vertical pass and final rounding differ between the two paths:

* Native OpenCV (``cv2.ipp.setUseIPP(False)``, or images with C not in {1, 3, 4}):
  the 8-lane SIMD kernel ``VResizeCubicVec_32s8u`` converts ``S`` to float32 and
  accumulates ``S0*b0 + (S1*b1 + (S2*b2 + S3*b3))`` with separately rounded
  float32 multiplies and adds (no FMA), rounds half to even and saturates to
  ``[0, 255]``. The last ``(W_out * C) % 8`` values of each output row (the scalar
  tail of the 8-lane loop) use the integer formula ``(sum_k S_k*b_k + 2**21) >> 22``.
  The float32 arithmetic is emulated exactly in int32: every intermediate is an
  integer multiple of ``2**-22`` below ``2**31`` in magnitude, so rounding to float32
  is rounding an int32 to 24 significant bits.
* IPP (the default for C in {1, 3, 4}): when every offset ``frac`` is a multiple of
  1/4 (weights are then multiples of 1/256, e.g. 96 -> 64, 32 -> 64, 96 -> 48), the
  result is the exact sum ``sum_k S_k*b_k / 2**22`` rounded half to even. For other
  ratios IPP evaluates the unquantised kernel in floating point, which this module
  does not reproduce (it raises instead).

The two paths differ only at near-ties: for 96 -> 64 about one pixel in 300 images.
Magnitudes stay below ``255 * 2816**2 < 2**31`` (2816 = largest row sum of ``|icoef|``).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

_A = np.float32(-0.75)
_COEF_SCALE = 2048  # INTER_RESIZE_COEF_SCALE = 1 << 11
_OUT_SHIFT = 22  # 2 * INTER_RESIZE_COEF_BITS
_SIMD_LANES = 8  # int16 lanes of OpenCV's 128-bit universal intrinsics (SSE baseline)
_IPP_CHANNELS = (1, 3, 4)  # channel counts IPP's resize handles


def _cubic_coeffs(x: np.ndarray) -> np.ndarray:
    """OpenCV ``interpolateCubic`` in float32 op order: float32[n] -> float32[n, 4]."""
    f = np.float32
    x1 = x + f(1)
    y = f(1) - x
    c0 = ((_A * x1 - f(5) * _A) * x1 + f(8) * _A) * x1 - f(4) * _A
    c1 = ((_A + f(2)) * x - (_A + f(3))) * x * x + f(1)
    c2 = ((_A + f(2)) * y - (_A + f(3))) * y * y + f(1)
    c3 = f(1) - c0 - c1 - c2
    return np.stack([c0, c1, c2, c3], axis=-1)


@functools.cache
def _float_table(n_in: int, n_out: int) -> tuple[np.ndarray, np.ndarray]:
    """Tap indices int32[n_out, 4] and float32 weights * 2048, float32[n_out, 4]."""
    if n_in < 1 or n_out < 1:
        raise ValueError(f"sizes must be positive, got {n_in} -> {n_out}")
    scale = 1.0 / (n_out / n_in)  # OpenCV: scale_x = 1. / inv_scale_x
    fx = ((np.arange(n_out, dtype=np.float64) + 0.5) * scale - 0.5).astype(np.float32)
    sx = np.floor(fx)
    idx = np.clip(sx.astype(np.int64)[:, None] + np.arange(-1, 3), 0, n_in - 1)
    return idx.astype(np.int32), _cubic_coeffs(fx - sx) * np.float32(_COEF_SCALE)


@functools.cache
def cubic_table(n_in: int, n_out: int) -> tuple[np.ndarray, np.ndarray]:
    """Tap indices and fixed-point weights of OpenCV's INTER_CUBIC for one axis.

    Args:
        n_in: source length along the axis.
        n_out: destination length along the axis.

    Returns:
        ``(idx, icoef)``, both read-only int32[n_out, 4]: output ``d`` is
        ``sum_k src[idx[d, k]] * icoef[d, k]`` in units of ``1 / 2048``.
    """
    idx, coef = _float_table(n_in, n_out)
    icoef = np.clip(np.rint(coef), -32768, 32767).astype(np.int32)  # saturate_cast<short>
    idx = idx.copy()
    idx.flags.writeable = False
    icoef.flags.writeable = False
    return idx, icoef


@functools.cache
def _quarter_pixel(n_in: int, n_out: int) -> bool:
    """Whether every offset ``frac`` of the axis is a multiple of 1/4.

    Then all weights are multiples of 1/256 and IPP's floating-point result equals
    the exact fixed-point sum (verified; 1/8 offsets already differ at near-ties).
    """
    coef = _float_table(n_in, n_out)[1]
    return bool(np.all(coef % 8 == 0))


@functools.cache
def _simd_mask(w_out: int, channels: int) -> np.ndarray:
    """bool[w_out, channels]: True where OpenCV's vectorised (float32) loop applies."""
    flat = np.arange(w_out * channels).reshape(w_out, channels)
    mask = flat < (w_out * channels) // _SIMD_LANES * _SIMD_LANES
    mask.flags.writeable = False
    return mask


def _round_f32(x: jax.Array) -> jax.Array:
    """Round int32 values to float32 precision (24 significant bits, ties to even)."""
    mag = jnp.abs(x)
    shift = jnp.maximum(8 - lax.clz(mag), 0)  # bit_length(mag) - 24, clamped at 0
    q = mag >> shift
    rem = mag - (q << shift)
    half = jnp.left_shift(jnp.int32(1), shift) >> 1
    up = (rem > half) | ((rem == half) & (shift > 0) & ((q & 1) == 1))
    mag = (q + up.astype(jnp.int32)) << shift
    return jnp.where(x < 0, -mag, mag)


def _shift_round_even(x: jax.Array, bits: int) -> jax.Array:
    """``round(x / 2**bits)`` with ties to even, on int32."""
    q = x >> bits
    rem = x & ((1 << bits) - 1)
    half = 1 << (bits - 1)
    up = (rem > half) | ((rem == half) & ((q & 1) == 1))
    return q + up.astype(jnp.int32)


def _take(x: jax.Array, idx: np.ndarray, axis: int) -> jax.Array:
    """Gather with static, in-range, sorted indices along ``axis``."""
    return jnp.take(x, idx, axis=axis, mode="clip", indices_are_sorted=True)


def _horizontal(img: jax.Array, idx: np.ndarray, coef: np.ndarray) -> jax.Array:
    """Width pass: uint8[..., H, W, C] -> int32[..., H, W_out, C] (units of 1/2048)."""
    taps = _take(img, idx.reshape(-1), axis=-2).astype(jnp.int32)  # [..., H, W_out*4, C]
    taps = taps.reshape(*img.shape[:-2], *idx.shape, img.shape[-1]) * coef[:, :, None]
    return taps[..., 0, :] + taps[..., 1, :] + taps[..., 2, :] + taps[..., 3, :]


@functools.cache
def _tap_matrix(n_in: int, n_out: int) -> np.ndarray:
    """The width pass as a matrix float32[n_in, n_out]: column d holds output d's four weights (x 2048) at its taps
    (clamped border taps add up on the same row)."""
    idx, icoef = cubic_table(n_in, n_out)
    m = np.zeros((n_in, n_out), np.float32)
    np.add.at(m, (idx, np.broadcast_to(np.arange(n_out)[:, None], idx.shape)), icoef.astype(np.float32))
    m.flags.writeable = False
    return m


def _horizontal_dot(img: jax.Array, n_out: int) -> jax.Array:
    """The width pass as one float32 matmul: uint8[..., H, W, C] -> int32[..., H, W_out, C], equal to
    :func:`_horizontal`. Exact: every product and partial sum is an integer below 255 * 2**12 < 2**24, so no
    float32 rounding happens in any summation order (``Precision.HIGHEST``: no TF32 on GPUs).

    Why: on XLA:CPU the gather of :func:`_horizontal` fuses with whatever produced the image (the renderer's
    shading), recomputing it per tap in a strided loop (10x slower than rendering alone); a dot is never fused with
    its producer, so the image is materialised once."""
    m = _tap_matrix(img.shape[-2], n_out)
    x = jnp.swapaxes(img, -1, -2).astype(jnp.float32)  # [..., H, C, W] (free for C = 1)
    s = jnp.matmul(x, m, precision=lax.Precision.HIGHEST)  # [..., H, C, W_out]
    return jnp.swapaxes(s.astype(jnp.int32), -1, -2)


HORIZONTAL_METHODS = ("auto", "dot", "gather")


def _vertical_native(prods: list[jax.Array], mask: np.ndarray) -> jax.Array:
    """OpenCV's own vertical sum: float32 SIMD body, integer scalar tail -> int32."""
    out = None
    if mask.any():  # S0*b0 + (S1*b1 + (S2*b2 + S3*b3)), every op rounded to float32
        acc = _round_f32(prods[3])
        for p in prods[2::-1]:
            acc = _round_f32(_round_f32(p) + acc)
        out = _shift_round_even(acc, _OUT_SHIFT)
    if not mask.all():  # FixedPtCast: round half up
        total = prods[0] + prods[1] + prods[2] + prods[3]
        tail = (total + (1 << (_OUT_SHIFT - 1))) >> _OUT_SHIFT
        out = tail if out is None else jnp.where(mask, out, tail)
    return out


def _vertical(rows: jax.Array, idx: np.ndarray, coef: np.ndarray, ipp: bool) -> jax.Array:
    """Height pass: int32[..., H, W_out, C] -> uint8[..., H_out, W_out, C]."""
    prods = [_take(rows, idx[:, k], axis=-3) * coef[:, k, None, None] for k in range(4)]
    if ipp:  # exact sum, round half to even
        out = _shift_round_even(prods[0] + prods[1] + prods[2] + prods[3], _OUT_SHIFT)
    else:
        out = _vertical_native(prods, _simd_mask(rows.shape[-2], rows.shape[-1]))
    return jnp.clip(out, 0, 255).astype(jnp.uint8)


def resize_cubic_uint8(img: jax.Array, out_hw: tuple[int, int], *, ipp: bool = True,
                       horizontal: str = "auto") -> jax.Array:
    """Bit-exact ``cv2.resize(img, (W_out, H_out), interpolation=cv2.INTER_CUBIC)``.

    Args:
        img: uint8[..., H, W, C], channels last, any leading batch dims.
        out_hw: static ``(H_out, W_out)``.
        ipp: True matches opencv-python's default x86 build (IPP enabled); for C in
            {1, 3, 4} this needs every fractional offset to be a multiple of 1/4
            (e.g. 96 -> 64) and raises ValueError otherwise. False matches OpenCV's
            own code (``cv2.ipp.setUseIPP(False)``) for any sizes.
        horizontal: how the width pass is computed, same result either way: 'dot' (one
            exact float32 matmul with the tap matrix), 'gather' (four indexed reads), or
            'auto' ('dot' on XLA:CPU, where the gather fuses with the image's producer
            and recomputes it per tap; 'gather' on other backends).

    Returns:
        uint8[..., H_out, W_out, C]. Works under ``jax.jit`` and ``jax.vmap``.
    """
    img = jnp.asarray(img)
    if img.dtype != jnp.uint8:
        raise TypeError(f"expected uint8 image, got {img.dtype}")
    if img.ndim < 3:
        raise ValueError(f"expected [..., H, W, C], got shape {img.shape}")
    h_in, w_in, channels = img.shape[-3:]
    h_out, w_out = (int(s) for s in out_hw)
    if (h_out, w_out) == (h_in, w_in):
        return img  # cv2.resize copies the source for an identity size
    use_ipp = ipp and channels in _IPP_CHANNELS
    if use_ipp and not (_quarter_pixel(h_in, h_out) and _quarter_pixel(w_in, w_out)):
        raise ValueError(
            f"ipp=True is bit-exact only for quarter-pixel ratios, not "
            f"{(h_in, w_in)} -> {(h_out, w_out)}; pass ipp=False for OpenCV's native path"
        )
    if horizontal not in HORIZONTAL_METHODS:
        raise ValueError(f"unknown horizontal method {horizontal!r}; valid: {list(HORIZONTAL_METHODS)}")
    if horizontal == "auto":
        horizontal = "dot" if jax.default_backend() == "cpu" else "gather"
    idx_y, coef_y = cubic_table(h_in, h_out)
    if horizontal == "dot":
        rows = _horizontal_dot(img, w_out)
    else:
        rows = _horizontal(img, *cubic_table(w_in, w_out))
    return _vertical(rows, idx_y, coef_y, use_ipp)
