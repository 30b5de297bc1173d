"""scripts/reproduce.py: the job list per env, skip-when-done, cut-on-time-limit, and the packed results."""

from __future__ import annotations

import argparse
import json
import os
import sys
import tarfile
import time

import pytest

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "scripts"))

import reproduce  # noqa: E402


def _args(tmp_path, **kw):
    a = dict(out=str(tmp_path / "repro"), quick=True, srl_steps=0, sac_steps=0, sac_evals=0, fig6_steps=512,
             no_figure6=False)
    a.update(kw)
    return argparse.Namespace(**a)


def test_jobs_order_and_dependencies(tmp_path):
    jobs = reproduce.jobs_for("pendulum", [0, 1, 2], _args(tmp_path, srl_steps=4096, sac_steps=1000))
    names = [j[0] for j in jobs]
    # the ground-truth policies come first (RAE-explor's expert), then XSRL, RAE(-explor), then the other transfers
    assert names[:4] == ["pendulum/transfer/ground_truth", "pendulum/xsrl", "pendulum/rae", "pendulum/rae_explor"]
    # one population process per algorithm family and per representation, every seed in it
    assert len(names) == 4 + len(reproduce.TRANSFER_REPRS["pendulum"]) - 1
    cmd = dict((j[0], j[1]) for j in jobs)
    done = dict((j[0], j[2]) for j in jobs)
    needs = dict((j[0], j[3]) for j in jobs)
    srl = os.path.join(str(tmp_path / "repro"), "srl")
    tr = os.path.join(str(tmp_path / "repro"), "transfer", "pendulum")
    for fam in ("xsrl", "rae", "rae_explor"):
        assert "seeds=[0,1,2]" in cmd[f"pendulum/{fam}"] and "resume=false" in cmd[f"pendulum/{fam}"]
        assert f"run_dir={os.path.join(srl, '{env}_{algo}_s{seed}')}" in cmd[f"pendulum/{fam}"]
        assert done[f"pendulum/{fam}"] == [os.path.join(srl, f"pendulum_{fam}_s{s}", "summary.json") for s in range(3)]
        # SAC on the family's phi: seed s on pretraining run s, once every member's summary is there
        t = cmd[f"pendulum/transfer/{fam}"]
        assert t[2] == "xsrl_jax.sac_population" and "seeds=[0,1,2]" in t
        assert f"repr.run_dir={os.path.join(srl, f'pendulum_{fam}_s' + '{seed}')}" in t
        assert f"run_dir={os.path.join(tr, fam + '_s{seed}')}" in t
        assert needs[f"pendulum/transfer/{fam}"] == done[f"pendulum/{fam}"]
        assert done[f"pendulum/transfer/{fam}"] == [os.path.join(tr, f"{fam}_s{s}", "result.json") for s in range(3)]
    assert "repr=rae" in cmd["pendulum/transfer/rae_explor"] and "repr=xsrl" in cmd["pendulum/transfer/xsrl"]
    assert "algos=[xsrl]" in cmd["pendulum/xsrl"] and cmd["pendulum/rae"][2] == "xsrl_jax.rae"
    explor = cmd["pendulum/rae_explor"]
    assert "rae.explor=true" in explor and "rae.explor=true" not in cmd["pendulum/rae"]
    assert any(c.startswith("rae.explor_policy=") and c.endswith("ground_truth_s0") for c in explor)
    assert needs["pendulum/rae_explor"] == [os.path.join(tr, "ground_truth_s0", "result.json")]
    assert needs["pendulum/rae_explor"][0] in done["pendulum/transfer/ground_truth"]
    assert "max_steps=4096" in cmd["pendulum/xsrl"] and "preset=quick" in cmd["pendulum/xsrl"]
    assert "sac.num_timesteps=1000" in cmd["pendulum/transfer/position"] and not needs["pendulum/transfer/position"]
    # every pendulum representation of Table 4 is there, the maze has no 'position' but has Figure 6
    assert {n.split("/")[-1] for n in names if "/transfer/" in n} == set(reproduce.TRANSFER_REPRS["pendulum"])
    maze = [j[0] for j in reproduce.jobs_for("maze", [0], _args(tmp_path))]
    assert "maze/figure6" in maze and "maze/transfer/position" not in maze
    explor_maze = dict((j[0], j[1]) for j in reproduce.jobs_for("maze", [0], _args(tmp_path)))["maze/rae_explor"]
    assert not any(c.startswith("rae.explor_policy=") for c in explor_maze)  # maze: random resets, no expert
    # a finished member is left out of the next round's population, a cut one resumes; all finished: done
    for s, files in ((0, ["summary.json", "checkpoints/3/x"]), (1, ["checkpoints/2/x"])):
        for f in files:
            p = tmp_path / "repro" / "srl" / f"pendulum_xsrl_s{s}" / f
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_text("{}")
    again = dict((j[0], j) for j in reproduce.jobs_for("pendulum", [0, 1], _args(tmp_path)))["pendulum/xsrl"]
    assert "seeds=[1]" in again[1] and "resume=true" in again[1]
    assert again[2] == [os.path.join(srl, "pendulum_xsrl_s1", "summary.json")]
    (tmp_path / "repro" / "srl" / "pendulum_xsrl_s2" / "checkpoints").mkdir(parents=True)
    mixed = dict((j[0], j) for j in reproduce.jobs_for("pendulum", [1, 2], _args(tmp_path)))["pendulum/xsrl"]
    assert "seeds=[1,2]" in mixed[1] and "resume=auto" in mixed[1]  # seed 2 has no checkpoint yet
    (tmp_path / "repro" / "srl" / "pendulum_xsrl_s1" / "summary.json").write_text("{}")
    st = reproduce.run_jobs([dict((j[0], j) for j in reproduce.jobs_for("pendulum", [0, 1], _args(tmp_path)))[
        "pendulum/xsrl"]], reproduce.Clock(0), [], 0)
    assert st == {"pendulum/xsrl": "done"}  # every member has its summary: not run again
    # the same for a SAC population: seed 0's result is there, seed 1 runs alone
    (tmp_path / "repro" / "transfer" / "pendulum" / "open_loop_s0").mkdir(parents=True)
    (tmp_path / "repro" / "transfer" / "pendulum" / "open_loop_s0" / "result.json").write_text("{}")
    ol = dict((j[0], j) for j in reproduce.jobs_for("pendulum", [0, 1], _args(tmp_path)))["pendulum/transfer/open_loop"]
    assert "seeds=[1]" in ol[1] and ol[2] == [os.path.join(tr, "open_loop_s1", "result.json")]


