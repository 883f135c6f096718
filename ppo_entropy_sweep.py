"""PPO with an entropy bonus, swept over coefficients (paper section 4.3, figures 2, 12, 13).

This file is `ppo_continuous.py` whose entry point trains one run per coefficient of `--ent-coefs`
(default the paper's six: 0.0, 0.01, 0.05, 0.5, 1.0, 10.0), one after another in this process. Each
run is seeded afresh, so it equals a run with that `--ent-coef` alone, and has its own TensorBoard
run, whose `exp_name` carries the coefficient (`ppo_entropy_sweep_ent0.05`). A run that fails (a
non-finite loss, say) is reported and the sweep goes on; the exit status is non-zero if any failed.
`--ent-coefs 0.0` is exactly `ppo_continuous.py`. The changes are marked `# entropy sweep:`.
The algorithm reads top to bottom down to `train`; below the banner after it is the machinery
(checkpoints, evaluation, progress, adapters).

Logged losses (`losses/*`) are means over every minibatch of the iteration, not the last
minibatch's. `losses/entropy` is the policy's entropy summed over action dimensions; for Normal,
Laplace and Gumbel it depends only on the learned scale.
"""

import contextlib
import dataclasses
import glob
import io
import json
import os
import random
import shutil
import signal
import socket
import sys
import threading
import time
import warnings
from collections import deque
from dataclasses import dataclass
from typing import Optional

import gymnasium as gym
import numpy as np
import torch
import torch.nn as nn
import tyro
from torch.distributions import Laplace, Normal


class Gumbel(torch.distributions.Gumbel):
    """torch's Gumbel, but every draw a point the family can give at its precision: torch's sampler clamps
    torch.rand's exact 0 (chance 2^-24 in float32) to the smallest normal float, 4.47 scales below the mode, where a
    Gumbel is with chance e^-87 (one such draw made a ratio of 2.6e10 under RPO's shift). Here that draw is half the
    grid's step (2^-25: 2.85 scales below the mode, where a Gumbel is with chance 2^-25)."""

    def rsample(self, sample_shape=torch.Size()):
        u = torch.rand(self._extended_shape(sample_shape), dtype=self.loc.dtype, device=self.loc.device)
        return self.loc - self.scale * torch.log(-torch.log(u.clamp(min=torch.finfo(u.dtype).eps / 4)))

    def sample(self, sample_shape=torch.Size()):
        with torch.no_grad():
            return self.rsample(sample_shape)


DISTRIBUTIONS = {"normal": Normal, "laplace": Laplace, "gumbel": Gumbel}


@dataclass
class Args:
    # Algorithm specific arguments (paper, Table 2)
    rpo_alpha: float = 0.0  # RPO: the mean is shifted by z ~ U(-rpo_alpha, rpo_alpha) in the update; 0 is PPO
    dist: str = "normal"  # the action distribution: normal, laplace or gumbel
    env_id: str = "HalfCheetah-v4"  # the id of the environment
    total_timesteps: int = 1000000  # total timesteps of the experiments
    learning_rate: float = 3e-4  # the learning rate of the optimizer
    num_envs: int = 1  # the number of parallel game environments
    num_steps: int = 2048  # the number of steps to run in each environment per policy rollout
    anneal_lr: bool = True  # toggle learning rate annealing for policy and value networks
    gamma: float = 0.99  # the discount factor gamma
    gae_lambda: float = 0.95  # the lambda for the general advantage estimation
    num_minibatches: int = 32  # the number of mini-batches
    update_epochs: int = 10  # the K epochs to update the policy
    norm_adv: bool = True  # toggles advantages normalization
    clip_coef: float = 0.2  # the surrogate clipping coefficient
    clip_vloss: bool = True  # toggles whether or not to use a clipped loss for the value function, as per the paper
    ent_coef: float = 0.0  # coefficient of the entropy (of one run; the sweep sets it from `ent_coefs`)
    ent_coefs: tuple[float, ...] = (0.0, 0.01, 0.05, 0.5, 1.0, 10.0)  # entropy sweep: the paper's, one run each
    vf_coef: float = 0.5  # coefficient of the value function
    max_grad_norm: float = 0.5  # the maximum norm for the gradient clipping
    target_kl: Optional[float] = None  # the target KL divergence threshold
    bootstrap_truncated: bool = False  # bootstrap from the final observation's value at a truncation (the paper: no)

    # Experiment, logging and long runs
    exp_name: str = os.path.basename(__file__)[: -len(".py")]  # the name of this experiment
    seed: int = 1  # seed of the experiment
    torch_deterministic: bool = True  # if toggled, `torch.backends.cudnn.deterministic=True`
    torch_threads: int = 1  # torch's intra-op threads: 1 measured fastest here (docs/speed.md); 0: torch's own
    cuda: bool = True  # if toggled, cuda is used when available (CPU otherwise)
    track: bool = False  # if toggled, this experiment is tracked with Weights and Biases
    wandb_project_name: str = "rpo"  # the wandb project name
    wandb_entity: Optional[str] = None  # the entity (team) of the wandb project
    capture_video: bool = False  # whether to capture videos of the agent (env 0) into the run folder's `videos/`
    compile: bool = True  # the minibatch step as one torch.compile graph (eager, saying why, if it cannot compile)
    runs_dir: str = "runs"  # the folder of the run folders `<env>__<exp_name>__<seed>__<unix time>`
    checkpoint_every: int = 10  # write `checkpoint.pt` every this many iterations (0: only at start, end and signal)
    resume: Optional[str] = None  # continue the run of this checkpoint or run folder (experiment flags may not change)
    stop_after: Optional[int] = None  # stop after the iteration that reaches this step, on --total-timesteps' schedule
    save_model: bool = False  # save the agent, its observation normalization and args in the run folder's `model.pt`
    eval_episodes: Optional[int] = None  # episodes of the mean action evaluated at the end (10 with --save-model)
    eval_model: Optional[str] = None  # evaluate this saved `model.pt` for --eval-episodes (default 10) and exit

    # to be filled in runtime (not flags)
    batch_size: tyro.conf.Suppress[int] = 0  # the batch size (computed in runtime)
    minibatch_size: tyro.conf.Suppress[int] = 0  # the mini-batch size (computed in runtime)
    num_iterations: tyro.conf.Suppress[int] = 0  # the number of iterations (computed in runtime)
    sweep: tyro.conf.Suppress[str] = ""  # entropy sweep: the sweep's name (when it started), shared by its runs


def make_env(env_id, idx, capture_video, video_dir, gamma):
    def thunk():
        if capture_video and idx == 0:
            os.environ.setdefault("MUJOCO_GL", "egl")  # headless rendering for MuJoCo and DeepMind Control
            env = gym.make(env_id, render_mode="rgb_array")
            env = gym.wrappers.RecordVideo(env, video_dir)
        else:
            env = gym.make(env_id)
        if not isinstance(env.action_space, gym.spaces.Box):
            raise ValueError(f"{env_id} has a {type(env.action_space).__name__} action space; these scripts need a "
                             "continuous (Box) one")
        env = gym.wrappers.FlattenObservation(env)  # DeepMind Control observations are dicts
        env = gym.wrappers.RecordEpisodeStatistics(env)  # before any reward change: raw returns
        env = gym.wrappers.ClipAction(env)
        env = gym.wrappers.NormalizeObservation(env)  # also casts observations to float32
        env.obs_rms = RunningMeanStd(shape=env.obs_rms.mean.shape, dtype=env.obs_rms.mean.dtype)  # the same, faster
        env = gym.wrappers.TransformObservation(env, lambda obs: np.clip(obs, -10, 10), env.observation_space)
        env = gym.wrappers.NormalizeReward(env, gamma=gamma)
        env.return_rms = RunningMeanStd(shape=env.return_rms.mean.shape, dtype=env.return_rms.mean.dtype)
        env = gym.wrappers.TransformReward(env, lambda reward: np.clip(reward, -10, 10))
        return env

    return thunk


class RunningMeanStd(gym.wrappers.utils.RunningMeanStd):
    """gymnasium's running mean and variance, whose update by one sample (each env step's) skips np.mean and
    np.var, a third of the wrapper chain's time, with the same numbers: numpy computes one sample's mean as x / 1
    and its variance as (x - x) ** 2 / 1."""

    def update(self, x):
        if len(x) != 1 or x.dtype.kind != "f":
            return super().update(x)
        self.update_from_moments(x[0], np.square(x[0] - x[0]), 1)


def make_envs(args, video_dir):
    """The vector env, or a one-line exit naming what is wrong with the id."""
    import_env_family(args.env_id)
    try:
        # SAME_STEP autoreset: every step returned is a real transition; the final observation of an
        # episode is in infos["final_obs"] (the default NEXT_STEP mode inserts a reset step instead).
        # copy=False: no deepcopy of each step's observations, as the rollout copies them into its storage
        return gym.vector.SyncVectorEnv(
            [make_env(args.env_id, i, args.capture_video, video_dir, args.gamma) for i in range(args.num_envs)],
            autoreset_mode=gym.vector.AutoresetMode.SAME_STEP, copy=False)
    except gym.error.DependencyNotInstalled as e:
        sys.exit(f"error: {args.env_id}: {e}".replace("\n", " "))
    except gym.error.Error as e:
        sys.exit(f"error: unknown env id {args.env_id!r}: {e}; see the README's environment list".replace("\n", " "))
    except ImportError as e:  # a task the installed stack cannot run (gymnasium 1.x: Pusher-v4 needs mujoco<3)
        name, _, version = args.env_id.rpartition("-v")
        versions = [int(v) for n, _, v in (i.rpartition("-v") for i in gym.registry) if n == name and v.isdigit()]
        newest = max(versions, default=-1)
        fix = (f"use {name}-v{newest}" if version.isdigit() and newest > int(version) else
               "install what it names, or pick a task the installed packages run")
        sys.exit(f"error: {args.env_id}: {e}; fix: {fix}".replace("\n", " "))
    except ValueError as e:
        sys.exit(f"error: {e}")


