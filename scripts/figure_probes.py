"""Probe R^2 and test-set prediction error against training steps: XSRL, XSRL-random and RAE, seeds and bands.

    python scripts/figure_probes.py --out docs/figures --envs pendulum maze --seeds 0 1 2 --epochs 6

Trains every (env, method, seed) in this process at a small scale (``--num-envs`` agents, ``--epoch-steps`` steps per
epoch, ``--epochs`` epochs; the defaults fit a CPU), or reuses the finished runs under ``--runs``; the trainers log
the probes of their representation every epoch (``probe/r2`` in ``metrics.jsonl``, see ``xsrl_jax.probes``).
Plots, per env, the held-out ridge R^2 of the representation on the env's test set (top) and the test-set
prediction error (bottom: XSRL's next-frame error, RAE's reconstruction error, per-image SSE / n_stack) against
training steps: the mean over seeds and its 95 % confidence band (Student t over seeds), with the probe of a random
network and of the untrained phi at step 0 (XSRL's seeds). Writes ``probes_curves.png`` and ``probes_curves.json``
(every curve and the wall time of each run) into ``--out``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

METHODS = {"xsrl": "XSRL", "xsrl_random": "XSRL-random", "rae": "RAE"}
ERROR_KEY = {"xsrl": "test/next_frame_error", "xsrl_random": "test/next_frame_error",
             "rae": "test/reconstruction_error"}


def _compose(module: str, name: str, overrides: list[str]) -> dict:
    from hydra import compose, initialize_config_module
    from omegaconf import OmegaConf

    with initialize_config_module(module, version_base="1.3"):
        return OmegaConf.to_container(compose(name, overrides=overrides), resolve=True)


def run_config(method: str, env: str, seed: int, args, run_dir: str) -> dict:
    common = [f"env={env}", f"seed={seed}", f"run_dir={run_dir}", f"testset_dir={args.testsets}",
              f"num_envs={args.num_envs}", f"max_epochs={args.epochs}", "early_stopping.enabled=false",
              "progress=false", "tensorboard=false", "recon_every=0", "eval_every=1", "probe_every=1"]
    if method == "rae":
        from xsrl_jax import rae

        rae.register_resolvers()
        return _compose("xsrl_jax.conf_transfer", "rae", common + [f"rae.epoch_steps={args.epoch_steps}"])
    return _compose("xsrl_jax.conf", "config", common + [
        f"algo={method}", f"algo.epoch_steps={args.epoch_steps}", f"algo.min_pi_update={args.epoch_steps // 2}",
        f"algo.pi_batch_size={4 * args.num_envs}", "video_every=0"])


def train_one(method: str, cfg: dict) -> float:
    """Trains (or reuses a run with summary.json or ``max_epochs`` probed epochs); returns its wall time in seconds
    (None if reused)."""
    from xsrl_jax import rae, train
    from xsrl_jax.logging import read_metrics

    done = os.path.exists(os.path.join(cfg["run_dir"], "summary.json")) or (
        os.path.exists(os.path.join(cfg["run_dir"], "metrics.jsonl"))
        and sum("probe/r2" in m for m in read_metrics(cfg["run_dir"])) >= int(cfg["max_epochs"]))
    if done:
        return None

    t0 = time.perf_counter()
    (rae.run if method == "rae" else train.run)(cfg)
    return time.perf_counter() - t0


def references(env: str, args, seeds: list[int], num_envs: int) -> dict:
    """The probe R^2 of a random network (one per seed) and of XSRL's untrained phi (one per seed)."""
    import jax

    from xsrl_jax import evaluate, runs, train, xsrl

    cfg = run_config("xsrl", env, 0, args, "/nonexistent")
    xcfg = runs.algo_config(cfg["algo"], num_envs)
    progs = train.programs(cfg["env"], xcfg)
    spec = xsrl.Spec(progs.venv.config.n_stack, progs.venv.action_size, progs.venv.config.image_size)
    ts = evaluate.load_or_make_probeset(env, args.testsets, dict(cfg["env"].get("options") or {}))
    rand, untrained = [], []
    for s in seeds:
        key = jax.random.PRNGKey(s)
        rand.append(evaluate.probe_references(ts, progs.venv, xcfg.state_dim, key=key)["random network"]["r2"])
        untrained.append(evaluate.probe_xsrl(xcfg, spec, progs.learner(key)[0].phi, ts)["r2"])
    return {"random network": rand, "untrained phi": untrained}


