"""Parity of the maze's JAX twin (envs_mjx/maze.py) against the PyBullet original (envs_bullet/maze.py).

    python scripts/parity_maze.py --episodes 4 --steps 100 [--distractor] [--out runs/parity]

writes ``maze.json`` (``maze_distractor.json`` with ``--distractor``) and ``maze_frames.png`` (without) into ``--out``
(default ``runs/parity``, outside the tracked files; ``--out docs/parity`` refreshes the committed report);
``--json`` / ``--figure`` name other files, ``--json ''`` / ``--figure ''`` write none.

Both are driven from the same start (the PyBullet env's seeded reset: fixed position, random heading) with the same
uniformly random actions (bumps included: nothing is resampled) and, with ``--distractor``, the same wall colours.
Per step: position error (m) and heading error (rad) against PyBullet's float64 state, bump and reward agreement
(srl mode: -1 on a bump in both), PSNR of the
64x64 observation, IoU of the wall mask at 96x96 (our geom-id image against PyBullet's segmentation mask).
The kinematic rule is the same in both, so positions agree to float32 precision; bump disagreements can only come
from a centre within float32 rounding of a wall limit (reported, never seen so far).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys

import jax
import jax.numpy as jnp
import numpy as np

import envs_mjx
from envs_bullet.maze import MazeEnv


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = float(np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2))
    return 100.0 if mse == 0 else min(100.0, 10 * np.log10(255.0**2 / mse))  # identical frames: 100 dB


def iou(a: np.ndarray, b: np.ndarray) -> float:
    union = np.logical_or(a, b).sum()
    return 1.0 if union == 0 else float(np.logical_and(a, b).sum() / union)


def run(episodes: int, steps: int, distractor: bool, seed: int, zero_every: int = 10, frames_at=()) -> dict:
    jenv = envs_mjx.make("maze", check_actions=False)
    wall_ids = jnp.asarray(jenv.wall_geom_ids)

    @jax.jit
    def jstep(state, action, rgb):
        state = state.replace(pipeline_state=state.pipeline_state.replace(wall_rgb=rgb))
        new = jenv.step_once(state, action)
        _, seg = jenv.render_full(new.pipeline_state)
        return new, jnp.isin(seg, wall_ids)

    @jax.jit
    def jstart(x, y, theta, rgb):
        st = jenv.state_at(x, y, theta, wall_rgb=rgb, horizon=10**6)
        _, seg = jenv.render_full(st.pipeline_state)
        return st, jnp.isin(seg, wall_ids)

    rows, frames = [], []
    for ep in range(episodes):
        benv = MazeEnv(mode="srl", seed=seed + ep + 1, distractor=distractor, horizon=10**6)
        rng = np.random.RandomState(1000 + seed + ep)
        bobs = benv.reset()
        rgb0 = jenv.wall_rgb0
        x, y = benv.position
        jst, jmask = jstart(jnp.float32(x), jnp.float32(y), jnp.float32(benv.theta), jnp.asarray(rgb0))
        pos_err, head_err, bump_agree, reward_agree, bumps, psnrs, ious = [], [], [], [], 0, [], []

        def compare(t, bobs, jst, jmask, b_bumped=None, j_bumped=None):
            _, bseg = benv.render_full()
            bmask = benv.wall_mask(bseg)
            jx = np.asarray(jst.obs["ground_truth"], np.float64)
            pos_err.append(float(np.abs(jx[:2] - benv.position).max()))
            d = (float(jst.pipeline_state.theta) - benv.theta + np.pi) % (2 * np.pi) - np.pi
            head_err.append(abs(d))
            jpix = np.asarray(jst.obs["pixels"])
            psnrs.append(psnr(jpix, bobs["pixels"]))
            ious.append(iou(np.asarray(jmask), bmask))
            if b_bumped is not None:
                bump_agree.append(bool(b_bumped) == bool(j_bumped))
            if ep == 0 and t in frames_at:
                frames.append((t, bobs["pixels"].transpose(1, 2, 0), jpix.transpose(1, 2, 0)))

        compare(0, bobs, jst, jmask)
        for t in range(1, steps + 1):
            a = rng.uniform(-1, 1, 2).astype(np.float32)
            if zero_every and t % zero_every == 0:
                a = np.zeros(2, np.float32)  # heading must stay
            c = rng.randint(0, 255, 3) if distractor else None
            bobs, brew, _, binfo = benv.step(a, distractor_rgb=c)
            rgb = (np.asarray(c, np.float32) / 255.0) if distractor else rgb0
            jst, jmask = jstep(jst, jnp.asarray(a), jnp.asarray(rgb))
            bumps += int(binfo["bumped"])
            reward_agree.append(float(brew) == float(jst.reward))
            compare(t, bobs, jst, jmask, binfo["bumped"], float(jst.info["bumped"]) > 0)
        benv.close()
        rows.append({"episode": ep, "steps": steps, "max_position_error_m": max(pos_err),
                     "max_heading_error_rad": max(head_err), "bump_agreement": float(np.mean(bump_agree)),
                     "reward_agreement": float(np.mean(reward_agree)), "bumps": bumps,
                     "psnr_mean_db": float(np.mean(psnrs)), "psnr_min_db": float(np.min(psnrs)),
                     "wall_iou_mean": float(np.mean(ious)), "wall_iou_min": float(np.min(ious))})
    summary = {k: (max if k.startswith("max") or k == "bumps" else min)(r[k] for r in rows)
               for k in ("max_position_error_m", "max_heading_error_rad", "bump_agreement", "reward_agreement",
                         "psnr_min_db", "wall_iou_min")}
    summary["bumps"] = sum(r["bumps"] for r in rows)
    summary["psnr_mean_db"] = float(np.mean([r["psnr_mean_db"] for r in rows]))
    summary["wall_iou_mean"] = float(np.mean([r["wall_iou_mean"] for r in rows]))
    return {"summary": summary, "episodes": rows, "frames": frames}


def save_figure(frames, path: str, scale: int = 3) -> None:
    import imageio.v3 as iio

    rows = []
    for _, b, j in frames:
        gap = np.full((b.shape[0], 4, 3), 255, np.uint8)
        rows.append(np.concatenate([b, gap, j, gap, np.abs(b.astype(int) - j.astype(int)).astype(np.uint8) * 4], 1))
        rows.append(np.full((4, rows[-1].shape[1], 3), 255, np.uint8))
    img = np.concatenate(rows, 0).repeat(scale, 0).repeat(scale, 1)
    iio.imwrite(path, img)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--episodes", type=int, default=4)
    p.add_argument("--steps", type=int, default=100)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--distractor", action="store_true")
    p.add_argument("--out", default=os.path.join("runs", "parity"), help="directory of the report (created)")
    p.add_argument("--json", default=None, help="report JSON (default: OUT/maze[_distractor].json; '' for none)")
    p.add_argument("--figure", default=None, help="PNG: PyBullet | JAX twin | 4x difference, a row per shown step "
                                                 "(default: OUT/maze_frames.png without --distractor; '' for none)")
    args = p.parse_args(argv)
    if args.json is None:
        args.json = os.path.join(args.out, "maze_distractor.json" if args.distractor else "maze.json")
    if args.figure is None and not args.distractor:
        args.figure = os.path.join(args.out, "maze_frames.png")
    out = run(args.episodes, args.steps, args.distractor, args.seed, frames_at=(0, 1, 5, 20, 50, 100))
    meta = {"command": "python " + " ".join([os.path.relpath(sys.argv[0])] + sys.argv[1:]) if argv is None else
            "parity_maze.run", "python": platform.python_version(), "jax": jax.__version__,
            "distractor": args.distractor, "episodes": args.episodes, "steps": args.steps}
    report = {"meta": meta, "summary": out["summary"], "episodes": out["episodes"]}
    print(json.dumps(report["summary"], indent=1))
    if args.json:
        os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
        with open(args.json, "w") as f:
            json.dump(report, f, indent=1)
    if args.figure:
        os.makedirs(os.path.dirname(os.path.abspath(args.figure)), exist_ok=True)
        save_figure(out["frames"], args.figure)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
