"""What a user's mistakes get from the CLIs (subprocesses, as a user runs them): one-line refusals that leave the run
directory as it was, resume=true/auto, a corrupt newest checkpoint, Ctrl-C and its resume, the progress line."""

from __future__ import annotations

import hashlib
import json
import os
import pathlib
import re
import shlex
import shutil
import signal
import subprocess
import sys
import time

from conftest import RAE_SMALL
from xsrl_jax.training.checkpoint import Checkpointer

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TESTSETS = os.environ["XSRL_TEST_TESTSETS"]  # conftest.py: one per test session
# conftest.py's small RAE, for long enough that a Ctrl-C after its first checkpoint lands before its end
RAE_RUN = RAE_SMALL + ["max_epochs=4"]


def _cmd(program, run_dir, args):
    testsets = [] if program == "transfer" else [f"testset_dir={TESTSETS}"]
    return [sys.executable, "-m", f"xsrl_jax.{program}", f"run_dir={run_dir}", *testsets, *args]


def _cli(program, run_dir, args, timeout=900):
    return subprocess.run(_cmd(program, run_dir, args), cwd=ROOT, capture_output=True, text=True, timeout=timeout)


# runs commands one after another in one Python process, each through its CLI's main() with its argv
_DRIVER = """
import contextlib, importlib, io, json, sys
out = []
for program, argv in json.loads(sys.argv[1]):
    err, code = io.StringIO(), 0
    sys.argv = argv
    try:
        with contextlib.redirect_stderr(err):
            importlib.import_module("xsrl_jax.cli." + program).main()
    except SystemExit as e:
        code = e.code
    out.append([code, err.getvalue()])
print(json.dumps(out))
"""


