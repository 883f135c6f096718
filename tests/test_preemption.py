"""benchmarks/sweep.py survives pre-emption: jobs and drivers SIGKILLed at random moments (no handler runs), on the
local and Ray backends; a killed driver's orphan keeps its job's lock, and a rerun waits for it; SIGHUP stops a
driver as SIGTERM does. Seeded (PREEMPTION_SEED) so that a failure can be replayed."""

import csv
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import ROOT, read_scalars, run_dirs, run_sweep
from test_sweep import SWEEP, TINY, markers

SEED = int(os.environ.get("PREEMPTION_SEED", "0"))
STEPS = 256 * 12


def processes(text):
    """The pids of the processes whose command line holds `text`."""
    found = []
    for proc in Path("/proc").iterdir():
        try:
            if proc.name.isdigit() and text in (proc / "cmdline").read_bytes().replace(b"\0", b" ").decode():
                found.append(int(proc.name))
        except OSError:
            pass
    return found


def alive(pid):
    try:
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except OSError:
        return False


def kill(pid):
    """SIGKILL; whether the process was there."""
    try:
        os.kill(pid, signal.SIGKILL)
        return True
    except ProcessLookupError:
        return False


def running_jobs(out):
    """{job: marker} of the jobs whose marker says they run, their process alive."""
    return {name: m for name, m in markers(out).items() if m["status"] is None and alive(m.get("pid", -1))}


def kill_leftovers(out):
    for pid in processes(str(out)):  # only the test's own jobs name this folder
        kill(pid)


def check_complete(out, tmp_path, jobs):
    """Every run finished, each tag on a continuous step axis with no step logged twice or missing, and runs.csv's
    rows those of the event files."""
    folders = {}
    for name in jobs:
        finished = [d for d in run_dirs(out) if d.name.startswith(name + "__") and (d / "status.json").exists()]
        assert len(finished) == 1, (name, finished, f"PREEMPTION_SEED={SEED}")
        folders[name] = finished[0]
        scalars = read_scalars(finished[0])
        assert [s for s, _ in scalars["charts/learning_rate"]] == list(range(256, STEPS + 1, 256)), (
            name, f"PREEMPTION_SEED={SEED}")
        for tag, points in scalars.items():
            steps = [s for s, _ in points]
            assert steps == sorted(set(steps)), (name, tag, steps, f"PREEMPTION_SEED={SEED}")
    result = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "plot.py"), str(out), "--out",
                             str(tmp_path / "figures"), "--reps", "50"], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    with open(tmp_path / "figures" / "runs.csv") as f:
        rows = {f"{r['task']}__{r['method']}__{r['seed']}": r for r in csv.DictReader(f)}
    assert sorted(rows) == sorted(jobs)
    for name, row in rows.items():
        returns = [v for _, v in read_scalars(folders[name])["charts/episodic_return"]]
        assert (row["last_step"], row["total_timesteps"], row["state"]) == (str(STEPS), str(STEPS), "finished")
        assert float(row["final_return"]) == pytest.approx(np.mean(returns[-10:]), abs=1e-3)


