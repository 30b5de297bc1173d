"""Bit-exactness of ``envs_mjx.resize`` against ``cv2.resize(..., interpolation=cv2.INTER_CUBIC)``."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import cv2
import jax
import numpy as np
import pytest

from envs_mjx.resize import cubic_table, resize_cubic_uint8


@contextlib.contextmanager
def _cv2_ipp(enabled: bool) -> Iterator[None]:
    """Run cv2 with IPP on or off, restoring the previous setting."""
    previous = cv2.ipp.useIPP()
    cv2.ipp.setUseIPP(enabled)
    try:
        if enabled and not cv2.ipp.useIPP():
            pytest.skip("this cv2 build has no IPP")
        yield
    finally:
        cv2.ipp.setUseIPP(previous)


def _cv2_resize(imgs: np.ndarray, out_hw: tuple[int, int], ipp: bool) -> np.ndarray:
    """cv2 INTER_CUBIC on uint8[B, H, W, C] -> uint8[B, H_out, W_out, C]."""
    h, w = out_hw
    with _cv2_ipp(ipp):
        outs = [cv2.resize(img, (w, h), interpolation=cv2.INTER_CUBIC) for img in imgs]
    return np.stack(outs).reshape(len(imgs), h, w, imgs.shape[-1])


def _jax_resize(imgs: np.ndarray, out_hw: tuple[int, int], ipp: bool, horizontal: str = "auto") -> np.ndarray:
    """Jitted resize_cubic_uint8 on a batch."""
    return np.asarray(jax.jit(lambda x: resize_cubic_uint8(x, out_hw, ipp=ipp, horizontal=horizontal))(imgs))


def _assert_matches_cv2(imgs: np.ndarray, out_hw: tuple[int, int], ipp: bool) -> None:
    """Exact equality with cv2 for both width-pass methods, reporting the first mismatching pixels."""
    ref = _cv2_resize(imgs, out_hw, ipp)
    for horizontal in ("dot", "gather"):
        ours = _jax_resize(imgs, out_hw, ipp, horizontal)
        bad = np.argwhere(ours != ref)
        assert bad.size == 0, f"{horizontal}: {len(bad)} mismatches, first at {bad[:5].tolist()}"


def _random(seed: int, shape: tuple[int, ...]) -> np.ndarray:
    """Seeded uniform uint8 images."""
    return np.random.default_rng(seed).integers(0, 256, shape, dtype=np.uint8)


def _special_images() -> np.ndarray:
    """uint8[N, 96, 96, 3]: constants, checkerboards, stripes, gradients, random 0/255."""
    yy, xx = np.mgrid[0:96, 0:96]
    planes = [
        np.zeros((96, 96)),
        np.full((96, 96), 128),
        np.full((96, 96), 255),
        (xx + yy) % 2 * 255,  # 1-pixel checkerboard
        (xx // 2 + yy // 2) % 2 * 255,  # 2-pixel checkerboard
        (xx // 3 + yy // 5) % 2 * 255,
        xx % 2 * 255,  # vertical stripes
        yy % 3 // 2 * 255,  # horizontal stripes
        xx * 255 // 95,  # gradients
        yy * 255 // 95,
        (xx + yy) * 255 // 190,
        127.5 + 127.5 * np.sin(0.3 * xx + 0.17 * yy),
    ]
    imgs = np.stack([np.repeat(p[..., None], 3, axis=-1) for p in planes]).astype(np.uint8)
    rng = np.random.default_rng(7)
    binary = (rng.integers(0, 2, (8, 96, 96, 3)) * 255).astype(np.uint8)
    return np.concatenate([imgs, binary, 255 - imgs[3:6]])


def test_cubic_table_96_to_64() -> None:
    """Indices, weights, dtypes and caching of the 96 -> 64 table."""
    idx, icoef = cubic_table(96, 64)
    assert idx.shape == icoef.shape == (64, 4)
    assert idx.dtype == icoef.dtype == np.int32
    assert not idx.flags.writeable and not icoef.flags.writeable
    # fx = 1.5 * dx + 0.25: offsets alternate 0.25 / 0.75, left border replicated.
    np.testing.assert_array_equal(idx[:2], [[0, 0, 1, 2], [0, 1, 2, 3]])
    np.testing.assert_array_equal(icoef[:2], [[-216, 1800, 536, -72], [-72, 536, 1800, -216]])
    np.testing.assert_array_equal(idx[-1], [93, 94, 95, 95])
    assert (icoef.sum(axis=1) == 2048).all()
    assert cubic_table(96, 64) is cubic_table(96, 64)  # lru-cached


def test_cubic_table_is_not_renormalised() -> None:
    """OpenCV rounds each weight on its own: some rows sum to 2047 or 2049."""
    sums = cubic_table(96, 61)[1].sum(axis=1)
    assert set(np.unique(sums)) == {2047, 2048, 2049}


@pytest.mark.parametrize("ipp", [True, False])
def test_random_96_to_64(ipp: bool) -> None:
    """300 random RGB images, against cv2 with IPP on (default) and off."""
    _assert_matches_cv2(_random(3, (300, 96, 96, 3)), (64, 64), ipp)


def test_ipp_and_native_paths_differ() -> None:
    """The batch holds a near-tie (exact value 252.500015) that the float32 path rounds down."""
    imgs = _random(3, (300, 96, 96, 3))
    assert (_jax_resize(imgs, (64, 64), True) != _jax_resize(imgs, (64, 64), False)).any()


@pytest.mark.parametrize("ipp", [True, False])
def test_special_images_96_to_64(ipp: bool) -> None:
    """Constant, checkerboard, stripe, gradient and 0/255 images (saturating overshoot)."""
    _assert_matches_cv2(_special_images(), (64, 64), ipp)


@pytest.mark.parametrize("ipp", [True, False])
@pytest.mark.parametrize("channels", [1, 2, 4])
def test_channels_96_to_64(channels: int, ipp: bool) -> None:
    """Other channel counts (IPP handles 1, 3 and 4 only)."""
    _assert_matches_cv2(_random(channels, (64, 96, 96, channels)), (64, 64), ipp)


@pytest.mark.parametrize("ipp", [True, False])
def test_upscale_32_to_64(ipp: bool) -> None:
    """Upscale by 2 (negative source coordinates at the border)."""
    _assert_matches_cv2(_random(11, (64, 32, 32, 3)), (64, 64), ipp)


@pytest.mark.parametrize(
    ("in_shape", "out_hw"),
    [
        ((96, 80, 3), (64, 48)),  # non-square
        ((96, 96, 3), (61, 61)),  # 183 values per row: 8-lane float body + 7-value integer tail
        ((96, 46, 1), (64, 23)),  # integer tail on quarter-pixel weights (exact ties)
        ((37, 53, 3), (29, 71)),
        ((64, 64, 3), (96, 96)),  # non-dyadic upscale
        ((5, 7, 2), (3, 11)),
        ((1, 1, 3), (4, 4)),
    ],
)
def test_native_any_size(in_shape: tuple[int, int, int], out_hw: tuple[int, int]) -> None:
    """ipp=False equals OpenCV's own implementation for arbitrary sizes."""
    _assert_matches_cv2(_random(sum(in_shape), (128, *in_shape)), out_hw, ipp=False)


