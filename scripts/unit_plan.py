"""What a unit of ``scripts/reproduce.py`` costs on a card, from measured rates: ``reproduce.py --plan``.

Rates, first found first used:
1. a unit's own measurements, ``rates.json`` (written by ``reproduce.py`` after its jobs, packed with the results;
   searched under ``docs/results/``): per pretraining population its member-steps/s (all members together, the
   median epoch after the first) and its fixed cost (process start, compiles, test sets, the last summary: the
   job's wall time less its steady epochs); per SAC population its seconds per member and SAC env step, fixed costs
   included (one number: a SAC population runs one budget);
2. ``docs/bench/train_population_<card>_<env>.json`` (``scripts/bench_train.py --members``): the XSRL population's
   steps/s at the measured sizes (the total interpolated linearly between sizes, flat past the largest), its
   compile and first-run times as the fixed cost; RAE takes XSRL's rate (no RAE population is measured; RAE has no
   policies to update, so this over-estimates it);
3. ``docs/bench/sac_population_<card>.json``: gradient steps/s of SAC populations on the ground truth (the env step
   with pixels and phi left out: a lower bound for pixel representations).
A job with no rate says so. Cards are named by their model (``h100``, ``h200``)."""

from __future__ import annotations

import glob
import json
import os
import statistics
import subprocess

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CARDS = ("h100", "h200")
PRETRAINING = ("xsrl", "rae", "rae_explor")


def card_name() -> str:
    """``h100`` / ``h200`` from nvidia-smi, else ``cpu``."""
    try:
        out = subprocess.run(["nvidia-smi", "--query-gpu=name", "--format=csv,noheader"], capture_output=True,
                             text=True, timeout=20).stdout.lower()
    except (OSError, subprocess.SubprocessError):
        return "cpu"
    return next((c for c in CARDS if c in out), "cpu" if not out.strip() else out.split("\n")[0].strip())


# ----------------------------------------------------------------------------------------------- measuring a unit
def _metrics(run_dir: str) -> list[dict]:
    path = os.path.join(run_dir, "metrics.jsonl")
    rows = []
    if os.path.exists(path):
        for line in open(path):
            try:
                rows.append(json.loads(line))
            except ValueError:
                continue
    return rows


def _arg(cmd: list[str], key: str) -> str | None:
    return next((c.split("=", 1)[1] for c in cmd if c.startswith(key + "=")), None)


def _seeds(cmd: list[str]) -> list[int]:
    return [int(s) for s in (_arg(cmd, "seeds") or "[]").strip("[]").split(",") if s]


def unit_rates(out: str, jobs: list, log: list[dict], card: str) -> list[dict]:
    """The rates of the jobs of ``log`` that ran to the end (``jobs``: reproduce.py's (name, cmd, done, needs)):
    pretraining populations from their members' ``metrics.jsonl`` and ``summary.json``, SAC populations from
    their wall time and budget."""
    cmds = {name: cmd for name, cmd, _, _ in jobs}
    rates = []
    for rec in log:
        name = rec["job"]
        if rec.get("status") != "ran" or name not in cmds:
            continue
        cmd, (env, _, rest) = cmds[name], name.partition("/")
        seeds = _seeds(cmd)
        if rest in PRETRAINING:
            template = _arg(cmd, "run_dir")
            dirs = [template.format(env=env, algo=rest, seed=s) for s in seeds]  # {algo}: xsrl, rae, rae_explor
            per_member = [m["steps_per_s"] for d in dirs[:1] for m in _metrics(d)[1:] if "steps_per_s" in m]
            summaries = [json.load(open(os.path.join(d, "summary.json"))) for d in dirs]
            steps = sum(s["steps"] for s in summaries)
            if not per_member or not steps:
                continue
            rate = len(seeds) * statistics.median(per_member)  # member-steps/s of the whole population
            rates.append({"card": card, "env": env, "job": rest, "members": len(seeds), "steps_per_member":
                          steps // len(seeds), "member_steps_per_s": rate, "wall_s": rec["wall_s"],
                          "fixed_s": max(0.0, rec["wall_s"] - steps / rate),
                          "stopped": sorted({s["stopped"] for s in summaries})})
        elif rest.startswith("transfer/"):
            budget = int(_arg(cmd, "sac.num_timesteps") or 0)
            if not budget:
                continue
            rates.append({"card": card, "env": env, "job": rest, "members": len(seeds), "sac_env_steps": budget,
                          "wall_s": rec["wall_s"], "s_per_member_env_step": rec["wall_s"] / (len(seeds) * budget)})
    if rates:
        with open(os.path.join(out, "rates.json"), "w") as f:
            json.dump(rates, f, indent=1)
    return rates


# ----------------------------------------------------------------------------------------------- planning a unit
def measured(results_dir: str = os.path.join(ROOT, "docs", "results")) -> list[dict]:
    found = []
    for path in sorted(glob.glob(os.path.join(results_dir, "**", "rates.json"), recursive=True)):
        for r in json.load(open(path)):
            found.append({**r, "source": os.path.relpath(path, ROOT)})
    return found


def _interp(points: list[tuple[int, float]], m: int) -> float:
    """Linear in the members between measured sizes; the nearest measured size's value outside them."""
    points = sorted(points)
    if m <= points[0][0]:
        return points[0][1] * (m / points[0][0])  # fewer members than measured: the same per-member rate
    for (m0, v0), (m1, v1) in zip(points, points[1:]):
        if m <= m1:
            return v0 + (v1 - v0) * (m - m0) / (m1 - m0)
    return points[-1][1]


