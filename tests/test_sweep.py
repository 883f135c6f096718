"""benchmarks/sweep.py: the cross product, presets, dry run; real tiny jobs on the local and Ray backends."""

import contextlib
import csv
import io
import json
import os
import shutil
import signal
import subprocess
import sys
import time
import types

import pytest

from conftest import ROOT, read_scalars, run_dirs, run_sweep
from benchmarks import sweep

SWEEP = str(ROOT / "benchmarks" / "sweep.py")
TINY = ["--", "--num-steps", "256", "--num-minibatches", "2", "--update-epochs", "1", "--no-compile"]


def dry_run(*flags):
    """The sweep's commands, in this process (the scripts imported once for the sweep's resolving)."""
    said = io.StringIO()
    with contextlib.redirect_stdout(said):
        assert sweep.main(["--dry-run", *flags]) == 0
    return [line.split() for line in said.getvalue().splitlines()]


def flag(cmd, name):
    return cmd[cmd.index(name) + 1]


def test_cross_product_and_default_seeds():
    args = sweep.parse_args(["--scripts", "rpo_continuous.py", "ppo_continuous.py", "--env-ids", "A-v0", "B-v1"])
    assert args.seeds == 10 == sweep.PAPER_SEEDS
    cmds = dry_run("--scripts", "rpo_continuous.py", "ppo_continuous.py", "--env-ids", "Pendulum-v1",
                   "dm_control/walker-walk-v0", "--total-timesteps", "8000000", "--", "--gamma", "0.98")
    assert len(cmds) == 2 * 2 * 10
    combos = {(c[1].rsplit("/", 1)[1], flag(c, "--env-id"), int(flag(c, "--seed"))) for c in cmds}
    assert combos == {(s, e, seed) for s in ("rpo_continuous.py", "ppo_continuous.py")
                      for e in ("Pendulum-v1", "dm_control/walker-walk-v0") for seed in range(1, 11)}
    for c in cmds:  # the extra flags reach every job, after the sweep's own
        assert c[-2:] == ["--gamma", "0.98"] and flag(c, "--total-timesteps") == "8000000"
        assert flag(c, "--exp-name") == c[1].rsplit("/", 1)[1][:-3]


def test_presets():
    table3 = dry_run("--preset", "table3")
    assert len(table3) == 11 * 4 * 10
    assert {flag(c, "--exp-name") for c in table3} == {"ppo", "rad", "drac", "rpo"}
    assert "dm_control/pendulum-swingup-v0" in {flag(c, "--env-id") for c in table3}
    for name, (_, methods, _) in sweep.PRESETS.items():
        cmds = dry_run("--preset", name, "--seeds", "1")
        assert {flag(c, "--exp-name") for c in cmds} == {sweep.METHODS[m].exp_name for m in methods}, name
        assert all((ROOT / c[1].rsplit("/", 1)[1]).exists() for c in cmds)
    alpha = dry_run("--preset", "alpha", "--seeds", "1")
    assert {flag(c, "--rpo-alpha") for c in alpha if "--rpo-alpha" in c} >= {"0.001", "0.5", "1000"}
    dists = dry_run("--preset", "dists", "--seeds", "1", "--env-ids", "Hopper-v4")
    assert sorted((flag(c, "--exp-name"), flag(c, "--dist") if "--dist" in c else "normal") for c in dists) == sorted(
        (b if d == "normal" else f"{b}_{d}", d) for b in ("ppo", "rpo") for d in ("normal", "laplace", "gumbel"))
    entropy = dry_run("--preset", "entropy", "--seeds", "1", "--env-ids", "dm_control/walker-stand-v0")
    assert sorted(flag(c, "--ent-coefs") for c in entropy if "--ent-coefs" in c) == sorted(
        ["0", "0.01", "0.05", "0.5", "1", "10"])
    assert len(dry_run("--preset", "dmc", "--seeds", "1")) == 2 * 51
    dmc48 = dry_run("--preset", "dmc48", "--seeds", "2")  # CleanRL's 48: seed 1 of every task and method first
    tasks = [flag(c, "--env-id") for c in dmc48]
    cleanrl = {row["task"] for row in csv.DictReader(open(ROOT / "benchmarks/results/dmc-48/cleanrl-8m.csv"))}
    assert len(set(tasks)) == 48 and set(tasks) == cleanrl  # the tasks of CleanRL's published table
    assert [flag(c, "--seed") for c in dmc48] == ["1"] * 96 + ["2"] * 96
    mujoco, anneal = ({(flag(c, "--env-id"), flag(c, "--exp-name")) for c in dry_run("--preset", p, "--seeds", "1")}
                      for p in ("mujoco", "anneal"))
    assert {m for _, m in mujoco & anneal} == {"ppo", "rpo"}  # figures 10, 11 and 4 on one --out: no run twice
    dists, pybullet = ({(flag(c, "--env-id"), flag(c, "--exp-name")) for c in dry_run(
        "--preset", p, "--seeds", "1", "--env-ids", "AntBulletEnv-v0")} for p in ("dists", "pybullet"))
    assert dists & pybullet == pybullet  # figure 9's Ant runs are figure 5's Gaussian ones


