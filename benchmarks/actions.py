"""The action scale of trained runs: how wide each policy is, and how much of what it samples the env clips.

    python benchmarks/actions.py runs --tasks Ant-v4 Reacher-v4 [--methods ppo rpo] --episodes 3 [--out actions.md]

For every run folder under RUNS (named `<env>__<method>__<seed>__<time>`, with TensorBoard event files, as plot.py
reads them) that holds a `checkpoint.pt`, loads the agent and its frozen observation normalization as the
checkpoint has them, and plays `--episodes` episodes of the policy the rollout samples (unperturbed: RPO perturbs
only in the update) on a new env of the scripts' own chain (a batched script's run: one episode in each of
`--episodes` new worlds, which clamp actions to [-1, 1]); a seed run twice counts once, the run that got furthest.
Per task and method, mean ± sample std over seeds of each run's:
- `scale`: the action distribution's scale (`exp(actor_logstd)`, the same in every state: a Normal's std, a
  Laplace's b, a Gumbel's beta), its geometric mean over the action's dimensions, and its largest dimension;
- `|loc|`: the mean absolute location, over steps and dimensions (the mean action of a Normal or a Laplace);
- `clipped`: the share of sampled action components outside the action space's bounds, which ClipAction clips;
- `log-prob`: the sampled actions' log-probability, summed over dimensions, under the policy and (in brackets)
  under RPO's perturbed one, the location shifted by a fresh z ~ U(-alpha, alpha) as the update computes it (a
  PPO run, alpha 0: the same): a ratio of the two far from 1 is what RPO's update sees;
- `ctrl`: the env's own control reward per step (info's `reward_ctrl` or `reward_quadctrl`, Gym MuJoCo's
  penalty on the squared action, after the clip), where the env reports one;
- `return`: the raw episodic return of these sampled episodes.
A reading of why a method fails on a task: a scale far above the bounds' half-width makes most sampled components
hit the bounds, so the env acts on a bang-bang policy and a control penalty grows with it.
"""

import argparse
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from benchmarks.common import run_dirs  # noqa: E402

CTRL_KEYS = ("reward_ctrl", "reward_quadctrl")  # Gym MuJoCo's control-cost terms of info (v4 and v5)


def summary(scale, locs, clipped, logps, ctrl, returns):
    logp, logp_perturbed = np.mean(logps, 0)
    return {"scale": float(np.exp(np.log(scale).mean())), "scale_max": float(scale.max()), "loc": float(np.mean(locs)),
            "clipped": float(np.mean(clipped)), "logp": float(logp), "logp_perturbed": float(logp_perturbed),
            "ctrl": float(np.mean(ctrl)), "return": float(np.mean(returns))}


def log_probs(agent, obs, dist, action):
    """Each sampled action's log-probability (summed over dimensions) under the policy `dist` and under RPO's
    perturbed one (the update's: the location shifted by a fresh z ~ U(-alpha, alpha))."""
    return dist.log_prob(action).sum(-1), agent.get_dist(obs, perturb=True).log_prob(action).sum(-1)


def measure(run_dir, episodes, seed=0):
    """{scale, scale_max, loc, clipped, logp, logp_perturbed, ctrl, return} of the run's checkpoint: `episodes`
    episodes of its sampled policy; ctrl is nan where the env reports no control reward."""
    import gymnasium as gym
    import torch

    import rpo_continuous as script  # every script's Agent and env chain are the same text (test_shared_blocks)

    checkpoint = script.load_file(script.checkpoint_file(str(run_dir)))
    args = checkpoint["args"]
    if "engine" in args:  # rpo_continuous_batched.py's
        return measure_batched(checkpoint, episodes, seed)
    script.import_env_family(args["env_id"])
    env = obs_norm = script.make_env(args["env_id"], 0, False, None, args["gamma"])()
    while not isinstance(obs_norm, gym.wrappers.NormalizeObservation):
        obs_norm = obs_norm.env
    obs_norm.update_running_mean = False
    obs_norm.obs_rms.mean, obs_norm.obs_rms.var, obs_norm.obs_rms.count = checkpoint["normalization"][0][0]
    low, high = env.unwrapped.action_space.low, env.unwrapped.action_space.high  # ClipAction widens its own
    agent = script.Agent(env.observation_space.shape[0], low.shape[0], args["dist"], checkpoint["rpo_alpha"])
    agent.load_state_dict(checkpoint["agent"])
    torch.manual_seed(seed)
    scale = agent.actor_logstd.detach().exp()[0].numpy()
    locs, clipped, logps, ctrl, returns = [], [], [], [], []
    obs, _ = env.reset(seed=seed)
    while len(returns) < episodes:
        with torch.inference_mode():
            x = torch.as_tensor(obs[None])
            dist = agent.get_dist(x)
            sample = dist.sample()
            logps.append([logp.item() for logp in log_probs(agent, x, dist, sample)])
        action = sample[0].numpy()
        locs.append(np.abs(dist.loc[0].numpy()).mean())
        clipped.append(np.mean((action < low) | (action > high)))
        obs, _, terminated, truncated, info = env.step(action)
        ctrl.append(next((info[k] for k in CTRL_KEYS if k in info), np.nan))
        if terminated or truncated:
            returns.append(float(info["episode"]["r"]))
            obs, _ = env.reset()
    env.close()
    return summary(scale, locs, clipped, logps, ctrl, returns)