def test_run_job_skips_done_and_cuts_on_time(tmp_path):
    log = []
    done = tmp_path / "result.json"
    ok = [sys.executable, "-c", f"open({str(done)!r}, 'w').write('{{}}')"]
    assert reproduce.run_job("a", ok, str(done), reproduce.Clock(0), log, 0) == "ran"
    assert reproduce.run_job("a", ok, str(done), reproduce.Clock(0), log, 0) == "done"  # not run again
    slow = [sys.executable, "-c", "import time; time.sleep(60)"]
    t = time.monotonic()
    assert reproduce.run_job("b", slow, str(tmp_path / "never"), reproduce.Clock(2), log, 0) == "cut"
    assert time.monotonic() - t < 30
    assert reproduce.run_job("c", slow, str(tmp_path / "never"), reproduce.Clock(5), log, 60) == "skipped"
    fail = [sys.executable, "-c", "raise SystemExit(3)"]
    assert reproduce.run_job("d", fail, str(tmp_path / "never"), reproduce.Clock(0), log, 0) == "failed"
    marker = tmp_path / "marker"
    assert reproduce.run_job("e", [sys.executable, "-c", "pass"], str(marker), reproduce.Clock(0), log, 0,
                             mark=True) == "ran" and marker.exists()
    assert [x["status"] for x in log] == ["ran", "done", "cut", "skipped", "failed", "ran"]