def test_preset_names_a_missing_script(monkeypatch):
    monkeypatch.setattr(sweep, "SCRIPTS", ["ppo_continuous.py", "rpo_continuous.py"])
    with pytest.raises(SystemExit, match="needs rad_drac_ppo.py"):
        sweep.select(sweep.parse_args(["--preset", "table3"]))


def test_dry_run_runs_nothing(tmp_path):
    result = run_sweep("--methods", "ppo", "--env-ids", "Pendulum-v1", "--seeds", "2", "--out", str(tmp_path / "o"),
                       "--dry-run", cwd=tmp_path)
    assert result.returncode == 0 and len(result.stdout.splitlines()) == 2
    assert list(tmp_path.iterdir()) == []


def markers(out):
    return {p.stem: json.loads(p.read_text()) for p in (out / "_jobs").glob("*.json")}


@pytest.mark.parametrize("backend", ["local", "ray"])
def test_real_jobs_failure_and_rerun(tmp_path, backend):
    if backend == "ray":
        pytest.importorskip("ray")
    out = tmp_path / "runs"
    flags = ["--methods", "ppo", "rpo", "--env-ids", "Pendulum-v1", "NoSuchEnv-v0", "--seeds", "1",
             "--total-timesteps", "512", "--out", str(out), "--workers", "2", "--backend", backend, *TINY]
    result = run_sweep(*flags, cwd=tmp_path)
    assert result.returncode == 1, result.stdout + result.stderr
    status = markers(out)
    assert {k: v["status"] for k, v in status.items() if k.startswith("Pendulum")} == {
        "Pendulum-v1__ppo__1": 0, "Pendulum-v1__rpo__1": 0}
    assert all(status[f"NoSuchEnv-v0__{m}__1"]["status"] != 0 for m in ("ppo", "rpo"))
    for m in ("ppo", "rpo"):  # listed at the end, with the log that says why
        log = out / "_jobs" / f"NoSuchEnv-v0__{m}__1.log"
        assert f"FAILED NoSuchEnv-v0__{m}__1: status 1, log {log}" in result.stdout
        assert "unknown env id 'NoSuchEnv-v0'" in log.read_text()
    assert sorted(d.name.rsplit("__", 1)[0] for d in run_dirs(out)) == ["Pendulum-v1__ppo__1", "Pendulum-v1__rpo__1"]

    again = run_sweep(*flags, cwd=tmp_path)
    assert again.returncode == 1
    assert "4 jobs, 2 already done (finished), 2 to run" in again.stdout
    assert len(run_dirs(out)) == 2  # the finished jobs did not run again
    assert markers(out)["Pendulum-v1__ppo__1"] == status["Pendulum-v1__ppo__1"]


