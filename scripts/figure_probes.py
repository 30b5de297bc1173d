"""Probe R^2 and test-set prediction error against training steps: XSRL, XSRL-random and RAE, seeds and bands.

    python scripts/figure_probes.py --out docs/figures --envs pendulum maze --seeds 0 1 --epochs 4

Trains every (env, method, seed) at a small scale (``--num-envs`` agents, ``--epoch-steps`` steps per epoch,
``--epochs`` epochs; the defaults are the quick preset's and fit a CPU) one after another (``--population``: the
XSRL runs of an env as one ``xsrl_jax.populations.xsrl`` program), or reuses the finished runs under ``--runs``
(``--train-only``: train and stop, so that several processes can share the runs; ``--reuse-only``: train nothing,
plot the epochs the runs there have probed). The trainers log the probes of their representation every epoch
(``probe/r2`` in ``metrics.jsonl``, see ``xsrl_jax.eval.probes``). Plots, per env, the held-out ridge R^2 of the
representation on the env's probe set (top; the maze: the mean R^2 of the position x, y, see ``SHOWN``) and the
test-set prediction error (bottom: XSRL's next-frame error, RAE's reconstruction error, per-image SSE / n_stack)
against training steps: each seed (thin), the mean over seeds and its 95 % confidence band (Student t over seeds),
with the probe of a random network, of the untrained phi (XSRL's seeds) and of time alone (random Fourier features
of the decision index) as horizontal lines. Writes ``probes_curves.png`` and ``probes_curves.json`` (every curve,
every probe scalar per epoch, the references and the wall time of each run) into ``--out``.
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
# the ground-truth components whose mean R^2 the figure shows (others: the overall R^2 of every component): the
# maze's position (its heading theta mod 2 pi jumps at 0 = 2 pi, no linear read-out of it is expected)
SHOWN = {"maze": ("x", "y")}


def shown_r2(env: str, probe: dict) -> float:
    """The R^2 the figure shows, from probe scalars (``probe/r2``, ``probe/r2/<component>``)."""
    names = SHOWN.get(env)
    return probe["probe/r2"] if names is None else float(np.mean([probe[f"probe/r2/{n}"] for n in names]))


def r2_label(env: str) -> str:
    names = SHOWN.get(env)
    return "probe R^2" if names is None else f"probe R^2 of {', '.join(names)}"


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
        from xsrl_jax.cli import resolvers

        resolvers.register_rae()
        return _compose("xsrl_jax.conf_transfer", "rae", common + [f"rae.epoch_steps={args.epoch_steps}"])
    return _compose("xsrl_jax.conf", "config", common + [
        f"algo={method}", f"algo.epoch_steps={args.epoch_steps}", f"algo.min_pi_update={args.epoch_steps // 2}",
        f"algo.pi_batch_size={4 * args.num_envs}", "video_every=0"])


def finished(cfg: dict) -> bool:
    """A run with summary.json or ``max_epochs`` probed epochs (reused)."""
    from xsrl_jax.training.runlog import read_metrics

    return os.path.exists(os.path.join(cfg["run_dir"], "summary.json")) or (
        os.path.exists(os.path.join(cfg["run_dir"], "metrics.jsonl"))
        and sum("probe/r2" in m for m in read_metrics(cfg["run_dir"])) >= int(cfg["max_epochs"]))


def run_wall(run_dir: str) -> float | None:
    """A finished run's wall time: from its config.json (written as it starts) to its summary.json."""
    paths = [os.path.join(run_dir, f) for f in ("config.json", "summary.json")]
    return os.path.getmtime(paths[1]) - os.path.getmtime(paths[0]) if all(map(os.path.exists, paths)) else None


def train_all(jobs: list[tuple[str, dict]], as_population: bool = False) -> dict[str, float]:
    """Trains the unfinished runs of ``jobs`` ((method, config) of one env) one after another, or with
    ``as_population`` the XSRL ones (both methods, every seed) as one population (``xsrl_jax.populations.xsrl``, one
    program per structure; on a CPU it is not faster per run than solo runs). Returns the wall time in seconds of
    each part trained (none: all reused)."""
    from xsrl_jax.training import train_rae
    from xsrl_jax.populations import xsrl as population
    from xsrl_jax.training import train_xsrl as train

    todo = [(m, c) for m, c in jobs if not finished(c)]
    wall = {}
    if as_population and any(m != "rae" for m, _ in todo):
        xs = [c for m, c in todo if m != "rae"]
        t0 = time.perf_counter()
        population.run(xs)
        wall[f"xsrl population ({len(xs)} members)"] = time.perf_counter() - t0
        todo = [(m, c) for m, c in todo if m == "rae"]
    for m, c in todo:
        t0 = time.perf_counter()
        (train_rae.run if m == "rae" else train.run)(c)
        wall[os.path.basename(c["run_dir"])] = time.perf_counter() - t0
    return wall


