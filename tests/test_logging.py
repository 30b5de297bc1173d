"""xsrl_jax.training.runlog: real tensorboardX event files, real PNG/GIF files (no mocks)."""

from __future__ import annotations

import glob
import io
import json
import logging
import os
import struct

import imageio.v3 as iio
import jax.numpy as jnp
import numpy as np
import pytest

from xsrl_jax.training.runlog import Progress, RunLogger, _summary_writer_class, read_metrics

_summary_writer_class()  # tensorboardX imported as the project imports it: without PyTorch (tests/conftest.py)


def _masked_crc(data: bytes) -> int:
    from tensorboardX.crc32c import crc32c

    crc = crc32c(data)
    return (((crc >> 15) | (crc << 17)) + 0xA282EAD8) & 0xFFFFFFFF


def read_events(run_dir: str) -> list:
    """Decode every TFRecord of the run's event files (CRCs checked) into tensorboardX Event protos."""
    from tensorboardX.proto.event_pb2 import Event

    files = sorted(glob.glob(os.path.join(run_dir, "events.out.tfevents.*")))
    assert files, f"no TensorBoard event file in {run_dir}"
    events = []
    for path in files:
        data = open(path, "rb").read()
        assert len(data) > 0
        pos = 0
        while pos < len(data):
            header = data[pos : pos + 8]
            (length,) = struct.unpack("<Q", header)
            (hcrc,) = struct.unpack("<I", data[pos + 8 : pos + 12])
            assert hcrc == _masked_crc(header)
            payload = data[pos + 12 : pos + 12 + length]
            (pcrc,) = struct.unpack("<I", data[pos + 12 + length : pos + 16 + length])
            assert pcrc == _masked_crc(payload)
            events.append(Event.FromString(payload))
            pos += 16 + length
    return events


def summaries(run_dir: str) -> list[tuple[int, object]]:
    return [(e.step, v) for e in read_events(run_dir) if e.HasField("summary") for v in e.summary.value]


def test_scalars_jsonl_and_tensorboard(tmp_path):
    run = str(tmp_path / "run")
    lg = RunLogger(run)
    lg.scalars(0, {"loss": 1.5, "acc": np.float32(0.25)})
    lg.scalars(1, {"loss": jnp.asarray(0.75), "n_updates": np.int64(7), "lr": jnp.asarray([1e-3])})
    with pytest.raises(ValueError):
        lg.scalars(2, {"vec": np.ones(3)})
    lg.close()

    lines = [json.loads(x) for x in open(os.path.join(run, "metrics.jsonl"))]
    assert lines == [
        {"step": 0, "loss": 1.5, "acc": 0.25},
        {"step": 1, "loss": 0.75, "n_updates": 7, "lr": pytest.approx(1e-3)},
    ]
    assert type(lines[1]["n_updates"]) is int
    assert read_metrics(run) == lines

    try:  # the real TensorBoard reader, where installed
        from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    except ImportError:
        EventAccumulator = None
    if EventAccumulator is not None:
        acc = EventAccumulator(run)
        acc.Reload()
        assert [(s.step, s.value) for s in acc.Scalars("loss")] == [(0, 1.5), (1, 0.75)]

    got = {(step, v.tag): v.simple_value for step, v in summaries(run) if v.HasField("simple_value")}
    assert got == {
        (0, "loss"): 1.5, (0, "acc"): 0.25, (1, "loss"): 0.75, (1, "n_updates"): 7.0,
        (1, "lr"): pytest.approx(1e-3),
    }


def test_image_and_video_files(tmp_path):
    run = str(tmp_path / "run")
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (12, 16, 3), dtype=np.uint8)
    frames = rng.integers(0, 256, (10, 8, 6, 3), dtype=np.uint8)
    with RunLogger(run) as lg:
        png = lg.image(42, "obs/rgb", img)
        gif = lg.video(42, "rollout/episode", frames, fps=10)
        lg.video(43, "short", frames[:3])
        with pytest.raises(TypeError):
            lg.image(1, "bad", img.astype(np.float32))
        with pytest.raises(ValueError):
            lg.video(1, "bad", img)

    assert png == os.path.join(run, "images", "obs_rgb_00000042.png")
    assert np.array_equal(iio.imread(png), img)  # PNG is lossless
    assert gif == os.path.join(run, "videos", "rollout_episode_00000042.gif")
    gif_frames = iio.imread(gif, index=None)
    assert gif_frames.shape[0] == 10 and gif_frames.shape[1:3] == (8, 6)
    assert os.path.exists(os.path.join(run, "videos", "short_00000043.gif"))

    images = {(step, v.tag): v.image for step, v in summaries(run) if v.HasField("image")}
    assert (images[(42, "obs/rgb")].height, images[(42, "obs/rgb")].width) == (12, 16)
    strip = images[(42, "rollout/episode/frames")]
    assert (strip.height, strip.width) == (8, 8 * 6)  # 8 of the 10 frames side by side
    assert iio.imread(strip.encoded_image_string).shape == (8, 48, 3)
    assert images[(43, "short/frames")].width == 3 * 6