def interrupt_when_checkpointed(cmd, run_glob, cwd):
    """Start a sweep, SIGINT it once a run matching run_glob is in its training loop; returns its stdout."""
    proc = subprocess.Popen(cmd, cwd=cwd, stdout=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while not list(run_glob()) and time.time() < deadline:
        time.sleep(0.2)
    time.sleep(0.5)  # the iteration-0 checkpoint is written: the job is in its training loop
    proc.send_signal(signal.SIGINT)
    stdout, _ = proc.communicate(timeout=120)
    assert proc.returncode == 130, stdout
    return stdout


# the entropy sweep's runs are named by their coefficient, not by the --exp-name given: resume must not repeat it
@pytest.mark.parametrize("method", ["rpo", "ppo_ent0.01"])
def test_interrupt_keeps_finished_jobs_and_a_rerun_resumes_the_stopped_one(method, tmp_path):
    out = tmp_path / "runs"
    steps = 256 * 100  # long enough not to end before the signal, on a busy machine too
    first = ["--methods", "ppo", "--env-ids", "Pendulum-v1", "--seeds", "1", "--total-timesteps", str(steps),
             "--out", str(out), *TINY, "--checkpoint-every", "2"]
    assert run_sweep(*first, cwd=tmp_path).returncode == 0
    long = ["--methods", "ppo", method, "--env-ids", "Pendulum-v1", "--seeds", "1", "--total-timesteps", str(steps),
            "--out", str(out), "--workers", "1", *TINY, "--checkpoint-every", "2"]
    stdout = interrupt_when_checkpointed([sys.executable, SWEEP, *long],
                                         lambda: out.glob(f"Pendulum-v1__{method}__1__*/checkpoint.pt"), tmp_path)
    assert "rerun the same command" in stdout
    status = markers(out)
    assert status["Pendulum-v1__ppo__1"]["status"] == 0  # finished before: untouched
    assert status[f"Pendulum-v1__{method}__1"]["status"] == 75  # stopped, with its checkpoint written
    (stopped,) = out.glob(f"Pendulum-v1__{method}__1__*")

    again = run_sweep(*long, cwd=tmp_path)
    assert again.returncode == 0, again.stdout + again.stderr
    assert "1 to run (1 resumed)" in again.stdout
    assert list(out.glob(f"Pendulum-v1__{method}__1__*")) == [stopped]  # continued in its folder
    lr_steps = [s for s, _ in read_scalars(stopped)["charts/learning_rate"]]
    assert lr_steps == list(range(256, steps + 1, 256))


def test_the_entropy_sweep_script_as_a_job_resumes_its_runs(tmp_path):
    """`--scripts ppo_entropy_sweep.py` makes one job a coefficient, named as the script names its runs
    (`..._ent<c>`), so that each run has one job that resumes it; a rerun after an interrupt continues the stopped
    run in its folder and then trains the rest, once each."""
    out, steps = tmp_path / "runs", 256 * 60
    cmd = ["--scripts", "ppo_entropy_sweep.py", "--env-ids", "Pendulum-v1", "--seeds", "1", "--total-timesteps",
           str(steps), "--out", str(out), "--workers", "1", *TINY, "--checkpoint-every", "2",
           "--ent-coefs", "0.01", "0"]
    assert [flag(c, "--exp-name") for c in dry_run(*cmd)] == ["ppo_entropy_sweep"] * 2
    assert len(dry_run("--scripts", "ppo_entropy_sweep.py", "--env-ids", "Pendulum-v1", "--seeds", "1")) == 6
    first = "Pendulum-v1__ppo_entropy_sweep_ent0.01__1__*"
    interrupt_when_checkpointed([sys.executable, SWEEP, *cmd], lambda: out.glob(first + "/checkpoint.pt"), tmp_path)
    assert markers(out)["Pendulum-v1__ppo_entropy_sweep_ent0.01__1"]["status"] == 75
    (stopped,) = out.glob(first)
    again = run_sweep(*cmd, cwd=tmp_path)
    assert again.returncode == 0, again.stdout + again.stderr
    assert "2 to run (1 resumed)" in again.stdout
    runs = sorted(d.name.rsplit("__", 1)[0] for d in run_dirs(out))
    assert runs == ["Pendulum-v1__ppo_entropy_sweep_ent0.01__1", "Pendulum-v1__ppo_entropy_sweep_ent0__1"]
    assert list(out.glob(first)) == [stopped]  # continued in its folder
    for run in run_dirs(out):  # each on one continuous step axis, to the end
        assert [s for s, _ in read_scalars(run)["charts/learning_rate"]] == list(range(256, steps + 1, 256)), run


def test_a_rerun_with_other_arguments_is_refused_and_an_explicit_default_is_not(tmp_path):
    """A job is its resolved arguments: a rerun that changes the experiment (the budget, a flag after `--`) neither
    skips the finished job as done nor resumes it; it stops with one line that names the fields and the ways out.
    A default given explicitly (`--dist normal`) is the same job; flags that --resume accepts may change."""
    out = tmp_path / "runs"
    base = ["--methods", "ppo", "--env-ids", "Pendulum-v1", "--seeds", "1", "--out", str(out), *TINY]
    assert run_sweep(*base[:-len(TINY)], "--total-timesteps", "256", *TINY, cwd=tmp_path).returncode == 0
    marker = markers(out)["Pendulum-v1__ppo__1"]
    for flags, said in [(["--total-timesteps", "512", *TINY], "--total-timesteps 256 then, 512 now"),
                        (["--total-timesteps", "256", *TINY, "--gamma", "0.9"], "--gamma 0.99 then, 0.9 now")]:
        result = run_sweep(*base[:-len(TINY)], *flags, cwd=tmp_path)
        assert result.returncode == 1 and result.stdout.count("\n") == 0, result.stdout + result.stderr
        (line,) = result.stderr.strip().splitlines()
        assert line.startswith("error: job Pendulum-v1__ppo__1 in ") and said in line, line
        assert "num-iterations" not in line  # what check_args computes is said only when alone
        assert "pick another --out" in line and "Pendulum-v1__ppo__1.json" in line, line
    assert markers(out)["Pendulum-v1__ppo__1"] == marker and len(run_dirs(out)) == 1  # nothing ran
    same = run_sweep(*base[:-len(TINY)], "--total-timesteps", "256", *TINY, "--checkpoint-every", "3", "--compile",
                     "--dist", "normal", "--gamma=0.99", cwd=tmp_path)
    assert same.returncode == 0 and "1 already done (finished), 0 to run" in same.stdout, same.stdout + same.stderr


def copy_of_the_repo(tmp_path):
    """The scripts and benchmarks/ in a folder of their own: a clone whose script files a user edits."""
    repo = tmp_path / "repo"
    (repo / "benchmarks").mkdir(parents=True)
    for script in [*sweep.SCRIPTS, sweep.BATCHED]:
        shutil.copy(ROOT / script, repo / script)
    for module in (ROOT / "benchmarks").glob("*.py"):
        shutil.copy(module, repo / "benchmarks" / module.name)
    return repo


def test_an_edited_default_in_the_script_file_is_another_experiment(tmp_path):
    """The single-file workflow: edit a default in the script, rerun the sweep. The runs record the arguments they
    ran with, the sweep resolves its command with the edited script's parser: the finished job is not skipped as
    done (nor a checkpoint resumed with the old arguments), the rerun is refused and names the field."""
    repo, out = copy_of_the_repo(tmp_path), tmp_path / "runs"
    cmd = [sys.executable, str(repo / "benchmarks" / "sweep.py"), "--methods", "ppo", "--env-ids", "Pendulum-v1",
           "--seeds", "1", "--total-timesteps", "256", "--out", str(out), *TINY]
    assert subprocess.run(cmd, cwd=tmp_path, capture_output=True, timeout=300).returncode == 0
    script = repo / "ppo_continuous.py"
    text = script.read_text()
    assert text.count("gamma: float = 0.99") == 1
    script.write_text(text.replace("gamma: float = 0.99", "gamma: float = 0.9"))
    again = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert again.returncode == 1 and "--gamma 0.99 then, 0.9 now" in again.stderr, again.stdout + again.stderr
    assert len(run_dirs(out)) == 1


def test_flags_the_sweep_sets_and_repeated_names_are_refused(monkeypatch, tmp_path):
    """Flags after `--` that the sweep sets itself would name runs the reruns never find (or resume another run);
    one that a method sets would mislabel its runs; a method or task given twice makes two jobs of one name. Each is
    one line, before anything runs."""
    monkeypatch.chdir(tmp_path)
    base = ["--methods", "ppo", "--env-ids", "Pendulum-v1", "--seeds", "2", "--dry-run"]
    for extra, said in [(["--seed", "2"], "set --seed"), (["--exp-name", "x"], "set --exp-name"),
                        (["--exp_name=x"], "set --exp-name"), (["--runs-dir", "x"], "set --runs-dir"),
                        (["--resume", "x"], "set --resume"), (["--stop-after", "512"], "set --stop-after"),
                        (["--total-timesteps", "4096"], "set --total-timesteps"),
                        (["--env-id", "Hopper-v4"], "set --env-id")]:
        with pytest.raises(SystemExit, match=f"error: the flags after -- {said}, which the sweep sets itself"):
            sweep.main([*base, "--", *extra])
    with pytest.raises(SystemExit, match="change --dist, which method ppo_normal sets"):
        sweep.main(["--methods", "ppo_normal", *base[2:], "--", "--dist", "laplace"])
    with pytest.raises(SystemExit, match="change --ent-coefs, which method ppo_ent0.01 sets"):
        sweep.main(["--methods", "ppo_ent0.01", *base[2:], "--", "--ent-coefs", "0.5", "0"])
    with pytest.raises(SystemExit, match="error: method ppo is given twice"):
        sweep.main(["--methods", "ppo", "rpo", "ppo", *base[2:]])
    with pytest.raises(SystemExit, match="error: task Pendulum-v1 is given twice"):
        sweep.main([*base[:2], "--env-ids", "Pendulum-v1", "Pendulum-v1", *base[4:]])
    with pytest.raises(SystemExit, match="refuses the flags .* Unrecognized options: --no-such"):
        sweep.main([*base, "--", "--no-such", "1"])
    assert list(tmp_path.iterdir()) == []


def test_a_repeated_coefficient_and_stop_after_0_are_refused(monkeypatch, tmp_path):
    """An entropy coefficient given twice in any spelling (0 and 0.0, 0.01 and 1e-2) is one job name twice; --stop-after
    0 is a count below 1, like --seeds 0. Each is one line, before anything runs."""
    monkeypatch.chdir(tmp_path)
    base = ["--scripts", "ppo_entropy_sweep.py", "--env-ids", "Pendulum-v1", "--seeds", "1", "--dry-run"]
    for coefs, name in [(["0", "0.0"], "0"), (["0.01", "0.5", "1e-2"], "0.01")]:  # the script's own refusal
        with pytest.raises(SystemExit, match=f"^error: ppo_entropy_sweep.py refuses the flags --ent-coefs "
                                             f"{' '.join(coefs)}: --ent-coefs gives {name} more than once"):
            sweep.main([*base, "--", "--ent-coefs", *coefs])
    for count in ("0", "-1"):
        with pytest.raises(SystemExit, match="^error: --seeds, --workers, --total-timesteps and --stop-after must be"):
            sweep.main(["--methods", "ppo", *base[2:], "--stop-after", count])
    assert list(tmp_path.iterdir()) == []


def test_stop_after_runs_a_sweep_in_pieces(tmp_path):
    """`--stop-after` stops every run there, on the schedule of --total-timesteps; the same command again has nothing
    to do; a larger value continues each run in its folder, and none runs it to the end. The markers, runs.csv and
    the table say how far each run got, of which schedule."""
    out, steps = tmp_path / "runs", 256 * 4
    cmd = ["--methods", "ppo", "--env-ids", "Pendulum-v1", "--seeds", "1", "--total-timesteps", str(steps),
           "--out", str(out), *TINY]
    first = run_sweep(*cmd[:-len(TINY)], "--stop-after", "500", *TINY, cwd=tmp_path)
    assert first.returncode == 0, first.stdout + first.stderr
    # the sweep ends with its folder's plot.py command, its paths relative to where the sweep ran
    assert first.stdout.splitlines()[-1] == "[sweep] figures and tables: python " \
        f"{ROOT / 'benchmarks' / 'plot.py'} runs --out runs/figures", first.stdout
    marker = markers(out)["Pendulum-v1__ppo__1"]
    assert (marker["state"], marker["global_step"], marker["total_timesteps"], marker["stop_after"]) == (
        "stopped_early", 512, steps, 500)
    (run,) = run_dirs(out)
    figures = tmp_path / "figures"
    plotted = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "plot.py"), str(out), "--out", str(figures),
                              "--reps", "50"], capture_output=True, text=True, timeout=300)
    assert plotted.returncode == 0, plotted.stderr
    with open(figures / "runs.csv") as f:
        (row,) = csv.DictReader(f)
    assert (row["last_step"], row["total_timesteps"], row["state"]) == ("512", str(steps), "stopped_early")
    # Pendulum's episodes of 200 steps end at 200 and 400: none in the run's last tenth, (460.8, 512]
    assert "| – (no seed logged an episode in its last tenth; 512 of 1.02k steps) |" in (figures / "table.md").read_text()
    same = run_sweep(*cmd[:-len(TINY)], "--stop-after", "500", *TINY, cwd=tmp_path)
    assert "1 already done (finished, or at --stop-after 500), 0 to run" in same.stdout, same.stdout + same.stderr
    longer = run_sweep(*cmd[:-len(TINY)], "--stop-after", "768", *TINY, cwd=tmp_path)
    assert longer.returncode == 0 and "1 to run (1 resumed)" in longer.stdout, longer.stdout + longer.stderr
    assert markers(out)["Pendulum-v1__ppo__1"]["global_step"] == 768
    rest = run_sweep(*cmd, cwd=tmp_path)
    assert rest.returncode == 0 and "1 to run (1 resumed)" in rest.stdout, rest.stdout + rest.stderr
    assert run_dirs(out) == [run] and markers(out)["Pendulum-v1__ppo__1"]["state"] == "finished"
    assert [s for s, _ in read_scalars(run)["charts/learning_rate"]] == list(range(256, steps + 1, 256))


