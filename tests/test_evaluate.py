"""Test datasets on disk (xsrl_jax/evaluate.py): runs started together share one file, made once (CPU)."""

from __future__ import annotations

import os
import threading
import time

import numpy as np
import pytest

from xsrl_jax import evaluate


def test_runs_started_together_make_the_test_set_once(tmp_path, monkeypatch):
    calls = []

    def slow_make(name, options=None):
        calls.append(name)
        time.sleep(0.5)  # long enough for the other runs to find the file missing and wait for it
        return {"observations": np.full((3, 9, 64, 64), len(calls), np.uint8), "actions": np.zeros((2, 1), np.float32),
                "measures": np.zeros((3, 5), np.float32), "env": np.asarray(name), "seed": np.asarray(0)}

    monkeypatch.setattr(evaluate, "make_testset", slow_make)
    out, errors = [None] * 4, []

    def load(i):
        try:
            out[i] = evaluate.load_or_make_testset("pendulum", str(tmp_path / "testsets"))
        except Exception as e:  # noqa: BLE001
            errors.append(e)

    threads = [threading.Thread(target=load, args=(i,)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors and calls == ["pendulum"]
    for o in out:
        np.testing.assert_array_equal(o["observations"], out[0]["observations"])
    assert sorted(os.listdir(tmp_path / "testsets")) == ["testset_pendulum.npz", "testset_pendulum.npz.lock"]
    # a file of another env under this name is refused, not used
    os.replace(tmp_path / "testsets" / "testset_pendulum.npz", tmp_path / "testsets" / "testset_cheetah.npz")
    with pytest.raises(ValueError, match="not a test set of 'cheetah'"):
        evaluate.load_or_make_testset("cheetah", str(tmp_path / "testsets"))
