"""Training steps/s of each script against its environment, on the same machine at the same time.

    python benchmarks/throughput.py --env-id HalfCheetah-v4 --steps 40960 --repeats 2
    python benchmarks/throughput.py --env-id HalfCheetah-v4 --steps 40960 --baseline-rev de0c511

Each script trains for `--steps` steps at its defaults (1 env, 2048 steps, 32 minibatches, 10 epochs:
compiled, unless `--extra --no-compile`) as its own process, exactly as a user runs it. Right before
and right after each training run the environment is stepped with random actions twice: raw (the
simulator of `gym.make(env_id).unwrapped`, no wrapper, reset at its episode limit) and through the
script's own wrapper chain (its `make_envs`); a run's ratios are its training steps/s over the mean
of those, so a shared machine whose speed drifts from minute to minute moves both alike. Training
steps/s is the steady state: steps over wall time from the end of the first iteration to the end of
the last (read from the run's TensorBoard events), so start-up and compilation are left out. The
whole run is also given: its own last `charts/SPS` (compilation included, start-up not) and steps
over the process's wall time (start-up, imports and compilation included).

`--profile-chain` prints instead what each wrapper of ppo_continuous.py's chain costs per env step
(and the baseline's, with `--baseline-rev`).

`--baseline-rev REV` runs that commit's scripts (read from this repository's git history) interleaved
with the current ones, in alternating order, and adds the current-over-baseline ratios of the steady
state and of steps over wall time, each run taken over the raw steps/s measured around it: a speed
claim is then a ratio measured in one run. With `--repeats R` every script runs R times; the table
gives medians and the range of the training / raw ratio.

`--batched` measures rpo_continuous_batched.py instead, for Cartpole and BallBalance at each of
`--num-envs` (256, 1024 and 4096 worlds): the batched task step alone (physics, resets, rewards,
observations; random actions) in world-steps/s, and training at the script's defaults but the world
count, steady state as above, on the CPU with each simulator (`--engine warp` and `mujoco`), and on the
GPU too (warp) when there is one. The task step is also given per CPU second of the measuring process,
steadier than wall time on a shared machine; `--step-only` measures it alone. With `--baseline-rev` that
commit's batched script runs right after each of this one's warp rows, so that the two compare within
one run.

    python benchmarks/throughput.py --batched --iterations 3 --baseline-rev 66b54fa"""

import argparse
import importlib.util
import inspect
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from benchmarks.common import BATCHED, ONE_RUN, ROOT, SCRIPTS, read_scalars  # noqa: E402


