"""Run the cross product of scripts (or methods), tasks and seeds as separate processes, locally or on Ray.

    python benchmarks/sweep.py --scripts rpo_continuous.py ppo_continuous.py \\
        --env-ids dm_control/walker-walk-v0 Pendulum-v1 --seeds 10 --total-timesteps 8000000 [-- flags]
    python benchmarks/sweep.py --preset table3 --dry-run

Each job is one process of a script with CLI flags, exactly as a user runs it by hand: `--env-id`,
`--seed`, `--total-timesteps`, `--exp-name` (the method's label, which names its runs) and
`--runs-dir OUT`, then the method's own flags, then whatever follows `--`. Every run lands in OUT
(default `runs/`), in the layout the scripts write and TensorBoard reads: `tensorboard --logdir OUT`.

Jobs keep a log and a marker in `OUT/_jobs/`: the marker records the job's command when it starts, and
its exit status and wall time when it ends. A rerun of the same sweep skips the jobs whose marker says
status 0 and reruns the rest; a job whose run folder holds a checkpoint continues from it (`--resume`
with the job's flags, which the script checks against the checkpoint's) instead of starting over. A
rerun whose command differs from a job's recorded one (another `--total-timesteps`, other flags after
`--`) is refused before anything runs, unless only flags that `--resume` accepts differ. Failed jobs
are listed at the end and make the exit status 1.
Ctrl-C (or SIGTERM) stops the running jobs with SIGTERM (the scripts then write a checkpoint) and
leaves the finished ones as they are; exit 130.

Backends: `local` (default) runs `--workers` jobs at once; `ray` submits the same commands as Ray
tasks of one CPU each to the cluster at `--ray-address` (or `RAY_ADDRESS`), or to a local Ray
instance when neither is given. On a cluster, the repository and OUT must be at the same path on
every node (a shared filesystem): the jobs write their runs, logs and markers there.
"""

import argparse
import glob
import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from benchmarks.common import BATCHED, ROOT, SCRIPTS, script_constant  # noqa: E402

PAPER_SEEDS = 10  # the paper runs every experiment with 10 seeds
PAPER_STEPS = 8_000_000  # Table 3 and the DeepMind Control figures: 8M timesteps
PRESET_STEPS = {"isaacgym": 100_000_000}  # figure 8: 100M timesteps a run
ENT_COEFS = (0.0, 0.01, 0.05, 0.5, 1.0, 10.0)  # figure 2's entropy coefficients
ALPHAS = (0.001, 0.01, 0.1, 0.5, 1, 3, 10, 100, 1000)  # figure 3's alphas


@dataclass(frozen=True)
class Method:
    """A script with flags. `label` names its runs: it is passed as --exp-name, except for the
    entropy sweep script, which appends `_ent<coef>` to the exp_name it is given."""

    label: str
    script: str
    flags: tuple = ()
    exp_name: str = ""

    def __post_init__(self):
        if not self.exp_name:
            object.__setattr__(self, "exp_name", self.label)


def script_method(script):
    """A script at its defaults; its label is the file's stem."""
    return Method(Path(script).stem, script)


PPO, RPO = Method("ppo", "ppo_continuous.py"), Method("rpo", "rpo_continuous.py")
RAD = Method("rad", "rad_drac_ppo.py", ("--method", "rad"))
DRAC = Method("drac", "rad_drac_ppo.py", ("--method", "drac"))
RPO_ANNEAL = Method("rpo_anneal", "rpo_anneal.py")
PPO_BATCHED, RPO_BATCHED = Method("ppo_batched", BATCHED, ("--rpo-alpha", "0")), Method("rpo_batched", BATCHED)


def entropy(coef):
    return Method(f"ppo_ent{coef:g}", "ppo_entropy_sweep.py", ("--ent-coefs", f"{coef:g}"), exp_name="ppo")


def rpo_alpha(alpha):
    return Method(f"rpo_alpha{alpha:g}", "rpo_continuous.py", ("--rpo-alpha", f"{alpha:g}"))


def with_dist(method, dist):
    return Method(f"{method.label}_{dist}", method.script, (*method.flags, "--dist", dist))