def preempted_sweep(tmp_path, backend, rounds, kill_what):
    """Start the sweep, SIGKILL what `kill_what(rng, out, driver)` picks at a random moment, `rounds` times; then rerun
    the same command until it reports all done. Returns the sweep's out folder and job names."""
    rng, out = random.Random(SEED), tmp_path / "runs"
    cmd = [sys.executable, SWEEP, "--methods", "ppo", "rpo", "--env-ids", "Pendulum-v1", "--seeds", "1",
           "--total-timesteps", str(STEPS), "--out", str(out), "--workers", "2", "--backend", backend, *TINY,
           "--checkpoint-every", "1"]
    jobs, kills = ["Pendulum-v1__ppo__1", "Pendulum-v1__rpo__1"], 0
    try:
        for _ in range(rounds):
            driver = subprocess.Popen(cmd, cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            deadline = time.time() + 60
            while not running_jobs(out) and driver.poll() is None and time.time() < deadline:
                time.sleep(0.1)
            time.sleep(rng.uniform(0.2, 3.0))  # somewhere in a job's life: its start, a rollout, a checkpoint
            kills += bool(kill_what(rng, out, driver))
            if driver.poll() is None:
                try:
                    driver.wait(timeout=120)
                except subprocess.TimeoutExpired:
                    kill(driver.pid)
        for _ in range(4):  # the same command until it says all is done (the first waits for any orphan)
            result = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=300)
            if result.returncode == 0:
                break
        assert result.returncode == 0, (result.stdout + result.stderr)[-3000:] + f" PREEMPTION_SEED={SEED}"
        assert kills, "nothing was killed"
    finally:
        kill_leftovers(out)
    return out, jobs


def kill_a_job_or_the_driver(rng, out, driver):
    """A running job's process, or the driver (its jobs go on as orphans)."""
    running = running_jobs(out)
    if running and rng.random() < 0.6:
        return kill(running[rng.choice(sorted(running))]["pid"])
    return kill(driver.pid)


def test_local_sweep_survives_sigkills(tmp_path):
    out, jobs = preempted_sweep(tmp_path, "local", rounds=4, kill_what=kill_a_job_or_the_driver)
    check_complete(out, tmp_path, jobs)


def test_ray_sweep_survives_its_workers_killed(tmp_path):
    """On Ray a job runs under a worker process: that worker SIGKILLed (a node lost, say) leaves the job running; the
    rerun waits for it, then resumes or skips it."""
    pytest.importorskip("ray")

    def kill_a_worker_or_a_job(rng, out, driver):
        running = running_jobs(out)
        if running:
            marker = running[rng.choice(sorted(running))]
            return kill(marker["runner_pid"] if rng.random() < 0.7 else marker["pid"])

    out, jobs = preempted_sweep(tmp_path, "ray", rounds=2, kill_what=kill_a_worker_or_a_job)
    check_complete(out, tmp_path, jobs)


def test_a_killed_drivers_orphan_keeps_its_job_and_a_rerun_waits(tmp_path):
    """A driver SIGKILLed leaves its job running (its own session) with its marker saying "running": the job's
    process holds the lock, so a rerun does not resume the checkpoint the orphan still writes; it waits, then
    finds the run finished (or resumes it), on one continuous step axis."""
    out, steps = tmp_path / "runs", 256 * 1000  # long: the orphan still runs when the rerun looks
    cmd = [sys.executable, SWEEP, "--methods", "ppo", "--env-ids", "Pendulum-v1", "--seeds", "1", "--total-timesteps",
           str(steps), "--out", str(out), *TINY, "--checkpoint-every", "2"]
    try:
        driver = subprocess.Popen(cmd, cwd=tmp_path, stdout=subprocess.DEVNULL)
        deadline = time.time() + 120
        while not list(out.glob("Pendulum-v1__ppo__1__*/status.json")) and time.time() < deadline:
            time.sleep(0.1)
        kill(driver.pid)
        driver.wait()
        orphan = markers(out)["Pendulum-v1__ppo__1"]["pid"]
        assert alive(orphan) and markers(out)["Pendulum-v1__ppo__1"]["status"] is None
        rerun = subprocess.Popen(cmd, cwd=tmp_path, stdout=subprocess.PIPE, text=True)
        said = [rerun.stdout.readline(), rerun.stdout.readline()]
        assert said[1].startswith(f"[sweep] waiting for Pendulum-v1__ppo__1: its run is written by pid {orphan} "), said
        time.sleep(3)  # the rerun retries every 2 s: it still does not resume what the orphan writes
        assert alive(orphan) and not processes("--resume " + str(out)), "a second writer of the orphan's run"
        kill(orphan)  # now the lock is free: the rerun resumes the orphan's last checkpoint
        deadline = time.time() + 60
        while not processes("--resume " + str(out)) and time.time() < deadline:
            time.sleep(0.2)
        time.sleep(2)
        rerun.send_signal(signal.SIGINT)  # its job checkpoints and stops; enough of the run was written
        rerun.communicate(timeout=120)
        assert rerun.returncode == 130 and markers(out)["Pendulum-v1__ppo__1"]["command"][2] == "--resume"
    finally:
        kill_leftovers(out)
    (run,) = run_dirs(out)  # one run, continued in its folder: one step axis, nothing twice, nothing missing
    logged = [s for s, _ in read_scalars(run)["charts/learning_rate"]]
    assert logged == list(range(256, logged[-1] + 1, 256)) and logged[-1] >= 256 * 4


