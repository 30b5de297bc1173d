"""A short parity check of the maze's JAX twin against the PyBullet original (scripts/parity_maze.py)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))

import parity_maze  # noqa: E402


@pytest.mark.parametrize("distractor", [False, True])
def test_maze_twins_agree(distractor):
    out = parity_maze.run(episodes=1, steps=40, distractor=distractor, seed=3)
    s = out["summary"]
    assert s["max_position_error_m"] < 1e-5  # same kinematic rule: float32 against float64 only
    assert s["max_heading_error_rad"] < 1e-5
    assert s["bump_agreement"] == 1.0 and s["bumps"] > 0  # random actions do bump, identically
    assert s["reward_agreement"] == 1.0  # srl mode: -1 on each of those bumps in both twins
    assert s["wall_iou_mean"] >= 0.99 and s["wall_iou_min"] >= 0.95
    assert s["psnr_min_db"] > 35


def test_the_report_goes_to_an_output_directory_outside_the_tracked_files(tmp_path):
    """Run as documented (no output arguments) from another directory: the report lands in runs/parity there."""
    import os
    import subprocess

    root = Path(__file__).resolve().parents[1]
    env = dict(os.environ, PYTHONPATH=str(root))
    p = subprocess.run([sys.executable, str(root / "scripts" / "parity_maze.py"), "--episodes", "1", "--steps", "2"],
                       cwd=tmp_path, env=env, capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stderr[-2000:]
    out = tmp_path / "runs" / "parity"
    assert sorted(os.listdir(out)) == ["maze.json", "maze_frames.png"]