def test_pack_is_small_and_leaves_checkpoints(tmp_path):
    out = tmp_path / "repro"
    run = out / "srl" / "pendulum_xsrl_s0"
    (run / "checkpoints" / "3").mkdir(parents=True)
    (run / "checkpoints" / "3" / "big.json").write_text("{}")
    (run / "summary.json").write_text(json.dumps({"steps": 1}))
    (run / "metrics.jsonl").write_text("{}\n")
    report = out / "report"
    report.mkdir()
    (report / "table4.md").write_text("| x |")
    files = reproduce.pack(str(out), str(report), str(tmp_path / "pack"))
    assert len(files) <= 8 and "table4.md" in files
    with tarfile.open(tmp_path / "pack" / "runs_json.tgz") as t:
        names = t.getnames()
    assert "srl/pendulum_xsrl_s0/summary.json" in names and not any("checkpoints" in n for n in names)


def test_run_jobs_parallel_with_dependencies(tmp_path):
    def py(code):
        return [sys.executable, "-c", code]

    a, b, x, y = (str(tmp_path / n) for n in ("a", "b", "x", "y"))
    wait = "import os, time\nwhile not os.path.exists({!r}): time.sleep(0.05)\nopen({!r}, 'w').close()"
    jobs = [
        # x and y each wait for a file the other writes first: both finish only if they run at the same time
        ("x", py(f"open({x + '.go'!r}, 'w').close()\n" + wait.format(y + ".go", x)), x, []),
        ("y", py(f"open({y + '.go'!r}, 'w').close()\n" + wait.format(x + ".go", y)), y, []),
        ("a", py("raise SystemExit(1)"), a, []),
        ("needs_a", py("pass"), str(tmp_path / "na"), [a]),  # a failed: skipped, never started
        ("needs_x", py(f"import os; assert os.path.exists({x!r}); open({b!r}, 'w').close()"), b, [x]),
    ]
    log = []
    st = reproduce.run_jobs(jobs, reproduce.Clock(60), log, 0, parallel=2, logdir=str(tmp_path / "logs"))
    assert st == {"x": "ran", "y": "ran", "a": "failed", "needs_a": "skipped", "needs_x": "ran"}
    assert os.path.exists(tmp_path / "logs" / "a.log")
    # one at a time the same pair cannot both finish: the first is cut at the time limit, the second never starts
    for f in (x, y, x + ".go", y + ".go"):
        os.remove(f)
    st = reproduce.run_jobs(jobs[:2], reproduce.Clock(3), [], 0.5, parallel=1)
    assert st["x"] == "cut" and st["y"] == "skipped"


def test_a_unit_is_one_family_and_every_sac_population_on_it(tmp_path):
    """``--unit ENV/NAME``: the pretraining population of one family and the SAC populations on its phi (maze/xsrl),
    RAE's with the ground-truth policy RAE-explor needs, the baselines; ``--srl-time`` is the pretraining CLIs'
    wall-clock budget; a bad unit is refused with the valid ones."""
    args = _args(tmp_path, quick=False, srl_steps=163840, srl_time=780, sac_steps=480000)
    jobs = reproduce.unit_jobs("maze/xsrl", [0, 1, 2, 3, 4], args)
    assert [j[0] for j in jobs] == ["maze/xsrl", "maze/transfer/xsrl"]
    assert "max_time_s=780" in jobs[0][1] and "max_steps=163840" in jobs[0][1] and "seeds=[0,1,2,3,4]" in jobs[0][1]
    assert jobs[1][3] == jobs[0][2]  # SAC waits for every member's summary.json
    assert [j[0] for j in reproduce.unit_jobs("pendulum/rae", [0], args)] == [
        "pendulum/transfer/ground_truth", "pendulum/rae", "pendulum/rae_explor", "pendulum/transfer/rae",
        "pendulum/transfer/rae_explor"]
    assert {j[0] for j in reproduce.unit_jobs("maze/baselines", [0], args)} == {
        "maze/transfer/ground_truth", "maze/transfer/open_loop", "maze/transfer/random_network"}
    assert [j[0] for j in reproduce.unit_jobs("maze/figure6", [0], args)] == ["maze/figure6"]
    for bad in ("maze/foo", "pendulum/figure6", "moon/xsrl"):
        with pytest.raises(SystemExit, match="valid units: .*'maze/xsrl'"):
            reproduce.unit_jobs(bad, [0], args)


