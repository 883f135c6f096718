"""Run the cross product of scripts (or methods), tasks and seeds as separate processes, locally or on Ray.

    python benchmarks/sweep.py --scripts rpo_continuous.py ppo_continuous.py \\
        --env-ids dm_control/walker-walk-v0 Pendulum-v1 --seeds 10 --total-timesteps 8000000 [-- flags]
    python benchmarks/sweep.py --preset table3 --dry-run

Each job is one process of a script with CLI flags, exactly as a user runs it by hand: `--env-id`,
`--seed`, `--total-timesteps`, `--exp-name` (the method's label, which names its runs) and
`--runs-dir OUT`, then the method's own flags, then whatever follows `--`. Every run lands in OUT
(default `runs/`), in the layout the scripts write and TensorBoard reads: `tensorboard --logdir OUT`.

A job is its resolved arguments, and one job has one writer. Jobs keep a log, a marker and a lock in `OUT/_jobs/`:
the marker records the job's command, pid and host when it starts, and its exit status, wall time and how far its
run got when it ends; the lock is held by the job's process for its life. A rerun of the same sweep skips the jobs
whose run is done (finished, or at `--stop-after`; their markers brought up to their runs' status.json), continues
the others from their checkpoint (`--resume`), starts the rest, and waits for a job another process still writes
(a killed driver's orphan, or another sweep). Before anything runs, each job's command is resolved with its
script's own parser and checks, and compared with the arguments its run folders record (status.json): a job whose
runs are of another experiment (another flag, an edited default in the script) is refused in one line; fields that
`--resume` may change, `--stop-after` among them, may differ. `--stop-after STEPS` stops every run there, on the
schedule of `--total-timesteps`; a rerun with a larger value continues them. Failed jobs are listed at the end and
make the exit status 1. Ctrl-C, SIGTERM or SIGHUP (a closed terminal) stops the running jobs with SIGTERM (the
scripts then write a checkpoint) and leaves the finished ones as they are; exit 130 (on Ray too: the driver's
handlers are put back after ray.init replaces them).

Backends: `local` (default) runs `--workers` jobs at once; `ray` submits the same commands as Ray
tasks of one CPU each to the cluster at `--ray-address` (or `RAY_ADDRESS`), or to a local Ray
instance when neither is given. On a cluster, the repository and OUT must be at the same path on
every node (a shared filesystem): the jobs write their runs, logs and markers there.
"""

import argparse
import contextlib
import dataclasses
import fcntl
import functools
import glob
import importlib.util
import io
import json
import os
import re
import shlex
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import tyro

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from benchmarks.common import BATCHED, ROOT, SCRIPTS  # noqa: E402

PAPER_SEEDS = 10  # the paper runs every experiment with 10 seeds
PAPER_STEPS = 8_000_000  # Table 3 and the DeepMind Control figures: 8M timesteps
PRESET_STEPS = {"isaacgym": 100_000_000}  # figure 8: 100M timesteps a run
ENT_COEFS = (0.0, 0.01, 0.05, 0.5, 1.0, 10.0)  # figure 2's entropy coefficients
ALPHAS = (0.001, 0.01, 0.1, 0.5, 1, 3, 10, 100, 1000)  # figure 3's alphas


@dataclass(frozen=True)
class Method:
    """A script with flags. `label` names its runs: it is passed as --exp-name, except for the
    entropy sweep script, which appends `_ent<coef>` to the exp_name it is given. `after`: flags after
    the sweep's `--` ones (the one coefficient of a job of `--scripts ppo_entropy_sweep.py`)."""

    label: str
    script: str
    flags: tuple = ()
    exp_name: str = ""
    after: tuple = ()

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


def cleanrl_dmc_tasks():
    """The 48 tasks of CleanRL's RPO benchmark on DeepMind Control: the suite's 51 but humanoid_CMU walk and the two
    LQR tasks, in the suite's order."""
    left_out = dmc("humanoid_CMU-walk", "lqr-lqr_2_1", "lqr-lqr_6_2")
    return [task for task in all_dmc_tasks() if task not in left_out]