def import_env_family(env_id):
    """Gymnasium 1.x loads no plugins: import the package that registers `env_id`, if it needs one; then quiet what
    the libraries print that a user cannot act on (`quiet_libraries`)."""
    modules = []
    if env_id == "MinitaurBulletEnv-v0":  # the original's episode limit, as truncation
        gym.register(env_id, entry_point=MinitaurEnv, max_episode_steps=1000)
        modules, pip_name = ["pybullet"], "pybullet"
    elif env_id.startswith("dm_control/"):
        os.environ.setdefault("MUJOCO_GL", "egl")  # headless rendering; some tasks abort without it
        modules, pip_name = ["shimmy"], "shimmy[dm-control]"
    elif "Bullet" in env_id:
        modules, pip_name = ["pybullet_envs_gymnasium", "pybullet"], "pybullet-envs-gymnasium"
    for module in modules:
        quiet = c_output_quiet() if module == "pybullet" else contextlib.nullcontext()  # its banner: C's, at load
        with exit_on(ImportError, lambda e: f"{env_id} needs {module} ({e}); fix: pip install {pip_name}"), quiet:
            __import__(module)
    quiet_libraries()


def layer_init(layer, std=np.sqrt(2), bias_const=0.0):
    torch.nn.init.orthogonal_(layer.weight, std)
    torch.nn.init.constant_(layer.bias, bias_const)
    return layer


class Agent(nn.Module):
    """The rollout samples `get_dist(x)` and values states by `get_value(x)`; the update scores
    `get_action_and_value(x, action)`. Change the policy in `get_dist` (and the critic in `critic`): after each
    rollout, before its update, the run checks that the three agree (`check_rollout`), and stops in one line
    naming the method if they do not."""

    def __init__(self, obs_dim, action_dim, dist="normal", rpo_alpha=0.0, hidden=64):
        super().__init__()
        self.dist = DISTRIBUTIONS[dist]
        self.rpo_alpha = rpo_alpha
        self.critic = nn.Sequential(layer_init(nn.Linear(obs_dim, hidden)), nn.Tanh(),
                                    layer_init(nn.Linear(hidden, hidden)), nn.Tanh(),
                                    layer_init(nn.Linear(hidden, 1), std=1.0))
        self.actor_mean = nn.Sequential(layer_init(nn.Linear(obs_dim, hidden)), nn.Tanh(),
                                        layer_init(nn.Linear(hidden, hidden)), nn.Tanh(),
                                        layer_init(nn.Linear(hidden, action_dim), std=0.01))
        self.actor_logstd = nn.Parameter(torch.zeros(1, action_dim))

    def get_value(self, x):
        return self.critic(x)

    def get_dist(self, x, perturb=False):
        """The action distribution at x; with `perturb`, RPO's: location + z, z ~ U(-alpha, alpha)."""
        loc = self.actor_mean(x)
        if perturb and self.rpo_alpha > 0:  # RPO: perturb the mean in the update, a fresh z per sample and dimension
            # alpha scales a U(-1, 1) draw (rather than being its bound) so that torch.compile can keep it a variable
            loc = loc + torch.empty_like(loc).uniform_(-1.0, 1.0) * self.rpo_alpha
        # validate_args=False: no argument checks on the hot path
        return self.dist(loc, self.actor_logstd.exp().expand_as(loc), validate_args=False)

    def get_action_and_value(self, x, action=None):
        """Without `action` (rollout): sample the unperturbed policy. With it (update): RPO perturbs."""
        probs = self.get_dist(x, perturb=action is not None)
        if action is None:
            action = probs.sample()
        return action, probs.log_prob(action).sum(1), probs.entropy().sum(1), self.critic(x)


def compute_gae(rewards, values, terminations, truncations, final_values, next_value, gamma, gae_lambda,
                bootstrap_truncated=False):
    """Generalized advantage estimation over a rollout of shape (num_steps, num_envs); returns (advantages, returns).
    Step t's successor value is values[t + 1] (next_value after the last step), unless step t ended its episode:
    then 0 after a termination, and after a truncation 0 too (the paper's implementation) or, with
    `bootstrap_truncated`, final_values[t], the value of the episode's final observation."""
    dones = terminations | truncations
    successor = np.concatenate([values[1:], next_value[None]])
    bootstrap = truncations & ~terminations if bootstrap_truncated else np.zeros_like(dones)
    successor = np.where(dones, np.where(bootstrap, final_values, 0.0), successor)
    deltas = rewards + gamma * successor - values
    decay = gamma * gae_lambda * (1.0 - dones)
    advantages = np.zeros_like(rewards)
    lastgaelam = np.zeros_like(rewards[0])
    for t in reversed(range(rewards.shape[0])):
        lastgaelam = advantages[t] = deltas[t] + decay[t] * lastgaelam
    return advantages, advantages + values


def ppo_loss(agent, mb_obs, mb_actions, mb_logprobs, mb_advantages, mb_returns, mb_values, args):
    """The PPO loss of one minibatch and its diagnostics (CleanRL's ppo_continuous_action)."""
    _, newlogprob, entropy, newvalue = agent.get_action_and_value(mb_obs, mb_actions)
    logratio = newlogprob - mb_logprobs
    ratio = logratio.exp()
    if args.norm_adv:
        mb_advantages = (mb_advantages - mb_advantages.mean()) / (mb_advantages.std() + 1e-8)
    # Policy loss
    pg_loss1 = -mb_advantages * ratio
    pg_loss2 = -mb_advantages * torch.clamp(ratio, 1 - args.clip_coef, 1 + args.clip_coef)
    pg_loss = torch.max(pg_loss1, pg_loss2).mean()
    # Value loss
    newvalue = newvalue.view(-1)
    if args.clip_vloss:
        v_loss_unclipped = (newvalue - mb_returns) ** 2
        v_clipped = mb_values + torch.clamp(newvalue - mb_values, -args.clip_coef, args.clip_coef)
        v_loss_clipped = (v_clipped - mb_returns) ** 2
        v_loss = 0.5 * torch.max(v_loss_unclipped, v_loss_clipped).mean()
    else:
        v_loss = 0.5 * ((newvalue - mb_returns) ** 2).mean()
    entropy_loss = entropy.mean()
    loss = pg_loss - args.ent_coef * entropy_loss + v_loss * args.vf_coef
    return loss, torch.stack([v_loss, pg_loss, entropy_loss]).detach(), logratio.detach()


def ratio_stats(logratio, clip_coef):
    """old_approx_kl, approx_kl (http://joschu.net/blog/kl-approx.html) and clipfrac of log-ratios."""
    ratio = logratio.exp()
    return (-logratio).mean(), ((ratio - 1) - logratio).mean(), ((ratio - 1.0).abs() > clip_coef).float().mean()


def explained_variance(y_pred, y_true):
    var_y = np.var(y_true)
    return np.nan if var_y == 0 else 1 - np.var(y_true - y_pred) / var_y


# The update step: what loss.backward(), clip_grad_norm_ and torch.optim.Adam do, up to float rounding, written out on
# one flat parameter tensor: elementwise work on one tensor instead of one per layer, and one graph to compile.
def flatten_parameters(module):
    """Move every parameter into one contiguous tensor, returned; the parameters become views into it."""
    params = list(module.parameters())
    flat = torch.cat([p.detach().reshape(-1) for p in params])
    offset = 0
    for p in params:
        p.data = flat[offset:offset + p.numel()].view_as(p)
        offset += p.numel()
    return flat


def clip_grad_norm(grad, max_norm):
    """`grad` scaled as torch.nn.utils.clip_grad_norm_ scales it (a new tensor)."""
    return grad * torch.clamp(max_norm / (torch.linalg.vector_norm(grad) + 1e-6), max=1.0)


def adam_state(flat_params):
    """Adam's step count (float64: bias corrections in double, as torch.optim.Adam) and moment estimates."""
    return {"step": torch.zeros((), dtype=torch.float64, device=flat_params.device),
            "exp_avg": torch.zeros_like(flat_params), "exp_avg_sq": torch.zeros_like(flat_params)}


def adam_step(flat_params, grad, adam, lr, betas=(0.9, 0.999), eps=1e-5):
    """torch.optim.Adam's update of `flat_params` in place (eps 1e-5: CleanRL's)."""
    adam["step"] += 1
    adam["exp_avg"].lerp_(grad, 1 - betas[0])
    adam["exp_avg_sq"].mul_(betas[1]).addcmul_(grad, grad, value=1 - betas[1])
    denom = (adam["exp_avg_sq"].sqrt() / (1 - betas[1] ** adam["step"]).sqrt()).add_(eps)
    flat_params.sub_(adam["exp_avg"] / denom * (lr / (1 - betas[0] ** adam["step"])))


class FlatAdam:
    """The optimizer: torch.optim.Adam with torch.nn.utils.clip_grad_norm_, up to float rounding, on one flat tensor
    holding every parameter of `module` (the functions above). `step(loss, lr, max_grad_norm)` is CleanRL's
    optimizer.zero_grad(), loss.backward(), clip_grad_norm_ and optimizer.step(); `state` is Adam's, checkpointed."""

    def __init__(self, module, betas=(0.9, 0.999), eps=1e-8):
        self.params = list(module.parameters())
        self.flat_params = flatten_parameters(module)
        self.state, self.betas, self.eps = adam_state(self.flat_params), betas, eps

    def step(self, loss, lr, max_grad_norm):
        grad = torch.cat([g.view(-1) for g in torch.autograd.grad(loss, self.params)])  # backward, one flat gradient
        with torch.no_grad():
            adam_step(self.flat_params, clip_grad_norm(grad, max_grad_norm), self.state, lr, self.betas, self.eps)