# every method a preset or --methods can name
METHODS = {m.label: m for m in [PPO, RPO, RAD, DRAC, RPO_ANNEAL, PPO_BATCHED, RPO_BATCHED]}
METHODS.update({m.label: m for m in [entropy(c) for c in ENT_COEFS]})
METHODS.update({m.label: m for m in [rpo_alpha(a) for a in ALPHAS]})
METHODS.update({m.label: m for m in [with_dist(b, d) for b in (PPO, RPO) for d in ("normal", "laplace", "gumbel")]})


def dmc(*tasks):
    return [f"dm_control/{task}-v0" for task in tasks]


def all_dmc_tasks():
    """Every DeepMind Control suite task (51; the paper's figure 6 shows 48 without naming the rest)."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    from dm_control import suite

    return dmc(*[f"{domain}-{task}" for domain, task in suite.ALL_TASKS])


def pybullet_tasks():
    """Every task pybullet_envs_gymnasium registers, and the paper's Minitaur (figure 9)."""
    import gymnasium as gym
    import pybullet_envs_gymnasium  # noqa: F401  (registers its ids)

    return ["AntBulletEnv-v0"] + sorted(e for e in gym.registry if e.endswith("BulletEnv-v0")
                                        and e != "AntBulletEnv-v0") + ["MinitaurBulletEnv-v0"]


TABLE3_TASKS = dmc("acrobot-swingup", "fish-swim", "humanoid-stand", "humanoid-run", "pendulum-swingup",
                   "quadruped-walk", "quadruped-run", "quadruped-escape", "walker-stand", "walker-walk",
                   "walker-run")
MUJOCO_V4 = ["Ant-v4", "HalfCheetah-v4", "Hopper-v4", "Humanoid-v4", "HumanoidStandup-v4", "InvertedDoublePendulum-v4",
             "InvertedPendulum-v4", "Pusher-v4", "Reacher-v4", "Swimmer-v4", "Walker2d-v4"]
GYM = ["Pendulum-v1", "BipedalWalker-v3"]

# name: (what it reproduces, methods, tasks (a list, or a function that lists them))
# The figures' extracted text names few tasks: where it names none, the tasks are the suite it shows.
PRESETS = {
    "table3": ("Table 3: DeepMind Control, PPO vs RAD, DrAC and RPO", ["ppo", "rad", "drac", "rpo"], TABLE3_TASKS),
    "dmc": ("figures 1, 6: every DeepMind Control task, PPO vs RPO", ["ppo", "rpo"], all_dmc_tasks),
    "gym": ("figure 7: Gym Pendulum and BipedalWalker, PPO vs RPO", ["ppo", "rpo"], GYM),
    "mujoco": ("figures 10, 11: Gym MuJoCo v4, PPO vs RPO at alpha 0.5 and 0.01",
               ["ppo", "rpo_alpha0.5", "rpo_alpha0.01"], MUJOCO_V4),
    "pybullet": ("figure 9: PyBullet (Ant, Minitaur and the other tasks), PPO vs RPO", ["ppo", "rpo"], pybullet_tasks),
    "entropy": ("figures 2, 12, 13: PPO's entropy coefficients vs RPO on DeepMind Control",
                [f"ppo_ent{c:g}" for c in ENT_COEFS] + ["rpo"], TABLE3_TASKS),
    "alpha": ("figures 3, 15: RPO's alpha from 0.001 to 1000, and PPO",
              ["ppo"] + [f"rpo_alpha{a:g}" for a in ALPHAS],
              dmc("quadruped-run", "walker-run")),
    "anneal": ("figures 4, 23, 24: RPO-Annealing on Gym MuJoCo v4, with PPO and RPO", ["ppo", "rpo", "rpo_anneal"],
               MUJOCO_V4),
    "dists": ("figures 5, 16-19: Gaussian, Laplace and Gumbel, each with (RPO) and without (PPO) perturbation",
              [f"{b}_{d}" for b in ("ppo", "rpo") for d in ("normal", "laplace", "gumbel")],
              GYM + ["HalfCheetah-v4", "Hopper-v4", "Walker2d-v4", "Ant-v4", "AntBulletEnv-v0", "HopperBulletEnv-v0"]),
    "isaacgym": ("figure 8: IsaacGym's Cartpole and BallBalance as batched MuJoCo worlds, PPO vs RPO, 100M steps",
                 ["ppo_batched", "rpo_batched"], ["Cartpole", "BallBalance"]),
}


