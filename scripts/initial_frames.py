"""Frame of each MJX env at its (srl) initial state next to the original PyBullet frame.

    python scripts/initial_frames.py --reference ../shared/spec/reference --out docs/initial_frames.png

Writes the side-by-side figure and prints, per env, the PSNR of our 64x64 observation frame against the original's
(the reference PNGs are the original 64x64 frames upscaled 4x) and the IoU of the non-background masks (pixels that
are neither sky nor floor colours, i.e. the body).
"""

from __future__ import annotations

import argparse
import json
import os

import imageio.v2 as imageio
import jax
import numpy as np

import envs_mjx


def body_mask(img: np.ndarray) -> np.ndarray:
    """Grey body pixels: low saturation and not the white sky/floor (the floor blue is saturated)."""
    img = img.astype(np.int32)
    sat = img.max(-1) - img.min(-1)
    return (sat < 12) & (img.max(-1) < 225)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--reference", default=os.path.join("..", "shared", "spec", "reference"))
    p.add_argument("--out", default="docs/initial_frames.png")
    args = p.parse_args()
    rows, report = [], {}
    for name in envs_mjx.names():
        env = envs_mjx.make(name)
        state = jax.jit(env.reset)(jax.random.PRNGKey(0))
        ours = np.asarray(state.obs["pixels"][-3:]).transpose(1, 2, 0)
        ref = imageio.imread(os.path.join(args.reference, f"{name}_init.png"))[..., :3]
        ref64 = ref[::4, ::4]
        mse = np.mean((ours.astype(np.float64) - ref64) ** 2)
        mo, mr = body_mask(ours), body_mask(ref64)
        report[name] = {"psnr_db": float(10 * np.log10(255.0**2 / mse)),
                        "body_mask_iou": float((mo & mr).sum() / max((mo | mr).sum(), 1))}
        up = np.kron(ours, np.ones((4, 4, 1), np.uint8))
        gap = np.full((256, 8, 3), 255, np.uint8)
        rows.append(np.concatenate([up, gap, ref], 1))
    fig = np.concatenate([np.concatenate([r, np.full((8, r.shape[1], 3), 255, np.uint8)], 0) for r in rows], 0)
    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    imageio.imwrite(args.out, fig)
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
