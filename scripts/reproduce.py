"""The paper's whole pipeline per env on one machine, resumable: Table 4, Figure 4, Figure 6, Figure 7.

    python scripts/reproduce.py --envs pendulum --seeds 0 1 2 --out runs/repro --time-limit 3000      # GPU, one round
    python scripts/reproduce.py --envs pendulum maze --seeds 0 --quick --out /tmp/repro               # CPU smoke

Per env, in this order (cheapest and most needed first), each job a CLI of this project in its own process:
1. ``xsrl_jax.sac_population repr=ground_truth seeds=[...]`` (SAC of every seed as one population; seed 0's
   policy is RAE-explor's expert on pendulum/cheetah; a Table 4 row);
2. ``xsrl_jax.train algos=[xsrl] seeds=[...]`` (XSRL pretraining of every seed as one population, ``--srl-steps``
   budget, early stopping per member as the original);
3. ``xsrl_jax.rae seeds=[...]`` and ``xsrl_jax.rae seeds=[...] rae.explor=true`` (the RAE baselines, same budget, one
   population each: RAE-explor waits for the ground-truth policy, so the two are separate processes);
4. ``xsrl_jax.sac_population`` on xsrl, rae, rae_explor, random_network, open_loop (and position on the pendulum),
   one population per representation over the seeds (seed s transfers the frozen phi of pretraining run s);
5. maze only: ``scripts/figure6.py`` (XSRL vs MaxEnt vs random, with and without the distractor);
then ``scripts/table4.py`` over everything, and ``--pack DIR`` copies the results without the checkpoints to DIR
(the report's markdown/JSON/figures, Figure 6 and one tarball of every run's JSON).

Resumable: a job whose result is on disk (``summary.json`` of every member for a pretraining population,
``result.json`` of every member for a SAC population) is not run again; a population leaves out its members that
have theirs; one cut by ``--time-limit`` (SIGTERM, then SIGKILL) continues from its members' last epoch checkpoints
next time (``resume=true``); a cut SAC population starts over (Brax SAC keeps no checkpoint). Every job gets the time
that is left, so a round ends on time and the next round picks up where it stopped.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import tarfile
import time

import unit_plan

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
ENVS = ("pendulum", "maze", "cheetah")
TRANSFER_REPRS = {"pendulum": ["ground_truth", "position", "open_loop", "random_network", "xsrl", "rae", "rae_explor"],
                  "maze": ["ground_truth", "open_loop", "random_network", "xsrl", "rae", "rae_explor"],
                  "cheetah": ["ground_truth", "open_loop", "random_network", "xsrl", "rae", "rae_explor"]}


# A unit: what one GPU window makes (a pretraining family and every SAC population on it; "baselines" the
# representations that need no pretraining; "figure6" the maze's Figure 6). Jobs by their name's last part.
UNITS = {"xsrl": ("xsrl", "transfer/xsrl"),
         "rae": ("transfer/ground_truth", "rae", "rae_explor", "transfer/rae", "transfer/rae_explor"),
         "baselines": ("transfer/ground_truth", "transfer/position", "transfer/open_loop", "transfer/random_network"),
         "figure6": ("figure6",)}


def unit_jobs(unit: str, seeds: list[int], args) -> list:
    """The jobs of one unit ``ENV/NAME`` (``maze/xsrl``; NAME one of ``UNITS``), in their order; a bad name is refused
    with the valid ones."""
    env, _, name = unit.partition("/")
    if env not in ENVS or name not in UNITS or (name == "figure6" and env != "maze"):
        valid = [f"{e}/{n}" for e in ENVS for n in UNITS if n != "figure6" or e == "maze"]
        raise SystemExit(f"reproduce.py: unit {unit!r} is not valid; valid units: {valid}")
    return [j for j in jobs_for(env, seeds, args) if j[0].split("/", 1)[1] in UNITS[name]]


class Clock:
    def __init__(self, limit: float):
        self.t0, self.limit = time.monotonic(), limit

    def left(self) -> float:
        return self.limit - (time.monotonic() - self.t0) if self.limit > 0 else float("inf")


def run_job(name: str, cmd: list[str], done: str, clock: Clock, log: list, min_s: float, mark: bool = False) -> str:
    """Runs ``cmd`` unless ``done`` exists; returns 'done', 'ran', 'cut', 'failed' or 'skipped' (no time).
    ``mark``: the job writes no result file of its own; ``done`` is created when it exits with 0."""
    return run_jobs([(name, cmd, done, [])], clock, log, min_s, marks={name} if mark else set())[name]


def _tail(path: str | None, n: int = 12) -> list[str]:
    if not path or not os.path.exists(path):
        return []
    with open(path, errors="replace") as f:
        return [ln.rstrip()[-300:] for ln in f.readlines()[-n:]]


def _paths(done) -> list[str]:
    return [done] if isinstance(done, str) else list(done)


def _exist(done) -> bool:
    """Whether a job is done: its file exists (a population's: every member's)."""
    return all(os.path.exists(p) for p in _paths(done))


def run_jobs(jobs: list, clock: Clock, log: list, min_s: float, parallel: int = 1, marks: set = frozenset(),
             logdir: str | None = None, poll_s: float = 0.5) -> dict[str, str]:
    """Runs (name, cmd, done, needs) jobs (``done``: a path or a list of paths, all written when the job is done),
    at most ``parallel`` at once, each in the order given once the files in
    ``needs`` exist; a job whose needs can no longer appear (their job failed, was cut or skipped) is skipped. A job
    is not started with less than ``min_s`` seconds left; at the time limit every running job is cut (SIGTERM, then
    SIGKILL after 30 s). With ``logdir`` each job's output goes to ``logdir/<name>.log`` (its tail is printed and
    logged when it fails), else to this process's stdout. Returns each job's status."""
    status: dict[str, str] = {}
    producer = {path: name for name, _, done, _ in jobs for path in _paths(done)}
    pending = list(jobs)
    running: dict[str, tuple] = {}  # name -> (Popen, t0, log path, done)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [ROOT, HERE, os.environ.get("PYTHONPATH")])))

    def finish(name, st, rc, t0, path, why=None):
        status[name] = st
        rec = {"job": name, "status": st}
        if t0 is not None:
            rec.update(returncode=rc, wall_s=round(time.monotonic() - t0, 1))
        if why:
            rec["why"] = why
        if st in ("failed", "cut") and path:
            rec["tail"] = _tail(path)
            print("\n".join(f"  | {ln}" for ln in rec["tail"]), flush=True)
        log.append(rec)
        if t0 is not None:
            print(f"[reproduce] {name}: {st} in {time.monotonic() - t0:.0f} s", flush=True)

    while pending or running:
        started = False
        for job in list(pending):  # start what can start, in order
            name, cmd, done, needs = job
            if _exist(done):
                pending.remove(job)
                status[name] = "done"
                log.append({"job": name, "status": "done"})
                continue
            missing = [n for n in needs if not os.path.exists(n)]
            lost = [n for n in missing if n not in producer or producer[n] in status]  # no job left will write it
            if lost:
                pending.remove(job)
                finish(name, "skipped", None, None, None, why=f"needs {lost}")
                continue
            if missing or len(running) >= parallel:
                continue
            left = clock.left()
            if left < min_s:
                pending.remove(job)
                finish(name, "skipped", None, None, None, why=f"{left:.0f} s left")
                continue
            pending.remove(job)
            print(f"[reproduce] {name}: {' '.join(cmd)}", flush=True)
            path = None
            if logdir:
                os.makedirs(logdir, exist_ok=True)
                path = os.path.join(logdir, name.replace("/", "__") + ".log")
            out = open(path, "w") if path else None
            p = subprocess.Popen(cmd, cwd=ROOT, env=env, process_group=0, stdout=out,
                                 stderr=subprocess.STDOUT if out else None)
            if out:
                out.close()
            running[name] = (p, time.monotonic(), path, done)
            started = True
        if not running:
            if not started:  # what is left waits on files no job will write
                for name, _, _, needs in pending:
                    finish(name, "skipped", None, None, None, why=f"needs {needs}")
                pending = []
            continue
        time.sleep(poll_s)
        for name, (p, t0, path, done) in list(running.items()):
            rc = p.poll()
            if rc is None:
                continue
            del running[name]
            if name in marks and rc == 0:
                open(done, "w").close()
            finish(name, "ran" if rc == 0 and _exist(done) else "failed", rc, t0, path)
        if clock.left() <= 0:
            for name, (p, t0, path, done) in list(running.items()):
                os.killpg(p.pid, signal.SIGTERM)
            for name, (p, t0, path, done) in list(running.items()):
                try:
                    p.wait(timeout=30)
                except subprocess.TimeoutExpired:
                    os.killpg(p.pid, signal.SIGKILL)
                    p.wait()
                del running[name]
                finish(name, "cut", None, t0, path)
    return status


def jobs_for(env: str, seeds: list[int], args) -> list[tuple[str, list[str], str, list[str]]]:
    """(name, command, file that marks it done, files it needs) for one env, in the order they start."""
    py = sys.executable
    out = os.path.abspath(args.out)
    srl, tr = os.path.join(out, "srl"), os.path.join(out, "transfer")
    train_q = ["preset=quick"] if args.quick else []
    rae_q = ["rae_preset=quick"] if args.quick else []
    tr_q = ["preset=quick"] if args.quick else []
    srl_budget = [f"max_steps={args.srl_steps}"] if args.srl_steps else []
    if getattr(args, "srl_time", 0):
        srl_budget.append(f"max_time_s={int(args.srl_time)}")
    sac_budget = [f"sac.num_timesteps={args.sac_steps}"] if args.sac_steps else []
    if args.sac_evals:
        sac_budget.append(f"sac.num_evals={args.sac_evals}")
    common = ["progress=false", f"testset_dir={os.path.join(out, 'testsets')}"]
    jobs = []

    def transfer(repr_name: str, srl_family: str | None = None):
        """SAC on one representation over every seed as one population (``xsrl_jax.sac_population``); members
        whose result.json exists are left out. ``srl_family``: seed s transfers the phi of that family's run s."""
        tag = srl_family or repr_name
        dirs = {seed: os.path.join(tr, env, f"{tag}_s{seed}") for seed in seeds}
        todo = [s for s in seeds if not os.path.exists(os.path.join(dirs[s], "result.json"))] or seeds
        cmd = [py, "-m", "xsrl_jax.sac_population", f"env={env}", f"repr={'rae' if tag == 'rae_explor' else tag}",
               f"seeds=[{','.join(map(str, todo))}]", f"run_dir={os.path.join(tr, env, tag + '_s{seed}')}",
               "progress=false", *tr_q, *sac_budget]
        needs = []
        if srl_family:
            cmd.append(f"repr.run_dir={os.path.join(srl, f'{env}_{srl_family}_s' + '{seed}')}")
            needs = [os.path.join(srl, f"{env}_{srl_family}_s{s}", "summary.json") for s in todo]
        jobs.append((f"{env}/transfer/{tag}", cmd, [os.path.join(dirs[s], "result.json") for s in todo], needs))

    gt_dir = os.path.join(tr, env, f"ground_truth_s{seeds[0]}")
    transfer("ground_truth")  # 1. the ground-truth policy first: RAE-explor's expert needs it
    # 2. XSRL, 3. RAE and RAE-explor: one population process each (every seed in one vmapped program); a member
    # whose summary.json exists is left out, and the population continues its members' checkpoints
    for family in ("xsrl", "rae", "rae_explor"):
        dirs = {seed: os.path.join(srl, f"{env}_{family}_s{seed}") for seed in seeds}
        todo = [s for s in seeds if not os.path.exists(os.path.join(dirs[s], "summary.json"))] or seeds
        template = os.path.join(srl, "{env}_{algo}_s{seed}")
        members = [f"seeds=[{','.join(map(str, todo))}]", f"run_dir={template}", f"resume={_resume(dirs, todo)}"]
        if family == "xsrl":
            cmd = [py, "-m", "xsrl_jax.train", f"env={env}", "algos=[xsrl]", *members, "video_every=0", *common,
                   *train_q, *srl_budget]
        else:
            cmd = [py, "-m", "xsrl_jax.rae", f"env={env}", *members, *common, *rae_q, *srl_budget]
        needs = []
        if family == "rae_explor":
            cmd.append("rae.explor=true")
            if env != "maze":
                cmd.append(f"rae.explor_policy={gt_dir}")
                needs.append(os.path.join(gt_dir, "result.json"))
        jobs.append((f"{env}/{family}", cmd, [os.path.join(dirs[s], "summary.json") for s in todo], needs))
    for r in TRANSFER_REPRS[env]:  # 4. SAC on every other representation, one population each
        if r != "ground_truth":
            transfer(r, r if r in ("xsrl", "rae", "rae_explor") else None)
    if env == "maze" and not args.no_figure6:  # 5. Figure 6
        fig = os.path.join(out, "figure6")
        cmd = [py, os.path.join(HERE, "figure6.py"), "--seeds", *map(str, seeds), "--out", fig,
               "--max-steps", str(args.fig6_steps)]
        if args.quick:
            cmd += ["--num-envs", "4", "--epoch-steps", "256"]
        jobs.append(("maze/figure6", cmd, os.path.join(fig, f"done_{'_'.join(map(str, seeds))}_{args.fig6_steps}"),
                     []))
    return jobs