@dataclass
class Job:
    method: Method
    env_id: str
    seed: int
    total_timesteps: int
    extra: tuple = ()
    name: str = field(init=False)

    def __post_init__(self):
        self.name = f"{self.env_id.replace('/', '-')}__{self.method.label}__{self.seed}"

    def command(self, out, resume=None):
        script = [sys.executable, str(ROOT / self.method.script)]
        experiment = ["--env-id", self.env_id, "--seed", str(self.seed), "--total-timesteps", str(self.total_timesteps)]
        if resume:  # the script refuses a checkpoint of another experiment; the run keeps its exp_name and folder
            return [*script, "--resume", str(resume), *experiment, *self.method.flags, *self.extra]
        return [*script, *experiment, "--exp-name", self.method.exp_name, "--runs-dir", str(out), *self.method.flags,
                *self.extra]

    def run_names(self):
        """The exp_names of the runs the job trains: its own, or with the entropy sweep one per coefficient of its
        --ent-coefs (the last one given, as the script reads them), `<exp_name>_ent<coef>`."""
        if Path(self.method.script).name != "ppo_entropy_sweep.py":
            return [self.method.exp_name]
        flags = flags_of([*self.method.flags, *self.extra])
        coefs = [float(c) for c in flags["--ent-coefs"]] if flags.get("--ent-coefs") else script_constant(
            "ppo_entropy_sweep.py", "ent_coefs")
        return [f"{self.method.exp_name}_ent{c:g}" for c in coefs]

    def run_prefix(self, run_name):
        """The start of the folder names of this job's run `run_name`: the unix time follows."""
        return f"{self.env_id.replace('/', '-')}__{run_name}__{self.seed}__"

    def run_folders(self, out, run_name=None):
        """The folders in out of this job's runs (or of its run `run_name`), oldest first (a job rerun from scratch
        may have left more than one of a run)."""
        folders = []
        for name in [run_name] if run_name else self.run_names():
            prefix = self.run_prefix(name)
            folders += [p for p in Path(out).glob(glob.escape(prefix) + "*") if p.name[len(prefix):].isdigit()]
        return sorted(folders, key=lambda p: int(p.name.rsplit("__", 1)[1]))


def build_jobs(methods, env_ids, seeds, total_timesteps, extra=()):
    """The cross product, seeds outermost, so that the first jobs cover every method and task."""
    return [Job(m, env, seed, total_timesteps, tuple(extra)) for seed in seeds for env in env_ids for m in methods]


def paths(out, job):
    jobs_dir = Path(out) / "_jobs"
    return jobs_dir / f"{job.name}.log", jobs_dir / f"{job.name}.json"


def marker_of(out, job):
    marker = paths(out, job)[1]
    if not marker.exists():
        return None
    try:
        return json.loads(marker.read_text())
    except ValueError as e:
        sys.exit(f"error: cannot read the marker {marker} ({e}); remove it (the job then resumes its checkpoint)")