def test_a_rerun_refreshes_the_record_of_a_job_it_skips_as_done(tmp_path, capsys):
    """A driver SIGKILLed leaves its job's marker as it started ({"status": null}, no state nor step); its orphan
    finishes the run. The rerun skips the job as done and brings its marker up to the run's status.json, keeping
    what it said of the job (its command, pid, host); the exit status nobody saw stays null."""
    out = tmp_path / "runs"
    flags = ["--methods", "ppo", "--env-ids", "Pendulum-v1", "--seeds", "1", "--total-timesteps", "512",
             "--out", str(out), *TINY]
    assert run_sweep(*flags, cwd=tmp_path).returncode == 0
    path = out / "_jobs" / "Pendulum-v1__ppo__1.json"
    ended = json.loads(path.read_text())
    started = {k: ended[k] for k in ("job", "command", "log", "pid", "host", "runner_pid")}
    path.write_text(json.dumps({"status": None, **started, "started": "2025-01-01 00:00:00"}))  # as the kill left it
    assert sweep.main(flags) == 0
    assert "1 jobs, 1 already done (finished), 0 to run" in capsys.readouterr().out
    marker = json.loads(path.read_text())
    (run,) = run_dirs(out)
    assert {k: marker[k] for k in started} == started and marker["status"] is None and "refreshed" in marker
    assert (marker["run"], marker["state"], marker["global_step"], marker["total_timesteps"], marker["done"]) == (
        str(run), "finished", 512, 512, True)
    assert sweep.main(flags) == 0 and json.loads(path.read_text()) == marker  # up to date: left as it is