def test_ipp_rejects_non_quarter_pixel_ratio() -> None:
    """ipp=True refuses ratios it cannot reproduce; C=2 never goes through IPP."""
    img = np.zeros((96, 80, 3), np.uint8)
    with pytest.raises(ValueError, match="ipp=False"):
        resize_cubic_uint8(img, (64, 48))
    assert resize_cubic_uint8(img[..., :2], (64, 48)).shape == (64, 48, 2)  # no IPP for C=2


def test_vmap_and_leading_dims() -> None:
    """Nested vmap, leading batch dims and a single image under jit."""
    imgs = _random(5, (2, 4, 96, 96, 3))
    ref = _cv2_resize(imgs.reshape(8, 96, 96, 3), (64, 64), ipp=True).reshape(2, 4, 64, 64, 3)
    resize = jax.jit(jax.vmap(jax.vmap(lambda x: resize_cubic_uint8(x, (64, 64)))))
    np.testing.assert_array_equal(np.asarray(resize(imgs)), ref)
    np.testing.assert_array_equal(_jax_resize(imgs, (64, 64), ipp=True), ref)
    single = jax.jit(lambda x: resize_cubic_uint8(x, (64, 64)))(imgs[0, 0])
    assert single.shape == (64, 64, 3) and single.dtype == np.uint8
    np.testing.assert_array_equal(np.asarray(single), ref[0, 0])


def test_identity_and_input_checks() -> None:
    """Identity size returns the input; wrong dtype or rank raises."""
    img = _random(0, (96, 96, 3))
    np.testing.assert_array_equal(np.asarray(resize_cubic_uint8(img, (96, 96))), img)
    with pytest.raises(TypeError):
        resize_cubic_uint8(img.astype(np.float32), (64, 64))
    with pytest.raises(ValueError):
        resize_cubic_uint8(img[..., 0], (64, 64))
    with pytest.raises(ValueError, match="horizontal"):
        resize_cubic_uint8(img, (64, 64), horizontal="fft")


def test_dot_width_pass_is_exact_at_the_extremes() -> None:
    """The matmul width pass equals the gather one on images that maximise the partial sums (0/255 patterns
    aligned with the positive and negative lobes of every ratio tested)."""
    for n_in, n_out in ((96, 64), (32, 64), (37, 71), (200, 7)):
        idx, icoef = cubic_table(n_in, n_out)
        pos = np.zeros((n_out, n_in), np.uint8)
        for d in range(n_out):
            pos[d, idx[d][icoef[d] > 0]] = 255
        imgs = np.stack([pos[:, None, :, None].repeat(3, -1), (255 - pos)[:, None, :, None].repeat(3, -1)])
        imgs = imgs.reshape(-1, 1, n_in, 3)
        a = _jax_resize(imgs, (1, n_out), ipp=False, horizontal="dot")
        b = _jax_resize(imgs, (1, n_out), ipp=False, horizontal="gather")
        np.testing.assert_array_equal(a, b)