def write_marker(path, marker):
    """The marker, written whole or not at all (a crash while writing leaves the previous one)."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(marker, indent=1))
    os.replace(tmp, path)


def finished(out, job):
    return (marker_of(out, job) or {}).get("status") == 0


def resume_point(out, job):
    """The newest folder of the job's first run that holds a checkpoint, or None. The entropy sweep resumed there
    goes on to the coefficients after it, continuing those of its runs that it finds."""
    with_checkpoint = [f for f in job.run_folders(out, job.run_names()[0]) if (f / "checkpoint.pt").exists()]
    return with_checkpoint[-1] if with_checkpoint else None


def flags_of(tokens):
    """{flag: (its values)} of a command's tokens, as tyro reads them: `--a-b`, `--a_b`, `--a-b=value` are one flag,
    the last occurrence wins; numbers are compared as numbers (1e-2 is 0.01)."""
    flags, current = {}, None
    for token in tokens:
        if token.startswith("--"):
            current, _, value = token.partition("=")
            current = current.replace("_", "-")
            flags[current] = (value,) if value else ()
        elif current is not None:
            flags[current] += (token,)
    return {flag: tuple(number_or_text(v) for v in values) for flag, values in flags.items()}


def number_or_text(value):
    try:
        number = float(value)
    except ValueError:
        return value
    return str(int(number)) if number.is_integer() else repr(number)


def changed_flags(out, job):
    """{flag: (recorded values, values now)} where this sweep's command of the job differs from the one its marker
    recorded, but for the flags that --resume accepts (they do not change the experiment)."""
    marker = marker_of(out, job) or {}
    recorded = marker.get("job") or marker.get("command")  # markers of before "job" recorded the command run
    if not recorded or "--resume" in recorded:
        return {}
    resumable = script_constant(job.method.script, "RESUMABLE_CHANGES")
    before, now = flags_of(recorded[2:]), flags_of(job.command(out)[2:])
    names = {flag: flag[2:].replace("-", "_") for flag in {*before, *now}}  # --no-compile: compile
    return {flag: (before.get(flag), now.get(flag)) for flag, name in sorted(names.items())
            if before.get(flag) != now.get(flag) and not {name, name.removeprefix("no_")} & resumable}


def refuse_changed(out, jobs):
    """A one-line exit if a job's command differs from the one its marker recorded (its runs are of another
    experiment: skipping or resuming them would report them as this sweep's)."""
    changed = [(job, diff) for job in jobs if (diff := changed_flags(out, job))]
    if not changed:
        return
    job, diff = changed[0]

    def shown(values):
        return "(absent)" if values is None else " ".join(values) or "(given)"

    said = "; ".join(f"{flag} {shown(before)} then, {shown(now)} now" for flag, (before, now) in diff.items())
    more = f" (and {len(changed) - 1} more jobs)" if len(changed) > 1 else ""
    folders = " ".join(str(out / f"{job.run_prefix(name)}*") for name in job.run_names())
    sys.exit(f"error: job {job.name}{more} in {out} ran another command ({said}); to run this one, pick another --out, "
             f"or remove {paths(out, job)[1]} and the job's run folders {folders}, or rerun with the flags it had")


def run_job(cmd, log_path, marker_path, stop=None, job_command=None):
    """Run one job's command to its end (or until `stop()` is true: then SIGTERM it), writing its log and its
    marker: at the start with `job_command` (the job's own command, which a rerun compares), at the end with the
    status too. Returns (status, wall time). Shared by both backends."""
    log_path.parent.mkdir(parents=True, exist_ok=True)
    start = time.time()
    recorded = {"job": job_command or cmd, "command": cmd, "log": str(log_path)}
    write_marker(marker_path, {"status": None, **recorded, "started": time.strftime("%Y-%m-%d %H:%M:%S")})
    with open(log_path, "a") as log:
        log.write(f"$ {' '.join(cmd)}\n")
        log.flush()
        env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}  # one thread per job
        proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, cwd=log_path.parent.parent, env=env, start_new_session=True)
        try:
            while proc.poll() is None:
                if stop is not None and stop():
                    proc.terminate()
                    proc.wait()
                    break
                time.sleep(0.2)
        except BaseException:  # the driver was interrupted (or a Ray task cancelled): stop the job cleanly
            proc.terminate()
            proc.wait()
            raise
        finally:
            wall = time.time() - start
            marker = {"status": proc.returncode, "wall_time": round(wall, 1), **recorded,
                      "ended": time.strftime("%Y-%m-%d %H:%M:%S")}
            write_marker(marker_path, marker)
    return proc.returncode, wall


class Progress:
    """The live line: tqdm on a terminal, a plain line per finished job otherwise."""

    def __init__(self, total, skipped):
        self.total, self.done, self.failed, self.running = total, skipped, 0, 0
        self.start, self.skipped = time.time(), skipped
        self.bar = None
        if sys.stderr.isatty():
            try:
                from tqdm import tqdm

                self.bar = tqdm(total=total, initial=skipped, unit="job", dynamic_ncols=True)
            except ImportError:
                pass
        self.show()

    def update(self, running=None, ended=None, status=0):
        if running is not None:
            self.running = running
        if ended is not None:
            self.done += 1
            self.failed += status != 0
            if self.bar is not None:
                self.bar.update(1)
        self.show(ended, status)

    def show(self, ended=None, status=0):
        ran = self.done - self.skipped
        left = (time.time() - self.start) / ran * (self.total - self.done) if ran else float("nan")
        text = f"done {self.done}/{self.total}, running {self.running}, failed {self.failed}, left ~{left / 60:.0f} min"
        if self.bar is not None:
            self.bar.set_postfix_str(text, refresh=True)
        elif ended is not None:
            print(f"[sweep] {ended} ended with status {status}; {text}", flush=True)

    def close(self):
        if self.bar is not None:
            self.bar.close()


