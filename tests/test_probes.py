"""The probes (xsrl_jax/eval/probes.py) on representations whose answer is known (numpy, CPU)."""

from __future__ import annotations

import json
import math
import os
import shutil

import jax
import numpy as np
import pytest

import envs_mjx
from xsrl_jax.eval import probes
from xsrl_jax.training import runs


def _trajectory(n: int = 200, seed: int = 0) -> np.ndarray:
    """A smooth 4-d ground truth along a trajectory (as a test set's measures), one component constant."""
    t = np.linspace(0, 6 * np.pi, n)
    rng = np.random.default_rng(seed)
    return np.stack([np.cos(t), np.sin(1.3 * t), 0.1 * t + 0.05 * rng.standard_normal(n), np.full(n, 2.0)], 1)


def test_split_holds_out_whole_blocks_with_a_gap():
    train, test, groups = probes.split(100)
    L = 100 // probes.BLOCKS
    assert not set(train) & set(test) and len(test) == L * len(probes.TEST_BLOCKS)
    # the test part is whole contiguous blocks; no train state lies within GAP steps of a test state
    assert sorted(test) == [b * L + i for b in probes.TEST_BLOCKS for i in range(L)]
    assert np.min(np.abs(train[:, None] - test[None, :])) == probes.GAP + 1
    assert set(groups) == set(range(probes.BLOCKS)) - set(probes.TEST_BLOCKS)
    with pytest.raises(ValueError, match="at least 40 states"):
        probes.split(10)
    with pytest.raises(ValueError, match="test blocks"):
        probes.split(100, test_blocks=(22,))


def test_split_by_rollout_holds_out_whole_rollouts():
    rollout = np.repeat(np.arange(6), 10)
    train, test, groups = probes.split_rollouts(rollout)
    assert set(rollout[test]) == {1, 4} and set(groups) == {0, 2, 3, 5} and len(train) + len(test) == 60
    with pytest.raises(ValueError, match="at least 3 rollouts"):
        probes.split_rollouts(np.repeat(np.arange(2), 10))
    # probe() splits by rollout when given several, by blocks otherwise
    G = _trajectory(60)
    assert probes.probe(G, G, rollout=rollout)["split"] == {"by": "rollout", "train": 40, "test": 20}
    assert probes.probe(G, G)["split"]["by"] == "block"


def test_the_ground_truth_itself_and_a_linear_map_of_it_are_perfect():
    G = _trajectory()
    rng = np.random.default_rng(1)
    M = rng.standard_normal((4, 7))  # an invertible-on-its-image linear map into 7 dims, plus an offset
    for Z in (G, G @ M + 3.0):
        r = probes.probe(Z, G, names=["a", "b", "c", "const"])
        for n in "abc":
            assert r["components"][n]["r2"] > 0.999
        assert r["components"]["const"]["r2"] is None and r["components"]["const"]["gtc"] is None
        assert r["r2"] > 0.999
    r = probes.probe(G, G)
    assert r["gtc"] == pytest.approx(1.0) and r["knn_mse"] < 0.05
    # GTC of a component that appears (scaled, shifted) in Z is exactly 1
    assert probes.gtc(np.c_[rng.standard_normal(200), -5 * G[:, 1] + 2], G)[1] == pytest.approx(1.0)


def test_noise_knows_nothing():
    G = _trajectory()
    r2s, gtcs = [], []
    for seed in range(5):
        Z = np.random.default_rng(10 + seed).standard_normal((len(G), 20))
        r = probes.probe(Z, G)
        r2s.append(r["r2"])
        gtcs.append(r["gtc"])
    assert max(r2s) < 0.1  # held out, CV-chosen ridge: noise predicts no better than the test mean
    assert max(gtcs) < 0.5  # the largest of 20 chance correlations over 200 samples


def test_r2_of_one_component_in_the_representation():
    G = _trajectory()
    Z = np.c_[G[:, 0], np.random.default_rng(3).standard_normal(len(G))]
    r = probes.probe(Z, G, names=["a", "b", "c", "const"])
    assert r["components"]["a"]["r2"] > 0.99
    assert r["components"]["b"]["r2"] < 0.2
    # overall = the mean over the non-constant components
    assert r["r2"] == pytest.approx(np.mean([r["components"][n]["r2"] for n in "abc"]))


def test_knn_mse_definition():
    rng = np.random.default_rng(0)
    G = rng.standard_normal((50, 3))
    assert probes.knn_mse(G, G, k=5) == pytest.approx(
        np.mean([np.sort(np.sum((G - G[i]) ** 2, 1))[1:6].mean() for i in range(50)]))
    # identical sets: every state's nearest neighbours (duplicates of it) have its ground truth
    Z2 = np.repeat(rng.standard_normal((10, 4)), 6, axis=0)
    G2 = np.repeat(rng.standard_normal((10, 2)), 6, axis=0)
    assert probes.knn_mse(Z2, G2, k=5) == 0.0
    # a representation that scrambles the states does worse than the ground truth
    assert probes.knn_mse(rng.standard_normal((50, 3)), G) > probes.knn_mse(G, G)
    with pytest.raises(ValueError, match="1 <= k < N"):
        probes.knn_mse(G, G, k=50)