def _bench(name: str) -> dict | None:
    path = os.path.join(ROOT, "docs", "bench", name)
    return (json.load(open(path)), os.path.relpath(path, ROOT)) if os.path.exists(path) else None


def pretraining_estimate(card: str, env: str, job: str, members: int, steps: int, rates: list[dict]):
    """(seconds, source) of a pretraining population of ``members`` x ``steps``; (None, why) without a rate."""
    same = [r for r in rates if r["card"] == card and r["env"] == env and r["job"] == job and "member_steps_per_s" in r]
    if not same and job != "xsrl":
        same = [r for r in rates if r["card"] == card and r["env"] == env and r["job"] == "xsrl"
                and "member_steps_per_s" in r]
    if same:
        r = min(same, key=lambda r: abs(r["members"] - members))
        rate = r["member_steps_per_s"] * (members / r["members"] if members < r["members"] else 1.0)
        return r["fixed_s"] + members * steps / rate, f"{r['source']} ({r['job']}, M={r['members']})"
    b = _bench(f"train_population_{card}_{env}.json")
    if b is None:
        return None, f"no measured rate for {env} on {card}"
    data, src = b
    pops = [p for row in data["rows"] for p in row.get("population", [])]
    if not pops:
        return None, f"{src} has no population rows"
    rate = _interp([(p["members"], p["population_steps_per_s"]) for p in pops], members)
    near = min(pops, key=lambda p: abs(p["members"] - members))
    fixed = data["rows"][0].get("init_first_call_s", 0.0) + near.get("pop_first_call_s", 0.0)
    return fixed + members * steps / rate, src + ("" if job == "xsrl" else " (XSRL's rate)")


def sac_estimate(card: str, env: str, job: str, members: int, env_steps: int, rates: list[dict], sac: dict):
    same = [r for r in rates if r["card"] == card and r["env"] == env and r["job"] == job and
            "s_per_member_env_step" in r]
    if same:
        r = min(same, key=lambda r: abs(r["members"] - members))
        return r["s_per_member_env_step"] * members * env_steps, f"{r['source']} ({r['job']}, M={r['members']})"
    b = _bench(f"sac_population_{card}.json")
    if b is None:
        return None, f"no measured SAC rate on {card}"
    data, src = b
    rate = _interp([(r["members"], r["member_gradient_steps_per_s"]) for r in data["rows"]], members)
    grads = max(0, env_steps - sac["min_replay_size"]) / sac["num_envs"] * sac["grad_updates_per_step"]
    fixed = max(r["init_prefill_first_call_s"] + r["epoch_first_call_s"] for r in data["rows"])
    return fixed + members * grads / rate, src + " (gradient steps only)"


def env_sac_steps(env: str) -> int:
    """The env's SAC budget (``sac_timesteps`` of ``xsrl_jax/conf_transfer/env/<env>.yaml``)."""
    import yaml

    with open(os.path.join(ROOT, "xsrl_jax", "conf_transfer", "env", f"{env}.yaml")) as f:
        return int(yaml.safe_load(f)["sac_timesteps"])


def plan(jobs: list, card: str, srl_steps: int, sac_steps: int, rates: list[dict] | None = None) -> list[dict]:
    """One row per job of ``jobs`` (reproduce.py's): its members, budget, estimated seconds and their source."""
    from xsrl_jax.config import SACConfig

    rates = measured() if rates is None else rates
    d = SACConfig()
    sac = {"min_replay_size": d.min_replay_size, "num_envs": d.num_envs, "grad_updates_per_step": d.grad_updates_per_step}
    rows = []
    for name, cmd, _, _ in jobs:
        env, _, rest = name.partition("/")
        members = len(_seeds(cmd)) or 1
        if rest in PRETRAINING:
            steps = srl_steps or 163_840
            s, src = pretraining_estimate(card, env, rest, members, steps, rates)
            rows.append({"job": name, "members": members, "budget": f"{steps:,} steps/member", "s": s, "source": src})
        elif rest.startswith("transfer/"):
            steps = sac_steps or env_sac_steps(env)
            s, src = sac_estimate(card, env, rest, members, steps, rates, sac)
            rows.append({"job": name, "members": members, "budget": f"{steps:,} SAC env steps/member", "s": s,
                         "source": src})
        else:
            rows.append({"job": name, "members": members, "budget": "", "s": None, "source": "not estimated"})
    return rows


def print_plan(unit: str, rows: list[dict], card: str, window_min: float = 25.0) -> float | None:
    """The plan as a table; returns the unit's total minutes (None when a job has no rate)."""
    print(f"unit {unit} on {card}:")
    print(f"  {'job':32s} {'M':>3s} {'budget':>28s} {'minutes':>8s}  rate from")
    total = 0.0
    for r in rows:
        mins = None if r["s"] is None else r["s"] / 60
        total = None if mins is None or total is None else total + mins
        print(f"  {r['job']:32s} {r['members']:3d} {r['budget']:>28s} {'-' if mins is None else f'{mins:8.1f}':>8s}"
              f"  {r['source']}")
    if total is None:
        print(f"  total: not known (a job has no measured rate)")
    else:
        print(f"  total: {total:.1f} min ({'fits' if total <= window_min else 'does not fit'} {window_min:g} min)")
    return total
