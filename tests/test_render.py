"""The batched ray-casting renderer against closed-form expectations (CPU)."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from envs_mjx import render as rnd

SCENE = """
<mujoco>
  <worldbody>
    <geom name="floor" type="plane" size="0 0 1" rgba="1 1 1 1"/>
    <geom name="sphere" type="sphere" pos="-1.5 0 1" size="0.3" rgba="1 0 0 1"/>
    <geom name="box" type="box" pos="-0.5 0 1" size="0.2 0.2 0.2" rgba="0 1 0 1"/>
    <geom name="cyl" type="cylinder" pos="0.5 0 1" size="0.2 0.3" rgba="0 0 1 1"/>
    <geom name="caps" type="capsule" pos="1.5 0 1" size="0.15 0.25" rgba="1 1 0 1"/>
    <geom name="ell" type="ellipsoid" pos="0 0 2.2" size="0.5 0.2 0.2" rgba="0 1 1 1"/>
    <camera name="front" pos="0 -5 1.2" xyaxes="1 0 0 0 0 1" fovy="60"/>
  </worldbody>
</mujoco>
"""
H = W = 64


@pytest.fixture(scope="module")
def scene():
    m = mujoco.MjModel.from_xml_string(SCENE)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    sc = rnd.make_scene(m, checker=rnd.Checker(cell=1.0, rgb1=(0.5, 0.5, 0.5), rgb2=(1.0, 1.0, 1.0)))
    rays = rnd.camera_rays(H, W, 60.0)
    fn = jax.jit(lambda xp, xm, cp, cm: rnd.render(sc, rays, xp, xm, cp, cm))
    args = (jnp.asarray(d.geom_xpos), jnp.asarray(d.geom_xmat.reshape(-1, 3, 3)), jnp.asarray(d.cam_xpos[0]),
            jnp.asarray(d.cam_xmat[0].reshape(3, 3)))
    rgb, seg = fn(*args)
    return m, d, fn, args, np.asarray(rgb), np.asarray(seg)


def _project(d, point):
    """Pixel (row, col) of a world point for the scene's camera."""
    rel = np.asarray(point) - d.cam_xpos[0]
    cam = d.cam_xmat[0].reshape(3, 3).T @ rel
    f = (H / 2) / math.tan(math.radians(30))
    return int(H / 2 - f * cam[1] / -cam[2]), int(W / 2 + f * cam[0] / -cam[2])


def test_types_and_ids(scene):
    m, d, fn, args, rgb, seg = scene
    assert rgb.dtype == np.uint8 and rgb.shape == (H, W, 3)
    assert seg.dtype == np.int32 and seg.shape == (H, W)
    for name in ("sphere", "box", "cyl", "caps", "ell"):
        g = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name)
        r, c = _project(d, d.geom_xpos[g])
        assert seg[r, c] == g, (name, seg[r, c])
    assert seg[0, 0] == -1 and np.all(rgb[0, 0] == 255), "sky is white"
    assert seg[-1, W // 2] == mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "floor")


def test_silhouette_areas_match_projection(scene):
    m, d, fn, args, rgb, seg = scene
    f = (H / 2) / math.tan(math.radians(30))
    dist = 5.0  # all primitives sit in the plane y = 0, the camera at y = -5
    expect = {"sphere": math.pi * 0.3**2, "box": 0.4 * 0.4, "cyl": 0.4 * 0.6,
              "caps": 0.3 * 0.5 + math.pi * 0.15**2, "ell": math.pi * 0.5 * 0.2}
    for name, area in expect.items():
        g = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name)
        # a perspective camera sees a slightly larger outline for the near half of solid bodies; 25 % tolerance
        pixels = area * (f / dist) ** 2
        assert abs((seg == g).sum() - pixels) < 0.25 * pixels + 4, (name, (seg == g).sum(), pixels)


def test_lambert_shading_and_colours(scene):
    m, d, fn, args, rgb, seg = scene
    g = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "box")
    lit = rnd.Lighting()
    light = np.asarray(lit.direction) / np.linalg.norm(lit.direction)
    # the box's front face has normal -y everywhere: one flat colour, pure green times the shading
    face = rgb[seg == g]
    expected = round(255 * (lit.ambient + lit.diffuse * max(0.0, -light[1])))
    assert np.all(face[:, 0] == 0) and np.all(face[:, 2] == 0)
    assert np.median(face[:, 1]) == expected
    # a sphere is brighter where its normal faces the light than at its rim
    s = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "sphere")
    red = rgb[..., 0][seg == s]
    assert red.max() - red.min() > 30


def test_checker_floor(scene):
    m, d, fn, args, rgb, seg = scene
    floor = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "floor")
    values = np.unique(rgb[seg == floor][:, 0])
    lit = rnd.Lighting()
    shade = lit.ambient + lit.diffuse * (np.asarray(lit.direction) / np.linalg.norm(lit.direction))[2]
    assert set(values.tolist()) == {round(255 * 0.5 * shade), round(255 * shade)}


def test_moves_with_the_geoms_and_vmaps(scene):
    m, d, fn, args, rgb, seg = scene
    xpos, xmat, cp, cm = args
    g = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "sphere")
    moved = xpos.at[g, 0].add(0.5)
    batch = jax.vmap(fn, in_axes=(0, None, None, None))(jnp.stack([xpos, moved]), xmat, cp, cm)
    rgb_b, seg_b = np.asarray(batch[0]), np.asarray(batch[1])
    np.testing.assert_array_equal(rgb_b[0], rgb)
    np.testing.assert_array_equal(seg_b[0], seg)
    col0 = np.nonzero((seg_b[0] == g).any(0))[0].mean()
    col1 = np.nonzero((seg_b[1] == g).any(0))[0].mean()
    f = (W / 2) / math.tan(math.radians(30))
    assert abs((col1 - col0) - 0.5 * f / 5.0) < 1.0


def test_unsupported_geom_is_refused():
    m = mujoco.MjModel.from_xml_string("""<mujoco><asset><hfield name="h" nrow="2" ncol="2" size="1 1 1 1"/></asset>
      <worldbody><geom type="hfield" hfield="h"/></worldbody></mujoco>""")
    with pytest.raises(ValueError, match=r"type .* cannot draw.*box.*capsule"):
        rnd.make_scene(m)


def test_matmul_and_gather_winners_give_the_same_image(scene):
    m, d, fn, args, rgb, seg = scene
    sc = rnd.make_scene(m, checker=rnd.Checker(cell=1.0, rgb1=(0.5, 0.5, 0.5), rgb2=(1.0, 1.0, 1.0)))
    rays = rnd.camera_rays(H, W, 60.0)
    for winner in ("matmul", "gather"):
        rgb_w, seg_w = jax.jit(lambda *a, w=winner: rnd.render(sc, rays, *a, winner=w))(*args)
        np.testing.assert_array_equal(np.asarray(rgb_w), rgb)
        np.testing.assert_array_equal(np.asarray(seg_w), seg)
    with pytest.raises(ValueError, match="unknown winner method"):
        rnd.render(sc, rays, *args, winner="scan")
