"""Table 4, Figure 7 and Figure 4 of the paper from this project's run directories.

    python scripts/table4.py --runs runs/transfer --srl runs --out runs/table4

- Table 4: the final score of every transfer run (``result.json`` of ``python -m xsrl_jax.transfer``: 100
  deterministic episodes, scored as the original) normalised with the original's constants (spec 6.7), per env and
  representation: mean +- std over runs, and the interquartile mean with a 95 % stratified-bootstrap confidence
  interval (``rliable``).
- Figure 7: the learning curves (normalised evaluation score against gradient steps), mean +- std over runs.
- Figure 4: the test-set prediction error of the SRL runs (XSRL's next-frame error, RAE's reconstruction error,
  both per-image SSE / n_stack) over training, and its final value per method. SRL runs are the directories under
  ``--srl`` holding ``config.json`` and ``summary.json``, plus the runs the transfer results name.
- Probes and transfer: for every transfer run of a pretrained representation (XSRL, RAE), the probes of the
  checkpoint it used (``xsrl_jax.eval.probes``: held-out ridge R^2, GTC, KNN-MSE on the env's test set) next to its SAC
  score, and per env the Spearman rank correlation between the probe R^2 and the score (does the probe predict the
  transfer?). The probes come from the run's ``probes.json`` (``python -m xsrl_jax.evaluate``) for that epoch, else
  from the trainer's per-epoch probe in its ``metrics.jsonl``, else (``--compute-probes``) are computed.

Writes ``table4.md`` (what is printed), ``table4.json`` (with ``probes``), ``fig7_learning_curves.png`` and
``fig4_prediction_error.png`` to ``--out``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import warnings
from collections import defaultdict

import numpy as np

import envs_mjx
from xsrl_jax.training.runlog import read_metrics
from xsrl_jax.transfer.run import LABELS, env_score, normalise_score

ENV_ORDER = ["maze", "pendulum", "cheetah"]
# the paper's Table 4 (normalised final score, mean +- std over its seeds)
PAPER = {"maze": {"XSRL": (0.98, 0.02), "RAE-explor": (0.34, 0.04), "RAE": (0.34, 0.06), "random network": (0.27, 0.1),
                  "ground truth": (0.98, 0.02), "open-loop": (0.04, 0.03)},
         "pendulum": {"XSRL": (1.0, 0.0), "RAE-explor": (0.99, 0.0), "RAE": (0.93, 0.03), "random network": (0.74, 0.02),
                      "ground truth": (1.0, 0.0), "open-loop": (0.0, 0.06)},
         "cheetah": {"XSRL": (0.82, 0.03), "RAE-explor": (0.87, 0.09), "RAE": (0.85, 0.08),
                     "random network": (0.31, 0.05), "ground truth": (1.0, 0.1), "open-loop": (0.0, 0.0)}}
ROW_ORDER = ["XSRL", "XSRL-MaxEnt", "XSRL-random", "RAE", "RAE-explor", "random network", "ground truth",
             "position", "open-loop"]


# ------------------------------------------------------------------------------------------------- collect
def find_results(roots: list[str]) -> list[dict]:
    out = []
    for root in roots:
        for dirpath, _, files in os.walk(root):
            if "result.json" in files:
                with open(os.path.join(dirpath, "result.json")) as f:
                    res = json.load(f)
                if "final_score" not in res or "env" not in res:
                    continue
                res["dir"] = dirpath
                res["final_score_normalised"] = float(normalise_score(res["env"], res["final_score"]))
                out.append(res)
    return sorted(out, key=lambda r: r["dir"])


def srl_label(cfg: dict) -> str | None:
    if "rae" in cfg:
        return LABELS["rae_explor" if cfg["rae"].get("explor") else "rae"]
    if "algo" in cfg:
        return LABELS.get(cfg["algo"].get("name", "xsrl"), cfg["algo"].get("name"))
    return None


def find_srl_runs(roots: list[str], results: list[dict]) -> list[dict]:
    dirs = set()
    for root in roots:
        for dirpath, _, files in os.walk(root):
            if "config.json" in files and "summary.json" in files:
                dirs.add(os.path.abspath(dirpath))
    for r in results:
        d = (r.get("repr_meta") or {}).get("run_dir")
        if d and os.path.exists(os.path.join(d, "summary.json")):
            dirs.add(os.path.abspath(d))
    runs = []
    for d in sorted(dirs):
        with open(os.path.join(d, "config.json")) as f:
            cfg = json.load(f)
        label = srl_label(cfg)
        if label is None:
            continue
        with open(os.path.join(d, "summary.json")) as f:
            summary = json.load(f)
        key = "test/reconstruction_error" if "rae" in cfg else "test/next_frame_error"
        final = summary.get("test_reconstruction_error" if "rae" in cfg else "test_next_frame_error")
        curve = [(m["step"], m[key]) for m in read_metrics(d) if key in m]
        runs.append({"dir": d, "env": cfg["env"]["name"], "label": label, "final": final, "curve": curve})
    return runs


def run_probe(run_dir: str, epoch: int | None, compute: bool = False) -> dict | None:
    """The probes (``r2``, ``gtc``, ``knn_mse``, ``source``) of an SRL run's representation at ``epoch`` (None: the
    last): from ``probes.json``, the trainer's ``metrics.jsonl``, or computed (``compute``); None if not found."""
    path = os.path.join(run_dir, "probes.json")
    if os.path.exists(path):
        with open(path) as f:
            rep = json.load(f)
        if epoch is None or int(rep["epoch"]) == int(epoch):
            first = next(iter(rep["representations"].values()))
            return {k: first[k] for k in ("r2", "gtc", "knn_mse")} | {"epoch": rep["epoch"], "source": "probes.json"}
    with open(os.path.join(run_dir, "config.json")) as f:
        cfg = json.load(f)
    epoch_steps = int((cfg.get("algo") or cfg.get("rae") or {}).get("epoch_steps", 0))
    rows = [m for m in read_metrics(run_dir) if "probe/r2" in m]
    if epoch is not None:
        rows = [m for m in rows if m["step"] == int(epoch) * epoch_steps]
    if rows:
        m = rows[-1]
        return {"r2": m["probe/r2"], "gtc": m.get("probe/gtc"), "knn_mse": m.get("probe/knn_mse"),
                "epoch": m["step"] // epoch_steps if epoch_steps else epoch, "source": "metrics.jsonl"}
    if compute:
        from xsrl_jax.cli import evaluate

        out = evaluate.evaluate_run(run_dir, epoch)
        first = next(iter(out["probes"].values()))
        return {k: first[k] for k in ("r2", "gtc", "knn_mse")} | {"epoch": out["epoch"], "source": "computed"}
    return None


def probes_vs_scores(results: list[dict], compute: bool = False) -> dict:
    """Per transfer run of a pretrained representation: its SRL run's probes and its normalised score; per env the
    Spearman correlation of probe R^2 and score over the runs that have both (None with fewer than 3)."""
    from scipy.stats import spearmanr

    rows = []
    for r in results:
        meta = r.get("repr_meta") or {}
        d = meta.get("run_dir")
        if not d or not os.path.exists(os.path.join(d, "config.json")):
            continue
        p = run_probe(d, meta.get("epoch"), compute)
        rows.append({"env": r["env"], "label": r["label"], "seed": r.get("seed"), "transfer_dir": r["dir"],
                     "srl_dir": d, "score": r["final_score_normalised"], "probe": p})
    corr = {}
    for env in sorted({x["env"] for x in rows}, key=lambda e: _order(ENV_ORDER, e)):
        pts = [(x["probe"]["r2"], x["score"]) for x in rows if x["env"] == env and x["probe"]
               and x["probe"]["r2"] is not None]
        rho = None
        if len(pts) >= 3 and len({p[0] for p in pts}) > 1 and len({p[1] for p in pts}) > 1:
            rho = float(spearmanr([p[0] for p in pts], [p[1] for p in pts]).statistic)
        corr[env] = {"n": len(pts), "spearman_r2_score": rho}
    return {"rows": rows, "correlation": corr}


def probes_markdown(pv: dict) -> str:
    if not pv["rows"]:
        return ""
    fmt = lambda v: "-" if v is None else f"{v:.3f}"  # noqa: E731
    lines = ["## Probes of the pretrained representations and their SAC score", "",
             "ridge R^2 held out, GTC, KNN-MSE (k = 5) on the env's test set (`xsrl_jax.eval.probes`); score normalised "
             "as Table 4", "", "| env | representation | SRL run (epoch) | probe R^2 | GTC | KNN-MSE | transfer seed "
             "| normalised score |", "|---|---|---|---|---|---|---|---|"]
    for x in sorted(pv["rows"], key=lambda x: (_order(ENV_ORDER, x["env"]), _order(ROW_ORDER, x["label"]),
                                              x["srl_dir"], str(x["seed"]))):
        p = x["probe"] or {}
        run = f"{os.path.basename(os.path.normpath(x['srl_dir']))} ({p.get('epoch', '?')})"
        lines.append(f"| {x['env']} | {x['label']} | {run} | {fmt(p.get('r2'))} | {fmt(p.get('gtc'))} | "
                     f"{fmt(p.get('knn_mse'))} | {x['seed']} | {x['score']:.3f} |")
    lines += ["", "Spearman correlation of probe R^2 and normalised score, per env: " + ", ".join(
        f"{e} {fmt(c['spearman_r2_score'])} (n={c['n']})" for e, c in pv["correlation"].items())]
    return "\n".join(lines) + "\n"


# -------------------------------------------------------------------------------------------------- stats
def iqm_ci(groups: dict[str, np.ndarray], reps: int, seed: int = 0) -> dict[str, tuple[float, float, float]]:
    """IQM and its 95 % stratified-bootstrap CI per group (rliable); one task per group here."""
    from rliable import library as rly
    from rliable import metrics

    scores = {k: np.asarray(v, np.float64).reshape(-1, 1) for k, v in groups.items()}
    with warnings.catch_warnings():  # arch: "random_state is deprecated" (rliable 1.2 still passes it)
        warnings.simplefilter("ignore", FutureWarning)
        point, ci = rly.get_interval_estimates(scores, lambda x: np.array([metrics.aggregate_iqm(x)]), reps=reps,
                                               random_state=np.random.RandomState(seed))
    return {k: (float(point[k][0]), float(ci[k][0, 0]), float(ci[k][1, 0])) for k in scores}


def _pretraining_steps(r: dict) -> int | None:
    """Training steps of the SRL run a transfer result used (its summary.json), None for no pretraining."""
    d = (r.get("repr_meta") or {}).get("run_dir")
    path = os.path.join(d, "summary.json") if d else None
    if not path or not os.path.exists(path):
        return None
    with open(path) as f:
        return json.load(f).get("steps")


def _span(values) -> str:
    vals = sorted({v for v in values if v is not None})
    if not vals:
        return "-"
    return f"{vals[0]:,}" if len(vals) == 1 else f"{vals[0]:,}-{vals[-1]:,}"


def table(results: list[dict], reps: int, card: str | None = None, commit: str | None = None) -> dict:
    """Per (env, representation): n, mean, std, IQM with its 95 % CI, the budgets (pretraining steps of the SRL runs
    used, SAC env steps), the card and commit (``card``/``commit``, else what the results record), the paper's value
    and whether the CI excludes it."""
    by, runs = defaultdict(list), defaultdict(list)
    for r in results:
        by[(r["env"], r["label"])].append(r["final_score_normalised"])
        runs[(r["env"], r["label"])].append(r)
    envs = [e for e in ENV_ORDER if any(k[0] == e for k in by)] + sorted({k[0] for k in by} - set(ENV_ORDER))
    rows = [lab for lab in ROW_ORDER if any(k[1] == lab for k in by)] + sorted({k[1] for k in by} - set(ROW_ORDER))
    cells: dict = {}
    for env in envs:
        groups = {lab: np.array(by[(env, lab)]) for lab in rows if (env, lab) in by}
        iqms = iqm_ci(groups, reps) if groups else {}
        for lab, v in groups.items():
            rs = runs[(env, lab)]
            paper = PAPER.get(env, {}).get(lab)
            lo, hi = iqms[lab][1], iqms[lab][2]
            cells[f"{env}/{lab}"] = {
                "n": int(v.size), "mean": float(v.mean()), "std": float(v.std()), "iqm": iqms[lab][0],
                "iqm_ci": [lo, hi], "values": v.tolist(), "seeds": sorted(r.get("seed") for r in rs),
                "pretraining_steps": _span(_pretraining_steps(r) for r in rs),
                "sac_env_steps": _span(r.get("env_steps") for r in rs),
                "card": card or _span(r.get("card") for r in rs), "commit": commit or _span(r.get("commit") for r in rs),
                "paper": list(paper) if paper else None,
                "excludes_paper": bool(paper and not lo - 1e-9 <= paper[0] <= hi + 1e-9)}
    return {"envs": envs, "rows": rows, "cells": cells}


def cell_tables(tab: dict) -> list[str]:
    """Per env, one row per representation: our IQM [95 % CI] (marked when the CI excludes the paper's mean), mean
    +- std over n seeds, the paper's value, the budgets, card and commit of the cell."""
    lines = []
    for env in tab["envs"]:
        lines += [f"### {env}", "", "| representation | IQM [95% CI] | mean ± std | seeds | paper | pretraining steps "
                  "| SAC env steps | card | commit |", "|---|---|---|---|---|---|---|---|---|"]
        for lab in tab["rows"]:
            c = tab["cells"].get(f"{env}/{lab}")
            if not c:
                continue
            mark = " ✗" if c["excludes_paper"] else ""
            paper = f"{c['paper'][0]:g} ± {c['paper'][1]:g}" if c["paper"] else "-"
            lines.append(f"| {lab} | {c['iqm']:.3f} [{c['iqm_ci'][0]:.3f}, {c['iqm_ci'][1]:.3f}]{mark} | "
                         f"{c['mean']:.3f} ± {c['std']:.3f} | {c['n']} | {paper} | {c['pretraining_steps']} | "
                         f"{c['sac_env_steps']} | {c['card']} | {c['commit']} |")
        lines.append("")
    lines.append("✗: the 95 % CI of our IQM excludes the paper's mean.")
    return lines


def markdown(tab: dict, srl: list[dict]) -> str:
    envs, rows, cells = tab["envs"], tab["rows"], tab["cells"]
    lines = ["## Table 4: normalised final score (100 deterministic episodes; (score - lo) / (hi - lo), spec 6.7)", ""]
    lines += cell_tables(tab) + ["", "All envs side by side:", ""]
    lines.append("| representation | " + " | ".join(f"{e} mean ± std (n)" for e in envs) + " | "
                 + " | ".join(f"{e} IQM [95% CI]" for e in envs) + " |")
    lines.append("|" + "---|" * (1 + 2 * len(envs)))
    for lab in rows:
        a, b = [], []
        for e in envs:
            c = cells.get(f"{e}/{lab}")
            a.append(f"{c['mean']:.3f} ± {c['std']:.3f} ({c['n']})" if c else "-")
            b.append(f"{c['iqm']:.3f} [{c['iqm_ci'][0]:.3f}, {c['iqm_ci'][1]:.3f}]" if c else "-")
        lines.append(f"| {lab} | " + " | ".join(a + b) + " |")
    lines.append("")
    lines.append("constants (lo, hi): " + ", ".join(f"{e} {(env_score(e).low, env_score(e).high)}" for e in envs
                                                   if e in envs_mjx.names()))
    if srl:
        lines += ["", "## Figure 4: test-set prediction error at the end of SRL training (per-image SSE / n_stack)", "",
                  "| env | method | mean ± std (n) |", "|---|---|---|"]
        by = defaultdict(list)
        for r in srl:
            if r["final"] is not None:
                by[(r["env"], r["label"])].append(r["final"])
        for (env, lab), v in sorted(by.items(), key=lambda kv: (_order(ENV_ORDER, kv[0][0]),
                                                                 _order(ROW_ORDER, kv[0][1]))):
            v = np.array(v)
            lines.append(f"| {env} | {lab} | {v.mean():.2f} ± {v.std():.2f} ({v.size}) |")
    return "\n".join(lines) + "\n"


def _order(order: list[str], x: str) -> int:
    return order.index(x) if x in order else len(order)


# ------------------------------------------------------------------------------------------------- figures
def _mean_std_curves(curves: list[list[tuple[float, float]]], points: int = 100):
    """Mean and std over runs on a common x grid (each run interpolated; up to the shortest run's end)."""
    curves = [np.asarray(c, np.float64) for c in curves if len(c)]
    if not curves:
        return None
    if all(len(c) == 1 for c in curves):
        ys = np.array([c[0, 1] for c in curves])
        return np.array([np.mean([c[0, 0] for c in curves])]), ys.mean(0), ys.std(0)
    end = min(c[-1, 0] for c in curves)
    start = max(c[0, 0] for c in curves)
    x = np.linspace(start, end, points) if end > start else np.array([end])
    ys = np.stack([np.interp(x, c[:, 0], c[:, 1]) for c in curves])
    return x, ys.mean(0), ys.std(0)


def _plot_by_env(rows: list[dict], curve, path: str, xlabel: str, ylabel: str, title: str) -> None:
    """One panel per env, one mean +- std curve per label; ``curve(row)`` -> [(x, y), ...]."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    envs = [e for e in ENV_ORDER if any(r["env"] == e for r in rows)]
    envs += sorted({r["env"] for r in rows} - set(envs))
    fig, axes = plt.subplots(1, max(len(envs), 1), figsize=(5 * max(len(envs), 1), 3.6), squeeze=False)
    for ax, env in zip(axes[0], envs):
        by = defaultdict(list)
        for r in rows:
            if r["env"] == env:
                by[r["label"]].append(curve(r))
        for lab in sorted(by, key=lambda x: _order(ROW_ORDER, x)):
            ms = _mean_std_curves(by[lab])
            if ms is None:
                continue
            x, m, s = ms
            line, = ax.plot(x, m, label=f"{lab} ({len(by[lab])})", marker="o" if x.size == 1 else None)
            ax.fill_between(x, m - s, m + s, alpha=0.2, color=line.get_color())
        ax.set_title(env)
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.legend(fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_curves(results: list[dict], path: str) -> None:
    """Figure 7: normalised score against gradient steps."""
    _plot_by_env(results, lambda r: [(p["gradient_steps"], p["eval/score_normalised"]) for p in r.get("curve", [])],
                 path, "gradient steps", "normalised score", "SAC on frozen representations (mean ± std over runs)")


def plot_prediction_error(srl: list[dict], path: str) -> None:
    """Figure 4: test-set prediction error of XSRL and RAE against training steps."""
    _plot_by_env(srl, lambda r: r["curve"], path, "training steps", "test-set error (SSE / n_stack)",
                 "Test-set prediction error (XSRL: next frame; RAE: reconstruction)")


# -------------------------------------------------------------------------------------------------------- main
def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", nargs="+", default=["runs/transfer"], help="directories searched for result.json")
    ap.add_argument("--srl", nargs="*", default=[], help="directories searched for XSRL / RAE runs (Figure 4)")
    ap.add_argument("--out", default="runs/table4")
    ap.add_argument("--reps", type=int, default=2000, help="bootstrap replications for the IQM CIs")
    ap.add_argument("--card", default=None, help="the card the runs ran on, stated in every cell (e.g. H100)")
    ap.add_argument("--commit", default=None, help="the commit the runs ran at, stated in every cell")
    ap.add_argument("--compute-probes", action="store_true",
                    help="compute the probes of SRL runs that have neither probes.json nor per-epoch probes")
    args = ap.parse_args(argv)
    results = find_results(args.runs)
    if not results:
        raise SystemExit(f"no transfer result.json under {args.runs}")
    srl = find_srl_runs(args.srl, results)
    tab = table(results, args.reps, args.card, args.commit)
    os.makedirs(args.out, exist_ok=True)
    pv = probes_vs_scores(results, args.compute_probes)
    text = markdown(tab, srl)
    extra = probes_markdown(pv)
    if extra:
        text += "\n" + extra
    print(text)
    with open(os.path.join(args.out, "table4.md"), "w") as f:
        f.write(text)
    plot_curves(results, os.path.join(args.out, "fig7_learning_curves.png"))
    if srl:
        plot_prediction_error(srl, os.path.join(args.out, "fig4_prediction_error.png"))
    report = {"table": tab, "runs": [{k: r[k] for k in ("dir", "env", "label", "seed", "final_score",
                                                        "final_score_normalised")} for r in results],
              "srl": [{k: r[k] for k in ("dir", "env", "label", "final")} for r in srl], "probes": pv}
    with open(os.path.join(args.out, "table4.json"), "w") as f:
        json.dump(report, f, indent=1)
    return report


if __name__ == "__main__":
    main(sys.argv[1:])