def pybullet_tasks():
    """Every task pybullet_envs_gymnasium registers, and the paper's Minitaur (figure 9)."""
    import gymnasium as gym
    import pybullet_envs_gymnasium  # noqa: F401  (registers its ids)

    first, last = "AntBulletEnv-v0", "MinitaurBulletEnv-v0"  # Minitaur: registered by a script, if one ran here
    return [first, *sorted(e for e in gym.registry if e.endswith("BulletEnv-v0") and e not in (first, last)), last]


TABLE3_TASKS = dmc("acrobot-swingup", "fish-swim", "humanoid-stand", "humanoid-run", "pendulum-swingup",
                   "quadruped-walk", "quadruped-run", "quadruped-escape", "walker-stand", "walker-walk",
                   "walker-run")
# the paper's Gym MuJoCo v4 tasks, but Pusher-v4 -> Pusher-v5: gymnasium 1.x runs Pusher-v4 only on mujoco<3
MUJOCO_V4 = ["Ant-v4", "HalfCheetah-v4", "Hopper-v4", "Humanoid-v4", "HumanoidStandup-v4", "InvertedDoublePendulum-v4",
             "InvertedPendulum-v4", "Pusher-v5", "Reacher-v4", "Swimmer-v4", "Walker2d-v4"]
GYM = ["Pendulum-v1", "BipedalWalker-v3"]

