"""The paper's Figure 6: training steps until any agent reaches the other end of the maze, XSRL against its
ablations, with and without the distractor.

    python scripts/figure6.py --seeds 0 1 2 --max-steps 40960 --out runs/figure6            # GPU: real budget
    python scripts/figure6.py --seeds 0 1 --num-envs 4 --max-steps 512 --epoch-steps 256 \
        --out runs/figure6_cpu                                                                # CPU: a short run

Each (algo, distractor, seed) is one ``xsrl_jax.train`` run on the maze's JAX twin with the original's
``--evalExplor`` settings (episodes of 469..500 steps, stop once an agent crosses the end line, spec 1.8) and a
step budget; a run that never gets there counts as censored at the budget (drawn hollow; the mean then is a lower
bound). The seeds of one (algo, distractor) group train as one population (``xsrl_jax.train seeds=[...]``, one
vmapped program, each member stopping on its own). A finished run is not run again (its ``summary.json`` is read)
and a cut one continues from its checkpoint, so the script resumes where it was cut.
Writes ``figure6.json`` (every run, per-group mean and bootstrap 95 % confidence interval of the mean) and
``figure6.png``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np

ALGOS = ("xsrl", "xsrl_maxent", "xsrl_random")
LABELS = {"xsrl": "XSRL", "xsrl_maxent": "XSRL-MaxEnt", "xsrl_random": "XSRL-random"}


def bootstrap_ci(x: np.ndarray, n: int = 10000, seed: int = 0, level: float = 0.95) -> tuple[float, float]:
    """Percentile bootstrap confidence interval of the mean."""
    x = np.asarray(x, np.float64)
    if len(x) < 2:
        return float(x.mean()), float(x.mean())
    rng = np.random.default_rng(seed)
    means = x[rng.integers(0, len(x), (n, len(x)))].mean(1)
    lo, hi = np.quantile(means, [(1 - level) / 2, (1 + level) / 2])
    return float(lo), float(hi)


def tag_of(algo: str, distractor: bool, seed) -> str:
    return f"{algo}_{'distractor' if distractor else 'plain'}_s{seed}"


def overrides_of(out: str, algo: str, distractor: bool, seeds: list[int], args) -> list[str]:
    """The ``xsrl_jax.train`` overrides of one group's seeds: one population (``seeds=[...]``), each member in
    ``OUT/<algo>_<plain|distractor>_s<seed>``."""
    ov = ["env=maze", f"algos=[{algo}]", f"seeds=[{','.join(map(str, seeds))}]", f"num_envs={args.num_envs}",
          f"run_dir={os.path.join(out, tag_of(algo, distractor, '{seed}'))}", f"max_steps={args.max_steps}",
          "stop_at_end=true", f"+env.options.srl_horizon={500 - 31}", "early_stopping.enabled=false", "video_every=0",
          f"visit_every={args.visit_every}", f"recon_every={args.visit_every}", "progress=false",
          f"eval_every={args.eval_every}", f"testset_dir={os.path.join(out, 'testsets')}",
          "resume=auto"]  # continue a cut member, start one that has no checkpoint yet
    if distractor:
        ov.append("+env.options.distractor=true")
    if args.epoch_steps:
        ov += [f"algo.epoch_steps={args.epoch_steps}", f"algo.min_pi_update={min(512, args.epoch_steps)}",
               f"algo.pi_batch_size={max(args.num_envs // 2, min(128, args.num_envs * 4))}"]
    return ov


def run_group(out: str, algo: str, distractor: bool, args) -> list[dict]:
    """The group's rows; its seeds without a ``summary.json`` train first, as one population process."""
    todo = [s for s in args.seeds if not os.path.exists(os.path.join(out, tag_of(algo, distractor, s), "summary.json"))]
    wall = None
    if todo:
        cmd = [sys.executable, "-m", "xsrl_jax.train", *overrides_of(out, algo, distractor, todo, args)]
        print(" ".join(cmd), flush=True)
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True)
        wall = time.perf_counter() - t0
    rows = []
    for seed in args.seeds:
        run_dir = os.path.join(out, tag_of(algo, distractor, seed))
        with open(os.path.join(run_dir, "summary.json")) as f:
            summary = json.load(f)
        det = summary.get("end_detection")
        rows.append({"algo": algo, "distractor": distractor, "seed": seed, "run_dir": run_dir,
                     "reached": det is not None, "steps": det["gradients"] if det else int(summary["steps"]),
                     "budget": int(args.max_steps), "population_wall_s": wall if seed in todo else None,
                     "population_members": len(todo) if seed in todo else None})
    return rows