def _in_one_process(cases):
    """``[(program, run_dir, args), ...]`` as the commands of :func:`_cmd`, run in one Python process (the refusals
    exit before anything is built: one Python start and one import for them all); each one's exit status and stderr
    as a CompletedProcess."""
    jobs = [[program, _cmd(program, run_dir, args)[2:]] for program, run_dir, args in cases]
    p = subprocess.run([sys.executable, "-c", _DRIVER, json.dumps(jobs)], cwd=ROOT, capture_output=True, text=True,
                       timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    results = json.loads(p.stdout.strip().splitlines()[-1])
    return [subprocess.CompletedProcess(argv, code, "", err) for (_, argv), (code, err) in zip(jobs, results)]


def _ok(p):
    assert p.returncode == 0, f"{p.args} failed:\n{p.stdout[-3000:]}\n{p.stderr[-3000:]}"
    return p


def _message(p) -> str:
    """stderr without the lines optional backends may print on import."""
    return "\n".join(ln for ln in p.stderr.splitlines() if ln.strip() and not ln.startswith("Failed to import"))


def _tree_hash(d) -> dict:
    """Every path under ``d`` (files and directories) and its content hash: equal before and after = untouched."""
    out = {}
    for dirpath, dirs, files in os.walk(d):
        for name in dirs:
            out[os.path.relpath(os.path.join(dirpath, name), d) + "/"] = ""
        for name in files:
            p = os.path.join(dirpath, name)
            out[os.path.relpath(p, d)] = hashlib.sha256(open(p, "rb").read()).hexdigest()
    return out


def _refused(p, *words):
    msg = _message(p)
    assert p.returncode == 2, (p.args, p.returncode, p.stderr[-3000:])
    assert "Traceback" not in p.stderr and len(msg.splitlines()) == 1, p.stderr[-3000:]
    for w in words:
        assert w in msg, (w, msg)
    return msg


def test_config_errors_are_one_line_refusals_that_write_nothing(tmp_path):
    run_dir = tmp_path / "new"
    cases = [(("train", run_dir, args), words) for args, words in [
        (["num_envs=abc"], ["num_envs='abc'", "integer >= 1"]),
        (["num_envs=0"], ["num_envs=0", "integer >= 1"]),
        (["num_envs=-4"], ["num_envs=-4", "integer >= 1"]),
        (["+foo=1"], ["'foo'", "+foo=1", "num_envs"]),  # refused as foo=1 is (Hydra's struct mode takes + appends)
        (["+algo.w_lpbb=1"], ["algo.w_lpbb", "w_lpb"]),
        (["algo.lr=fast"], ["algo.lr='fast'", "number > 0"]),
        (["checkpoint_keep=0"], ["checkpoint_keep=0", "integer >= 1"]),
        (["resume=yes"], ["resume='yes'", "true, false or auto"]),
        (["num_envs=3"], ["num_envs (3)", "n_policies (2)"]),
        (["+env.options.substep=2"], ["substep", "substeps"]),
        (["resume=true"], ["resume=true", "no checkpoint", "resume=auto"]),  # a typo in run_dir starts nothing
    ]]
    # the other CLIs check their configs the same way
    cases += [(("rae", run_dir, ["+rae.foo=1"]), ["rae.foo", "latent_lambda"]),
              (("rae", run_dir, ["resume=true"]), ["no checkpoint"]), (("transfer", run_dir, ["+x=1"]), ["'x'"])]
    for p, (_, words) in zip(_in_one_process([c for c, _ in cases]), cases):
        _refused(p, *words)
    assert not os.path.exists(run_dir)
    # and each program in a process of its own, as a user runs it: exit status 2 and one line
    _refused(_cli("train", run_dir, ["num_envs=abc"], timeout=300), "num_envs='abc'", "integer >= 1")
    _refused(_cli("rae", run_dir, ["num_envs=0"], timeout=300), "num_envs=0")
    _refused(_cli("transfer", run_dir, ["sac.num_envs=0"], timeout=300), "sac.num_envs=0")
    assert not os.path.exists(run_dir)


def test_a_run_logs_to_its_run_dir_and_refused_commands_leave_it_as_it_was(small_run, tmp_path):
    """On conftest.py's small run (by the training CLI: resume=auto on a fresh run_dir starts it; early stopping
    ends it at epoch 3): its log and progress line, then refused commands on a copy of it."""
    run_dir = tmp_path / "run"  # a copy: a refused command that wrote would not reach the other tests' run
    shutil.copytree(small_run.path, run_dir)
    summary = json.load(open(run_dir / "summary.json"))
    assert summary["stopped"] == "early_stopping" and summary["epochs"] == 3
    assert not os.path.exists(run_dir / ".hydra")  # Hydra writes nothing into run_dir
    log = open(run_dir / "train.log").read()
    assert log.startswith("command: python -m xsrl_jax.train") and "epoch 3/3" in log and "stopped (early_stopping)" \
        in log
    # the progress line: epochs until the early stopping horizon (3 from the start), an ETA, what happens after 100 %
    err = small_run.stderr.replace("\r", "\n")
    assert "epochs until early stopping" in err and "0/3" in err and "3/3" in err and "<" in err
    after = err[err.index("3/3"):]
    for word in ("now=video", "now=checkpoint", "now=summary"):
        assert word in after, word
    assert [f for f in os.listdir(run_dir / "videos") if f.endswith(".gif")]  # the video it announced
    before = _tree_hash(run_dir)
    cases = [
        (["num_envs=-4"], ["num_envs=-4"]),
        ([], ["already holds checkpoints", "resume=true"]),  # resume=false on a run with checkpoints
        (["resume=true", "seed=1"], ["refusing to resume"]),  # another config
        (["resume=true", "algo.lr=0"], ["algo.lr=0"]),
    ]
    for p, (_, words) in zip(_in_one_process([("train", run_dir, small_run.args + args) for args, _ in cases]),
                             cases):
        _refused(p, *words)
    assert _tree_hash(run_dir) == before


def test_a_corrupt_newest_checkpoint_names_the_last_intact_one_and_the_way_on(small_run, tmp_path):
    src = pathlib.Path(small_run.path)
    run_dir = tmp_path / "run"
    shutil.copytree(src, run_dir)
    ck = Checkpointer(str(run_dir / "checkpoints"))
    assert ck.all_steps() == [2, 3]  # checkpoint_keep=2
    state = run_dir / "checkpoints" / "3" / "state"
    victim = max((os.path.join(dp, f) for dp, _, fs in os.walk(state) for f in fs), key=os.path.getsize)
    with open(victim, "r+b") as f:  # one garbled byte in the largest file of the newest checkpoint
        f.seek(os.path.getsize(victim) // 2)
        b = f.read(1)
        f.seek(-1, os.SEEK_CUR)
        f.write(bytes([b[0] ^ 0xFF]))
    before = _tree_hash(run_dir)
    cmd = small_run.args + ["resume=true", "max_epochs=4", "early_stopping.enabled=false"]
    msg = _refused(_cli("train", run_dir, cmd, timeout=300), "checksum mismatch", "epoch 2", "mv ")
    assert _tree_hash(run_dir) == before
    mv = shlex.split(re.search(r"\((mv [^)]*)\)", msg).group(1))  # the way on it names, then the same command
    subprocess.run(mv, check=True)
    resumed = _ok(_cli("train", run_dir, cmd))
    assert "Traceback" not in resumed.stderr
    s = json.load(open(run_dir / "summary.json"))
    assert s["epochs"] == 4 and s["loss_history"][:3] == json.load(open(src / "summary.json"))["loss_history"]


def _start(program, run_dir, args):
    return subprocess.Popen(_cmd(program, run_dir, args), cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)


def _interrupt_after_first_checkpoint(proc, run_dir, wait):
    wait(proc, run_dir)
    assert proc.poll() is None, proc.communicate()[1][-3000:]
    t0 = time.time()
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    return time.time() - t0, err


def test_ctrl_c_stops_at_once_keeps_the_last_epoch_and_resume_continues_bit_for_bit(small_run, tmp_path,
                                                                                       checkpoint_wait):
    full = pathlib.Path(small_run.path)
    run_dir = tmp_path / "run"
    proc = _start("train", run_dir, small_run.args + ["progress=false"])
    waited, err = _interrupt_after_first_checkpoint(proc, run_dir, checkpoint_wait)
    assert proc.returncode == 130 and "Traceback" not in err, err[-3000:]
    assert waited < 20, waited  # not the end of the epoch in progress, nor of the run
    kept = Checkpointer(str(run_dir / "checkpoints")).latest_step()
    assert kept is not None and not os.path.exists(run_dir / "summary.json")
    msg = _message(subprocess.CompletedProcess([], 130, "", err)).splitlines()[-1]
    assert f"epoch {kept} (the last finished) is kept" in msg and "resume=true" in msg
    assert "interrupted" in open(run_dir / "train.log").read()
    resume = shlex.split(msg.split("continue it with: ", 1)[1])  # the command it names
    assert resume[:3] == ["python", "-m", "xsrl_jax.train"]
    p = _ok(subprocess.run([sys.executable, *resume[1:]], cwd=ROOT, capture_output=True, text=True, timeout=900))
    assert "Traceback" not in p.stderr
    a, b = json.load(open(full / "summary.json")), json.load(open(run_dir / "summary.json"))
    assert b["epochs"] == a["epochs"] == 3
    assert b["loss_history"] == a["loss_history"] and b["test_next_frame_error"] == a["test_next_frame_error"]


def test_rae_ctrl_c_and_resume_auto(tmp_path, checkpoint_wait):
    run_dir = tmp_path / "rae"
    proc = _start("rae", run_dir, RAE_RUN + ["resume=auto"])
    waited, err = _interrupt_after_first_checkpoint(proc, run_dir, checkpoint_wait)
    assert proc.returncode == 130 and "Traceback" not in err and "resume=true" in err, err[-3000:]
    kept = Checkpointer(str(run_dir / "checkpoints")).latest_step()
    p = _ok(_cli("rae", run_dir, RAE_RUN + ["resume=auto"]))  # auto: continues it
    s = json.load(open(run_dir / "summary.json"))
    assert kept is not None and s["epochs"] == 4 and len(s["loss_history"]) == 4
    assert "resumed at epoch" in open(run_dir / "rae.log").read() and "Traceback" not in p.stderr


def test_every_command_refuses_the_same_way(tmp_path):
    """One convention (xsrl_jax/cli/command.py): a refused command is one line, exit status 2, whichever command; the
    list keys of every population command are parsed alike (xsrl_jax/cli/lists.py)."""
    out = tmp_path / "out"
    jobs = [("evaluate", ["xsrl_jax.evaluate"], ["usage"]),
            ("evaluate", ["xsrl_jax.evaluate", f"run_dir={out}", "epoch=x"], ["epoch='x'", "integer >= 0"]),
            ("sac_population", ["xsrl_jax.sac_population", "seeds=3", f"run_dir={out}"], ["seeds=3", "non-empty list"]),
            ("sac_population", ["xsrl_jax.sac_population", "seeds=[0,x]", f"run_dir={out}"], ["'x' is not a seed"]),
            ("train", ["xsrl_jax.train", "seeds=[0,x]", f"run_dir={out}"], ["'x' is not a seed"]),
            ("train", ["xsrl_jax.train", "seeds=[1,1]", f"run_dir={out}"], ["repeats 1"]),
            ("rae", ["xsrl_jax.rae", "seed=1", "seeds=[0,1]", f"run_dir={out}"], ["either seed= or seeds="])]
    p = subprocess.run([sys.executable, "-c", _DRIVER, json.dumps([[prog, argv] for prog, argv, _ in jobs])], cwd=ROOT,
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    for (code, err), (_, argv, words) in zip(json.loads(p.stdout.strip().splitlines()[-1]), jobs):
        _refused(subprocess.CompletedProcess(argv, code, "", err), *words)
    assert not os.path.exists(out)