def references(env: str, args, seeds: list[int], num_envs: int) -> dict:
    """The probe R^2 (:func:`shown_r2`) of a random network (one per seed), of XSRL's untrained phi (one per seed)
    and of time alone (``xsrl_jax.eval.probes.clock_features``, one per seed); under ``<name> probe`` all the probe
    scalars of the first two."""
    import jax

    from xsrl_jax.cli import evaluate
    from xsrl_jax.eval import probes
    from xsrl_jax.training import runs
    from xsrl_jax.training import train_xsrl as train
    from xsrl_jax.algos import xsrl

    cfg = run_config("xsrl", env, 0, args, "/nonexistent")
    xcfg = runs.algo_config(cfg["algo"], num_envs)
    progs = train.programs(cfg["env"], xcfg)
    spec = xsrl.Spec(progs.venv.config.n_stack, progs.venv.action_size, progs.venv.config.image_size)
    ts = evaluate.load_or_make_probeset(env, args.testsets, dict(cfg["env"].get("options") or {}))
    out = {"random network": [], "untrained phi": []}
    for s in seeds:
        key = jax.random.PRNGKey(s)
        for name, r in (("random network", evaluate.probe_references(ts, progs.venv, xcfg.state_dim,
                                                                     key=key)["random network"]),
                        ("untrained phi", evaluate.probe_xsrl(xcfg, spec, progs.learner(key)[0].phi, ts))):
            out[name].append(shown_r2(env, probes.scalars(r)))
            out.setdefault(f"{name} probe", []).append(probes.scalars(r))
        R, n = ts["measures"].shape[:2]  # what time alone explains: a smooth function of the decision index
        r = probes.probe(probes.clock_features(n, R, s), ts["measures"].reshape(R * n, -1),
                         evaluate.measure_names(ts), rollout=np.repeat(np.arange(R), n))
        out.setdefault("time only", []).append(shown_r2(env, probes.scalars(r)))
    return out


def cached_references(env: str, args) -> dict:
    """:func:`references`, kept in ``--runs`` (``references_<env>_s<seeds>.json``) and reused."""
    path = os.path.join(args.runs, f"references_{env}_s{'_'.join(map(str, args.seeds))}.json")
    if os.path.exists(path):
        with open(path) as f:
            return json.load(f)
    out = references(env, args, args.seeds, args.num_envs)
    os.makedirs(args.runs, exist_ok=True)
    with open(path, "w") as f:
        json.dump(out, f, indent=1)
    return out