def test_ray_jobs_get_the_drivers_compile_cache(monkeypatch, tmp_path):
    """On a cluster a job runs in its node's environment: the driver's TORCHINDUCTOR_CACHE_DIR goes with it (Ray's
    runtime_env), so that one cache on a shared disk spares every node the compilation."""
    seen = {}

    class Stop(Exception):
        pass

    def init(**kwargs):
        seen.update(kwargs)
        raise Stop

    monkeypatch.setitem(sys.modules, "ray", types.SimpleNamespace(init=init))
    monkeypatch.setenv("TORCHINDUCTOR_CACHE_DIR", str(tmp_path / "cache"))
    with pytest.raises(Stop):
        sweep.run_ray([], tmp_path, "ray://head:10001", 1, None, lambda: False)
    assert seen["address"] == "ray://head:10001"
    assert seen["runtime_env"] == {"env_vars": {"TORCHINDUCTOR_CACHE_DIR": str(tmp_path / "cache")}}


def test_a_jobs_flags_are_read_by_the_scripts_parser():
    """`--a-b v`, `--a_b v` and `--a-b=v` are one flag to tyro, and 1e-2 is 0.01: the same resolved job either way,
    and an entropy-sweep job finds its coefficients in any spelling."""
    resolve = sweep.resolve
    assert resolve("ppo_continuous.py", ("--gamma=1e-2", "--no-compile", "--seed", "-1")) == resolve(
        "ppo_continuous.py", ("--gamma", "0.01", "--no_compile", "--seed=-1"))
    method = sweep.script_method("ppo_entropy_sweep.py")
    for extra in (["--ent-coefs=0.5", "0"], ["--ent_coefs", "0.5", "0"], ["--ent-coefs", "5e-1", "0.0"]):
        assert [m.label for m in sweep.one_run_each([method], extra)] == ["ppo_entropy_sweep_ent0.5",
                                                                          "ppo_entropy_sweep_ent0"]