def signal_once_written(cmd, cwd, out, name, signum, timeout):
    """Start a driver, send it `signum` once its job's run folder holds `name` (and half a second more), and return
    (the driver, its stdout, its stderr) when it has ended."""
    driver = subprocess.Popen(cmd, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + timeout
    while not list(out.glob(f"Pendulum-v1__ppo__1__*/{name}")) and time.time() < deadline:
        time.sleep(0.1)
    time.sleep(0.5)
    driver.send_signal(signum)
    return (driver, *driver.communicate(timeout=timeout))


def test_sighup_stops_a_driver_as_sigterm_does(tmp_path):
    """A closed terminal (SIGHUP) stops the driver's jobs with SIGTERM, so that they write their checkpoints, and
    leaves no orphan behind."""
    out = tmp_path / "runs"
    cmd = [sys.executable, SWEEP, "--methods", "ppo", "--env-ids", "Pendulum-v1", "--seeds", "1", "--total-timesteps",
           str(256 * 100), "--out", str(out), *TINY, "--checkpoint-every", "2"]
    try:
        driver, stdout, _ = signal_once_written(cmd, tmp_path, out, "status.json", signal.SIGHUP, 120)
        assert driver.returncode == 130, stdout
        assert markers(out)["Pendulum-v1__ppo__1"]["status"] == 75  # the job's own SIGTERM exit, checkpointed
        assert not processes(str(out))
    finally:
        kill_leftovers(out)


def test_sigterm_stops_a_ray_driver_and_a_rerun_resumes(tmp_path):
    """`kill -TERM` on a --backend ray driver: ray.init replaces the driver's SIGTERM handler, so the driver puts its
    own back; it then stops as on the local backend: its job SIGTERMed (its checkpoint written), the closing line,
    exit 130, no orphan; the same command resumes the run in its folder."""
    pytest.importorskip("ray")
    out, steps = tmp_path / "runs", 256 * 100
    cmd = [sys.executable, SWEEP, "--methods", "ppo", "--env-ids", "Pendulum-v1", "--seeds", "1", "--total-timesteps",
           str(steps), "--out", str(out), "--workers", "1", "--backend", "ray", *TINY, "--checkpoint-every", "2"]
    try:
        driver, stdout, stderr = signal_once_written(cmd, tmp_path, out, "checkpoint.pt", signal.SIGTERM, 180)
        assert driver.returncode == 130, stdout + stderr[-3000:]
        assert "rerun the same command to go on" in stdout
        assert markers(out)["Pendulum-v1__ppo__1"]["status"] == 75  # the job's own SIGTERM exit, checkpointed
        assert not processes(str(out))
        (run,) = run_dirs(out)
        assert (run / "checkpoint.pt").exists()
        again = run_sweep(*cmd[2:], cwd=tmp_path)
        assert again.returncode == 0 and "1 to run (1 resumed)" in again.stdout, again.stdout + again.stderr[-3000:]
    finally:
        kill_leftovers(out)
    assert run_dirs(out) == [run]
    assert [s for s, _ in read_scalars(run)["charts/learning_rate"]] == list(range(256, steps + 1, 256))