def _has_ckpt(d: str) -> bool:
    c = os.path.join(d, "checkpoints")
    return os.path.isdir(c) and any(n.isdigit() for n in os.listdir(c))


def _resume(dirs: dict, seeds: list[int]) -> str:
    """resume= for a population of ``seeds``: true if every member has a checkpoint, false if none, else auto."""
    have = [_has_ckpt(dirs[s]) for s in seeds]
    return "true" if all(have) else "false" if not any(have) else "auto"


def pack(out: str, report: str, dest: str) -> list[str]:
    """At most 8 small files: the report's files and one tarball of every run's JSON/JSONL (no checkpoints)."""
    os.makedirs(dest, exist_ok=True)
    files = []
    for name in ("table4.md", "table4.json", "fig7_learning_curves.png", "fig4_prediction_error.png"):
        if os.path.exists(os.path.join(report, name)):
            shutil.copy(os.path.join(report, name), dest)
            files.append(name)
    if os.path.exists(os.path.join(out, "rates.json")):
        shutil.copy(os.path.join(out, "rates.json"), dest)
        files.append("rates.json")
    for name in ("figure6.json", "figure6.png"):
        p = os.path.join(out, "figure6", name)
        if os.path.exists(p):
            shutil.copy(p, dest)
            files.append(name)
    tar = os.path.join(dest, "runs_json.tgz")
    with tarfile.open(tar, "w:gz") as t:
        for dirpath, dirnames, names in os.walk(out):
            dirnames[:] = [d for d in dirnames if d not in ("checkpoints", "policy")]
            for n in names:
                if n.endswith((".json", ".jsonl")):
                    p = os.path.join(dirpath, n)
                    t.add(p, arcname=os.path.relpath(p, out))
    files.append("runs_json.tgz")
    return files


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--envs", nargs="+", default=["pendulum", "maze"], choices=ENVS)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--out", default="runs/repro")
    p.add_argument("--srl-steps", type=int, default=0, help="XSRL/RAE step budget (0: early stopping only)")
    p.add_argument("--srl-time", type=float, default=0,
                   help="XSRL/RAE wall-clock budget per pretraining population, s (max_time_s; 0: none)")
    p.add_argument("--unit", default=None,
                   help="one unit ENV/NAME (NAME: " + ", ".join(UNITS) + "), e.g. maze/xsrl; --envs is then unused")
    p.add_argument("--sac-steps", type=int, default=0, help="SAC env steps per transfer run (0: the env's default)")
    p.add_argument("--sac-evals", type=int, default=0, help="learning-curve points per SAC run (0: the config's 100)")
    p.add_argument("--fig6-steps", type=int, default=40960)
    p.add_argument("--no-figure6", action="store_true")
    p.add_argument("--time-limit", type=float, default=0, help="seconds for this round (0: no limit)")
    p.add_argument("--min-job-s", type=float, default=60, help="do not start a job with less time than this left")
    p.add_argument("--quick", action="store_true", help="every CLI's quick preset (CPU smoke run)")
    p.add_argument("--parallel", type=int, default=1,
                   help="jobs at once (one GPU and many host cores: 3-4 overlap the compiles; outputs go to OUT/logs/)")
    p.add_argument("--pack", default=None, help="copy the small results here (at most 8 files)")
    p.add_argument("--plan", action="store_true",
                   help="print each unit's minutes on --card from the measured rates (docs/), run nothing")
    p.add_argument("--card", default=None, help="the card --plan plans for: h100 or h200 (default: this machine's)")
    args = p.parse_args(argv)
    if args.plan:
        card = args.card or unit_plan.card_name()
        units = [args.unit] if args.unit else [f"{e}/{n}" for e in args.envs for n in UNITS
                                               if n != "figure6" or e == "maze"]
        for u in units:
            unit_plan.print_plan(u, unit_plan.plan(unit_jobs(u, args.seeds, args), card, args.srl_steps,
                                                   args.sac_steps), card)
        return 0
    clock = Clock(args.time_limit)
    os.makedirs(args.out, exist_ok=True)
    log: list[dict] = []
    if args.unit:
        jobs = unit_jobs(args.unit, args.seeds, args)
    else:
        jobs = [j for env in args.envs for j in jobs_for(env, args.seeds, args)]
    run_jobs(jobs, clock, log, args.min_job_s, parallel=args.parallel,
             marks={j[0] for j in jobs if j[0].endswith("figure6")},
             logdir=os.path.join(args.out, "logs") if args.parallel > 1 else None)
    unit_plan.unit_rates(args.out, jobs, log, unit_plan.card_name())  # rates.json: what --plan reads
    report = os.path.join(args.out, "report")
    if clock.left() > 20:
        subprocess.run([sys.executable, os.path.join(HERE, "table4.py"), "--runs", os.path.join(args.out, "transfer"),
                        "--srl", os.path.join(args.out, "srl"), "--out", report], cwd=ROOT, check=False,
                       env=dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [ROOT, HERE,
                                                                                     os.environ.get("PYTHONPATH")]))))
    with open(os.path.join(args.out, "reproduce_log.json"), "a") as f:
        f.write(json.dumps({"time": time.strftime("%Y-%m-%d %H:%M:%S"), "args": vars(args), "jobs": log}) + "\n")
    if args.pack:
        print("[reproduce] packed:", pack(args.out, report, args.pack))
    left = [j for j in log if j["status"] != "done" and j["status"] != "ran"]
    print(f"[reproduce] {len(log) - len(left)}/{len(log)} jobs finished; left: {[j['job'] for j in left]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