def band(ys: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean over seeds (axis 0, NaN-padded) and its 95 % Student-t confidence band (none where one seed)."""
    from scipy import stats

    k = np.isfinite(ys).sum(0)  # the seeds that reached each step (NaN: a run that stopped earlier)
    m = np.nanmean(ys, 0)
    sd = np.array([np.nanstd(c, ddof=1) if n > 1 else 0.0 for c, n in zip(ys.T, k)])
    h = np.where(k > 1, stats.t.ppf(0.975, np.maximum(k - 1, 1)) * sd / np.sqrt(np.maximum(k, 1)), 0.0)
    return m, m - h, m + h


def plot(report: dict, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    envs = report["envs"]
    fig, axes = plt.subplots(2, len(envs), figsize=(5 * len(envs), 6.4), squeeze=False)
    for j, env in enumerate(envs):
        seen = ([], [])  # the seeds' values: the axes' limits (a 95 % t-band over 2 seeds is wide)
        for method, label in METHODS.items():
            runs = [r for r in report["runs"] if r["env"] == env and r["method"] == method and r["curve"]]
            if not runs:
                continue
            n = max(len(r["curve"]) for r in runs)
            steps = np.array([p[0] for p in max((r["curve"] for r in runs), key=len)])
            for i, key in enumerate(("r2", "error")):
                ys = np.full((len(runs), n), np.nan)
                for r, y in zip(runs, ys):
                    y[:len(r["curve"])] = [np.nan if p[1 + i] is None else p[1 + i] for p in r["curve"]]
                m, lo, hi = band(ys)
                line, = axes[i, j].plot(steps, m, marker="o", ms=3, label=f"{label} ({len(runs)} seeds)")
                axes[i, j].fill_between(steps, lo, hi, alpha=0.15, color=line.get_color())
                for y in ys:  # each seed, thin
                    axes[i, j].plot(steps, y, color=line.get_color(), lw=0.6, alpha=0.6)
                seen[i].append(ys)
        for name, style in (("random network", ":"), ("untrained phi", "--"), ("time only", "-.")):
            v = report["references"][env].get(name)
            if v is None:
                continue
            axes[0, j].axhline(float(np.mean(v)), color="grey", ls=style, lw=1, label=f"{name} (mean of {len(v)})")
        for i, vals in enumerate(seen):
            if vals:
                v = np.concatenate([x.ravel() for x in vals])
                v = v[np.isfinite(v)]
                lo, hi = (min(v.min(), 0.0), 1.05) if i == 0 else (v.min(), v.max())
                pad = 0.1 * (hi - lo)
                axes[i, j].set_ylim(max(lo - pad, -0.5) if i == 0 else lo - pad, hi if i == 0 else hi + pad)
        axes[0, j].set_title(f"{env}: {r2_label(env)} (ridge, held out)")
        axes[1, j].set_title(f"{env}: test-set prediction error")
        axes[1, j].set_xlabel("training steps")
        axes[1, j].set_ylabel("SSE / n_stack")  # XSRL: the next frame; RAE: the same frame
        axes[0, j].set_ylabel("R^2")
        axes[0, j].legend(fontsize=7)
        axes[1, j].legend(fontsize=7)
    fig.suptitle(f"{report['num_envs']} agents, {report['epoch_steps']}-step epochs; mean over seeds (thin: each "
                 "seed; band: 95 % t-interval, clipped)")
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
    ap.add_argument("--epochs", type=int, default=4)
    ap.add_argument("--population", action="store_true", help="train the XSRL runs of an env as one population")
    ap.add_argument("--train-only", action="store_true", help="train (or reuse) the runs, then stop")
    ap.add_argument("--reuse-only", action="store_true",
                    help="train nothing: plot the runs there are, finished or not (their probed epochs)")
    args = ap.parse_args(argv)
    from xsrl_jax.training import compile_cache
    from xsrl_jax.training.runlog import read_metrics

    compile_cache.enable(os.environ.get("JAX_COMPILATION_CACHE_DIR", "~/.cache/xsrl_jax/jax"))
    report = {"envs": args.envs, "num_envs": args.num_envs, "epoch_steps": args.epoch_steps, "epochs": args.epochs,
              "seeds": args.seeds, "runs": [], "references": {}}
    t_all = time.perf_counter()
    for env in args.envs:
        jobs = [(method, run_config(method, env, seed, args, os.path.join(args.runs, f"{env}_{method}_s{seed}")))
                for method in args.methods for seed in args.seeds]
        if args.reuse_only:  # every run with a probed epoch, finished or not
            jobs = [(m, c) for m, c in jobs if os.path.exists(os.path.join(c["run_dir"], "metrics.jsonl"))]
        else:
            wall = train_all(jobs, args.population)
            report.setdefault("train_wall_s", {})[env] = wall
            print(f"{env}: training wall time {wall or 'none (all reused)'}", flush=True)
        if args.train_only:
            continue
        for method, cfg in jobs:
            rows = [m for m in read_metrics(cfg["run_dir"]) if "probe/r2" in m]
            rows = rows[:args.epochs]
            curve = [(m["step"], shown_r2(env, m), m.get(ERROR_KEY[method])) for m in rows]
            report["runs"].append({"env": env, "method": method, "seed": cfg["seed"], "run_dir": cfg["run_dir"],
                                   "wall_s": run_wall(cfg["run_dir"]), "curve": curve,
                                   "probes": [{k: v for k, v in m.items() if k.startswith("probe/")} for m in rows]})
            print(f"{env} {method} seed {cfg['seed']}: {len(curve)} epochs, "
                  f"final probe R^2 {curve[-1][1] if curve else None}", flush=True)
        if not args.train_only:
            report["references"][env] = cached_references(env, args)
    if args.train_only:
        return report
    report["wall_s"] = time.perf_counter() - t_all
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "probes_curves.json"), "w") as f:
        json.dump(report, f, indent=1)
    plot(report, os.path.join(args.out, "probes_curves.png"))
    return report


if __name__ == "__main__":
    main(sys.argv[1:])