def test_text(tmp_path):
    run = str(tmp_path / "run")
    with RunLogger(run) as lg:
        lg.text("config", "lr: 0.001\nbatch: 32")
        lg.text("note", "hello", step=5)
    recs = [json.loads(x) for x in open(os.path.join(run, "text.jsonl"))]
    assert [(r["tag"], r["text"], r["step"]) for r in recs] == [
        ("config", "lr: 0.001\nbatch: 32", None), ("note", "hello", 5)]
    tags = {v.tag for _, v in summaries(run)}
    assert any(t.startswith("config") for t in tags) and any(t.startswith("note") for t in tags)


def test_tensorboard_disabled(tmp_path):
    run = str(tmp_path / "run")
    with RunLogger(run, tensorboard=False) as lg:
        lg.scalars(3, {"x": 1.0})
        lg.image(3, "im", np.zeros((2, 2, 3), np.uint8))
    assert not glob.glob(os.path.join(run, "events.out.tfevents.*"))
    assert read_metrics(run) == [{"step": 3, "x": 1.0}]


def test_resume_appends_and_read_metrics_dedups(tmp_path, caplog):
    run = str(tmp_path / "run")
    with RunLogger(run) as lg:  # first run: steps 0..5, two scalars calls per step
        for s in range(6):
            lg.scalars(s, {"loss": float(s)})
            lg.scalars(s, {"eval/return": 10.0 * s})
    # killed mid-write: a partial last line without newline
    with open(os.path.join(run, "metrics.jsonl"), "a") as f:
        f.write('{"step": 6, "lo')
    n_before = sum(1 for _ in open(os.path.join(run, "metrics.jsonl")))

    with RunLogger(run, resume_step=3) as lg:  # resumed from the checkpoint at step 3
        for s in range(3, 8):
            lg.scalars(s, {"loss": 100.0 + s})

    lines = open(os.path.join(run, "metrics.jsonl")).read().splitlines()
    assert len(lines) == n_before + 5  # appended, not truncated
    with caplog.at_level(logging.WARNING):
        recs = read_metrics(run)
    assert "unparseable" in caplog.text
    assert [r["step"] for r in recs] == list(range(8))
    for r in recs[:3]:  # kept from the first run, both calls merged
        assert r == {"step": r["step"], "loss": float(r["step"]), "eval/return": 10.0 * r["step"]}
    for r in recs[3:]:  # last occurrence wins: the resumed run's values only
        assert r == {"step": r["step"], "loss": 100.0 + r["step"]}
    assert len(glob.glob(os.path.join(run, "events.out.tfevents.*"))) == 2
    # the resumed run tells TensorBoard to purge the old events from step 3 on: tensorboardX's purge marker is the
    # run-status record of the Event proto (field 7 of TensorBoard's event.proto) with status START (1) at that step
    from tensorboardX.proto.event_pb2 import Event

    status = Event.DESCRIPTOR.fields_by_number[7].name
    assert any(e.HasField(status) and getattr(e, status).status == 1 and e.step == 3 for e in read_events(run))


def test_read_metrics_missing(tmp_path):
    assert read_metrics(str(tmp_path / "none")) == []


def test_progress():
    with Progress(100, desc="train", disable=True) as pb:
        pb.update(1, loss=np.float32(0.123456), ret=jnp.asarray(3.0), phase="warmup")
        pb.update(9)
        assert pb.n == 10
    buf = io.StringIO()
    pb = Progress(50, desc="train", initial=10, file=buf, mininterval=0)
    for _ in range(5):
        pb.update(2, loss=0.5)
    pb.close()
    out = buf.getvalue()
    assert pb.n == 20 and "20/50" in out and "loss=0.5" in out and "<" in out  # tqdm's elapsed<remaining (ETA)


def test_tensorboard_writer_imports_no_pytorch(tmp_path):
    """A fresh process (the tests' stand-in torch first on its path, which raises when imported) writes scalars,
    images, a video strip and text to TensorBoard: tensorboardX is imported without PyTorch, and PyTorch is not
    imported afterwards either."""
    import subprocess
    import sys

    code = ("import sys, numpy as np\n"
            "from xsrl_jax.training.runlog import RunLogger\n"
            f"with RunLogger({str(tmp_path / 'run')!r}) as lg:\n"
            "    lg.scalars(1, {'loss': 1.0}); lg.image(1, 'recon', np.full((8, 8, 3), 7, np.uint8))\n"
            "    lg.video(1, 'policy', np.zeros((4, 8, 8, 3), np.uint8)); lg.text('note', 'x', 1)\n"
            "assert 'torch' not in sys.modules, sys.modules.get('torch')\n")
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    stand_in = subprocess.run([sys.executable, "-c", "import torch"], cwd=root, capture_output=True, text=True)
    assert stand_in.returncode == 1 and "RuntimeError: xsrl-jax imported PyTorch" in stand_in.stderr
    p = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-3000:]
    tags = {v.tag for _, v in summaries(str(tmp_path / "run"))}
    assert {"loss", "recon", "policy/frames"} <= tags