def load(path):
    """A script as a module of its own (the baseline's and the current ones side by side)."""
    spec = importlib.util.spec_from_file_location(f"throughput_{abs(hash(str(path)))}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def random_actions(space, steps, seed):
    space.seed(seed)
    return [space.sample() for _ in range(steps)]


def raw_sps(module, env_id, steps, seed=1):
    """Steps/s of the simulator alone: no wrapper, random actions, a reset at termination or the episode limit."""
    import gymnasium as gym

    module.import_env_family(env_id)  # gymnasium 1.x loads no plugins: the script's import of the id's package
    env = gym.make(env_id)
    limit, env = env.spec.max_episode_steps or steps, env.unwrapped
    env.reset(seed=seed)
    actions, length = random_actions(env.action_space, steps, seed), 0
    start = time.perf_counter()
    for action in actions:
        _, _, terminated, _, _ = env.step(action)
        length += 1
        if terminated or length == limit:
            env.reset()
            length = 0
    elapsed = time.perf_counter() - start
    env.close()
    return steps / elapsed


def chain_sps(module, env_id, steps, seed=1):
    """Steps/s of a script's vector env and wrapper chain under random actions."""
    args = module.check_args(module.Args(env_id=env_id, seed=seed))
    envs = module.make_envs(args, "throughput")
    envs.reset(seed=seed)
    actions = random_actions(envs.action_space, steps // args.num_envs, seed)
    start = time.perf_counter()
    for action in actions:
        envs.step(action)
    elapsed = time.perf_counter() - start
    envs.close()
    return steps / elapsed


def layer_costs(module, env_id, steps, seed=1):
    """Microseconds an env step spends in each layer of a script's make_env chain (innermost first; each layer
    stepped alone, the layers inside it subtracted), in its vector env around them, and in all."""
    env = module.make_env(env_id, 0, False, None, 0.99)()
    layers = [env]
    while hasattr(layers[-1], "env"):
        layers.append(layers[-1].env)
    actions, cumulative = random_actions(env.unwrapped.action_space, steps, seed), []
    for layer in reversed(layers):
        layer.reset(seed=seed)
        start = time.perf_counter()
        for action in actions:
            _, _, terminated, truncated, _ = layer.step(action)
            if terminated or truncated:
                layer.reset()
        cumulative.append((time.perf_counter() - start) / steps * 1e6)
    env.close()
    names = [type(layer).__name__ for layer in reversed(layers)] + ["SyncVectorEnv around the chain"]
    cumulative.append(1e6 / chain_sps(module, env_id, steps, seed))
    return {**dict(zip(names, np.diff(cumulative, prepend=0.0))), "the whole step": cumulative[-1]}


def profile_chain(modules, env_id, steps, repeats=5):
    """The table of layer_costs for each version, medians of interleaved repeats."""
    costs = {version: [] for version in modules}
    for _ in range(repeats):
        for version, module in modules.items():
            costs[version].append(layer_costs(module, env_id, steps))
    print(f"{env_id}: microseconds an env step spends in each layer (medians of {repeats})")
    print("| layer | " + " | ".join(v.strip(" @") or "current" for v in modules) + " |")
    print("|-|" + "-|" * len(modules))
    for name in costs[""][0]:
        print(f"| {name} | " + " | ".join(f"{np.median([c.get(name, np.nan) for c in costs[v]]):.1f}"
                                        for v in modules) + " |")


def training_sps(path, env_id, steps, extra=()):
    """(steady-state steps/s after the first iteration, the run's last charts/SPS, steps over its process's wall
    time) of one training run."""
    with tempfile.TemporaryDirectory() as workdir:
        cmd = [sys.executable, str(path), *ONE_RUN.get(path.name, []), "--env-id", env_id,
               "--total-timesteps", str(steps), *extra]
        start = time.perf_counter()
        subprocess.run(cmd, cwd=workdir, check=True, stdout=subprocess.DEVNULL)
        wall = time.perf_counter() - start
        sps = read_scalars(Path(workdir) / "runs", wall_time=True)["charts/SPS"]
    # logged at the end of each iteration: from the first to the last is the steady state
    (first_step, _, first_time), (last_step, last_sps, last_time) = sps[0], sps[-1]
    return (last_step - first_step) / (last_time - first_time), last_sps, last_step / wall


def batched_step_sps(module, env_id, num_envs, device, engine, world_steps=51200):
    """World-steps/s of a batched script's task step alone, random actions, after a warm-up: 50 steps, or fewer
    (at least 4) to keep to `world_steps` of many worlds."""
    import torch

    steps = max(4, min(50, world_steps // num_envs))
    accepts_engine = "engine" in inspect.signature(module.make_envs).parameters  # not before the C step existed
    envs = module.make_envs(env_id, num_envs, 1, torch.device(device), *[engine] * accepts_engine)
    actions = torch.rand(steps + 5, num_envs, envs.action_dim, device=device) * 2 - 1
    for action in actions[:5]:  # the first steps reset every world and load warp's kernels
        envs.step(action)
    sync = envs.warp.synchronize if hasattr(envs, "warp") else lambda: None
    sync()
    start, cpu = time.perf_counter(), time.process_time()
    for action in actions[5:]:
        envs.step(action)
    sync()
    # per second of wall time, and per CPU second of this process (steadier on a shared machine)
    return steps * num_envs / (time.perf_counter() - start), steps * num_envs / (time.process_time() - cpu)


def batched_table(args):
    """Each task, device, simulator and world count: the task step, then a training run, of this checkout's batched
    script and, with --baseline-rev, of that commit's right after it (its simulator, warp, only)."""
    import torch

    with tempfile.TemporaryDirectory() as baseline_dir:
        versions = {"": ROOT}
        if args.baseline_rev:
            checkout(args.baseline_rev, [BATCHED], Path(baseline_dir))
            versions[f" @ {args.baseline_rev}"] = Path(baseline_dir)
        modules = {version: load(folder / BATCHED) for version, folder in versions.items()}
        print(f"{BATCHED}, {args.iterations} iterations of 16 steps a run, {os.cpu_count()} cores")
        print("| task | device | engine | worlds | script | task step (world-steps/s) | "
              "task step (world-steps / CPU s) | training steps/s (steady) | charts/SPS (whole run) |")
        print("|-|-|-|-|-|-|-|-|-|")
        devices = ["cpu"] + ["cuda"] * torch.cuda.is_available()
        for env_id in ("Cartpole", "BallBalance"):
            for device in devices:
                for engine in ["warp", "mujoco"] if device == "cpu" else ["warp"]:
                    for num_envs in args.num_envs:
                        for version, module in modules.items():
                            if version and engine != "warp":
                                continue
                            stepped, per_cpu = batched_step_sps(module, env_id, num_envs, device, engine)
                            flags = ["--num-envs", str(num_envs), "--cuda" if device == "cuda" else "--no-cuda",
                                     *["--engine", engine] * (not version), *args.extra]
                            trained = "- | -"
                            if not args.step_only:
                                steady, logged, _ = training_sps(versions[version] / BATCHED, env_id,
                                                                 args.iterations * 16 * num_envs, flags)
                                trained = f"{steady:,.0f} | {logged:,.0f}"
                            print(f"| {env_id} | {device} | {engine} | {num_envs} | {BATCHED}{version} | "
                                  f"{stepped:,.0f} | {per_cpu:,.0f} | {trained} |", flush=True)


def checkout(rev, scripts, into):
    """The scripts of commit `rev`, written into the folder `into`."""
    for script in scripts:
        text = subprocess.run(["git", "-C", str(ROOT), "show", f"{rev}:{script}"], check=True, capture_output=True,
                              text=True).stdout
        (into / script).write_text(text)


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--env-id", default="HalfCheetah-v4")
    parser.add_argument("--steps", type=int, default=40960, help="training steps per run (at least 2 rollouts)")
    parser.add_argument("--env-steps", type=int, default=8192, help="raw and chain steps before and after each run")
    parser.add_argument("--repeats", type=int, default=1, help="runs of each script, interleaved")
    parser.add_argument("--scripts", nargs="+", default=SCRIPTS)
    parser.add_argument("--baseline-rev", help="also run this commit's scripts, interleaved with the current ones")
    parser.add_argument("--profile-chain", action="store_true",
                        help="instead: the cost of each wrapper of ppo_continuous.py's chain, per env step")
    parser.add_argument("--batched", action="store_true", help="instead: rpo_continuous_batched.py's two tasks")
    parser.add_argument("--num-envs", nargs="+", type=int, default=[256, 1024, 4096], help="with --batched")
    parser.add_argument("--iterations", type=int, default=3, help="with --batched: training iterations a run")
    parser.add_argument("--step-only", action="store_true", help="with --batched: the task step alone, no training")
    parser.add_argument("--extra", nargs=argparse.REMAINDER, default=[], help="flags passed to every script")
    args = parser.parse_args()
    if args.batched:
        return batched_table(args)
    if args.profile_chain:
        args.scripts = ["ppo_continuous.py"]

    with tempfile.TemporaryDirectory() as baseline_dir:
        versions = {"": ROOT}
        if args.baseline_rev:
            checkout(args.baseline_rev, args.scripts, Path(baseline_dir))
            versions[f" @ {args.baseline_rev}"] = Path(baseline_dir)
        modules = {(v, s): load(folder / s) for v, folder in versions.items() for s in args.scripts}
        if args.profile_chain:
            return profile_chain({v: modules[v, "ppo_continuous.py"] for v in versions}, args.env_id, args.env_steps)
        results = {key: [] for key in modules}  # (raw, chain, training, charts/SPS, whole) of each run
        for repeat in range(args.repeats):
            order = list(versions) if repeat % 2 == 0 else list(versions)[::-1]  # alternating: drift cancels
            for script in args.scripts:
                for version in order:
                    module, env_id, env_steps = modules[version, script], args.env_id, args.env_steps
                    before = raw_sps(module, env_id, env_steps), chain_sps(module, env_id, env_steps)
                    trained = training_sps(versions[version] / script, env_id, args.steps, args.extra)
                    after = raw_sps(module, env_id, env_steps), chain_sps(module, env_id, env_steps)
                    results[version, script].append((*np.mean([before, after], axis=0), *trained))

    extra = " ".join(args.extra)
    print(f"{args.env_id}, {args.steps} steps a run, {args.repeats} run(s) a script, {os.cpu_count()} cores")
    print("| run | raw steps/s | chain steps/s | training steps/s | training / raw | range | charts/SPS "
          "(whole run) | steps / wall time |" + (" steady / baseline | wall / baseline |" * bool(args.baseline_rev)))
    print("|-|-|-|-|-|-|-|-|" + "-|-|" * bool(args.baseline_rev))
    for (version, script), runs in results.items():
        raw, chain, sps, logged, whole = np.median(np.array(runs), axis=0)
        ratios = [s / r for r, _, s, _, _ in runs]
        label = f"{script}{version} {extra}".strip()
        row = (f"| {label} | {raw:,.0f} | {chain:,.0f} | {sps:,.0f} | {np.median(ratios):.3f} | "
               f"{min(ratios):.3f}-{max(ratios):.3f} | {logged:,.0f} | {whole:,.0f} |")
        if args.baseline_rev:  # per repeat, a run over the baseline's run next to it, each over its raw steps/s
            base = results[f" @ {args.baseline_rev}", script]
            steady = np.median([(s / r) / (bs / br) for (r, _, s, _, _), (br, _, bs, _, _) in zip(runs, base)])
            wall = np.median([(w / r) / (bw / br) for (r, *_, w), (br, *_, bw) in zip(runs, base)])
            row += " - | - |" if version else f" {steady:.2f} | {wall:.2f} |"
        print(row)


if __name__ == "__main__":
    main()