def test_plan_reads_a_units_measured_rates_before_the_benchmarks(tmp_path):
    """``--plan``: a unit's minutes from the rates a unit measured (its rates.json), else from docs/bench; the
    pretraining's fixed cost plus its member-steps over the population's rate; SAC's seconds per member and env
    step; a job without any rate says so; the env's SAC budget when none is given."""
    import unit_plan

    args = _args(tmp_path, quick=False, srl_steps=20480, sac_steps=100000)
    jobs = reproduce.unit_jobs("maze/xsrl", [0, 1, 2, 3, 4], args)
    rates = [{"card": "h100", "env": "maze", "job": "xsrl", "members": 5, "member_steps_per_s": 1000.0,
              "fixed_s": 200.0, "source": "r.json"},
             {"card": "h100", "env": "maze", "job": "transfer/xsrl", "members": 5, "s_per_member_env_step": 1e-4,
              "source": "r.json"}]
    rows = unit_plan.plan(jobs, "h100", 20480, 100000, rates)
    assert [r["job"] for r in rows] == ["maze/xsrl", "maze/transfer/xsrl"]
    assert abs(rows[0]["s"] - (200 + 5 * 20480 / 1000)) < 1e-6 and abs(rows[1]["s"] - 5 * 100000 * 1e-4) < 1e-6
    assert rows[0]["source"] == "r.json (xsrl, M=5)"
    # RAE without its own rate takes XSRL's; a card with nothing measured has no rate
    rae = unit_plan.plan(reproduce.unit_jobs("maze/rae", [0, 1, 2, 3, 4], args), "h100", 20480, 0, rates)
    assert {r["job"]: r["s"] for r in rae}["maze/rae"] == rows[0]["s"]
    assert "3,000,000" in {r["job"]: r["budget"] for r in rae}["maze/transfer/ground_truth"]  # the maze's own
    none = unit_plan.plan(jobs, "a100", 20480, 100000, rates)
    assert none[0]["s"] is None and "no measured rate" in none[0]["source"]
    assert unit_plan.print_plan("maze/xsrl", rows, "h100") == (rows[0]["s"] + rows[1]["s"]) / 60


def test_unit_rates_from_the_run_dirs_a_unit_left(tmp_path):
    """rates.json after a unit: the pretraining population's member-steps/s (members x the median per-member
    epoch rate after the first epoch) and its fixed cost (wall time less the steady epochs); SAC's seconds per
    member and env step; jobs that did not run to the end give none."""
    import unit_plan

    out = tmp_path / "repro"
    args = _args(tmp_path, quick=False, srl_steps=0, sac_steps=100000)
    jobs = reproduce.unit_jobs("maze/xsrl", [0, 1], args)
    for seed in (0, 1):
        d = out / "srl" / f"maze_xsrl_s{seed}"
        d.mkdir(parents=True)
        with open(d / "metrics.jsonl", "w") as f:
            for epoch, sps in enumerate((5.0, 100.0, 120.0, 110.0), 1):
                f.write(json.dumps({"step": 2048 * epoch, "steps_per_s": sps}) + "\n")
        json.dump({"steps": 4 * 2048, "stopped": "max_time"}, open(d / "summary.json", "w"))
    log = [{"job": "maze/xsrl", "status": "ran", "wall_s": 300.0},
           {"job": "maze/transfer/xsrl", "status": "ran", "wall_s": 50.0}]
    rates = unit_plan.unit_rates(str(out), jobs, log, "h100")
    assert json.load(open(out / "rates.json")) == rates
    pre, sac = rates
    assert pre["members"] == 2 and pre["member_steps_per_s"] == 2 * 110.0 and pre["steps_per_member"] == 8192
    assert abs(pre["fixed_s"] - (300 - 2 * 8192 / 220)) < 1e-9 and pre["stopped"] == ["max_time"]
    assert sac["s_per_member_env_step"] == 50.0 / (2 * 100000)
    assert unit_plan.unit_rates(str(out), jobs, [{"job": "maze/xsrl", "status": "cut", "wall_s": 9.0}], "h100") == []