def run_local(todo, out, workers, progress, stopping):
    """Up to `workers` jobs at once, each a thread waiting on its process."""
    from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait

    results = {}
    with ThreadPoolExecutor(workers) as pool:
        pending, queue = {}, list(todo)
        while queue or pending:
            while queue and len(pending) < workers and not stopping():
                job, cmd = queue.pop(0)
                pending[pool.submit(run_job, cmd, *paths(out, job), stopping, job.command(out))] = job
            progress.update(running=len(pending))
            if not pending:
                break
            done, _ = wait(pending, timeout=1.0, return_when=FIRST_COMPLETED)
            for future in done:
                job = pending.pop(future)
                results[job.name] = future.result()[0]
                progress.update(running=len(pending), ended=job.name, status=results[job.name])
    return results


def run_ray(todo, out, address, workers, progress, stopping):
    """The same commands as Ray tasks of one CPU each."""
    try:
        import ray
    except ImportError as e:
        sys.exit(f"error: --backend ray needs ray ({e}); fix: pip install ray (or the benchmarks extra)")
    address = address or os.environ.get("RAY_ADDRESS")
    # the driver's compile cache reaches the jobs on every node: on a shared disk, one compilation a script and shape
    cache = os.environ.get("TORCHINDUCTOR_CACHE_DIR")
    runtime_env = {"env_vars": {"TORCHINDUCTOR_CACHE_DIR": cache}} if cache else None
    if address:
        ray.init(address=address, log_to_driver=False, runtime_env=runtime_env)
    else:  # a local instance, sized like the local backend
        ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False, runtime_env=runtime_env)
    task = ray.remote(num_cpus=1, max_retries=0)(run_job)
    refs = {task.remote(cmd, *paths(out, job), None, job.command(out)): job for job, cmd in todo}
    results = {}
    try:
        progress.update(running=min(len(refs), workers))
        while refs and not stopping():
            done, _ = ray.wait(list(refs), num_returns=1, timeout=1.0)
            for ref in done:
                job = refs.pop(ref)
                try:
                    results[job.name] = ray.get(ref)[0]
                except Exception as e:  # the task itself failed (a node lost, say): count it as a failure
                    print(f"[sweep] {job.name}: ray task failed: {type(e).__name__}: {e}", file=sys.stderr)
                    results[job.name] = -1
                progress.update(running=min(len(refs), workers), ended=job.name, status=results[job.name])
    finally:
        for ref in refs:  # a cancelled task SIGTERMs its process (run_job's except clause)
            ray.cancel(ref)
        for ref in refs:
            try:
                ray.get(ref, timeout=60)
            except Exception:
                pass
        ray.shutdown()
    return results


def parse_args(argv):
    argv = list(argv)
    extra = argv[argv.index("--") + 1:] if "--" in argv else []
    argv = argv[: argv.index("--")] if "--" in argv else argv
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scripts", nargs="+", default=[], help="scripts at their defaults (label: the file stem)")
    parser.add_argument("--methods", nargs="+", default=[], help=f"named methods: {', '.join(METHODS)}")
    parser.add_argument("--env-ids", nargs="+", default=[], help="tasks (with --preset: keep only these)")
    parser.add_argument("--preset", choices=sorted(PRESETS), help="a paper experiment: its methods and tasks")
    parser.add_argument("--seeds", type=int, default=PAPER_SEEDS, help="seeds 1..N (default: the paper's 10)")
    parser.add_argument("--total-timesteps", type=int, help="steps per run (default 8M; --preset isaacgym: 100M)")
    parser.add_argument("--out", default="runs", help="the folder every run, log and marker goes to")
    parser.add_argument("--backend", choices=["local", "ray"], default="local")
    parser.add_argument("--workers", type=int, default=os.cpu_count(), help="jobs at once (default: the cores)")
    parser.add_argument("--ray-address", default=None, help="an existing Ray cluster (default: RAY_ADDRESS)")
    parser.add_argument("--dry-run", action="store_true", help="print the commands, run nothing")
    args = parser.parse_args(argv)
    args.extra = extra
    if args.total_timesteps is None:
        args.total_timesteps = PRESET_STEPS.get(args.preset, PAPER_STEPS)
    return args


