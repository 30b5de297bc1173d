"""Batched ray-casting renderer that runs inside ``jit``/``vmap`` on CPU and GPU.

One primary ray per pixel is intersected analytically with every geom of the model (plane, sphere, capsule,
ellipsoid, cylinder, box); the nearest hit is shaded flat-plus-Lambert (``albedo * (ambient + diffuse * max(0,
n.l))``), planes get a checker pattern, misses get the sky colour. Besides uint8 RGB it returns the geom-id image
(``-1`` for sky), the mask used for silhouette IoU against PyBullet's segmentation.

The model is static: a :class:`Scene` is built once from a ``mujoco.MjModel`` and closed over as constants, so a
render call only takes what moves (``geom_xpos``, ``geom_xmat``, camera pose). Geoms are grouped by type at trace
time, so each group is one vectorised closed-form intersection; the winner's normal is then computed once per pixel.

MJX's Warp ray tracer (``mujoco.mjx.render``) is a possible alternative backend on NVIDIA GPUs; it needs the whole
model in Warp form and ``warp-lang``, so it is kept out of this module (see ``scripts/bench_envs.py``).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Sequence

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

_INF = 1e10
# MuJoCo geom types this renderer draws (mjtGeom).
PLANE = int(mujoco.mjtGeom.mjGEOM_PLANE)
SPHERE = int(mujoco.mjtGeom.mjGEOM_SPHERE)
CAPSULE = int(mujoco.mjtGeom.mjGEOM_CAPSULE)
ELLIPSOID = int(mujoco.mjtGeom.mjGEOM_ELLIPSOID)
CYLINDER = int(mujoco.mjtGeom.mjGEOM_CYLINDER)
BOX = int(mujoco.mjtGeom.mjGEOM_BOX)
SUPPORTED = {PLANE: "plane", SPHERE: "sphere", CAPSULE: "capsule", ELLIPSOID: "ellipsoid", CYLINDER: "cylinder",
             BOX: "box"}


@dataclasses.dataclass(frozen=True)
class Lighting:
    """Flat-plus-Lambert shading and background, chosen to match the original PyBullet TinyRenderer frames.

    In ``shared/spec/reference/*.png`` the floor (albedo white / (173,199,239)) appears at 0.937 of its albedo and
    the grey bodies between 0.6 and 0.95 depending on their facing, the sky is white.
    """

    direction: tuple[float, float, float] = (-0.15, -0.25, 0.957)  # towards the light, world frame
    ambient: float = 0.6
    diffuse: float = 0.35
    sky: tuple[float, float, float] = (1.0, 1.0, 1.0)


@dataclasses.dataclass(frozen=True)
class Checker:
    """Checker pattern of planes, in the plane's local x/y (1 m cells, light blue / white as the original floor)."""

    cell: float = 1.0
    rgb1: tuple[float, float, float] = (1.0, 1.0, 1.0)  # cells with floor(x) + floor(y) even (the origin's cell)
    rgb2: tuple[float, float, float] = (173 / 255, 199 / 255, 239 / 255)  # phase checked against PyBullet's frames


@dataclasses.dataclass(frozen=True, eq=False)
class Scene:
    """Static description of what to draw, built once from a model by :func:`make_scene`.

    ``geom_ids`` are the MuJoCo ids of the drawn geoms (invisible and unsupported geoms are skipped);
    ``size``/``rgb`` follow that order.
    """

    geom_ids: np.ndarray  # int32[G]
    types: np.ndarray  # int32[G]
    size: np.ndarray  # float32[G, 3]
    rgb: np.ndarray  # float32[G, 3]
    lighting: Lighting
    checker: Checker

    @property
    def num_geoms(self) -> int:
        return len(self.geom_ids)

    @property
    def type_slot(self) -> np.ndarray:
        """Index of each geom's type in the renderer's type list (for one-hot tables)."""
        order = list(_HIT)
        return np.asarray([order.index(int(t)) for t in self.types], np.int32)


def make_scene(model: mujoco.MjModel, lighting: Lighting = Lighting(), checker: Checker = Checker(),
               skip_geoms: Sequence[str] = ()) -> Scene:
    """Collects the visible geoms of ``model`` (alpha > 0, group < 3, supported type)."""
    ids, types = [], []
    for g in range(model.ngeom):
        gtype = int(model.geom_type[g])
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g)
        if model.geom_rgba[g, 3] <= 0 or model.geom_group[g] >= 3 or name in skip_geoms:
            continue
        if gtype not in SUPPORTED:
            raise ValueError(f"geom {name or g} has type {gtype}, which the renderer cannot draw; "
                             f"supported types: {sorted(SUPPORTED.values())}")
        ids.append(g)
        types.append(gtype)
    ids_a = np.asarray(ids, np.int32)
    rgb = np.asarray(model.geom_rgba[ids_a, :3], np.float32)
    for k, g in enumerate(ids):  # a material colour multiplies the geom colour, as in MuJoCo
        if model.geom_matid[g] >= 0:
            rgb[k] *= model.mat_rgba[model.geom_matid[g], :3]
    return Scene(ids_a, np.asarray(types, np.int32), np.asarray(model.geom_size[ids_a], np.float32), rgb,
                 lighting, checker)


# PyBullet's TinyRenderer samples pixel (row i, column j) at the lower-left corner of the pixel (x = j, y = H - 1 - i
# from the bottom): with this offset our silhouettes match its segmentation masks best (IoU 0.97 against 0.88 for
# pixel centres, cheetah at its initial state, 96x96).
TINYRENDERER_OFFSET = (0.0, 1.0)


def camera_rays(height: int, width: int, fovy_deg: float,
                offset: tuple[float, float] = TINYRENDERER_OFFSET) -> np.ndarray:
    """Unit ray directions in the camera frame (x right, y up, looking along -z), row 0 at the top.

    ``offset`` = (dx, dy): where in the pixel the ray goes, in pixels from its top-left corner ((0.5, 0.5) = centre).
    Returns float32[H, W, 3].
    """
    tan = math.tan(math.radians(fovy_deg) / 2)
    aspect = width / height
    u = ((np.arange(width) + offset[0]) / width * 2 - 1) * tan * aspect
    v = (1 - (np.arange(height) + offset[1]) / height * 2) * tan
    d = np.stack(np.broadcast_arrays(u[None, :], v[:, None], -np.ones((height, width))), -1)
    return (d / np.linalg.norm(d, axis=-1, keepdims=True)).astype(np.float32)


def _safe_inv(x: jax.Array) -> jax.Array:
    return 1.0 / jnp.where(jnp.abs(x) < 1e-12, jnp.where(x < 0, -1e-12, 1e-12), x)


def _quadratic_near(a, b, c):
    """Entering root of a t^2 + 2 b t + c = 0 if it is positive, else inf; also whether the line meets at all."""
    disc = b * b - a * c
    t = (-b - jnp.sqrt(jnp.maximum(disc, 0.0))) * _safe_inv(a)
    return jnp.where((disc >= 0) & (t > 0), t, _INF), disc >= 0


# Closed-form ray intersections in the geom's local frame. o: tuple of 3 scalars (ray origin), d: tuple of 3 [P]
# arrays (unit direction), size: 3 Python floats (static). Each returns t [P] (inf where missed).

def _hit_plane(o, d, size):
    t = -o[2] * _safe_inv(d[2])
    ok = (d[2] < 0) & (o[2] > 0)
    if size[0] > 0:
        ok &= jnp.abs(o[0] + t * d[0]) <= size[0]
    if size[1] > 0:
        ok &= jnp.abs(o[1] + t * d[1]) <= size[1]
    return jnp.where(ok, t, _INF)


def _hit_sphere(o, d, size):
    r = size[0]
    b = o[0] * d[0] + o[1] * d[1] + o[2] * d[2]
    c = o[0] * o[0] + o[1] * o[1] + o[2] * o[2] - r * r
    return _quadratic_near(1.0, b, c)[0]


def _hit_ellipsoid(o, d, size):
    os_ = [o[i] / size[i] for i in range(3)]
    ds = [d[i] / size[i] for i in range(3)]
    a = ds[0] * ds[0] + ds[1] * ds[1] + ds[2] * ds[2]
    b = os_[0] * ds[0] + os_[1] * ds[1] + os_[2] * ds[2]
    c = os_[0] * os_[0] + os_[1] * os_[1] + os_[2] * os_[2] - 1.0
    return _quadratic_near(a, b, c)[0]


def _hit_capsule(o, d, size):
    """Infinite cylinder, then the one end sphere on the side where the cylinder hit fell (one sqrt per test)."""
    r, h = size[0], size[1]
    a = d[0] * d[0] + d[1] * d[1]
    b = o[0] * d[0] + o[1] * d[1]
    c = o[0] * o[0] + o[1] * o[1] - r * r
    disc = b * b - a * c
    t_cyl = (-b - jnp.sqrt(jnp.maximum(disc, 0.0))) * _safe_inv(a)
    z = o[2] + t_cyl * d[2]
    # a ray parallel to the axis (a ~ 0) or an end-on view: fall back to the sphere of the end the ray sees first
    end = jnp.where(a < 1e-9, -jnp.sign(d[2]), jnp.sign(z)) * h
    oz = o[2] - end
    bs = o[0] * d[0] + o[1] * d[1] + oz * d[2]
    cs = o[0] * o[0] + o[1] * o[1] + oz * oz - r * r
    t_sph, _ = _quadratic_near(1.0, bs, cs)
    on_side = (jnp.abs(z) <= h) & (t_cyl > 0) & (a >= 1e-9)
    return jnp.where(disc >= 0, jnp.where(on_side, t_cyl, t_sph), _INF)


def _hit_cylinder(o, d, size):
    r, h = size[0], size[1]
    a = d[0] * d[0] + d[1] * d[1]
    b = o[0] * d[0] + o[1] * d[1]
    c = o[0] * o[0] + o[1] * o[1] - r * r
    t, _ = _quadratic_near(a, b, c)
    z = o[2] + t * d[2]
    t = jnp.where(jnp.abs(z) <= h, t, _INF)
    inv = _safe_inv(d[2])
    for sgn in (1.0, -1.0):
        tc = (sgn * h - o[2]) * inv
        x = o[0] + tc * d[0]
        y = o[1] + tc * d[1]
        t = jnp.minimum(t, jnp.where((tc > 0) & (x * x + y * y <= r * r), tc, _INF))
    return t


def _hit_box(o, d, size):
    tmin, tmax = None, None
    for i in range(3):
        inv = _safe_inv(d[i])
        t1 = (-size[i] - o[i]) * inv
        t2 = (size[i] - o[i]) * inv
        lo, hi = jnp.minimum(t1, t2), jnp.maximum(t1, t2)
        tmin = lo if tmin is None else jnp.maximum(tmin, lo)
        tmax = hi if tmax is None else jnp.minimum(tmax, hi)
    return jnp.where((tmax >= tmin) & (tmin > 0), tmin, _INF)


_HIT = {PLANE: _hit_plane, SPHERE: _hit_sphere, CAPSULE: _hit_capsule, ELLIPSOID: _hit_ellipsoid,
        CYLINDER: _hit_cylinder, BOX: _hit_box}


def _normal(gtype: int, p, size):
    """Outward normal (not normalised) at local hit point p (tuple of 3 [P] arrays)."""
    zero = jnp.zeros_like(p[0])
    if gtype == PLANE:
        return zero, zero, zero + 1.0
    if gtype == SPHERE:
        return p
    if gtype == CAPSULE:
        return p[0], p[1], p[2] - jnp.clip(p[2], -size[1], size[1])
    if gtype == ELLIPSOID:
        return tuple(p[i] / (size[i] * size[i]) for i in range(3))
    if gtype == CYLINDER:
        cap = jnp.abs(p[2]) >= size[1] * (1 - 1e-4)
        return jnp.where(cap, 0.0, p[0]), jnp.where(cap, 0.0, p[1]), jnp.where(cap, jnp.sign(p[2]), 0.0)
    q = [jnp.abs(p[i]) / size[i] for i in range(3)]  # box: the face whose slab the point lies on
    ax0 = (q[0] >= q[1]) & (q[0] >= q[2])
    ax1 = ~ax0 & (q[1] >= q[2])
    ax2 = ~ax0 & ~ax1
    return tuple(jnp.where(ax, jnp.sign(p[i]), 0.0) for i, ax in enumerate((ax0, ax1, ax2)))


WINNER_METHODS = ("auto", "matmul", "gather")


def render(scene: Scene, rays: np.ndarray, geom_xpos: jax.Array, geom_xmat: jax.Array, cam_pos: jax.Array,
           cam_mat: jax.Array, winner: str = "auto", channels_first: bool = False,
           rgb: jax.Array | None = None) -> tuple[jax.Array, jax.Array]:
    """Renders one image (``vmap`` it for a batch).

    Every geom is unrolled at trace time with its type and size as constants, and the nearest hit is kept in
    running ``where``s, so the hit search is one fused elementwise loop over the pixels (no [G, P] buffer); the
    winner's normal and colour are then computed once per pixel.

    Args:
      scene: static scene from :func:`make_scene`.
      rays: float32[H, W, 3] camera-frame ray directions from :func:`camera_rays` (static).
      geom_xpos: float32[ngeom, 3] world positions of all model geoms (``mjx.Data.geom_xpos``).
      geom_xmat: float32[ngeom, 3, 3] world orientations (``mjx.Data.geom_xmat``).
      cam_pos: float32[3] camera position; cam_mat: float32[3, 3] camera frame (columns x right, y up, z back),
        as ``mjx.Data.cam_xpos[i]`` / ``cam_xmat[i]``.
      winner: how each pixel fetches its geom's frame, size and colour: 'matmul' (one-hot times a small table:
        fastest on XLA:CPU, where per-pixel gathers are slow), 'gather' (an indexed read that fuses into the
        shading kernel: fastest on GPUs, where the matmul's [F, P] buffer costs memory traffic), or 'auto' (by
        backend). Both give the same image.
      channels_first: return rgb as uint8[3, H, W] (the planes as computed, no interleaving pass; what the envs
        use: on XLA:CPU an interleaved [H, W, 3] output feeding further ops in the same program makes the whole
        shading run in a strided layout, several times slower).
      rgb: optional float32[G, 3] geom colours in the scene's order, replacing ``scene.rgb`` (colours that change
        at run time, such as the maze's distractor wall).

    Returns:
      rgb uint8[H, W, 3] (or [3, H, W]) and seg int32[H, W] (MuJoCo geom id of the visible geom, -1 for the sky).
    """
    height, width = rays.shape[:2]
    r = rays.reshape(-1, 3)
    # world ray directions, one [P] array per component
    d = tuple(r[:, 0] * cam_mat[i, 0] + r[:, 1] * cam_mat[i, 1] + r[:, 2] * cam_mat[i, 2] for i in range(3))
    ts = []
    for k in range(scene.num_geoms):
        g = int(scene.geom_ids[k])
        pos, mat = geom_xpos[g], geom_xmat[g]
        rel = cam_pos - pos
        o_l = tuple(rel[0] * mat[0, i] + rel[1] * mat[1, i] + rel[2] * mat[2, i] for i in range(3))  # R^T (o - p)
        d_l = tuple(d[0] * mat[0, i] + d[1] * mat[1, i] + d[2] * mat[2, i] for i in range(3))
        ts.append(_HIT[int(scene.types[k])](o_l, d_l, tuple(float(v) for v in scene.size[k])))
    best_t, kk = ts[0], jnp.zeros(ts[0].shape, jnp.int32)
    for k in range(1, len(ts)):  # running nearest hit (no [G, P] concatenation: slow on XLA:CPU)
        kk = jnp.where(ts[k] < best_t, k, kk)
        best_t = jnp.minimum(ts[k], best_t)
    hit = best_t < _INF * 0.5

    # the winner's frame, size and colour from a small per-geom table [F, G], laid out [F, P] so every field is a
    # contiguous row
    t_hit = jnp.where(hit, best_t, 0.0)
    n_geom = scene.num_geoms
    table = jnp.concatenate([geom_xpos[scene.geom_ids].T, geom_xmat[scene.geom_ids].reshape(n_geom, 9).T,
                             jnp.asarray(scene.size.T), jnp.asarray(scene.rgb if rgb is None else rgb).T,
                             jnp.asarray(np.eye(len(_HIT), dtype=np.float32)[scene.type_slot].T)], 0)
    if winner not in WINNER_METHODS:
        raise ValueError(f"unknown winner method {winner!r}; valid: {list(WINNER_METHODS)}")
    if winner == "auto":
        winner = "matmul" if jax.default_backend() == "cpu" else "gather"
    if winner == "matmul":
        onehot = (kk[None, :] == jnp.arange(n_geom)[:, None]).astype(table.dtype)  # [G, P]
        w = jnp.matmul(table, onehot, precision=jax.lax.Precision.HIGHEST)  # [F, P]; exact (no TF32 on GPUs)
    else:
        w = jnp.take(table, kk, axis=1, mode="clip")  # [F, P]
    mat_w = lambda i, j: w[3 + 3 * i + j]  # noqa: E731  (row i, column j of the winner's rotation)
    size = (w[12], w[13], w[14])
    rel = [cam_pos[i] + t_hit * d[i] - w[i] for i in range(3)]
    p_l = tuple(rel[0] * mat_w(0, i) + rel[1] * mat_w(1, i) + rel[2] * mat_w(2, i) for i in range(3))
    slot = {ty: 18 + i for i, ty in enumerate(_HIT)}
    present = sorted(set(int(x) for x in scene.types))
    n_l = _normal(present[0], p_l, size)
    for ty in present[1:]:
        n_ty = _normal(ty, p_l, size)
        n_l = tuple(jnp.where(w[slot[ty]] > 0.5, n_ty[i], n_l[i]) for i in range(3))
    n = (tuple(mat_w(i, 0) * n_l[0] + mat_w(i, 1) * n_l[1] + mat_w(i, 2) * n_l[2] for i in range(3)))
    albedo = w[15:18]  # [3, P]; kept as one array: XLA:CPU is very slow at concatenating fused expressions
    if PLANE in present:
        ch = scene.checker
        parity = (jnp.floor(p_l[0] / ch.cell) + jnp.floor(p_l[1] / ch.cell)) % 2 == 0
        checker = jnp.where(parity[None], np.asarray(ch.rgb1, np.float32)[:, None],
                            np.asarray(ch.rgb2, np.float32)[:, None])
        albedo = jnp.where(w[slot[PLANE]][None] > 0.5, albedo * checker, albedo)
    light = np.asarray(scene.lighting.direction, np.float64)
    light = light / np.linalg.norm(light)
    norm = jnp.sqrt(jnp.maximum(n[0] * n[0] + n[1] * n[1] + n[2] * n[2], 1e-24))
    lambert = jnp.maximum((n[0] * light[0] + n[1] * light[1] + n[2] * light[2]) / norm, 0.0)
    shade = scene.lighting.ambient + scene.lighting.diffuse * lambert
    color = jnp.where(hit[None], albedo * shade[None], np.asarray(scene.lighting.sky, np.float32)[:, None])
    out = jnp.clip(jnp.round(color * 255.0), 0, 255).astype(jnp.uint8)  # [3, P]
    out = out.reshape(3, height, width)
    if not channels_first:
        out = out.transpose(1, 2, 0)
    seg = jnp.where(hit, jnp.asarray(scene.geom_ids)[kk], -1).astype(jnp.int32)
    return out, seg.reshape(height, width)