def train(args):
    """One training run of `args` (checked by `check_args`), or the rest of the run of `args.resume`;
    returns its run folder's name."""
    run = Run(args)  # the run's folder, its checkpoints, logs and signals; on a resume, the checkpoint's
    if run.done:  # finished, or at its --stop-after already
        return run.name

    # TRY NOT TO MODIFY: seeding
    random.seed(args.seed)
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)
    torch.backends.cudnn.deterministic = args.torch_deterministic
    torch.set_num_threads(args.torch_threads or torch.get_num_threads())  # 0: torch's own setting
    device = torch.device("cuda" if torch.cuda.is_available() and args.cuda else "cpu")

    envs = make_envs(args, run.video_dir)
    writer = run.open_writer()
    obs_dim = int(np.prod(envs.single_observation_space.shape))
    action_dim = int(np.prod(envs.single_action_space.shape))
    action_dtype = envs.single_action_space.dtype
    agent = Agent(obs_dim, action_dim, args.dist, args.rpo_alpha).to(device)
    optimizer = FlatAdam(agent, eps=1e-5)  # torch.optim.Adam with CleanRL's eps, on one flat tensor

    def update_step(minibatch, lr):
        """One minibatch: the PPO loss and the optimizer's step; returns loss terms and log-ratios."""
        loss, losses, logratio = ppo_loss(agent, *minibatch, args)
        optimizer.step(loss, lr, args.max_grad_norm)  # zero_grad, backward, clip_grad_norm_ and step
        return losses, logratio

    update_step = compile_step(update_step, args.compile)  # one compiled graph, or eager: a line says which
    generators = {}  # random-number generators of the script's own, for the checkpoints

    # Rollout storage, on the host: the env loop writes numpy, the update reads it as tensors without copies
    obs = np.zeros((args.num_steps, args.num_envs, obs_dim), dtype=np.float32)
    actions = np.zeros((args.num_steps, args.num_envs, action_dim), dtype=np.float32)
    rewards = np.zeros((args.num_steps, args.num_envs), dtype=np.float32)
    terminations = np.zeros((args.num_steps, args.num_envs), dtype=bool)
    truncations = np.zeros((args.num_steps, args.num_envs), dtype=bool)
    final_values = np.zeros((args.num_steps, args.num_envs), dtype=np.float32)

    # TRY NOT TO MODIFY: start the game
    global_step = run.start(agent, optimizer, envs, generators)  # a resume restores all before the reset
    next_obs, _ = envs.reset(seed=run.reset_seed)
    with run:  # the logs are closed on disk whatever ends the run
        for iteration in run.iterations():  # to the schedule's end, --stop-after's, or a signal
            # Annealing the rate if instructed to do so.
            frac = 1.0 - (iteration - 1.0) / args.num_iterations
            lr_now = frac * args.learning_rate if args.anneal_lr else args.learning_rate

            with torch.inference_mode():
                policy = rollout_policy(agent, next_obs, obs)  # the unperturbed policy, its noise drawn
                for step in range(args.num_steps):
                    global_step += args.num_envs
                    obs[step] = next_obs
                    actions[step] = policy(next_obs)
                    next_obs, reward, terminations[step], truncations[step], infos = envs.step(
                        actions[step].astype(action_dtype, copy=False))
                    rewards[step] = reward
                    if "final_info" in infos:
                        final = infos["final_info"]
                        if "episode" in final:
                            for i in np.flatnonzero(final["_episode"]):
                                writer.add_scalar("charts/episodic_return", final["episode"]["r"][i], global_step)
                                writer.add_scalar("charts/episodic_length", final["episode"]["l"][i], global_step)
                                run.recent_returns.append(final["episode"]["r"][i])
                        if args.bootstrap_truncated and truncations[step].any():
                            ended = np.flatnonzero(truncations[step])
                            final_obs = np.stack(infos["final_obs"][ended]).astype(np.float32)
                            final_values[step, ended] = (
                                agent.get_value(torch.from_numpy(final_obs).to(device)).view(-1).cpu().numpy())
                    if run.stop:  # SIGTERM or SIGINT: stop after this env step
                        break
            if run.stop:  # the rollout was cut short: the checkpoint is the last whole iteration's
                break

            # The policy did not change during the rollout: log-probabilities and values in one batch
            b_obs = torch.from_numpy(obs.reshape(-1, obs_dim)).to(device)
            b_actions = torch.from_numpy(actions.reshape(-1, action_dim)).to(device)
            with torch.no_grad():
                b_dist = agent.get_dist(b_obs)
                check_rollout(agent, policy, b_obs, b_dist, b_actions)  # the update can score what was sampled
                b_logprobs = b_dist.log_prob(b_actions).sum(1)
                values = agent.get_value(b_obs).view(args.num_steps, args.num_envs).cpu().numpy()
                next_value = agent.get_value(torch.from_numpy(next_obs).to(device)).view(-1).cpu().numpy()

            advantages, returns = compute_gae(rewards, values, terminations, truncations, final_values, next_value,
                                              args.gamma, args.gae_lambda, args.bootstrap_truncated)
            final_values[:] = 0.0
            b_advantages = torch.from_numpy(advantages.reshape(-1)).to(device)
            b_returns = torch.from_numpy(returns.reshape(-1)).to(device)
            b_values = torch.from_numpy(values.reshape(-1)).to(device)

            # Optimizing the policy and value network
            mb_losses, mb_logratios = [], []
            lr = torch.tensor(lr_now, dtype=torch.float64, device=device)  # a tensor: one graph for every rate
            for epoch in range(args.update_epochs):
                # one gather per epoch; the minibatches are then contiguous slices
                b_inds = torch.randperm(args.batch_size, device=device)
                batch = [t[b_inds] for t in (b_obs, b_actions, b_logprobs, b_advantages, b_returns, b_values)]
                for start in range(0, args.batch_size, args.minibatch_size):
                    minibatch = [t[start:start + args.minibatch_size] for t in batch]
                    losses, logratio = update_step(minibatch, lr)
                    mb_losses.append(losses)
                    mb_logratios.append(logratio)
                # CleanRL's early stop: the last minibatch's approx_kl
                if args.target_kl is not None and ratio_stats(logratio, args.clip_coef)[1] > args.target_kl:
                    break

            # the iteration's means over its minibatches (equal in size: the mean of all their samples), one sync
            value_loss, policy_loss, entropy = torch.stack(mb_losses).mean(0).tolist()
            old_approx_kl, approx_kl, clipfrac = torch.stack(
                ratio_stats(torch.cat(mb_logratios), args.clip_coef)).tolist()
            # logged, checked finite, checkpointed (every --checkpoint-every, at a signal and at the end), reported
            run.end_iteration(iteration, global_step, lr_now, {
                "charts/learning_rate": lr_now, "charts/rpo_alpha": agent.rpo_alpha,
                "losses/value_loss": value_loss, "losses/policy_loss": policy_loss, "losses/entropy": entropy,
                "losses/old_approx_kl": old_approx_kl, "losses/approx_kl": approx_kl, "losses/clipfrac": clipfrac,
                "losses/explained_variance": explained_variance(values, returns)})
        run.finish()  # model.pt, the evaluation and the closing line; after a signal, the checkpoint and exit
    return run.name


# ======================================================================================================================
# Above: all of PPO and RPO. Below: the machinery that is not the algorithm (argument checks and --resume's merging,
# the run folder with its checkpoints, signals and logs, evaluation, the Minitaur adapter), and last the entry point.
# ======================================================================================================================
EXIT_INTERRUPTED = 75  # the exit status of a run stopped by SIGTERM/SIGINT after its checkpoint (EX_TEMPFAIL)
RECENT_RETURNS = "the mean return of the last {} episodes"  # the statistic of the closing line
# the flags --resume lets change: they do not change the experiment
RESUMABLE_CHANGES = {"cuda", "torch_threads", "track", "wandb_project_name", "wandb_entity", "capture_video",
                     "compile", "runs_dir", "checkpoint_every", "resume", "stop_after", "save_model", "eval_episodes",
                     "eval_model"}
# what torch.load(weights_only=True) may build beyond tensors and plain values: numpy's arrays, scalars and dtypes
# (checkpoints and models hold nothing else; a file that asks for more is refused, its code never run)
NUMPY_GLOBALS = [np.ndarray, np.dtype, np.ndarray.__reduce__(np.zeros(1))[0], np.float64(0).__reduce__()[0],
                 *{type(np.dtype(code)) for code in np.typecodes["AllFloat"] + np.typecodes["AllInteger"] + "?"}]


@contextlib.contextmanager
def exit_on(kinds, message):
    """An exception of `kinds` inside becomes a one-line exit: "error: " and message(exception)."""
    try:
        yield
    except kinds as e:
        sys.exit(f"error: {message(e)}".replace("\n", " "))


