"""What the benchmarks and the tests share: the repo's scripts, and reading runs back."""

from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
# the five scripts, in the order of the issues that add them; any not yet written is skipped
ALL_SCRIPTS = ["ppo_continuous.py", "rpo_continuous.py", "rpo_anneal.py", "ppo_entropy_sweep.py", "rad_drac_ppo.py"]
SCRIPTS = [s for s in ALL_SCRIPTS if (ROOT / s).exists()]
# the sixth: IsaacGym's tasks as batched MuJoCo worlds (tested apart: its tasks are not gymnasium's)
BATCHED = "rpo_continuous_batched.py"
# the flags that make a script train a single run (the sweep trains one per coefficient)
ONE_RUN = {"ppo_entropy_sweep.py": ["--ent-coefs", "0.01"]}


def read_scalars(run_dir, wall_time=False):
    """{tag: [(step, value), ...]} for every scalar under run_dir (one run's folder), as TensorBoard shows
    it: a folder's event files are read together, so a resumed run's purge hides the points its stopped
    session logged after the checkpoint. With wall_time, [(step, value, wall time in seconds), ...]."""
    import logging

    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    logging.getLogger("tensorboard").setLevel(logging.ERROR)  # each purge is announced as a warning
    scalars = {}
    for folder in run_dirs(run_dir):
        acc = EventAccumulator(str(folder), size_guidance={"scalars": 0})
        acc.Reload()
        for tag in acc.Tags()["scalars"]:
            scalars.setdefault(tag, []).extend(
                (e.step, e.value, e.wall_time) if wall_time else (e.step, e.value) for e in acc.Scalars(tag))
    return scalars


def run_dirs(root):
    """The run folders (those holding event files) under root."""
    return sorted({p.parent for p in Path(root).rglob("events.out.tfevents.*")})