def summarise(rows: list[dict]) -> list[dict]:
    groups = []
    for distractor in (False, True):
        for algo in ALGOS:
            r = [x for x in rows if x["algo"] == algo and x["distractor"] == distractor]
            if not r:
                continue
            steps = np.array([x["steps"] for x in r], np.float64)
            lo, hi = bootstrap_ci(steps)
            groups.append({"algo": algo, "distractor": distractor, "runs": len(r),
                           "reached": int(sum(x["reached"] for x in r)), "mean_steps": float(steps.mean()),
                           "ci95": [lo, hi], "mean_is_lower_bound": not all(x["reached"] for x in r)})
    return groups


def plot(rows: list[dict], groups: list[dict], path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6), sharey=True)
    for ax, distractor in zip(axes, (False, True)):
        for i, algo in enumerate(ALGOS):
            g = [x for x in groups if x["algo"] == algo and x["distractor"] == distractor]
            if not g:
                continue
            g = g[0]
            ax.bar(i, g["mean_steps"], color=f"C{i}", alpha=0.6)
            ax.errorbar(i, g["mean_steps"], yerr=[[g["mean_steps"] - g["ci95"][0]], [g["ci95"][1] - g["mean_steps"]]],
                        color="k", capsize=4)
            pts = [x for x in rows if x["algo"] == algo and x["distractor"] == distractor]
            jitter = np.linspace(-0.15, 0.15, len(pts)) if len(pts) > 1 else [0.0]
            for j, x in zip(jitter, pts):
                ax.scatter(i + j, x["steps"], s=18, color="k", facecolors="k" if x["reached"] else "none", zorder=3)
        ax.set_xticks(range(len(ALGOS)), [LABELS[a] for a in ALGOS])
        ax.set_title("with distractor" if distractor else "without distractor")
        ax.set_ylabel("training steps to reach the end")
    fig.suptitle("Maze exploration (Figure 6): mean, bootstrap 95% CI; hollow = not reached within the budget",
                 fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    from envs_mjx import xla_flags

    xla_flags.apply()  # the project's XLA flags (envs_mjx/xla_flags.py), before JAX's backend starts
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--algos", nargs="+", default=list(ALGOS), choices=ALGOS)
    p.add_argument("--distractor", choices=["both", "off", "on"], default="both")
    p.add_argument("--num-envs", type=int, default=32)
    p.add_argument("--max-steps", type=int, default=40960, help="step budget per run (training steps)")
    p.add_argument("--epoch-steps", type=int, default=0, help="shorter epochs for short runs (0: the original 2048)")
    p.add_argument("--visit-every", type=int, default=5)
    p.add_argument("--eval-every", type=int, default=0)
    p.add_argument("--out", default="runs/figure6")
    args = p.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    dis = {"both": (False, True), "off": (False,), "on": (True,)}[args.distractor]
    import jax

    dev = jax.devices()[0]
    meta = {"command": " ".join(["python", "scripts/figure6.py"] + (sys.argv[1:] if argv is None else list(argv))),
            "device": f"{dev.platform}:{getattr(dev, 'device_kind', '')}", "jax": jax.__version__,
            "num_envs": args.num_envs, "max_steps": args.max_steps}
    rows, groups = [], []
    for d in dis:
        for algo in args.algos:
            rows += run_group(args.out, algo, d, args)
            for r in rows[-len(args.seeds):]:
                print(json.dumps(r), flush=True)
            groups = summarise(rows)  # written after every group: a cut job keeps what it finished
            with open(os.path.join(args.out, "figure6.json"), "w") as f:
                json.dump({"meta": meta, "groups": groups, "runs": rows}, f, indent=1)
            plot(rows, groups, os.path.join(args.out, "figure6.png"))
    for g in groups:
        print(f"{LABELS[g['algo']]:12s} distractor={g['distractor']!s:5s} reached {g['reached']}/{g['runs']}  "
              f"steps {g['mean_steps']:9.0f}  CI95 [{g['ci95'][0]:.0f}, {g['ci95'][1]:.0f}]"
              + ("  (lower bound)" if g["mean_is_lower_bound"] else ""))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