def band(ys: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean over seeds (axis 0) and its 95 % Student-t confidence band."""
    from scipy import stats

    m = ys.mean(0)
    if ys.shape[0] < 2:
        return m, m, m
    h = stats.t.ppf(0.975, ys.shape[0] - 1) * ys.std(0, ddof=1) / np.sqrt(ys.shape[0])
    return m, m - h, m + h


def plot(report: dict, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    envs = report["envs"]
    fig, axes = plt.subplots(2, len(envs), figsize=(5 * len(envs), 6.4), squeeze=False)
    for j, env in enumerate(envs):
        for method, label in METHODS.items():
            runs = [r for r in report["runs"] if r["env"] == env and r["method"] == method and r["curve"]]
            if not runs:
                continue
            n = min(len(r["curve"]) for r in runs)
            steps = np.array([p[0] for p in runs[0]["curve"][:n]])
            for i, key in enumerate(("r2", "error")):
                ys = np.array([[p[1 + i] for p in r["curve"][:n]] for r in runs], np.float64)
                m, lo, hi = band(ys)
                line, = axes[i, j].plot(steps, m, marker="o", ms=3, label=f"{label} ({len(runs)})")
                axes[i, j].fill_between(steps, lo, hi, alpha=0.2, color=line.get_color())
        for name, style in (("random network", ":"), ("untrained phi", "--")):
            v = report["references"][env][name]
            axes[0, j].axhline(float(np.mean(v)), color="grey", ls=style, lw=1, label=f"{name} (mean of {len(v)})")
        axes[0, j].set_title(f"{env}: probe R^2 (ridge, held out)")
        axes[1, j].set_title(f"{env}: test-set prediction error")
        axes[1, j].set_xlabel("training steps")
        axes[1, j].set_ylabel("SSE / n_stack")  # XSRL: the next frame; RAE: the same frame
        axes[0, j].set_ylabel("R^2")
        axes[0, j].legend(fontsize=7)
        axes[1, j].legend(fontsize=7)
    fig.suptitle(f"{report['num_envs']} agents, {report['epoch_steps']}-step epochs; mean and 95 % CI over seeds")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", required=True, help="directory of probes_curves.png and probes_curves.json")
    ap.add_argument("--runs", default="runs/figure_probes", help="run directories (finished ones are reused)")
    ap.add_argument("--testsets", default="runs/testsets")
    ap.add_argument("--envs", nargs="+", default=["pendulum", "maze"])
    ap.add_argument("--methods", nargs="+", default=list(METHODS), choices=list(METHODS))
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    ap.add_argument("--num-envs", type=int, default=4)
    ap.add_argument("--epoch-steps", type=int, default=256)
    ap.add_argument("--epochs", type=int, default=6)
    args = ap.parse_args(argv)
    from xsrl_jax import compile_cache
    from xsrl_jax.logging import read_metrics

    compile_cache.enable(os.environ.get("JAX_COMPILATION_CACHE_DIR", "~/.cache/xsrl_jax/jax"))
    report = {"envs": args.envs, "num_envs": args.num_envs, "epoch_steps": args.epoch_steps, "epochs": args.epochs,
              "seeds": args.seeds, "runs": [], "references": {}}
    t_all = time.perf_counter()
    for env in args.envs:
        for method in args.methods:
            for seed in args.seeds:
                run_dir = os.path.join(args.runs, f"{env}_{method}_s{seed}")
                cfg = run_config(method, env, seed, args, run_dir)
                wall = train_one(method, cfg)
                rows = [m for m in read_metrics(run_dir) if "probe/r2" in m]
                curve = [(m["step"], m["probe/r2"], m.get(ERROR_KEY[method])) for m in rows][:args.epochs]
                report["runs"].append({"env": env, "method": method, "seed": seed, "run_dir": run_dir,
                                       "wall_s": wall, "curve": curve})
                print(f"{env} {method} seed {seed}: {len(curve)} epochs, wall {wall and round(wall)} s, "
                      f"final probe R^2 {curve[-1][1] if curve else None}", flush=True)
        report["references"][env] = references(env, args, args.seeds, args.num_envs)
    report["wall_s"] = time.perf_counter() - t_all
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "probes_curves.json"), "w") as f:
        json.dump(report, f, indent=1)
    plot(report, os.path.join(args.out, "probes_curves.png"))
    return report


if __name__ == "__main__":
    main(sys.argv[1:])
