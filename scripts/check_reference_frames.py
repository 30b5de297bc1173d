"""The MJCF models and cameras against the original frames, through PyBullet, and our renderer against PyBullet.

    python scripts/check_reference_frames.py [--reference DIR] [--json out.json]

``--reference``: the directory of the original frames, by default the copies shipped in ``tests/data/reference``.

For each env at its srl initial state: (1) loads ``envs_mjx/assets/NAME.xml`` into PyBullet (the original's engine),
puts the original's camera on it, renders with TinyRenderer at 96x96 and resizes with cv2.INTER_CUBIC as the original
does, and compares with the original frame (``NAME_init.png``, 64x64 upscaled 4x); (2) compares the silhouette of
the robot in our geom-id image with PyBullet's segmentation mask (IoU at 96x96).
"""

from __future__ import annotations

import argparse
import json
import os

import cv2
import imageio.v2 as imageio
import jax
import numpy as np
import pybullet as p
import pybullet_data

import envs_mjx

# spec 2.3: computeViewMatrixFromYawPitchRoll(target, distance=3, yaw=0, pitch=0, roll=0, up=z), fov 60
TARGET = {"pendulum": ("cart", 1.5), "cheetah": ("torso", 1.0)}  # body tracked in x, y offset of the target


def pybullet_frame(name: str, qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """TinyRenderer frame uint8[96, 96, 3] and model mask bool[96, 96] (all but the floor) at joint positions qpos."""
    cid = p.connect(p.DIRECT)
    try:
        floor = p.loadSDF(os.path.join(pybullet_data.getDataPath(), "plane_stadium.sdf"), physicsClientId=cid)
        ids = p.loadMJCF(envs_mjx.base.asset_path(f"{name}.xml"), physicsClientId=cid)
        for i in ids:  # our file's floor plane: the original's floor is plane_stadium.sdf
            if p.getBodyInfo(i, physicsClientId=cid)[0] == b"floor":
                p.removeBody(i, physicsClientId=cid)
        robot = [i for i in ids if p.getNumJoints(i, physicsClientId=cid) > 0][0]
        joints = [j for j in range(p.getNumJoints(robot, physicsClientId=cid))
                  if p.getJointInfo(robot, j, physicsClientId=cid)[2] in (p.JOINT_REVOLUTE, p.JOINT_PRISMATIC)]
        for j, q in zip(joints, qpos):
            p.resetJointState(robot, j, float(q), physicsClientId=cid)
        links = {p.getJointInfo(robot, j, physicsClientId=cid)[12].decode(): j
                 for j in range(p.getNumJoints(robot, physicsClientId=cid))}
        body, dy = TARGET[name]
        pos = p.getLinkState(robot, links[body], physicsClientId=cid)[0]
        target = (pos[0], pos[1] + dy, 1.0) if name == "cheetah" else (pos[0], dy, 1.0)
        view = p.computeViewMatrixFromYawPitchRoll(target, 3, 0, 0, 0, 2)
        proj = p.computeProjectionMatrixFOV(60, 1, 0.1, 100)
        _, _, rgb, _, seg = p.getCameraImage(96, 96, view, proj, renderer=p.ER_TINY_RENDERER,
                                             flags=p.ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX,
                                             physicsClientId=cid)
        seg = np.asarray(seg).reshape(96, 96)
        obj = seg & ((1 << 24) - 1)
        mask = (seg >= 0) & ~np.isin(obj, floor)  # everything but the floor (the pendulum's rail is a body of its own)
        return np.asarray(rgb, np.uint8).reshape(96, 96, 4)[..., :3], mask
    finally:
        p.disconnect(cid)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--reference", default=os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                                                        "tests", "data", "reference"))
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    report = {}
    for name in TARGET:  # the envs with a PyBullet model (the maze's twin check is scripts/parity_maze.py)
        env = envs_mjx.make(name)
        state = jax.jit(env.reset)(jax.random.PRNGKey(0))
        # PyBullet's joint order = MJCF order; the cheetah's three root joints are at their zero
        qpos = np.asarray(state.pipeline_state.qpos)
        rgb, mask = pybullet_frame(name, qpos)
        small = cv2.resize(rgb, (64, 64), interpolation=cv2.INTER_CUBIC)
        ref = imageio.imread(os.path.join(args.reference, f"{name}_init.png"))[::4, ::4, :3]
        _, seg = jax.jit(env.render_full)(state.pipeline_state)
        ours = np.asarray(seg) >= 0
        ours &= np.asarray(seg) != 0  # geom 0 is the floor
        report[name] = {
            "pybullet_frame_vs_original_max_abs_diff": int(np.abs(small.astype(int) - ref).max()),
            "silhouette_iou_vs_pybullet_96": float((mask & ours).sum() / max((mask | ours).sum(), 1)),
        }
    print(json.dumps(report, indent=1))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(report, f, indent=1)


if __name__ == "__main__":
    main()