def quiet_libraries():
    """Silence, narrowly, what a run's start printed that a user cannot act on: torch.compile's own use of the
    deprecated torch.jit (shown since dm_control sets DeprecationWarnings to "always" when it loads: so this comes
    after), gymnasium's note that a v4 task (the paper's) has a v5, MuJoCo's deprecation of `settotalmass`, which
    gymnasium's v4 models use (its other warnings still print), and pybullet's `argv[0]=` at each connect."""
    warnings.filterwarnings("ignore", r"`torch\.jit\.script_method` is deprecated", DeprecationWarning)
    warnings.filterwarnings("ignore", r".*The environment \S+-v4 is out of date", DeprecationWarning)
    import mujoco

    mujoco.set_mju_user_warning(lambda text: None if "'settotalmass' is deprecated" in text else
                                print(f"WARNING: {text}", file=sys.stderr, flush=True))
    if "pybullet" in sys.modules and not hasattr(sys.modules["pybullet"].connect, "quiet"):
        pybullet, connect = sys.modules["pybullet"], sys.modules["pybullet"].connect

        def quiet_connect(*args, **kwargs):
            with c_output_quiet():
                return connect(*args, **kwargs)

        pybullet.connect, quiet_connect.quiet = quiet_connect, True


@contextlib.contextmanager
def c_output_quiet():
    """File descriptors 1 and 2 go to /dev/null inside, for a C library's printf; Python's output is flushed
    before, C's buffers before the end, so nothing of either crosses the boundary (a Python exception still does)."""
    import ctypes

    for stream in (sys.stdout, sys.stderr):
        if stream is not None:
            stream.flush()
    try:
        saved = [os.dup(1), os.dup(2)]
    except OSError:  # a closed stdout or stderr: nothing to quiet
        yield
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)
    os.dup2(devnull, 2)
    try:
        yield
    finally:
        ctypes.CDLL(None).fflush(None)
        for fd, copy in zip((1, 2), saved):
            os.dup2(copy, fd)
            os.close(copy)
        os.close(devnull)


def check_args(args):
    """Refuse bad settings with a one-line message, before anything is built."""
    if args.dist not in DISTRIBUTIONS:
        sys.exit(f"error: unknown --dist {args.dist!r}; choose one of {', '.join(DISTRIBUTIONS)}")
    if args.rpo_alpha < 0:
        sys.exit(f"error: --rpo-alpha must be >= 0 (got {args.rpo_alpha}); 0 is PPO, the paper's default is 0.5")
    for name in ("num_envs", "num_steps", "num_minibatches", "update_epochs", "total_timesteps"):
        if getattr(args, name) < 1:
            sys.exit(f"error: --{name.replace('_', '-')} must be >= 1 (got {getattr(args, name)})")
    if args.stop_after is not None and args.stop_after < 1:
        sys.exit(f"error: --stop-after must be >= 1 (got {args.stop_after}); it stops the run after the iteration "
                 "that reaches that step, on the schedule of --total-timesteps")
    if args.torch_threads < 0:
        sys.exit(f"error: --torch-threads must be >= 0 (got {args.torch_threads}); 0 keeps torch's default (one per "
                 "core), 1 is the measured fastest on 2 cores")
    args.batch_size = args.num_envs * args.num_steps
    if args.batch_size % args.num_minibatches:
        sys.exit(f"error: --num-minibatches {args.num_minibatches} does not divide the batch of {args.batch_size} "
                 "(num_envs x num_steps); pick a divisor, e.g. 32 for 2048")
    args.minibatch_size = args.batch_size // args.num_minibatches
    args.num_iterations = args.total_timesteps // args.batch_size
    if args.num_iterations == 0:
        sys.exit(f"error: --total-timesteps {args.total_timesteps} is less than one rollout of {args.batch_size} "
                 "steps (num_envs x num_steps); raise it or lower --num-steps")
    return args


def parse_args():
    """The command line's Args, checked. With --resume or --eval-model, the file's Args are the defaults, so
    only the flags given change them; --resume refuses a change to the experiment (RESUMABLE_CHANGES aside)."""
    args = tyro.cli(Args)
    if args.resume or args.eval_model:
        saved = load_file(checkpoint_file(args.resume) if args.resume else args.eval_model)["args"]
        names = {f.name for f in dataclasses.fields(Args)}
        defaults = Args(**{**{k: v for k, v in saved.items() if k in names},  # but for these, of this command only:
                           "resume": args.resume, "eval_model": args.eval_model, "stop_after": args.stop_after})
        args = tyro.cli(Args, default=defaults)
        experiment = sorted(names - RESUMABLE_CHANGES) if args.resume else []
        changed = [n for n in experiment if getattr(args, n) != getattr(defaults, n)]
        if changed:
            sys.exit(f"error: --resume cannot change {', '.join('--' + n.replace('_', '-') for n in changed)} "
                     f"(the run has {', '.join(f'{n}={getattr(defaults, n)!r}' for n in changed)}); "
                     "drop the flag, or start a new run")
    return check_args(args)


def compile_step(update_step, enabled):
    """The minibatch step to run, said in one line: `update_step` (loss, gradient, clipping, Adam) as one
    torch.compile graph, compiled at its first call, or eager: with --no-compile, without a C++ compiler (inductor
    builds C++ on the CPU), or when compiling fails, at the first call or at any later one that recompiles
    (rpo_anneal's alpha, say): that call and every one after it then run eager. Compiled graphs are kept in
    inductor's cache (TORCHINDUCTOR_CACHE_DIR), so the next run of the same shapes loads them."""
    if not enabled:
        print("update step: eager (--no-compile)", flush=True)
        return update_step
    if not (os.environ.get("CXX") or any(map(shutil.which, ("g++", "clang++", "c++", "cl")))):
        print("update step: eager, as torch.compile needs a C++ compiler: install g++ or clang++ (or name one in "
              "CXX), or pass --no-compile", flush=True)
        return update_step
    torch._dynamo.reset()  # this run's closure replaces an earlier run's (the entropy sweep runs several)
    if hasattr(torch._dynamo.config, "trace_autograd_ops"):  # newer torch: autograd.grad inside the graph
        torch._dynamo.config.trace_autograd_ops = True
    torch._dynamo.config.specialize_float = False  # a float that changes (rpo_anneal's alpha) recompiles once only
    torch._inductor.config.fallback_random = True  # RPO's z from torch's own generator, as in eager
    compiled = torch.compile(update_step, fullgraph=True)  # fullgraph: a failed compile has run none of the step
    from torch._dynamo.utils import counters
    from torch._inductor.runtime.runtime_utils import cache_dir

    def compiled_or_eager(*inputs):
        nonlocal step, first
        start, hits = time.time(), counters["inductor"]["fxgraph_cache_hit"]
        try:
            result = compiled(*inputs)
        except torch.OutOfMemoryError:  # the compiled step itself ran out of memory: not a compile failure
            raise
        except Exception as e:  # compiling at this call (the first, or a recompile) failed: eager from here on
            # Exception, not only TorchDynamoException: compiling raises others too (FailOnRecompileLimitHit, a
            # backend's IndexError, dynamo's own AssertionError). fullgraph compiles the whole step before it runs
            # any of it, so a failed compile ran none of it and the eager call runs this step once. An error of the
            # step itself (a shape error, say) fails the trace, and the eager call raises it again, eager's own:
            # clearer than dynamo's wrapping. BaseException (Ctrl-C, a second signal's SystemExit) stops the run
            first_line = (str(e).strip().splitlines() or [""])[0]
            print(f"update step: eager, as compiling failed ({type(e).__name__}: {first_line})", flush=True)
            step = update_step
            return update_step(*inputs)
        if first:
            cached = "loaded from" if counters["inductor"]["fxgraph_cache_hit"] > hits else "saved in"
            print(f"update step: compiled in {time.time() - start:.1f} s ({cached} the cache {cache_dir()}; "
                  "--no-compile runs eager)", flush=True)
            first = False
        return result

    step, first = compiled_or_eager, True
    return lambda *inputs: step(*inputs)