def test_results_are_json_ready_and_flatten_to_scalars():
    import json

    G = _trajectory(100)
    r = probes.probe(G[:, :2], G, names=["a", "b", "c", "const"])
    json.dumps(r, allow_nan=False)
    s = probes.scalars(r)
    assert {"probe/r2", "probe/gtc", "probe/knn_mse", "probe/r2/a", "probe/gtc/c"} <= set(s)
    assert "probe/r2/const" not in s and all(math.isfinite(v) for v in s.values())
    text = probes.table({"z": r, "truth": probes.probe(G, G, names=["a", "b", "c", "const"])})
    assert text.count("\n") == 3 and "R^2 const" in text


def test_bad_inputs_are_refused():
    G = _trajectory(100)
    with pytest.raises(ValueError, match="100 states, ground truth 99"):
        probes.probe(G, G[:99])
    with pytest.raises(ValueError, match="NaN"):
        probes.probe(np.full_like(G, np.nan), G)
    with pytest.raises(ValueError, match="component names"):
        probes.probe(G, G, names=["a"])


def test_table4_reports_the_probes_next_to_the_sac_scores(tmp_path):
    """scripts/table4.py: each transfer run of a pretrained representation gets its SRL run's probe at the epoch it
    used (probes.json, else the trainer's metrics.jsonl), and per env the Spearman correlation with the score."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("table4", os.path.join(os.path.dirname(__file__), "..", "scripts",
                                                                         "table4.py"))
    table4 = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(table4)
    results = []
    for i, r2 in enumerate([0.1, 0.3, 0.2]):
        d = tmp_path / f"srl{i}"
        d.mkdir()
        (d / "config.json").write_text(json.dumps({"algo": {"name": "xsrl", "epoch_steps": 64},
                                                   "env": {"name": "pendulum"}}))
        rows = [{"step": 64, "probe/r2": r2 - 0.05, "probe/gtc": 0.5, "probe/knn_mse": 3.0},
                {"step": 128, "probe/r2": r2, "probe/gtc": 0.6, "probe/knn_mse": 2.0}]
        (d / "metrics.jsonl").write_text("".join(json.dumps(m) + "\n" for m in rows))
        results.append({"env": "pendulum", "label": "XSRL", "seed": 0, "dir": str(tmp_path / f"t{i}"),
                        "final_score_normalised": r2 * 2, "repr_meta": {"run_dir": str(d), "epoch": 2}})
    (tmp_path / "srl0" / "probes.json").write_text(json.dumps(
        {"epoch": 2, "representations": {"XSRL": {"r2": 0.1, "gtc": 0.7, "knn_mse": 1.0}}}))
    pv = table4.probes_vs_scores(results)
    assert [x["probe"]["source"] for x in pv["rows"]] == ["probes.json", "metrics.jsonl", "metrics.jsonl"]
    assert [x["probe"]["r2"] for x in pv["rows"]] == [0.1, 0.3, 0.2] and pv["rows"][0]["probe"]["gtc"] == 0.7
    assert pv["correlation"]["pendulum"] == {"n": 3, "spearman_r2_score": pytest.approx(1.0)}
    text = table4.probes_markdown(pv)
    assert "| pendulum | XSRL | srl1 (2) | 0.300 | 0.600 | 2.000 | 0 | 0.600 |" in text
    # an epoch that was neither probed nor saved in probes.json has no probe (without --compute-probes)
    results[1]["repr_meta"]["epoch"] = 7
    assert table4.probes_vs_scores(results)["rows"][1]["probe"] is None


# ------------------------------------------------------------------------------------- the learning test (CPU)
TESTSETS = os.environ["XSRL_TEST_TESTSETS"]  # conftest.py: one per test session
MARGIN_UNTRAINED = 0.04


@pytest.fixture(scope="module")
def learned(quick_run, tmp_path_factory):
    """The learning test's XSRL run on the pendulum: the quick preset's first epochs through the training CLI
    (conftest.py's run, shared with the CLI smoke test), copied here (the evaluation writes into it); its config."""
    run_dir = str(tmp_path_factory.mktemp("learn") / "pendulum_xsrl_s0")
    shutil.copytree(quick_run, run_dir)
    cfg = json.load(open(os.path.join(run_dir, "config.json")))
    assert cfg["max_epochs"] == 2  # the margin below was measured after epoch 2
    return run_dir, cfg


@pytest.mark.slow
def test_evaluate_prints_and_writes_the_probes_of_a_run(learned):
    """``evaluate`` on the learned run: probes.json with the run's state, the untrained phi and the references; the
    ground truth is the ceiling; the state's row is the trainer's last per-epoch probe."""
    from xsrl_jax.cli import evaluate
    from xsrl_jax.training.runlog import read_metrics

    run_dir, cfg = learned
    out = evaluate.evaluate_run(run_dir)
    rep = json.load(open(os.path.join(run_dir, "probes.json")))
    assert list(rep["representations"]) == ["XSRL", "untrained phi", "random network", "ground truth", "open-loop"]
    assert rep["split"]["by"] == "rollout" and rep["components"] == list(envs_mjx.offers("pendulum").ground_truth)
    truth = rep["representations"]["ground truth"]
    assert truth["r2"] > 0.999 and truth["gtc"] == pytest.approx(1.0)
    last = [m for m in read_metrics(run_dir) if "probe/r2" in m][-1]
    assert rep["representations"]["XSRL"]["r2"] == pytest.approx(last["probe/r2"], abs=1e-6)
    assert set(probes.scalars(rep["representations"]["XSRL"])) <= set(last)
    assert out["epoch"] == cfg["max_epochs"] and os.path.exists(os.path.join(run_dir, "eval.json"))


@pytest.mark.slow
def test_xsrl_state_learns_what_its_untrained_phi_does_not_know(learned):
    """The learning test: 2 epochs of the quick preset on the pendulum (4 agents, 512 steps; conftest.py's run of the
    training CLI, which the CLI smoke test reads too) and XSRL's state's probe R^2 beats that of the same run's
    untrained phi by MARGIN_UNTRAINED.

    Measured on the pendulum's default dynamics (PyBullet's link damping and hard limits), probe R^2 of the trained
    state after epochs 1..4 against the untrained phi of the seed: seed 0: 0.275 0.302 0.293 0.320 (untrained
    0.182); after epoch 1 (the same configuration trained as a population): seed 0 0.274, seed 1 0.274 (untrained
    0.202), seed 2 0.264 (untrained 0.178). Trained minus untrained: 0.120 after epoch 2 (seed 0), 0.092, 0.072,
    0.086 after epoch 1; the margin is about half the smallest.

    Not asserted, because it does not hold at this scale: beating a random network (alpha's architecture, frozen
    random weights, transfer's ``random_network``): its probe R^2 is 0.369, 0.258, 0.247 for keys 0, 1, 2, so seed
    0's trained state is 0.05 below that of key 0 after 4 epochs. The random network's code sees the current stacked
    frames, which show the pole; XSRL's state after 1,024 steps has learnt the background (next-frame error
    131 -> 103) and only a little more of the state than its initial phi."""
    from xsrl_jax.cli import evaluate
    from xsrl_jax.training import train_xsrl as train
    from xsrl_jax.algos import xsrl
    from xsrl_jax.training.runlog import read_metrics

    run_dir, cfg = learned
    curve = [m["probe/r2"] for m in read_metrics(run_dir) if "probe/r2" in m]
    assert len(curve) == cfg["max_epochs"] and all(math.isfinite(v) for v in curve)
    xcfg = runs.algo_config(cfg["algo"], int(cfg["num_envs"]))
    progs = train.programs(cfg["env"], xcfg)
    spec = xsrl.Spec(progs.venv.config.n_stack, progs.venv.action_size, progs.venv.config.image_size)
    ps = evaluate.load_or_make_probeset("pendulum", TESTSETS)
    untrained = evaluate.probe_xsrl(xcfg, spec, progs.learner(jax.random.PRNGKey(int(cfg["seed"])))[0].phi, ps)
    assert curve[-1] > untrained["r2"] + MARGIN_UNTRAINED, (curve, untrained["r2"])



@pytest.mark.slow  # the pendulum probe set: 6 test sets to make, unless the learning test made them
def test_the_maze_probe_set_cannot_tell_position_from_time():
    """Why the maze has no position learning test: its probe set is the one expert path through the U (the test
    trajectory; the script always starts at the fixed start), so position is a smooth function of time there and a
    representation that knows only the decision index predicts the held-out position (x, y) almost perfectly. A
    recurrent state that merely drifts with time does as well: XSRL's untrained phi (seeds 0, 1, 2) has position
    R^2 0.92, 0.87, 0.81, above what the quick preset's 4 epochs leave (seed 0: 0.45 0.59 0.58 0.49 after epochs
    1..4) and above a random network on the frames (0.52, 0.45, 0.66). On the pendulum's probe set (6 rollouts from
    random starts, split by rollout) the same clock knows nothing. A maze position test needs rollouts from several
    starts (held out by rollout)."""
    from xsrl_jax.cli import evaluate

    maze = evaluate.load_or_make_probeset("maze", TESTSETS)
    assert maze["measures"].shape[0] == 1  # one trajectory: the probe splits it into blocks
    G = maze["measures"][0].astype(np.float64)
    for seed in range(3):
        r = probes.probe(probes.clock_features(len(G), 1, seed), G, evaluate.measure_names(maze))
        assert min(r["components"]["x"]["r2"], r["components"]["y"]["r2"]) > 0.99, r["components"]
    pend = evaluate.load_or_make_probeset("pendulum", TESTSETS)
    R, n = pend["measures"].shape[:2]
    r = probes.probe(probes.clock_features(n, R, 0), pend["measures"].reshape(R * n, -1), evaluate.measure_names(pend),
                     rollout=np.repeat(np.arange(R), n))
    assert r["r2"] < 0.05, r["components"]
