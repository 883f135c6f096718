"""Training steps/s of each script against the environment alone, on the same machine at the same time.

    python benchmarks/throughput.py --env-id HalfCheetah-v4 --steps 40960

The environment is stepped with random actions through the scripts' own wrapper chain
(`make_envs` of ppo_continuous.py: the same vector env, wrappers and autoreset) right before and
right after each training run, and that run's ratio is its training steps/s over the mean of the two:
a shared machine whose speed drifts from minute to minute moves both alike. Each script trains for
`--steps` steps at its defaults (1 env, 2048 steps, 32 minibatches, 10 epochs) as its own process,
exactly as a user runs it. Its steps/s is the steady state: steps over wall time from the end of the
first iteration to the end of the last (read from the run's TensorBoard events), so start-up and
`--compile`'s compilation are left out; its own last `charts/SPS` (first iteration included) is
shown beside it. With `--repeats R` every script runs R times, interleaved; the table gives medians
and the range of the ratio."""

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from benchmarks.common import ONE_RUN, ROOT, SCRIPTS, read_scalars  # noqa: E402


def env_only_sps(env_id, steps, seed=1):
    """Steps/s of the scripts' wrapper chain under random actions."""
    import ppo_continuous

    args = ppo_continuous.check_args(ppo_continuous.Args(env_id=env_id, seed=seed))
    envs = ppo_continuous.make_envs(args, "throughput")
    envs.reset(seed=seed)
    envs.action_space.seed(seed)
    actions = [envs.action_space.sample() for _ in range(steps // args.num_envs)]
    start = time.perf_counter()
    for action in actions:
        envs.step(action)
    elapsed = time.perf_counter() - start
    envs.close()
    return steps / elapsed


def training_sps(script, env_id, steps, extra=()):
    """(steps/s after the first iteration, the script's own charts/SPS) of one training run."""
    with tempfile.TemporaryDirectory() as workdir:
        cmd = [sys.executable, str(ROOT / script), *ONE_RUN.get(script, []), "--env-id", env_id,
               "--total-timesteps", str(steps), *extra]
        subprocess.run(cmd, cwd=workdir, check=True, stdout=subprocess.DEVNULL)
        sps = read_scalars(Path(workdir) / "runs", wall_time=True)["charts/SPS"]
    # logged at the end of each iteration: from the first to the last is the steady state
    (first_step, _, first_time), (last_step, last_sps, last_time) = sps[0], sps[-1]
    return (last_step - first_step) / (last_time - first_time), last_sps


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--env-id", default="HalfCheetah-v4")
    parser.add_argument("--steps", type=int, default=40960, help="training steps per script (at least 2 rollouts)")
    parser.add_argument("--env-steps", type=int, default=8192, help="env-only steps before and after each run")
    parser.add_argument("--repeats", type=int, default=1, help="runs of each script, interleaved")
    parser.add_argument("--scripts", nargs="+", default=SCRIPTS)
    parser.add_argument("--extra", nargs=argparse.REMAINDER, default=[], help="flags passed to every script")
    args = parser.parse_args()

    results = {script: [] for script in args.scripts}  # (env-only, training, charts/SPS) of each run
    for _ in range(args.repeats):
        for script in args.scripts:
            before = env_only_sps(args.env_id, args.env_steps)
            sps, logged = training_sps(script, args.env_id, args.steps, args.extra)
            env_sps = float(np.mean([before, env_only_sps(args.env_id, args.env_steps)]))
            results[script].append((env_sps, sps, logged))

    extra = " ".join(args.extra)
    print(f"{args.env_id}, {args.steps} steps a run, {args.repeats} run(s) a script, {os.cpu_count()} cores")
    print("| run | env only steps/s | training steps/s | training / env-only | range | charts/SPS (whole run) |")
    print("|-|-|-|-|-|-|")
    for script, runs in results.items():
        env_sps, sps, logged = np.median(np.array(runs), axis=0)
        ratios = [s / e for e, s, _ in runs]
        print(f"| {script} {extra} | {env_sps:,.0f} | {sps:,.0f} | {np.median(ratios):.2f} | "
              f"{min(ratios):.2f}-{max(ratios):.2f} | {logged:,.0f} |")


if __name__ == "__main__":
    main()