class Run:
    """A run's folder and what it writes there (TensorBoard events, checkpoint.pt, status.json, model.pt), its
    progress, and the signals that stop it: `train` calls start, iterations, end_iteration and finish, inside
    `with run:`. --resume continues the checkpoint's folder on the same step axis, with new episodes (simulators'
    states are not in checkpoints) seeded by (seed, iteration)."""

    def __init__(self, args):
        self.args, self.stop, self.handlers, self.bar, self.envs = args, [], {}, None, None
        self.recent_returns = deque(maxlen=10)  # of the progress and the closing line
        self.lock, self.checkpoint = None, None
        if args.resume:  # the folder's one writer first, then its checkpoint: the one no other process is writing
            self.dir = os.path.dirname(os.path.abspath(checkpoint_file(args.resume)))
            self.claim()
            self.checkpoint = load_file(checkpoint_file(args.resume))
        if self.checkpoint is None:  # the folder is made (exclusively) when the run first writes: see `claim`
            name = f"{args.env_id.replace('/', '-')}__{args.exp_name}__{args.seed}__{int(time.time())}"
            self.dir, self.last_checkpoint, self.global_step, videos = os.path.join(args.runs_dir, name), None, 0, ""
            self.reset_seed = args.seed
        else:
            self.last_checkpoint, self.global_step = self.checkpoint["iteration"], self.checkpoint["global_step"]
            self.reset_seed = int(np.random.SeedSequence([args.seed, self.last_checkpoint + 1]).generate_state(1)[0])
            videos = f"from_step_{self.global_step}"
        self.name, self.checkpoint_path = os.path.basename(self.dir), os.path.join(self.dir, "checkpoint.pt")
        self.start_iteration, self.video_dir = (self.last_checkpoint or 0) + 1, os.path.join(self.dir, "videos", videos)
        if getattr(args, "capture_video", False) and self.lock is None:  # videos: the folder is made with the envs
            with exit_on(ImportError, lambda e: f"--capture-video needs moviepy ({e}); fix: pip install "
                                                "\"gymnasium[other]\""):
                import moviepy  # noqa: F401  (before the folder is made: bad input writes nothing)
            self.claim()
        # a checkpoint from before "finished" existed is finished at its last iteration
        self.finished = self.checkpoint is not None and self.checkpoint.get("finished", self.start_iteration >
                                                                            args.num_iterations)
        if self.finished:
            print(f"run {self.dir} is finished (global step {self.global_step}): nothing to resume", flush=True)
        # --stop-after: this piece of the schedule ends after last_iteration; a later --resume goes on from there
        self.last_iteration = args.num_iterations if args.stop_after is None else min(
            args.num_iterations, -(-args.stop_after // args.batch_size))
        self.done = self.finished or self.last_iteration < min(self.start_iteration, args.num_iterations)
        if self.done and not self.finished:
            print(f"run {self.dir} is at global step {self.global_step}, --stop-after {args.stop_after}: nothing "
                  "to do; a larger --stop-after, or none, goes on", flush=True)
        if self.checkpoint is not None:  # this writer in status.json; a run with nothing to do, only if it is stale
            status = read_status(self.dir) or {}  # (a kill between the checkpoint's write and its own)
            if not self.done or (status.get("iteration"), status.get("global_step")) != (
                    self.last_checkpoint, self.global_step) or self.finished != (status.get("state") == "finished"):
                self.write_status(self.last_checkpoint, self.global_step, self.finished)
        if self.done:  # nothing written: the next writer may come
            self.release()
        else:
            steps = args.num_iterations * args.batch_size
            if steps != args.total_timesteps:
                print(f"--total-timesteps {args.total_timesteps} is not a multiple of the batch of {args.batch_size} "
                      f"steps: the run makes {steps} ({args.num_iterations} iterations)", flush=True)
            if self.checkpoint is not None:
                print(f"resumed {self.dir} at step {self.global_step} of {steps}", flush=True)

    def claim(self):
        """Make this process the run folder's one writer: a new run's folder is made here, exclusively (a name
        taken, by a run started in the same second, say: the next second's), and every run holds an exclusive
        flock on its folder until it ends (the kernel lets go of a killed writer's). A folder another process
        holds: a one-line exit naming it (status.json's `writer`)."""
        if self.checkpoint is None and not self.args.resume:
            head, stamp = self.dir.rsplit("__", 1)
            with exit_on(OSError, lambda e: f"cannot write the run folder {self.dir} ({e}); run from a writable "
                                            "directory or pick one with --runs-dir"):
                os.makedirs(os.path.dirname(self.dir) or ".", exist_ok=True)
                stamp = int(stamp)
                while True:
                    try:
                        os.mkdir(f"{head}__{stamp}")
                        break
                    except FileExistsError:
                        stamp += 1
            old, self.dir = self.dir, f"{head}__{stamp}"
            self.name, self.checkpoint_path = os.path.basename(self.dir), os.path.join(self.dir, "checkpoint.pt")
            self.video_dir = self.video_dir.replace(old, self.dir, 1)
        try:
            import fcntl
        except ImportError:  # not POSIX (Windows): no lock
            return
        with exit_on(OSError, lambda e: f"cannot open the run folder {self.dir} ({e}); give a run folder or its "
                                        "checkpoint.pt"):
            self.lock = os.open(self.dir, os.O_RDONLY)
        try:
            fcntl.flock(self.lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            writer = (read_status(self.dir) or {}).get("writer") or "another process"
            pid, _, host = writer.removeprefix("pid ").partition(" on ")
            if host == socket.gethostname() and os.path.isdir("/proc/self") and not os.path.exists(f"/proc/{pid}"):
                writer = "another process"  # status.json still names the last writer, which has ended
            self.release()
            sys.exit(f"error: the run folder {self.dir} is being written by {writer}; one process writes a run: "
                     "wait for it to end (or stop it), then --resume")
        self.writer_id = f"pid {os.getpid()} on {socket.gethostname()}"

    def release(self):
        """Let go of the run folder (after the last write)."""
        if self.lock is not None:
            os.close(self.lock)
            self.lock = None

    def open_writer(self):
        """The TensorBoard writer (wandb mirrors it with --track), or a one-line exit. On a resume, TensorBoard's
        purge hides the points a stopped run logged after its checkpoint."""
        args = self.args
        if args.track:  # before the writer, so that wandb mirrors its TensorBoard events
            with exit_on(ImportError, lambda e: f"--track needs wandb ({e}); fix: pip install wandb"):
                import wandb
            wandb.init(project=args.wandb_project_name, entity=args.wandb_entity, sync_tensorboard=True,
                       config=vars(args), name=self.name, save_code=True)
        with exit_on(ImportError, lambda e: f"logging needs tensorboard ({e}); fix: pip install tensorboard"):
            from torch.utils.tensorboard import SummaryWriter
        if self.lock is None:
            self.claim()
        with exit_on(OSError, lambda e: f"cannot write the run folder {self.dir} ({e}); run from a writable "
                                        "directory or pick one with --runs-dir"):
            self.writer = SummaryWriter(self.dir, flush_secs=10,
                                        purge_step=self.global_step + 1 if self.checkpoint else None)
            if self.checkpoint is None:  # with the threads torch uses (OMP_NUM_THREADS sets --torch-threads 0's)
                self.writer.add_text("hyperparameters", "|param|value|\n|-|-|\n%s" % (
                    "\n".join([f"|{key}|{value}|" for key, value in {**vars(args), "torch_threads_used":
                                                                     torch.get_num_threads()}.items()])))
            self.writer.flush()
        print(f"torch threads: {torch.get_num_threads()} (--torch-threads {args.torch_threads})", flush=True)
        return self.writer

    def start(self, agent, optimizer, envs, generators):
        """Training starts: SIGTERM and SIGINT are caught from now on; a resume puts back the agent, the optimizer
        and what `snapshot` takes (before the envs reset: its first observations are normalized with the saved
        statistics); a new run writes its first checkpoint (or exits in one line). Returns the global step."""
        self.agent, self.optimizer, self.envs, self.generators = agent, optimizer, envs, generators
        if threading.current_thread() is threading.main_thread():  # only the main thread may set handlers
            self.handlers = {s: signal.signal(s, self.on_signal) for s in (signal.SIGTERM, signal.SIGINT)}
        self.lr = self.args.learning_rate
        if self.checkpoint is not None:
            self.lr = restore_training(self.checkpoint, agent, optimizer.state, envs, generators)
        self.state = snapshot(envs, generators)  # what a checkpoint holds besides the agent and the optimizer
        if self.checkpoint is None:
            self.save(0, 0)
        self.iteration = self.start_iteration - 1  # the last whole iteration
        self.use_bar = sys.stderr.isatty()  # tqdm's bar on a terminal; without tqdm, or elsewhere, lines
        return self.global_step

    def on_signal(self, signum, frame):
        """The first SIGTERM or SIGINT stops the loop after the env step or the update under way (`finish` then writes
        the checkpoint of the last whole iteration); a second one (a hung env step, say) exits at once, the last
        checkpoint kept."""
        if self.stop:
            os.write(2, f"second signal {signum}: stopping at once, the last checkpoint is kept\n".encode())
            raise SystemExit(128 + signum)
        self.stop.append(signum)

    def iterations(self):
        """The iterations of this piece of the schedule (to --stop-after's), none more once a signal came."""
        self.start_time, self.start_step = time.time(), self.global_step
        for iteration in range(self.start_iteration, self.last_iteration + 1):
            if self.stop:
                return
            yield iteration

    def end_iteration(self, iteration, global_step, lr, scalars):
        """An iteration's end: its scalars and steps/s logged; the losses and parameters checked finite (or the
        run stops, its last good checkpoint kept); a checkpoint every --checkpoint-every iterations and at the last
        one; the progress reported."""
        finite_params = self.optimizer.flat_params.isfinite().all().item()
        losses = [scalars[f"losses/{term}"] for term in ("value_loss", "policy_loss", "entropy")]
        if not (finite_params and np.isfinite(losses).all()):
            raise FloatingPointError(
                f"non-finite loss or parameters at iteration {iteration} (global step {global_step}): value "
                f"{losses[0]}, policy {losses[1]}, entropy {losses[2]}; the last good checkpoint, kept, is "
                f"{self.checkpoint_path} (iteration {self.last_checkpoint})")
        sps = int((global_step - self.start_step) / (time.time() - self.start_time))
        for tag, value in {**scalars, "charts/SPS": sps}.items():
            self.writer.add_scalar(tag, value, global_step)
        self.iteration, self.global_step, self.lr = iteration, global_step, lr
        self.state = snapshot(self.envs, self.generators)
        periodic = self.args.checkpoint_every and iteration % self.args.checkpoint_every == 0
        if periodic or iteration == self.last_iteration:
            self.save(iteration, global_step)
        self.report_progress(iteration, global_step, sps)

    def save(self, iteration, global_step, finished=False):
        """checkpoint.pt: the state after `iteration` (the agent, the optimizer and the last `snapshot`)."""
        try:
            save_atomically({"args": vars(self.args), "iteration": iteration, "global_step": global_step,
                             "finished": finished, "learning_rate": self.lr, "rpo_alpha": self.agent.rpo_alpha,
                             "agent": self.agent.state_dict(), "adam": self.optimizer.state, **self.state},
                            self.checkpoint_path)
            self.last_checkpoint = iteration
            self.write_status(iteration, global_step, finished)
        except Exception as e:
            if self.last_checkpoint is None:  # a full disk, say: before any training
                sys.exit(f"error: cannot write the checkpoint {self.checkpoint_path} ({e}); free space or pick "
                         "--runs-dir")
            print(f"warning: checkpoint of iteration {iteration} not written ({type(e).__name__}: {e}); training "
                  f"goes on, the last one written is of iteration {self.last_checkpoint}", file=sys.stderr, flush=True)

    def write_status(self, iteration, global_step, finished):
        """status.json beside the checkpoint: how far the run has got and its resolved Args, readable without torch
        (a run killed outright still says "running", at its last checkpoint)."""
        args, path = self.args, os.path.join(self.dir, "status.json")
        state = ("finished" if finished else "stopped_early" if self.last_iteration <= iteration < args.num_iterations
                 else "interrupted" if self.stop else "running")  # a piece whose end a signal reached is whole
        status = {"state": state, "global_step": global_step, "iteration": iteration, "num_iterations":
                  args.num_iterations, "total_timesteps": args.total_timesteps, "stop_after": args.stop_after,
                  "writer": getattr(self, "writer_id", None), "args": vars(args)}
        with open(f"{path}.tmp", "w") as f:
            json.dump(status, f, indent=1, default=str)
        os.replace(f"{path}.tmp", path)

    def report_progress(self, iteration, global_step, sps):
        """The bar's step, steps/s and recent return; without a bar, a line every 10 iterations and at the end."""
        recent, n = f"{np.mean(self.recent_returns):.1f}" if self.recent_returns else "-", self.last_iteration
        if self.bar is None and self.use_bar:  # after the first iteration: the lines of its start stand above the bar
            with contextlib.suppress(ImportError):
                from tqdm import tqdm

                self.bar = tqdm(total=n * self.args.batch_size, initial=self.start_step, unit="step",
                                unit_scale=True, dynamic_ncols=True)
            self.use_bar = self.bar is not None
        if self.bar is not None:
            self.bar.update(global_step - self.bar.n)
            self.bar.set_postfix_str(f"SPS={sps} return={recent}", refresh=False)
        elif iteration % 10 == 0 or iteration == n:
            left = (time.time() - self.start_time) / (iteration - self.start_iteration + 1) * (n - iteration)
            print(f"iteration {iteration}/{n} global_step={global_step} SPS={sps} return(last 10)={recent} "
                  f"left={left / 60:.1f} min", flush=True)

    def finish(self):
        """The loop's end. After a signal: the checkpoint, a line saying how to go on, exit EXIT_INTERRUPTED. A run that
        --stop-after ends short of its schedule says where it stopped and how to go on. The schedule's end:
        model.pt with --save-model, the evaluation, a checkpoint that says "finished", and a closing line; a signal
        stops the evaluation, and then neither it nor "finished" is written: --resume does the end again."""
        args, agent, global_step, recent_returns = self.args, self.agent, self.global_step, self.recent_returns
        if self.bar is not None:
            self.bar.close()  # the closing line below the bar
        if self.stop:
            self.exit_interrupted()
        logs = f"curves: tensorboard --logdir {os.path.dirname(self.dir) or '.'}"
        recent = (f"{RECENT_RETURNS.format(len(recent_returns))} {np.mean(recent_returns):.2f}" if recent_returns
                  else "no episode ended")
        if self.last_iteration < args.num_iterations:
            print(f"stopped at step {global_step} of {args.total_timesteps} (--stop-after {args.stop_after}), "
                  f"{recent}: {self.dir}; go on with --resume {self.dir}; {logs}", flush=True)
            return
        episodes = args.eval_episodes if args.eval_episodes is not None else 10 * args.save_model
        obs_stats = self.state["normalization"][0][0]  # env 0's observation statistics
        if args.save_model:
            save_atomically({"args": vars(args), "obs_dim": int(np.prod(self.envs.single_observation_space.shape)),
                             "action_dim": int(np.prod(self.envs.single_action_space.shape)),
                             "agent": agent.state_dict(), "obs_rms": obs_stats},
                            os.path.join(self.dir, "model.pt"))
        device = next(agent.parameters()).device
        returns = self.evaluation(lambda: evaluate(agent, obs_stats, args, episodes, args.seed, device, self.stop)
                                  if episodes else [])
        if self.stop:
            self.exit_interrupted()
        if returns:
            self.writer.add_scalar("eval/episodic_return", np.mean(returns), global_step)
            print(f"eval: mean return {np.mean(returns):.3f} over {episodes} episodes: "
                  f"{' '.join(f'{r:.3f}' for r in returns)}", flush=True)
        self.save(args.num_iterations, global_step, finished=True)
        print(f"finished {self.dir}: {global_step} steps, {recent}; {logs}", flush=True)

    def evaluation(self, evaluate):
        """The final evaluation's returns; one that fails (an Agent whose distribution cannot act, say) is said in
        one line and leaves none: the trained run still ends "finished"."""
        try:
            return evaluate()
        except Exception as e:
            print(f"warning: the final evaluation failed ({type(e).__name__}: {' '.join(str(e).split())}); the "
                  "run is finished without it (--eval-model evaluates a saved model.pt)", file=sys.stderr, flush=True)
            return []

    def __enter__(self):
        return self

    def __exit__(self, *exception):
        self.close()

    def close(self):
        """Close the envs and the logs, so that all the run wrote is on disk (with --track, the videos go to wandb),
        then put the signal handlers back."""
        if self.bar is not None:
            self.bar.close()
        if self.envs is not None:
            self.envs.close()
        self.writer.close()
        if self.args.track:
            import wandb

            if self.args.capture_video:  # gymnasium 1.x's RecordVideo does not reach wandb by itself
                for video in sorted(glob.glob(os.path.join(self.dir, "videos", "**", "*.mp4"), recursive=True)):
                    wandb.log({"videos": wandb.Video(video)})
            wandb.finish()
        self.release()
        for s, handler in self.handlers.items():  # last: a signal during the teardown still exits EXIT_INTERRUPTED
            signal.signal(s, handler)

    def exit_interrupted(self):
        """A run stopped by a signal writes the checkpoint of its last whole iteration, says how to continue, and
        exits with EXIT_INTERRUPTED."""
        self.save(self.iteration, self.global_step)
        print(f"stopped by signal {self.stop[0]}: checkpoint of iteration {self.last_checkpoint} in "
              f"{self.checkpoint_path}; continue with --resume {self.dir}", file=sys.stderr, flush=True)
        raise SystemExit(EXIT_INTERRUPTED)


def read_status(folder):
    """A run folder's status.json, or None (none yet, or unreadable)."""
    try:
        with open(os.path.join(folder, "status.json")) as f:
            return json.load(f)
    except (OSError, ValueError):
        return None


def checkpoint_file(path):
    """A checkpoint's file: `path` itself, or a run folder's `checkpoint.pt`."""
    return os.path.join(path, "checkpoint.pt") if os.path.isdir(path) else path


def load_file(path):
    """A checkpoint or model.pt, built from tensors, numpy arrays and plain values only (a file that asks for more
    is refused: unpickling it could run code), or a one-line exit."""
    try:
        with torch.serialization.safe_globals(NUMPY_GLOBALS):
            return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:
        text = str(e)
        if "Weights only load failed" in text:  # the line before the advice says what it asks for
            reason = text.split("Check the documentation")[0].strip().splitlines()[-1].split(". Please use")[0]
            sys.exit(f"error: refusing {path}: it holds more than tensors, arrays and plain values "
                     f"({reason.replace('WeightsUnpickler error:', '').strip().rstrip('.')}), and loading it could "
                     "run code; give a checkpoint.pt or model.pt that these scripts wrote")
        sys.exit(f"error: cannot read {path} ({type(e).__name__}: {' '.join(text.split())}); give a checkpoint.pt, "
                 "model.pt or run folder")


def save_atomically(obj, path):
    """torch.save into a temporary file, then rename it: a crash while writing leaves the previous file intact."""
    tmp = f"{path}.tmp"
    try:
        with open(tmp, "wb") as f:
            torch.save(obj, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if os.path.isfile(tmp):
            os.remove(tmp)


def snapshot(envs, generators):
    """Copies of what changes outside the agent and Adam in a rollout: the normalization statistics and the state
    of every random-number generator (`generators`: the script's own, by name). The environments' own are not kept:
    a resumed run starts new episodes."""
    stats = [((o.mean.copy(), o.var.copy(), o.count), (r.mean.copy(), r.var.copy(), r.count, d.copy()))
             for o, r, d in zip(*map(envs.get_attr, ("obs_rms", "return_rms", "discounted_reward")))]
    rng = {"python": random.getstate(), "numpy": np.random.get_state(), "torch": torch.get_rng_state(),
           "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_initialized() else None}  # CPU runs: no CUDA
    for name, generator in generators.items():  # a torch.Generator, or a numpy one
        rng[name] = generator.get_state() if isinstance(generator, torch.Generator) else generator.bit_generator.state
    return {"normalization": stats, "rng": rng}


def restore(state, envs, generators):
    """Put back what `snapshot` took."""
    for o, r, (obs_stats, reward_stats) in zip(*map(envs.get_attr, ("obs_rms", "return_rms")), state["normalization"]):
        (o.mean, o.var, o.count), (r.mean, r.var, r.count) = obs_stats, reward_stats[:3]
    envs.set_attr("discounted_reward", [reward_stats[3] for _, reward_stats in state["normalization"]])
    rng = state["rng"]
    random.setstate(rng["python"])
    np.random.set_state(rng["numpy"])
    torch.set_rng_state(rng["torch"])
    if rng["cuda"] is not None and torch.cuda.is_initialized():  # a run on CUDA (a CPU run opens no CUDA context)
        torch.cuda.set_rng_state_all(rng["cuda"])
    for name, generator in generators.items():
        if isinstance(generator, torch.Generator):
            generator.set_state(rng[name])
        else:
            generator.bit_generator.state = rng[name]


def restore_training(checkpoint, agent, adam, envs, generators):
    """Put the agent, Adam, alpha and what `snapshot` took back as `checkpoint` has them; returns its learning rate."""
    agent.load_state_dict(checkpoint["agent"])
    for name, value in checkpoint["adam"].items():
        adam[name].copy_(value)
    restore(checkpoint, envs, generators)
    agent.rpo_alpha = checkpoint["rpo_alpha"]
    return checkpoint["learning_rate"]


def check_agent(agent, x):
    """Stop the run, in one line naming the method, if the Agent's methods disagree on observations x: the rollout
    samples `get_dist(x)` and values by `get_value(x)`, the update scores `get_action_and_value(x, action)`
    (compared unperturbed: alpha 0), and CleanRL's rollout call `get_action_and_value(x)` must draw get_dist's
    sample. The entropy, a term of the loss alone, is the update's to define. Log-probabilities that are not finite
    are check_rollout's. torch's generators are left as they were, so the run's numbers do not change."""
    device = x.device
    with torch.random.fork_rng(devices=[device] if device.type == "cuda" else [], device_type=device.type), \
            torch.no_grad():
        alpha, agent.rpo_alpha = agent.rpo_alpha, 0.0
        try:
            torch.manual_seed(0)
            try:
                dist = agent.get_dist(x)
                action = dist.sample()
                logprob = dist.log_prob(action).sum(1)
            except Exception as e:
                sys.exit(f"error: the Agent's get_dist(x) cannot be sampled and scored per action dimension "
                         f"({type(e).__name__}: {' '.join(str(e).split())}); return a distribution whose "
                         "log_prob(action) has one value per action dimension (a Normal, not an Independent)")
            torch.manual_seed(0)
            try:
                own_action, own_logprob, _, _ = agent.get_action_and_value(x)
                _, scored_logprob, _, scored_value = agent.get_action_and_value(x, action)
            except NotImplementedError as e:  # an entropy without a closed form (a tanh-squashed Normal), say
                sys.exit(f"error: the Agent's get_action_and_value(x) raises NotImplementedError ({e}), and the "
                         "update calls it: a distribution without a closed-form entropy (a tanh-squashed Normal, "
                         "say) needs get_action_and_value to return an entropy of its own (its base's, say)")
            pairs = {"get_action_and_value(x)'s action (get_dist(x)'s sample)": (own_action, action),
                     "get_action_and_value(x)'s log-probability": (own_logprob, logprob),
                     "get_action_and_value(x, action)'s log-probability": (scored_logprob, logprob),
                     "get_action_and_value(x, action)'s value": (scored_value.view(-1), agent.get_value(x).view(-1))}
            wrong = [what for what, (a, b) in pairs.items() if a.shape != b.shape or not torch.allclose(
                *(t.float()[torch.isfinite(a) & torch.isfinite(b)] for t in (a, b)), rtol=1e-4, atol=1e-5)]
        finally:
            agent.rpo_alpha = alpha
    if wrong:
        sys.exit(f"error: the Agent's methods disagree: {wrong[0]} is not what get_dist(x) and get_value(x) give; "
                 "the rollout samples get_dist and values by get_value, the update scores get_action_and_value: "
                 "change the policy in get_dist (and the critic in critic), and have get_action_and_value call them "
                 "(a layer that draws at random, a Dropout, makes them disagree too)")


def check_rollout(agent, policy, b_obs, b_dist, b_actions):
    """After a rollout, before its update: stop the run in one line if the update cannot score what the rollout
    sampled. The Agent's methods agreeing on the rollout's states (`check_agent`, on 2,048 spread over them at
    most); every log-probability finite (in float32 a tanh rounds to 1 from about 9 on, say); and a rollout that
    acted in numpy (`rollout_policy` approves it on a few states) computing get_dist's loc and scale on every state
    it saw (an edit of get_dist that changes some states only, a clamp, say, shows here)."""
    check_agent(agent, b_obs[::max(1, len(b_obs) // 2048)])
    not_finite = int((~torch.isfinite(b_dist.log_prob(b_actions).sum(1))).sum())
    if not_finite:
        sys.exit(f"error: {not_finite} of the rollout's {len(b_actions)} actions have no finite log-probability "
                 "under get_dist (a tanh that rounds to 1 in float32, say): the update cannot score them; keep what "
                 "get_dist samples inside what its log_prob can score (clamp a squashed action inside (-1, 1))")
    numpy_policy = getattr(policy, "numpy_policy", None)
    if numpy_policy is not None:  # 64 rows a call, as rollout_policy's check (numpy's matmul threads past that)
        x = b_obs.cpu().numpy()
        agree = np.zeros(len(x), dtype=bool)
        if type(b_dist) in FAMILIES:  # the location-scale families numpy samples
            zeros = np.zeros((len(x), b_dist.loc.shape[-1]), dtype=np.float32)
            loc = np.concatenate([numpy_policy(x[i:i + 64], zeros[i:i + 64]) for i in range(0, len(x), 64)])
            unit = np.concatenate([numpy_policy(x[i:i + 64], zeros[i:i + 64] + 1) for i in range(0, len(x), 64)])
            agree = (np.isclose(loc, b_dist.loc.cpu().numpy(), rtol=1e-4, atol=1e-5)
                     & np.isclose(unit - loc, b_dist.scale.cpu().numpy(), rtol=1e-4, atol=1e-5)).all(1)
        if not agree.all():
            sys.exit(f"error: the rollout acted in numpy (numpy_policy), which matches get_dist on the states it was "
                     f"checked on but not on {int((~agree).sum())} of this rollout's {len(x)}: get_dist was changed "
                     "for some states only; make numpy_policy compute it, or set agent.acts_in_torch = True (the "
                     "rollout then samples get_dist(obs) in torch)")


def numpy_policy(agent):
    """The rollout's policy, unperturbed, as a numpy function (obs, noise) -> loc + scale * noise of the Agent's
    current weights (its actor_mean's Linear layers with tanh between, its actor_logstd): Normal, Laplace and Gumbel
    are location-scale families, so with standard noise it samples. Numpy, as the rollout acts on one observation a
    step, where torch's per-call overhead costs more than the MLP."""
    layers = [(m.weight.detach().cpu().numpy().T, m.bias.detach().cpu().numpy())
              for m in agent.actor_mean if isinstance(m, nn.Linear)]
    scale = agent.actor_logstd.detach().exp().cpu().numpy()

    def act(x, noise):
        for w, b in layers[:-1]:
            x = np.tanh(x @ w + b)
        return x @ layers[-1][0] + layers[-1][1] + scale * noise

    return act


def rollout_policy(agent, next_obs, obs):
    """This rollout's policy, obs -> action, a sample of the agent's unperturbed distribution: `numpy_policy` with
    the rollout's standard noise drawn at once, if it computes the agent's own distribution (loc + scale * noise, to
    float32 rounding) on 32 observations spread over `next_obs` and `obs` (this rollout's first, the last rollout's).
    An Agent changed where numpy_policy does not follow (a ReLU, a LayerNorm, a state-dependent scale, a distribution
    without loc and scale, a tanh-squashed one) acts by torch's `agent.get_dist(obs).sample()` from then on, as one
    line says: slower, but the rollout then samples the policy whose log-probabilities the update uses."""
    device = next(agent.parameters()).device
    examples = np.concatenate([next_obs, obs.reshape(-1, obs.shape[-1])])
    examples = examples[::max(1, len(examples) // 32)]  # a few: numpy's matmul goes multithreaded past 64 rows
    examples = torch.from_numpy(examples).to(device)
    if not getattr(agent, "acts_in_torch", False):
        try:  # whatever a changed Agent breaks here sends it to torch
            dist = agent.get_dist(examples)
            loc, scale = dist.loc.cpu().numpy(), dist.scale.cpu().numpy()
            policy, zeros, x = numpy_policy(agent), np.zeros_like(loc), examples.cpu().numpy()
            # Normal, Laplace and Gumbel exactly, the noise of the family get_dist returns: a LogNormal, or a
            # squashed Normal that keeps a loc and a scale, samples otherwise, and would pass the comparison below
            family = FAMILIES.get(type(dist))
            unit = policy(x, zeros + 1) - policy(x, zeros)  # the scale, as numpy computes it
            if (family is not None and np.allclose(policy(x, zeros), loc, rtol=1e-4, atol=1e-5)
                    and np.allclose(unit, scale, rtol=1e-4, atol=1e-5)):
                standard = family(torch.zeros(loc.shape[1], device=device), torch.ones(loc.shape[1], device=device),
                                  validate_args=False)
                noise = iter(standard.sample(obs.shape[:2]).cpu().numpy())  # a step's noise per call
                def act(x):
                    return policy(x, next(noise))

                act.numpy_policy = policy  # check_rollout holds it to get_dist on every state
                return act
        except Exception:
            pass
        agent.acts_in_torch = True
        print("rollout: acting through torch (agent.get_dist(obs).sample()), as numpy_policy does not compute what "
              "Agent.get_dist does (was the Agent changed?); make numpy_policy match it to act in numpy again",
              flush=True)
    return lambda x: sample(agent.get_dist(torch.from_numpy(x).to(device))).cpu().numpy()


# the location-scale families the numpy rollout samples, by the type get_dist returns: torch's Gumbel is sampled as
# this file's Gumbel samples it
FAMILIES = {Normal: Normal, Laplace: Laplace, torch.distributions.Gumbel: Gumbel, Gumbel: Gumbel}


def sample(dist):
    """dist.sample(); a torch Gumbel's as this file's Gumbel draws it (every draw a point the family can give)."""
    if isinstance(dist, torch.distributions.Gumbel) and not isinstance(dist, Gumbel):
        dist = Gumbel(dist.loc, dist.scale, validate_args=False)
    return dist.sample()


def deterministic_action(dist):
    """The action evaluation takes: the distribution's mean (Normal, Laplace: the location; Gumbel: location + 0.5772
    scale); where the mean is not finite (a Cauchy's), the mode; a transformed distribution without one
    (tanh-squashed, say), its base's through its transforms."""
    try:
        action = dist.mean
        if torch.isfinite(action).all():
            return action
        return dist.mode  # a mean that is undefined (a Cauchy's): the mode
    except NotImplementedError:
        if not isinstance(dist, torch.distributions.TransformedDistribution):
            raise
        action = deterministic_action(dist.base_dist)
        for transform in dist.transforms:
            action = transform(action)
        return action


def evaluate(agent, obs_stats, args, episodes, seed, device, stop=()):
    """Raw returns of `episodes` episodes of the mean action, on a new env of the same chain whose observation
    normalization is frozen at `obs_stats` (mean, var, count), reset with `seed` once; fewer once `stop` is set."""
    env = obs_norm = make_env(args.env_id, 0, False, None, args.gamma)()
    while not isinstance(obs_norm, gym.wrappers.NormalizeObservation):
        obs_norm = obs_norm.env
    obs_norm.update_running_mean = False
    obs_norm.obs_rms.mean, obs_norm.obs_rms.var, obs_norm.obs_rms.count = obs_stats
    returns = []
    obs, _ = env.reset(seed=seed)
    while len(returns) < episodes and not stop:
        with torch.inference_mode():
            action = deterministic_action(agent.get_dist(torch.as_tensor(obs[None], device=device)))[0].cpu().numpy()
        obs, _, terminated, truncated, info = env.step(action.astype(env.action_space.dtype, copy=False))
        if terminated or truncated:
            returns.append(float(info["episode"]["r"]))
            obs, _ = env.reset()
    env.close()
    return returns


def evaluate_saved(args):
    """--eval-model: evaluate a saved model.pt for --eval-episodes (default 10) and print the returns."""
    saved = load_file(args.eval_model)
    import_env_family(args.env_id)
    device = torch.device("cuda" if torch.cuda.is_available() and args.cuda else "cpu")
    agent = Agent(saved["obs_dim"], saved["action_dim"], args.dist, args.rpo_alpha).to(device)
    agent.load_state_dict(saved["agent"])
    with exit_on((gym.error.Error, RuntimeError, ValueError), lambda e: f"cannot evaluate {args.eval_model} on "
                 f"{args.env_id} ({e}); is it the env it was trained on?"):
        returns = evaluate(agent, saved["obs_rms"], args, args.eval_episodes or 10, args.seed, device)
    print(f"eval {args.eval_model} on {args.env_id}, seed {args.seed}: mean return {np.mean(returns):.3f} "
          f"over {len(returns)} episodes: {' '.join(f'{r:.3f}' for r in returns)}", flush=True)
    return returns


class MinitaurEnv(gym.Env):
    """pybullet's MinitaurBulletEnv (paper, figure 9) as a gymnasium.Env. It ships only in pybullet's old-gym
    `pybullet_envs`, whose __init__ registers with old gym: its module is loaded alone, with stand-ins for `gym`
    and `pkg_resources` in sys.modules only while it loads."""

    def __init__(self, render_mode=None):
        import importlib.util
        import types

        stand_ins = {"gym": types.ModuleType("gym"), "pkg_resources": types.ModuleType("pkg_resources")}
        stand_ins["gym"].__dict__.update(__version__="0.21.0", Env=gym.Env, spaces=gym.spaces, utils=gym.utils)
        stand_ins["pkg_resources"].parse_version = lambda v: tuple(int(part) for part in v.split("."))
        root = importlib.util.find_spec("pybullet_envs").submodule_search_locations[0]  # does not run it
        for package, path in (("pybullet_envs", root), ("pybullet_envs.bullet", os.path.join(root, "bullet"))):
            stand_ins[package] = types.ModuleType(package)
            stand_ins[package].__path__ = [path]  # a package without its __init__
        before = dict(sys.modules)
        sys.modules.update(stand_ins, **{"gym.utils": gym.utils})
        try:
            env_class = importlib.import_module("pybullet_envs.bullet.minitaur_gym_env").MinitaurBulletEnv
        finally:  # leave sys.modules as it was
            for name in [n for n in sys.modules if n not in before or n in stand_ins or n == "gym.utils"]:
                del sys.modules[name]
            sys.modules.update({n: m for n, m in before.items() if n in stand_ins})
        # its float64 bounds for float32 Boxes make gymnasium warn, harmlessly; and it prints its urdf_root
        with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()):
            warnings.simplefilter("ignore")
            self._env, self.render_mode = env_class(), render_mode
        # the original builds its Boxes from the stand-in's spaces: gymnasium's, float32
        self.observation_space, self.action_space = self._env.observation_space, self._env.action_space

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        if seed is not None:  # the original's randomizer draws from the global random and numpy.random
            random.seed(seed)
            np.random.seed(seed)
            self._env.seed(seed)
        return np.asarray(self._env.reset(), dtype=np.float32), {}

    def step(self, action):
        obs, reward, done, info = self._env.step(action)  # the old 4-tuple: its done is a termination
        return np.asarray(obs, dtype=np.float32), float(reward), bool(done), False, info

    def render(self):
        return self._env.render(mode="rgb_array")


def check_ent_coefs(args, argv=None):
    """entropy sweep: refuse an empty, negative or repeated list of coefficients, and --ent-coef on the command line
    `argv` (default: this process's), whatever its value (the sweep sets it)."""
    given = [t for t in (sys.argv[1:] if argv is None else argv) if t.split("=")[0] in ("--ent-coef", "--ent_coef")]
    if given:
        sys.exit(f"error: --ent-coef is set by the sweep, one run per coefficient of --ent-coefs; for a run at one "
                 f"coefficient c alone, give --ent-coefs c (and no --ent-coef)")
    if not args.ent_coefs:
        sys.exit("error: --ent-coefs needs at least one coefficient, e.g. --ent-coefs 0.0 0.01")
    if min(args.ent_coefs) < 0:
        sys.exit(f"error: --ent-coefs must be >= 0 (got {min(args.ent_coefs)}); a negative bonus penalizes entropy")
    names = [f"{c:g}" for c in args.ent_coefs]  # what names each coefficient's run (`..._ent<c>`)
    repeated = sorted({name for name in names if names.count(name) > 1})
    if repeated:  # two runs of one name
        sys.exit(f"error: --ent-coefs gives {repeated[0]} more than once (a run is named by its coefficient to 6 "
                 "significant digits); one run a coefficient: drop the repeat")


def sweep_runs(args):
    """entropy sweep: the Args of each coefficient's run, in order, named as one sweep. With --resume (of any of
    its runs): every coefficient's run, the checkpoint's and, for the others, the newest run of that name beside
    it that is of this sweep (see `of_this_sweep`; a finished run does nothing), or else a new one."""
    if not args.resume:
        sweep = str(time.time_ns())
        return [dataclasses.replace(args, ent_coef=c, exp_name=f"{args.exp_name}_ent{c:g}", sweep=sweep)
                for c in args.ent_coefs]
    base = args.exp_name.removesuffix(f"_ent{args.ent_coef:g}")
    runs_dir = os.path.dirname(os.path.dirname(os.path.abspath(checkpoint_file(args.resume))))
    runs = []
    for c in args.ent_coefs:
        if c == args.ent_coef:
            runs.append(args)
            continue
        name = f"{base}_ent{c:g}"
        run_name = f"{args.env_id.replace('/', '-')}__{name}__{args.seed}__*"
        earlier = sorted(glob.glob(os.path.join(glob.escape(runs_dir), run_name, "checkpoint.pt")))
        earlier = [path for path in earlier if of_this_sweep(path, args)]
        runs.append(dataclasses.replace(args, resume=earlier[-1] if earlier else None, runs_dir=runs_dir, ent_coef=c,
                                        exp_name=name))
    return runs


def of_this_sweep(checkpoint_path, args):
    """entropy sweep: whether the run of `checkpoint_path` is of the sweep being resumed, not another one's in the
    same folder: the sweep's name, recorded in every run's Args, is the resumed run's (runs written before the name
    existed are no sweep's: a resume starts their coefficients anew)."""
    return bool(args.sweep) and load_file(checkpoint_path)["args"].get("sweep") == args.sweep


def later_coefs(args):
    """entropy sweep: the coefficients after this run's."""
    return args.ent_coefs[args.ent_coefs.index(args.ent_coef) + 1:]


if __name__ == "__main__":
    args = parse_args()
    check_ent_coefs(args)
    if args.eval_model:  # entropy sweep: a saved model
        evaluate_saved(args)
        sys.exit(0)
    runs, failed, names = sweep_runs(args), [], []
    for run_args in runs:
        try:
            names.append(train(run_args))
        except SystemExit as e:  # stopped by a signal: say that its --resume also runs the coefficients after it
            if e.code == EXIT_INTERRUPTED and later_coefs(run_args):
                print(f"entropy sweep: that --resume then runs ent_coef "
                      f"{' '.join(f'{c:g}' for c in later_coefs(run_args))}", file=sys.stderr, flush=True)
            raise
        except Exception as e:  # one failed coefficient must not lose the others
            print(f"error: ent_coef {run_args.ent_coef:g} failed: {type(e).__name__}: {e}", file=sys.stderr, flush=True)
            failed.append(f"{run_args.ent_coef:g}")
    if failed:
        sys.exit(f"error: {len(failed)} of {len(runs)} runs failed (ent_coef {', '.join(failed)})")
    print(f"entropy sweep: {len(names)} runs (ent_coef {' '.join(f'{r.ent_coef:g}' for r in runs)}) in "
          f"{runs[0].runs_dir}: {' '.join(names)}; curves: tensorboard --logdir {runs[0].runs_dir}", flush=True)