def select(args):
    """The methods and tasks of the command line, or a one-line exit saying what is wrong."""
    unknown = [m for m in args.methods if m not in METHODS]
    if unknown:
        sys.exit(f"error: unknown method {unknown[0]!r}; choose from {', '.join(METHODS)}")
    methods = [script_method(s) for s in args.scripts] + [METHODS[m] for m in args.methods]
    env_ids = list(args.env_ids)
    if args.preset:
        _, names, tasks = PRESETS[args.preset]
        methods = methods or [METHODS[n] for n in names]
        tasks = tasks() if callable(tasks) else tasks
        env_ids = [e for e in tasks if e in env_ids] if env_ids else tasks
        if not env_ids:
            sys.exit(f"error: none of --env-ids is a task of --preset {args.preset}: {' '.join(tasks)}")
    if not methods or not env_ids:
        sys.exit("error: name what to run: --scripts (or --methods) and --env-ids, or a --preset")
    present = SCRIPTS + [s for s in [BATCHED] if (ROOT / s).exists()]
    missing = sorted({m.script for m in methods if m.script not in present})
    if missing:
        what = f"--preset {args.preset}" if args.preset else "this sweep"
        sys.exit(f"error: {what} needs {', '.join(missing)}, which is not in {ROOT}")
    if args.seeds < 1 or args.workers < 1 or args.total_timesteps < 1:
        sys.exit("error: --seeds, --workers and --total-timesteps must be >= 1")
    return methods, env_ids


def main(argv=None):
    args = parse_args(sys.argv[1:] if argv is None else argv)
    methods, env_ids = select(args)
    out = Path(args.out).resolve()
    jobs = build_jobs(methods, env_ids, range(1, args.seeds + 1), args.total_timesteps, args.extra)
    if args.dry_run:
        for job in jobs:
            print(" ".join(job.command(out)))
        return 0
    try:
        (out / "_jobs").mkdir(parents=True, exist_ok=True)
    except OSError as e:
        sys.exit(f"error: cannot write --out {out} ({e}); pick a writable folder")

    refuse_changed(out, jobs)
    todo = [(job, job.command(out, resume_point(out, job))) for job in jobs if not finished(out, job)]
    print(f"[sweep] {len(jobs)} jobs, {len(jobs) - len(todo)} already finished, {len(todo)} to run "
          f"({sum('--resume' in cmd for _, cmd in todo)} resumed) on {args.backend}; runs in {out}", flush=True)
    stop = []  # set by SIGINT / SIGTERM: no new job starts, running ones get SIGTERM

    def on_signal(signum, frame):
        stop.append(signum)

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    progress = Progress(len(jobs), len(jobs) - len(todo))
    start = time.time()
    try:
        if args.backend == "ray":
            results = run_ray(todo, out, args.ray_address, args.workers, progress, lambda: bool(stop))
        else:
            results = run_local(todo, out, args.workers, progress, lambda: bool(stop))
    finally:
        progress.close()
        for s, handler in previous.items():
            signal.signal(s, handler)
    failed = [job for job, _ in todo if job.name in results and results[job.name] != 0]
    print(f"[sweep] {len(results)} ran in {time.time() - start:.0f} s; {len(failed)} failed", flush=True)
    for job in failed:
        what = "ended" if stop else "FAILED"  # after Ctrl-C, a non-zero status may be the stop itself
        print(f"[sweep] {what} {job.name}: status {results[job.name]}, log {paths(out, job)[0]}", flush=True)
    if stop:
        print(f"[sweep] stopped: {len(todo) - len(results)} jobs not finished; rerun the same command to go on")
        return 130
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