# name: (what it reproduces, methods, tasks (a list, or a function that lists them)); every task runs on the supported
# stack (gymnasium 1.x, mujoco >= 3), which a test checks
# The figures' extracted text names few tasks: where it names none, the tasks are the suite it shows.
PRESETS = {
    "table3": ("Table 3: DeepMind Control, PPO vs RAD, DrAC and RPO", ["ppo", "rad", "drac", "rpo"], TABLE3_TASKS),
    "dmc": ("figures 1, 6: every DeepMind Control task (51), PPO vs RPO", ["ppo", "rpo"], all_dmc_tasks),
    "dmc48": ("figures 1, 6: the 48 DeepMind Control tasks of CleanRL's RPO benchmark (the suite's 51 but "
              "humanoid_CMU walk and the two LQR tasks), PPO vs RPO", ["ppo", "rpo"], cleanrl_dmc_tasks),
    "gym": ("figure 7: Gym Pendulum and BipedalWalker, PPO vs RPO", ["ppo", "rpo"], GYM),
    # RPO at 0.5 is `rpo`, as in `anneal`: on one --out the two presets share their PPO and RPO runs
    "mujoco": ("figures 10, 11: Gym MuJoCo v4, PPO vs RPO at alpha 0.5 and 0.01",
               ["ppo", "rpo", "rpo_alpha0.01"], MUJOCO_V4),
    "pybullet": ("figure 9: PyBullet (Ant, Minitaur and the other tasks), PPO vs RPO", ["ppo", "rpo"], pybullet_tasks),
    "entropy": ("figures 2, 12, 13: PPO's entropy coefficients vs RPO on DeepMind Control",
                [f"ppo_ent{c:g}" for c in ENT_COEFS] + ["rpo"], TABLE3_TASKS),
    "alpha": ("figures 3, 15: RPO's alpha from 0.001 to 1000, and PPO",
              ["ppo"] + [f"rpo_alpha{a:g}" for a in ALPHAS],
              dmc("quadruped-run", "walker-run")),
    "anneal": ("figures 4, 23, 24: RPO-Annealing on Gym MuJoCo v4, with PPO and RPO", ["ppo", "rpo", "rpo_anneal"],
               MUJOCO_V4),
    # the Gaussian's are `ppo` and `rpo` (the scripts' default): on one --out they are the pybullet preset's runs
    "dists": ("figures 5, 16-19: Gaussian, Laplace and Gumbel, each with (RPO) and without (PPO) perturbation",
              ["ppo", "rpo"] + [f"{b}_{d}" for b in ("ppo", "rpo") for d in ("laplace", "gumbel")],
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
    stop_after: Optional[int] = None
    name: str = field(init=False)

    def __post_init__(self):
        self.name = f"{self.env_id.replace('/', '-')}__{self.method.label}__{self.seed}"

    def command(self, out, resume=None, method_last=False):
        script = [sys.executable, str(ROOT / self.method.script)]
        experiment = ["--env-id", self.env_id, "--seed", str(self.seed), "--total-timesteps", str(self.total_timesteps)]
        experiment += ["--stop-after", str(self.stop_after)] if self.stop_after is not None else []
        flags = [*self.method.flags, *self.extra, *self.method.after]
        if method_last:  # the method's own flags win (check_overrides compares)
            flags = [*self.extra, *self.method.flags, *self.method.after]
        if resume:  # the script refuses a checkpoint of another experiment; the run keeps its exp_name and folder
            return [*script, "--resume", str(resume), *experiment, *flags]
        return [*script, *experiment, "--exp-name", self.method.exp_name, "--runs-dir", str(out), *flags]

    def run_prefix(self):
        """The start of the folder names of the job's run (exp_name: the method's label); the unix time follows."""
        return f"{self.env_id.replace('/', '-')}__{self.method.label}__{self.seed}__"

    def run_folders(self, out):
        return run_folders(out, self.run_prefix())

    def spec(self, out):
        """What a worker needs to run the job, in plain values (a Ray task needs nothing of this repository)."""
        log, marker, lock = paths(out, self)
        args = resolve(self.method.script, tuple(self.command(out)[2:]))
        return {"name": self.name, "out": str(out), "prefix": self.run_prefix(), "fresh": self.command(out),
                "resume": self.command(out, RESUME), "job": self.command(out), "stop_after": self.stop_after,
                "log": str(log), "marker": str(marker), "lock": str(lock), "torch_threads": args["torch_threads"]}


RESUME = "{run folder}"  # in a job's spec, where its resume command names the run folder


def build_jobs(methods, env_ids, seeds, total_timesteps, extra=(), stop_after=None):
    """The cross product, seeds outermost, so that the first jobs cover every method and task."""
    return [Job(m, env, seed, total_timesteps, tuple(extra), stop_after) for seed in seeds for env in env_ids
            for m in methods]


def paths(out, job):
    jobs_dir = Path(out) / "_jobs"
    return jobs_dir / f"{job.name}.log", jobs_dir / f"{job.name}.json", jobs_dir / f"{job.name}.lock"


# ---- the scripts' own parser: a job is its resolved arguments -------------------------------------------------------
@functools.cache
def script_module(script):
    """A script as a module (its training sits under __main__, so importing it runs nothing)."""
    path = ROOT / script
    spec = importlib.util.spec_from_file_location(f"sweep_{path.stem}", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses and tyro look their module up
    spec.loader.exec_module(module)
    return module


def plain(value):
    """Values as status.json holds them (tuples as lists; what JSON lacks as text)."""
    return json.loads(json.dumps(value, default=str))


@functools.cache
def resolve(script, tokens):
    """The Args the script runs with for `tokens`, as status.json records them: tyro and check_args (the entropy
    sweep: its run's, with its ent_coef and exp_name), or a one-line exit naming the job's problem."""
    module, said = script_module(script), io.StringIO()
    try:
        with contextlib.redirect_stdout(said), contextlib.redirect_stderr(said):
            args = module.check_args(tyro.cli(module.Args, args=list(tokens)))
            if hasattr(module, "sweep_runs"):  # entropy sweep: one run per coefficient
                module.check_ent_coefs(args, tokens)
                runs = module.sweep_runs(args)
                args = runs[0] if len(runs) == 1 else dataclasses.replace(args, ent_coef=None)
    except SystemExit as e:
        text = e.code if isinstance(e.code, str) else re.sub(r"[─│╭╮╰╯]+| -{3,}|For full helptext.*", " ",
                                                             said.getvalue(), flags=re.S)  # tyro's box, unboxed
        reason = " ".join(text.split()).removeprefix("error: ")
        sys.exit(f"error: {script} refuses the flags {' '.join(tokens)}: {reason}")
    return plain(vars(args))


def ent_coefs(method, extra):
    """The coefficients an entropy-sweep method trains with these flags."""
    return resolve(method.script, (*method.flags, *extra, *method.after))["ent_coefs"]


def one_run_each(methods, extra):
    """Every method with one run a job: `--scripts ppo_entropy_sweep.py` (one process, a run per coefficient of its
    --ent-coefs) becomes a job per coefficient, labelled as the script names its runs, `<stem>_ent<c>`."""
    split = []
    for m in methods:
        entropy = Path(m.script).name == "ppo_entropy_sweep.py" and "--ent-coefs" not in m.flags
        coefs = ent_coefs(m, extra) if entropy else []
        if len(coefs) < 2:
            split.append(m)
            continue
        split += [Method(f"{m.label}_ent{c:g}", m.script, m.flags, m.exp_name, ("--ent-coefs", f"{c:g}"))
                  for c in coefs]
    return split


SWEEP_SETS = {"env_id": "--env-ids", "seed": "--seeds", "total_timesteps": "--total-timesteps",
              "exp_name": "the method's label", "runs_dir": "--out", "stop_after": "--stop-after",
              "resume": "a rerun (it resumes by itself)"}


# the fields that make a method what its label says, which a flag after `--` may not change whatever the method
# (`--methods rpo -- --rpo-alpha 0` would train PPO labelled rpo): RPO's alpha, the distribution, the entropy bonus,
# and every field a variant script adds to ppo_continuous.py's Args that sets its algorithm (RAD's and DrAC's;
# tests/test_trust.py checks that each added field is here or named there as not defining: the entropy sweep's
# --ent-coefs names each of its runs itself)
DEFINING = ("rpo_alpha", "dist", "ent_coef", "method", "drac_coef", "aug_low", "aug_high")


def check_overrides(job, out):
    """A one-line exit if the flags after `--` change what the sweep sets itself (the job would train a run its
    name, its reruns and plot.py never find), what the job's method sets, or what defines any method (DEFINING: the
    run would be mislabelled)."""
    args = resolve(job.method.script, tuple(job.command(out)[2:]))
    own = resolve(job.method.script, tuple(job.command(out, method_last=True)[2:]))
    for name in [t[2:].replace("-", "_") for t in job.method.flags if t.startswith("--")]:
        if args[name] != own[name]:
            sys.exit(f"error: the flags after -- change --{name.replace('_', '-')}, which method {job.method.label} "
                     "sets; drop it from after --, or name another method")
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):  # the method alone
        defined = plain(vars(tyro.cli(script_module(job.method.script).Args, args=[*job.method.flags,
                                                                                   *job.method.after])))
    for name in DEFINING:
        if name == "ent_coef" and "ent_coefs" in args:  # the entropy sweep's runs take theirs from --ent-coefs
            continue
        if name in args and args[name] != defined[name]:
            sys.exit(f"error: the flags after -- change --{name.replace('_', '-')}, which makes method "
                     f"{job.method.label} what its label says ({name}={defined[name]!r}); name the method that has "
                     f"the value you want (--methods: {', '.join(METHODS)}), or drop it from after --")
    meant = {"env_id": job.env_id, "seed": job.seed, "total_timesteps": job.total_timesteps,
             "exp_name": job.method.label, "runs_dir": str(out), "stop_after": job.stop_after, "resume": None}
    for name, value in meant.items():
        if args[name] != value:
            sys.exit(f"error: the flags after -- set --{name.replace('_', '-')}, which the sweep sets itself "
                     f"({SWEEP_SETS[name]}); drop it from after --")
    return args


def recorded_args(job, folder):
    """The resolved Args a run folder records: status.json's, or the checkpoint's (runs from before status.json);
    None without either."""
    status = read_status(folder)
    if status is not None:
        return status["args"]
    if (folder / "checkpoint.pt").exists():
        return plain(script_module(job.method.script).load_file(folder / "checkpoint.pt")["args"])
    return None


def progress_of(job, folder):
    """How far a run has got: its status.json, or for a run of older scripts its checkpoint's fields."""
    status = read_status(folder)
    if status is None and (folder / "checkpoint.pt").exists():
        checkpoint = script_module(job.method.script).load_file(folder / "checkpoint.pt")
        args = plain(checkpoint["args"])
        finished = checkpoint.get("finished", checkpoint["iteration"] >= args["num_iterations"])
        status = {"state": "finished" if finished else "running", "global_step": checkpoint["global_step"],
                  "iteration": checkpoint["iteration"], "num_iterations": args["num_iterations"], "args": args}
    return status


# what the runs of older scripts did not record, as the scripts read its absence
UNRECORDED = {"task_version": 1}  # the batched script's tasks: a file without one is of version 1


def changed_args(job, out, resolved):
    """{field: (recorded, now)} where a run folder of the job records other arguments than the sweep's command of it
    resolves to, the fields that --resume may change aside (--stop-after among them: a larger one extends the run),
    and the entropy sweep's name of its runs (a new one each time it starts)."""
    ignored = script_module(job.method.script).RESUMABLE_CHANGES | {"stop_after", "sweep"}
    for folder in job.run_folders(out):
        recorded = recorded_args(job, folder)
        if recorded is not None:
            recorded = {**{k: v for k, v in UNRECORDED.items() if k in resolved}, **recorded}
            diff = {k: (recorded.get(k, "(absent)"), resolved.get(k, "(absent)")) for k in {*recorded, *resolved}
                    if k not in ignored and recorded.get(k, "(absent)") != resolved.get(k, "(absent)")}
            if diff:
                return dict(sorted(diff.items()))
    return {}


DERIVED = {"batch_size", "minibatch_size", "num_iterations"}  # check_args computes them from the flags


def refuse_changed(out, jobs, resolved):
    """A one-line exit if a job's runs record other arguments than this sweep's (an edited default in the script
    file, another flag): skipping or resuming them would report them as this sweep's."""
    changed = [(job, diff) for job in jobs if (diff := changed_args(job, out, resolved[job.name]))]
    if not changed:
        return
    job, diff = changed[0]
    flags = {k: v for k, v in diff.items() if k not in DERIVED}
    fields = {f.name for f in dataclasses.fields(script_module(job.method.script).Args)}  # the rest: not flags
    said = "; ".join(f"{'--' + k.replace('_', '-') if k in fields else k} {then} then, {now} now"
                     for k, (then, now) in (flags or diff).items())
    more = f" (and {len(changed) - 1} more jobs)" if len(changed) > 1 else ""
    sys.exit(f"error: job {job.name}{more} in {out} ran other arguments ({said}); to run this one, pick another "
             f"--out, or remove {paths(out, job)[1]} and the job's run folders {out / job.run_prefix()}*, or rerun "
             "with the arguments it had")


# ---- what a worker runs: plain Python, nothing of this repository (a Ray task pickles it by value) ----------------
def run_folders(out, prefix):
    """The folders in out whose name is prefix and a unix time, oldest first (a job rerun from scratch may have left
    more than one)."""
    folders = [p for p in Path(out).glob(glob.escape(prefix) + "*") if p.name[len(prefix):].isdigit()]
    return sorted(folders, key=lambda p: int(p.name.rsplit("__", 1)[1]))


def resume_point(out, prefix):
    """The newest of the run's folders that holds a checkpoint, or None."""
    with_checkpoint = [f for f in run_folders(out, prefix) if (f / "checkpoint.pt").exists()]
    return with_checkpoint[-1] if with_checkpoint else None


def read_status(folder):
    """A run folder's status.json (state, global_step, iteration, num_iterations, total_timesteps, stop_after,
    args), or None."""
    try:
        return json.loads((Path(folder) / "status.json").read_text())
    except (OSError, ValueError):  # none yet (written with the first checkpoint), or a run of older scripts
        return None


def reached(status, stop_after):
    """Whether a run's status says it is done for this target: finished, or at the iteration --stop-after ends at
    (as the script reckons it: the first whose global step reaches it, if that is before the schedule's end)."""
    if status is None or status["state"] == "finished":
        return status is not None
    if stop_after is None:
        return False
    last = min(status["num_iterations"], -(-stop_after // status["args"]["batch_size"]))
    return last < status["num_iterations"] and status["iteration"] >= last


def write_marker(path, marker):
    """The marker, written whole or not at all (a crash while writing leaves the previous one)."""
    tmp = Path(f"{path}.tmp")
    tmp.write_text(json.dumps(marker, indent=1))
    os.replace(tmp, path)


RUN_FIELDS = ("run", "state", "global_step", "total_timesteps")  # a marker's record of how far the run has got


def run_record(spec):
    """How far a job's run has got, as its marker says it: the run folder, its status.json's state, global step and
    schedule's total, the sweep's target (--stop-after) and whether the run is done for it."""
    folder = resume_point(spec["out"], spec["prefix"])
    status = (read_status(folder) if folder else None) or {}
    return {"run": str(folder) if folder else None, **{k: status.get(k) for k in RUN_FIELDS[1:]},
            "stop_after": spec["stop_after"], "done": reached(status or None, spec["stop_after"])}


def refresh_marker(spec):
    """Bring the marker of a job a rerun skips as done up to its run's status.json: a driver SIGKILLed while its job
    ran never recorded the job's end (its marker says {"status": null} and no more), and its orphan may have
    finished the run since. The exit status nobody saw stays null; `refreshed` says when the record was taken. Nothing
    is written when the marker already says how far the run got, or while another process holds the job's lock (it
    records the end itself)."""
    lock = os.open(spec["lock"], os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return
        path = Path(spec["marker"])
        try:
            marker = json.loads(path.read_text())
        except (OSError, ValueError):  # no marker (a driver killed before it wrote one): the job's record from now
            marker = {"status": None, "job": spec["job"]}
        record = run_record(spec)
        if all(marker.get(k) == record[k] for k in RUN_FIELDS):
            return
        write_marker(path, {**marker, **record, "refreshed": time.strftime("%Y-%m-%d %H:%M:%S")})
    finally:
        os.close(lock)


def run_job(spec, stop=None):
    """Run one job to its end (or until `stop()` is true: then SIGTERM it), writing its log and its marker (the
    command, pid and host when it starts; its exit status, wall time and how far its run has got when it ends).
    Returns (status, wall time, None), or (None, 0, holder) when another process writes the job. Both backends.

    One job has one writer: the job's lock file is flock'ed here and its descriptor passed to the script's process,
    so the lock lives as long as either does. A driver (or Ray worker) SIGKILLed leaves its job running in its own
    session: that orphan still holds the lock, and a rerun waits for it instead of resuming the checkpoint the
    orphan is writing. (Killing the job with its driver, PR_SET_PDEATHSIG, would fire when the driver's thread that
    started it ends, and a lost node cannot kill anything; the marker cannot be the lock: it is replaced whole.)"""
    lock = os.open(spec["lock"], os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        holder = os.pread(lock, 4096, 0).decode(errors="replace").strip() or "(unknown)"
        os.close(lock)
        return None, 0.0, holder
    try:
        start = time.time()
        resumed = resume_point(spec["out"], spec["prefix"])  # now, under the lock: an orphan may have made one
        cmd = [str(resumed) if t == RESUME else t for t in spec["resume"]] if resumed else spec["fresh"]
        log_path, marker_path = Path(spec["log"]), Path(spec["marker"])
        log_path.parent.mkdir(parents=True, exist_ok=True)
        with open(log_path, "a") as log:
            log.write(f"$ {' '.join(cmd)}\n")
            log.flush()
            # one thread per job (numpy's BLAS too); a job at --torch-threads 0 (torch's own count) keeps the
            # machine's setting, so that the flag means in a sweep what it means by hand
            one = {} if spec["torch_threads"] == 0 else {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
            env = {**os.environ, **one}
            proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, cwd=spec["out"], env=env,
                                    start_new_session=True, pass_fds=(lock,))
            who = {"pid": proc.pid, "host": socket.gethostname(), "runner_pid": os.getpid()}
            os.ftruncate(lock, 0)
            os.pwrite(lock, f"pid {proc.pid} on host {who['host']}".encode(), 0)
            recorded = {"job": spec["job"], "command": cmd, "log": str(log_path), **who}
            write_marker(marker_path, {"status": None, **recorded, "started": time.strftime("%Y-%m-%d %H:%M:%S")})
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
                write_marker(marker_path, {"status": proc.returncode, "wall_time": round(wall, 1), **recorded,
                                           **run_record(spec), "ended": time.strftime("%Y-%m-%d %H:%M:%S")})
        return proc.returncode, wall, None
    finally:
        os.close(lock)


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


def waiting(job, holder, said):
    if job.name not in said:  # once a job
        said.add(job.name)
        print(f"[sweep] waiting for {job.name}: its run is written by {holder} (a killed sweep's job, or another "
              "sweep's)", flush=True)


def run_local(todo, out, workers, progress, stopping):
    """Up to `workers` jobs at once, each a thread waiting on its process; a job another process writes is retried
    every few seconds until its lock is free."""
    from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait

    results, said = {}, set()
    with ThreadPoolExecutor(workers) as pool:
        pending, queue = {}, [(0.0, job) for job in todo]
        while queue or pending:
            ready = [entry for entry in queue if entry[0] <= time.time()]
            while ready and len(pending) < workers and not stopping():
                entry = ready.pop(0)
                queue.remove(entry)
                pending[pool.submit(run_job, entry[1].spec(out), stopping)] = entry[1]
            progress.update(running=len(pending))
            if stopping() and not pending:
                break
            if not pending:
                time.sleep(0.5)
                continue
            done, _ = wait(pending, timeout=1.0, return_when=FIRST_COMPLETED)
            for future in done:
                job = pending.pop(future)
                status, _, holder = future.result()
                if status is None:
                    waiting(job, holder, said)
                    queue.append((time.time() + 2, job))
                    continue
                results[job.name] = status
                progress.update(running=len(pending), ended=job.name, status=status)
    return results


def run_ray(todo, out, address, workers, progress, stopping):
    """The same jobs as Ray tasks of one CPU each."""
    try:
        import ray
    except ImportError as e:
        sys.exit(f"error: --backend ray needs ray ({e}); fix: pip install ray (or the benchmarks extra)")
    address = address or os.environ.get("RAY_ADDRESS")
    # the driver's compile cache reaches the jobs on every node: on a shared disk, one compilation a script and shape
    cache = os.environ.get("TORCHINDUCTOR_CACHE_DIR")
    runtime_env = {"env_vars": {"TORCHINDUCTOR_CACHE_DIR": cache}} if cache else None
    # ray.init replaces the driver's SIGTERM handler (its own exits, or its core worker aborts: no stop, no 130)
    drivers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}

    def own_handlers():  # set again even where Python's table still names them: Ray's C++ handlers bypass it
        for s, handler in drivers.items():
            signal.signal(s, handler if handler is not None else signal.SIG_DFL)

    try:
        if address:
            ray.init(address=address, log_to_driver=False, runtime_env=runtime_env)
        else:  # a local instance, sized like the local backend
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False, runtime_env=runtime_env)
    finally:
        own_handlers()
    task = ray.remote(num_cpus=1, max_retries=0)(run_job)
    refs = {task.remote(job.spec(out)): job for job in todo}
    results, retry, said = {}, [], set()
    try:
        progress.update(running=min(len(refs), workers))
        while (refs or retry) and not stopping():
            for entry in [e for e in retry if e[0] <= time.time()]:  # a job another process writes: try again
                retry.remove(entry)
                refs[task.remote(entry[1].spec(out))] = entry[1]
            if not refs:
                time.sleep(0.5)
                continue
            done, _ = ray.wait(list(refs), num_returns=1, timeout=1.0)
            for ref in done:
                job = refs.pop(ref)
                try:
                    status, _, holder = ray.get(ref)
                except Exception as e:  # the task itself failed (its worker killed, a node lost): a failure
                    print(f"[sweep] {job.name}: ray task failed: {type(e).__name__}: {e}", file=sys.stderr)
                    status, holder = -1, None
                if status is None:
                    waiting(job, holder, said)
                    retry.append((time.time() + 2, job))
                    continue
                results[job.name] = status
                progress.update(running=min(len(refs), workers), ended=job.name, status=status)
    finally:
        for ref in refs:  # a cancelled task SIGTERMs its process (run_job's except clause)
            ray.cancel(ref)
        for ref in refs:
            try:
                ray.get(ref, timeout=60)
            except Exception:
                pass
        ray.shutdown()
        own_handlers()  # as they were before ray.init; main restores its caller's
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
    parser.add_argument("--stop-after", type=int, help="stop every run after this step, on the schedule of "
                        "--total-timesteps; a rerun with a larger value goes on")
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
    if min(args.seeds, args.workers, args.total_timesteps, 1 if args.stop_after is None else args.stop_after) < 1:
        sys.exit("error: --seeds, --workers, --total-timesteps and --stop-after must be >= 1")
    methods = one_run_each(methods, args.extra)  # the entropy sweep's coefficients as they resolve: 0 and 0.0 are one
    for given, what in (([m.label for m in methods], "method"), (env_ids, "task")):
        twice = sorted({x for x in given if given.count(x) > 1})
        if twice:  # two jobs of one name would share their runs, marker and lock
            sys.exit(f"error: {what} {twice[0]} is given twice; one job a name: drop the repeat")
    return methods, env_ids


def main(argv=None):
    args = parse_args(sys.argv[1:] if argv is None else argv)
    methods, env_ids = select(args)
    out = Path(args.out).resolve()
    jobs = build_jobs(methods, env_ids, range(1, args.seeds + 1), args.total_timesteps, args.extra, args.stop_after)
    resolved = {job.name: check_overrides(job, out) for job in jobs}  # bad flags: one line, before anything runs
    if args.dry_run:
        for job in jobs:
            print(" ".join(job.command(out)))
        return 0
    try:
        (out / "_jobs").mkdir(parents=True, exist_ok=True)
    except OSError as e:
        sys.exit(f"error: cannot write --out {out} ({e}); pick a writable folder")

    refuse_changed(out, jobs, resolved)
    points = {job.name: resume_point(out, job.run_prefix()) for job in jobs}
    todo = [job for job in jobs if not (points[job.name] and reached(progress_of(job, points[job.name]),
                                                                      args.stop_after))]
    for job in jobs:
        if job not in todo:  # the job records say how far each run has got, a killed driver's too
            refresh_marker(job.spec(out))
    target = f"finished, or at --stop-after {args.stop_after}" if args.stop_after is not None else "finished"
    print(f"[sweep] {len(jobs)} jobs, {len(jobs) - len(todo)} already done ({target}), {len(todo)} to run "
          f"({sum(bool(points[job.name]) for job in todo)} resumed) on {args.backend}; runs in {out}", flush=True)
    stop = []  # set by SIGINT / SIGTERM / SIGHUP: no new job starts, running ones get SIGTERM

    def on_signal(signum, frame):
        stop.append(signum)

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}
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
    failed = [job for job in todo if job.name in results and results[job.name] != 0]
    print(f"[sweep] {len(results)} ran in {time.time() - start:.0f} s; {len(failed)} failed", flush=True)
    for job in failed:
        what = "ended" if stop else "FAILED"  # after Ctrl-C, a non-zero status may be the stop itself
        print(f"[sweep] {what} {job.name}: status {results[job.name]}, log {paths(out, job)[0]}", flush=True)
    if stop:
        print(f"[sweep] stopped: {len(todo) - len(results)} jobs not finished; rerun the same command to go on")
        return 130
    print(f"[sweep] figures and tables: {plot_command(out)}", flush=True)
    return 1 if failed else 0


def plot_command(out):
    """The plot.py command of a sweep's folder, its paths relative to the current directory where they are inside
    it; the output goes to OUT/figures, beside the runs (it holds no event files: no sweep or plot.py takes it for a
    run)."""
    def shown(path):
        return shlex.quote(str(path.relative_to(Path.cwd()) if path.is_relative_to(Path.cwd()) else path))

    return f"python {shown(ROOT / 'benchmarks' / 'plot.py')} {shown(out)} --out {shown(out / 'figures')}"


if __name__ == "__main__":
    sys.exit(main())