def measure_batched(checkpoint, episodes, seed):
    """measure's figures for a run of the batched script: one episode in each of `episodes` new worlds on the CPU,
    reset from `seed`, as its evaluation plays them but sampled; the tasks clamp actions to [-1, 1] and report no
    control reward."""
    import torch

    import rpo_continuous_batched as batched

    args = checkpoint["args"]
    task = batched.TASKS[args["env_id"]]
    envs = batched.make_envs(args["env_id"], episodes, seed, "cpu", args["engine"])
    agent = batched.Agent(task.obs_dim, task.action_dim, args["dist"], checkpoint["rpo_alpha"], args["hidden"])
    agent.load_state_dict(checkpoint["agent"])
    torch.manual_seed(seed)
    locs, clipped, logps = [], [], []
    obs, returns, finished = envs.reset(), torch.zeros(episodes), torch.zeros(episodes, dtype=torch.bool)
    while not finished.all():
        live = ~finished  # the worlds still in their first episode
        with torch.inference_mode():
            dist = agent.get_dist(obs)
            action = dist.sample()
            logps.append([logp[live].mean().item() for logp in log_probs(agent, obs, dist, action)])
        locs.append(dist.loc[live].abs().mean().item())
        clipped.append((action[live].abs() > 1).float().mean().item())
        obs, _, done, (episode_return, _) = envs.step(action)
        returns = torch.where(done & ~finished, episode_return, returns)
        finished |= done
    return summary(agent.actor_logstd.detach().exp()[0].numpy(), locs, clipped, logps, [np.nan], returns.numpy())


def cell(values, digits):
    values = np.array(values)
    if np.isnan(values).all():
        return "–"
    values = values[~np.isnan(values)]
    spread = f" ± {values.std(ddof=1):.{digits}f}" if len(values) > 1 else ""
    return f"{values.mean():.{digits}f}{spread}"


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("runs", help="the folder of runs (a sweep's --out)")
    parser.add_argument("--tasks", nargs="*", help="only these env ids (default: every task found)")
    parser.add_argument("--methods", nargs="*", help="only these methods (default: every method found)")
    parser.add_argument("--episodes", type=int, default=3, help="sampled episodes a run")
    parser.add_argument("--out", help="also write the table to this markdown file")
    args = parser.parse_args(argv)
    if args.episodes < 1:
        sys.exit(f"error: --episodes {args.episodes}: give at least 1")
    import rpo_continuous as script
    from benchmarks.plot import task_id

    found, reached = defaultdict(dict), {}
    for run_dir in run_dirs(args.runs):
        parts = run_dir.name.split("__")
        if len(parts) != 4 or not parts[2].isdigit() or not (run_dir / "checkpoint.pt").exists():
            continue
        task, method, seed = task_id(parts[0]), parts[1], int(parts[2])
        if args.tasks and task not in args.tasks or args.methods and method not in args.methods:
            continue
        checkpoint = script.load_file(run_dir / "checkpoint.pt")
        if checkpoint["global_step"] > reached.get((task, method, seed), -1):  # the run that got furthest
            found[task, method][seed], reached[task, method, seed] = run_dir, checkpoint["global_step"]
    if not found:
        sys.exit(f"error: no run folder with a checkpoint.pt under {args.runs}"
                 + (f" for {', '.join(args.tasks)}" if args.tasks else "")
                 + (f" of {', '.join(args.methods)}" if args.methods else ""))
    lines = [f"_each run's last checkpoint, {args.episodes} episodes of its sampled (unperturbed) policy; mean ± "
             "sample std over seeds (n); scale: the action distribution's scale, its geometric mean over dimensions "
             "(its largest dimension's); clipped: the share of sampled components outside the action bounds; log-prob: "
             "of the sampled actions, summed over dimensions (under RPO's shifted location: the update's); ctrl: the "
             "env's control reward per step_", "",
             "| task | method | n | scale (largest) | mean abs loc | clipped | log-prob (shifted) | ctrl per step | "
             "return |", "|---|---|---|---|---|---|---|---|---|"]
    for (task, method), seeds in sorted(found.items()):
        rows = [measure(run_dir, args.episodes) for _, run_dir in sorted(seeds.items())]
        col = {k: [r[k] for r in rows] for k in rows[0]}
        lines.append(f"| {task} | {method} | {len(rows)} | {cell(col['scale'], 2)} ({cell(col['scale_max'], 2)}) | "
                     f"{cell(col['loc'], 2)} | {cell(col['clipped'], 3)} | {cell(col['logp'], 2)} "
                     f"({cell(col['logp_perturbed'], 2)}) | {cell(col['ctrl'], 3)} | "
                     f"{cell(col['return'], 1)} |")
        print(lines[-1], flush=True)
    if args.out:
        Path(args.out).write_text("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