def test_every_task_of_every_preset_builds():
    """Every preset lists only tasks that run on the supported stack (Pusher-v4 needs mujoco<3: Pusher-v5 instead):
    each gym id is made, reset and stepped once, as the scripts import their families. The DeepMind Control suite
    (the dmc preset's 51 tasks) is stepped task by task in test_dm_control.py, the batched tasks in test_batched.py:
    here they are only matched against those lists."""
    import gymnasium as gym
    from conftest import load_script

    script = load_script("ppo_continuous.py")
    tasks = {t for name, (_, _, ts) in sweep.PRESETS.items() if name not in ("dmc", "dmc48", "isaacgym")
             for t in (ts() if callable(ts) else ts)}
    assert "Pusher-v5" in tasks and "Pusher-v4" not in tasks
    for task in sorted(tasks):
        script.import_env_family(task)
        env = gym.make(task)
        env.reset(seed=0)
        env.step(env.action_space.sample())
        env.close()
    from dm_control import suite

    assert sweep.all_dmc_tasks() == [f"dm_control/{d}-{t}-v0" for d, t in suite.ALL_TASKS]
    assert set(sweep.PRESETS["isaacgym"][2]) == set(load_script(sweep.BATCHED).TASKS)


def test_the_pybullet_preset_names_minitaur_once_after_a_script_registered_it():
    """The scripts register MinitaurBulletEnv-v0 themselves: a sweep in a process that ran one (a worker of this
    suite) must still list it once, last."""
    from conftest import load_script

    load_script("ppo_continuous.py").import_env_family("MinitaurBulletEnv-v0")
    tasks = sweep.pybullet_tasks()
    assert len(tasks) == len(set(tasks)) and tasks[0] == "AntBulletEnv-v0" and tasks[-1] == "MinitaurBulletEnv-v0"


def test_batched_runs_of_older_scripts_read_as_task_version_1(tmp_path):
    """A batched run from before checkpoints recorded the task's version is of version 1, as the script reads it:
    the sweep takes an old Cartpole run (still version 1) as its job's, and refuses an old BallBalance one (now
    version 2) naming the version, not a flag that does not exist."""
    out = tmp_path / "runs"
    for task, said in (("Cartpole", None), ("BallBalance", "task_version 1 then, 2 now")):
        job = sweep.Job(sweep.METHODS["ppo_batched"], task, 1, 1024, ("--num-envs", "8", "--engine", "mujoco"))
        resolved = sweep.resolve(job.method.script, tuple(job.command(out)[2:]))
        folder = out / f"{job.run_prefix()}1797000000"
        folder.mkdir(parents=True)
        old = {k: v for k, v in resolved.items() if k != "task_version"}  # what an older script recorded
        (folder / "status.json").write_text(json.dumps({"state": "finished", "args": old}))
        assert sweep.changed_args(job, out, resolved) == ({} if said is None else {"task_version": (1, 2)})
        if said:
            with pytest.raises(SystemExit) as refused:
                sweep.refuse_changed(out, [job], {job.name: resolved})
            assert f"({said})" in refused.value.code, refused.value.code
