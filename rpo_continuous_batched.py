"""RPO on batched simulators: IsaacGym's Cartpole and BallBalance (paper, figure 8) as thousands of MuJoCo worlds.

A single-file script in CleanRL's style, after CleanRL's `ppo_continuous_action_isaacgym.py` (whose settings are
the defaults here) with RPO's perturbation (`rpo_alpha` 0.5); `--rpo-alpha 0` is PPO. The tasks are rebuilt from
IsaacGymEnvs' sources as the task spec in docs/batched.md records them ("the spec" below). It differs from
`rpo_continuous.py` in the environments, the rollout and what hangs on them (checkpoints and evaluation without
normalization statistics): the worlds are stepped together by `mujoco_warp` on the GPU (--cuda, when there is one)
or by MuJoCo's C step on the CPU (`--engine`), and their observations, rewards, resets and episode statistics stay
torch tensors on that device; the Agent, the loss, GAE and the update step are the other scripts' own. The tasks
keep IsaacGym's conventions: actions are clamped to [-1, 1] by the task, a world that ends returns its terminal
observation and is reset on the next step, and timeouts count as terminations (neither reference trainer
bootstraps them). No observation or reward normalization (CleanRL's). On a GPU it needs `pip install ".[batched]"`
(mujoco-warp, which brings warp-lang); `--cuda` is written for GPUs but has only been run on the CPU.

Logged losses (`losses/*`) are means over every minibatch of the iteration. `charts/episodic_return` and
`charts/episodic_length` are each finished episode's, logged at the step it ended (CleanRL's: one point an episode).
"""

import contextlib
import dataclasses
import importlib.metadata
import importlib.util
import json
import math
import os
import random
import shutil
import signal
import socket
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Optional

import mujoco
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
    # Algorithm specific arguments (CleanRL's ppo_continuous_action_isaacgym; the paper's figure 8: 100M steps)
    rpo_alpha: float = 0.5  # RPO: the mean is shifted by z ~ U(-rpo_alpha, rpo_alpha) in the update; 0 is PPO
    dist: str = "normal"  # the action distribution: normal, laplace or gumbel
    env_id: str = "Cartpole"  # the task: Cartpole or BallBalance (IsaacGym's)
    total_timesteps: int = 100000000  # total timesteps of the experiments
    learning_rate: float = 0.0026  # the learning rate of the optimizer
    num_envs: int = 4096  # the number of parallel worlds
    num_steps: int = 16  # the number of steps to run in each world per policy rollout
    anneal_lr: bool = False  # toggle learning rate annealing for policy and value networks
    gamma: float = 0.99  # the discount factor gamma
    gae_lambda: float = 0.95  # the lambda for the general advantage estimation
    num_minibatches: int = 2  # the number of mini-batches
    update_epochs: int = 4  # the K epochs to update the policy
    norm_adv: bool = True  # toggles advantages normalization
    clip_coef: float = 0.2  # the surrogate clipping coefficient
    clip_vloss: bool = False  # toggles whether or not to use a clipped loss for the value function
    ent_coef: float = 0.0  # coefficient of the entropy
    vf_coef: float = 2.0  # coefficient of the value function
    max_grad_norm: float = 1.0  # the maximum norm for the gradient clipping
    target_kl: Optional[float] = None  # the target KL divergence threshold
    hidden: int = 256  # the width of the actor's and critic's two hidden layers (CleanRL's IsaacGym networks)

    # Experiment, logging and long runs
    exp_name: str = os.path.basename(__file__)[: -len(".py")]  # the name of this experiment
    seed: int = 1  # seed of the experiment
    torch_deterministic: bool = True  # if toggled, `torch.backends.cudnn.deterministic=True`
    torch_threads: int = 1  # torch's intra-op threads: 1 measured fastest here (docs/speed.md); 0: torch's own
    cuda: bool = True  # if toggled, cuda is used when available for simulation and learning (CPU otherwise)
    engine: str = "auto"  # simulator: warp (mujoco_warp), mujoco (its C step), auto (warp on a GPU, else the faster)
    track: bool = False  # if toggled, this experiment is tracked with Weights and Biases
    wandb_project_name: str = "rpo"  # the wandb project name
    wandb_entity: Optional[str] = None  # the entity (team) of the wandb project
    compile: bool = True  # the minibatch step as one torch.compile graph (eager, saying why, if it cannot compile)
    runs_dir: str = "runs"  # the folder of the run folders `<env>__<exp_name>__<seed>__<unix time>`
    checkpoint_every: int = 10  # write `checkpoint.pt` every this many iterations (0: only at start, end and signal)
    resume: Optional[str] = None  # continue the run of this checkpoint or run folder (experiment flags may not change)
    stop_after: Optional[int] = None  # stop after the iteration that reaches this step, on --total-timesteps' schedule
    save_model: bool = False  # save the agent and args in the run folder's `model.pt`
    eval_episodes: Optional[int] = None  # episodes of the mean action evaluated at the end (10 with --save-model)
    eval_model: Optional[str] = None  # evaluate this saved `model.pt` for --eval-episodes (default 10) and exit

    # to be filled in runtime (not flags)
    batch_size: tyro.conf.Suppress[int] = 0  # the batch size (computed in runtime)
    minibatch_size: tyro.conf.Suppress[int] = 0  # the mini-batch size (computed in runtime)
    num_iterations: tyro.conf.Suppress[int] = 0  # the number of iterations (computed in runtime)


def make_envs(env_id, num_envs, seed, device, engine="auto"):
    """The task's batched worlds on `device`, their resets drawn from `seed`, stepped by `engine`."""
    return TASKS[env_id](num_envs, seed, device, simulator(env_id, engine, torch.device(device).type == "cuda"))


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

    envs = make_envs(args.env_id, args.num_envs, run.reset_seed, device, args.engine)
    writer = run.open_writer()
    obs_dim, action_dim = envs.obs_dim, envs.action_dim
    agent = Agent(obs_dim, action_dim, args.dist, args.rpo_alpha, args.hidden).to(device)
    optimizer = FlatAdam(agent, eps=1e-5)  # torch.optim.Adam with CleanRL's eps, on one flat tensor

    def update_step(minibatch, lr):
        """One minibatch: the PPO loss and the optimizer's step; returns loss terms and log-ratios."""
        loss, losses, logratio = ppo_loss(agent, *minibatch, args)
        optimizer.step(loss, lr, args.max_grad_norm)  # zero_grad, backward, clip_grad_norm_ and step
        return losses, logratio

    update_step = compile_step(update_step, args.compile)  # one compiled graph, or eager: a line says which

    # Rollout storage, on the simulation's device
    obs = torch.zeros((args.num_steps, args.num_envs, obs_dim), device=device)
    actions = torch.zeros((args.num_steps, args.num_envs, action_dim), device=device)
    rewards = torch.zeros((args.num_steps, args.num_envs), device=device)
    dones = torch.zeros((args.num_steps, args.num_envs), dtype=torch.bool, device=device)
    # the return and length of the episode each world ended at that step (read where done)
    episode_returns = torch.zeros((args.num_steps, args.num_envs), device=device)
    episode_lengths = torch.zeros((args.num_steps, args.num_envs), device=device)
    rollout_steps = torch.arange(args.num_steps, device=device)[:, None].expand(-1, args.num_envs)

    # TRY NOT TO MODIFY: start the game
    global_step = run.start(agent, optimizer, envs)  # a resume restores all before the reset
    next_obs = envs.reset()
    with run:  # the logs are closed on disk whatever ends the run
        for iteration in run.iterations():  # to the schedule's end, --stop-after's, or a signal
            # Annealing the rate if instructed to do so.
            frac = 1.0 - (iteration - 1.0) / args.num_iterations
            lr_now = frac * args.learning_rate if args.anneal_lr else args.learning_rate

            with torch.inference_mode():
                for step in range(args.num_steps):
                    obs[step] = next_obs
                    actions[step] = sample(agent.get_dist(next_obs))  # raw: the task clamps it
                    next_obs, rewards[step], dones[step], (episode_returns[step], episode_lengths[step]) = envs.step(
                        actions[step])
                    if run.stop:  # SIGTERM or SIGINT: stop after this step
                        break
            if run.stop:  # the rollout was cut short: the checkpoint is the last whole iteration's
                break
            # every episode that ended in the rollout, in step then world order, gathered in one host sync
            ended = torch.stack([rollout_steps, episode_returns, episode_lengths], -1)[dones].tolist()
            for step, episode_return, episode_length in ended:
                step_of = global_step + (int(step) + 1) * args.num_envs
                writer.add_scalar("charts/episodic_return", episode_return, step_of)
                writer.add_scalar("charts/episodic_length", episode_length, step_of)
                run.recent_returns.append(episode_return)
            global_step += args.num_steps * args.num_envs

            # The policy did not change during the rollout: log-probabilities and values in one batch
            b_obs, b_actions = obs.view(-1, obs_dim), actions.view(-1, action_dim)
            with torch.no_grad():
                b_dist = agent.get_dist(b_obs)
                check_rollout(agent, b_obs, b_dist, b_actions)  # the update can score what was sampled
                b_logprobs = b_dist.log_prob(b_actions).sum(1)
                values = agent.get_value(b_obs).view(args.num_steps, args.num_envs)
                next_value = agent.get_value(next_obs).view(-1)

            # the other scripts' GAE: every done (timeouts too) ends the return, as in both reference trainers
            values, no_truncation = values.cpu().numpy(), np.zeros((args.num_steps, args.num_envs), dtype=bool)
            advantages, returns = compute_gae(rewards.cpu().numpy(), values, dones.cpu().numpy(), no_truncation,
                                              np.zeros_like(values), next_value.cpu().numpy(), args.gamma,
                                              args.gae_lambda)  # final values: none, as nothing is truncated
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
# Above: all of PPO and RPO on batched worlds. Below: the machinery that is not the algorithm (the tasks' physics,
# argument checks and --resume's merging, the run folder with its checkpoints, signals and logs, evaluation), and last
# the entry point.
# ======================================================================================================================
# The tasks: IsaacGym's Cartpole and BallBalance rebuilt as batched MuJoCo worlds (the spec: docs/batched.md)


def simulator(env_id, engine, on_gpu):
    """The engine that runs: "auto" is mujoco_warp on a GPU and, on the CPU, the faster simulator for the task
    (warp for Cartpole, MuJoCo's C step for BallBalance)."""
    return engine if engine != "auto" else "warp" if on_gpu else TASKS[env_id].cpu_engine


# mj_step resets a world whose state it finds bad, with one of these warnings; the C engine stops the run instead
BAD_STATE = [int(w) for w in (mujoco.mjtWarning.mjWARN_BADQPOS, mujoco.mjtWarning.mjWARN_BADQVEL,
                              mujoco.mjtWarning.mjWARN_BADQACC)]


class BatchedTask:
    """num_envs worlds of one MJCF model stepped together by mujoco_warp (`engine` "warp": state, observations and
    rewards are torch views of warp's arrays on the device) or by MuJoCo's C step (`engine` "mujoco", on the CPU).
    step(actions) -> (obs, reward, done, episode) in IsaacGym's order: clamp the actions, the task's pre-physics,
    the substeps, then observations, reward and done; every world starts flagged for reset, and a world flagged
    done at one step is reset on the next. `episode` is (return, length) of the episodes that ended (valid where
    done), the done step's reward included. The state fields a task names in `recorded` are kept after every
    substep of the step, in `substep_state[name]` (substeps, num_envs, ...)."""

    xml, substeps, max_episode_length, obs_dim, action_dim, nconmax, njmax = "", 1, 500, 0, 0, 0, 0
    cpu_engine = "warp"  # --engine auto's simulator on the CPU: the faster one for the task here (docs/batched.md)
    recorded = ()  # the state fields (of qpos, qvel, qacc, xquat) kept after every substep
    # what a checkpoint keeps of the worlds (with the reset draws' generator and the solver's warm start), so that a
    # resumed run goes on with the episodes under way, as the run straight through does
    carried = ("qpos", "qvel", "reset_buf", "progress", "episode_return", "episode_length", "last_obs")
    # what the task has been, newest last: a checkpoint records its version (none: 1), a resume of another is refused
    versions = ("as first built",)

    def __init__(self, num_envs, seed, device, engine="warp"):
        self.num_envs, self.device, self.engine = num_envs, torch.device(device), engine
        self.mj_model = model = mujoco.MjModel.from_xml_string(self.xml)
        if engine == "mujoco":  # MuJoCo's C step world by world, on float32 tensors laid out as warp's arrays
            assert self.device.type == "cpu", "MuJoCo's C step runs on the CPU"
            self.worlds = [mujoco.MjData(model) for _ in range(num_envs)]
            self.qpos = torch.tensor(model.qpos0, dtype=torch.float32).repeat(num_envs, 1)
            self.qvel, self.qacc = torch.zeros(num_envs, model.nv), torch.zeros(num_envs, model.nv)
            self.ctrl, self.xquat = torch.zeros(num_envs, model.nu), torch.zeros(num_envs, model.nbody, 4)
        else:
            import warp

            warp.config.log_level = warp.LOG_WARNING  # no per-module load lines; set before mujoco_warp builds kernels
            import mujoco_warp

            self.warp, self.mjw = warp, mujoco_warp
            self.warp_device = "cpu" if self.device.type == "cpu" else f"cuda:{self.device.index or 0}"
            with warp.ScopedDevice(self.warp_device):
                self.model = mujoco_warp.put_model(model)
                # mujoco_warp >= 4.1 prints two lines whenever a world's line search ends at ls_iterations (a few times
                # a minute in BallBalance); MuJoCo's C step stops there silently, and so does this one
                self.model.opt.warn_overflow &= ~mujoco_warp.OverflowType.LS_ITERATIONS
                self.data = mujoco_warp.put_data(model, mujoco.MjData(model), nworld=num_envs,
                                                 nconmax=self.nconmax, njmax=self.njmax)
            # views, no copies; the bodies' poses as quaternions: mujoco_warp >= 4.1's Data has no xmat
            self.qpos, self.qvel, self.qacc, self.ctrl, self.xquat = (
                warp.to_torch(getattr(self.data, name)) for name in ("qpos", "qvel", "qacc", "ctrl", "xquat"))
            # on a GPU, warp's kernels go on torch's current stream (of now), ordered with the torch writes before
            # and the reads after; warp's handle of it is made once
            self.stream = warp.stream_from_torch(self.device) if self.device.type == "cuda" else None
        # the C step's in MjData's float64: numpy copies a field in without a cast, 3x as fast (0.3 us)
        kept_dtype = torch.float64 if engine == "mujoco" else torch.float32
        self.substep_state = {name: torch.zeros(self.substeps, *getattr(self, name).shape, dtype=kept_dtype,
                                                device=self.device) for name in self.recorded}
        self.generator = torch.Generator(self.device).manual_seed(seed)
        self.reset_buf = torch.ones(num_envs, dtype=torch.bool, device=self.device)
        self.progress = torch.zeros(num_envs, dtype=torch.long, device=self.device)
        self.episode_return = torch.zeros(num_envs, device=self.device)
        self.episode_length = torch.zeros(num_envs, dtype=torch.long, device=self.device)
        self.last_obs = torch.zeros(num_envs, self.obs_dim, device=self.device)  # IsaacGym's observation buffer

    def reset(self):
        """IsaacGym's reset() returns the observation buffer: zeros before the first step (after `load_state`, the
        last step's observations)."""
        return self.last_obs.clone()

    def close(self):
        """Nothing to close: the worlds are arrays."""

    def warm_start(self):
        """The solver's warm start of every world, (num_envs, nv): the last step's accelerations."""
        if self.engine == "mujoco":
            return torch.from_numpy(np.stack([data.qacc_warmstart for data in self.worlds]))
        return self.warp.to_torch(self.data.qacc_warmstart).cpu()

    def state(self):
        """The worlds as a checkpoint keeps them (on the CPU): `carried`, the warm start and the generator."""
        state = {name: getattr(self, name).detach().cpu().clone() for name in self.carried}
        return {**state, "qacc_warmstart": self.warm_start().float(), "generator": self.generator.get_state()}

    def load_state(self, state):
        """Put back what `state` took (the simulator may be the other engine)."""
        for name in self.carried:
            getattr(self, name).copy_(state[name])
        if self.engine == "mujoco":
            for data, warm_start in zip(self.worlds, state["qacc_warmstart"].double().numpy()):
                data.qacc_warmstart[:] = warm_start
        else:
            self.warp.to_torch(self.data.qacc_warmstart).copy_(state["qacc_warmstart"])
        self.generator.set_state(state["generator"])

    def simulate(self):
        if self.engine == "mujoco":
            qpos, qvel, qacc, ctrl, xquat = (t.numpy() for t in
                                             (self.qpos, self.qvel, self.qacc, self.ctrl, self.xquat))
            kept = [self.substep_state[name].numpy() for name in self.recorded]
            for i, data in enumerate(self.worlds):
                data.qpos[:], data.qvel[:], data.ctrl[:] = qpos[i], qvel[i], ctrl[i]
                # (this world's rows, MjData's array): each substep copies the array in
                world_kept = [(state[:, i], getattr(data, name)) for state, name in zip(kept, self.recorded)]
                for k in range(self.substeps):
                    mujoco.mj_step(self.mj_model, data)
                    for state, field in world_kept:
                        state[k] = field
                if data.warning.number[BAD_STATE].any():  # mj_step reset the world it found diverged
                    warned = [mujoco.mjtWarning(w).name for w in BAD_STATE if data.warning[w].number]
                    raise FloatingPointError(f"world {i} diverged (MuJoCo's {', '.join(warned)}): its state is not "
                                             "finite or too large for the solver")
                qpos[i], qvel[i], qacc[i], xquat[i] = data.qpos, data.qvel, data.qacc, data.xquat
            return
        stream = self.warp.ScopedStream(self.stream) if self.stream is not None else contextlib.nullcontext()
        with self.warp.ScopedDevice(self.warp_device), stream:
            for k in range(self.substeps):
                self.mjw.step(self.model, self.data)
                for name in self.recorded:
                    self.substep_state[name][k].copy_(getattr(self, name))

    def reset_worlds(self, mask, qpos, qvel):
        """The worlds of `mask` take the state (qpos, qvel): masked writes, no host sync, the same draws each step."""
        self.qpos.copy_(torch.where(mask[:, None], qpos.to(self.qpos.dtype), self.qpos))
        self.qvel.copy_(torch.where(mask[:, None], qvel.to(self.qvel.dtype), self.qvel))
        self.progress.masked_fill_(mask, 0)

    def end_step(self, obs, reward, done):
        self.reset_buf = done
        self.episode_return += reward
        self.episode_length += 1
        episode = (self.episode_return.clone(), self.episode_length.clone())
        self.episode_return.masked_fill_(done, 0.0)
        self.episode_length.masked_fill_(done, 0)
        self.last_obs = obs.clamp(-5.0, 5.0)  # reward and done saw the unclipped state
        return self.last_obs, reward, done.clone(), episode


CARTPOLE_XML = """
<mujoco model="cartpole">
  <!-- the 0.0166 s control step as 2 substeps; no contacts: the pole cannot reach the ground -->
  <option timestep="0.0083" gravity="0 0 -9.81"><flag contact="disable"/></option>
  <!-- MjData's arena: MuJoCo's default reserves 14 MB a world (the C step's 4096 worlds, 56 GB of address space,
       which a fork cannot commit); the task uses under 1 KB -->
  <size memory="1M"/>
  <worldbody>
    <geom name="slider" type="box" size="0.015 4 0.015" pos="0 0 2" contype="0" conaffinity="0"/>
    <body name="cart" pos="0 0 2">
      <joint name="slider_to_cart" type="slide" axis="0 1 0" range="-4 4" limited="true"/>
      <geom type="box" size="0.1 0.125 0.1" contype="0" conaffinity="0"/>
      <!-- the URDF gives no inertia tensors: a uniform box's, as the spec advises (the cart's has no effect) -->
      <inertial pos="0 0 0" mass="1" diaginertia="0.0085 0.0067 0.0085"/>
      <body name="pole" pos="0.12 0 0">
        <joint name="cart_to_pole" type="hinge" axis="1 0 0" limited="false"/>
        <geom type="box" size="0.02 0.03 0.5" pos="0 0 0.47" contype="0" conaffinity="0"/>
        <inertial pos="0 0 0.47" mass="1" diaginertia="0.08363 0.08347 0.00043"/>
      </body>
    </body>
  </worldbody>
  <actuator><motor joint="slider_to_cart" gear="400"/></actuator>
</mujoco>
"""


class Cartpole(BatchedTask):
    """IsaacGym's Cartpole: obs (x, x_dot, theta, theta_dot), the action a force of 400 N x a on the cart; reward
    1 - theta^2 - 0.01 |x_dot| - 0.005 |theta_dot|, or -2 on failure (|x| > 3 or |theta| > pi/2); 500-step
    episodes. A world done at step k is reset after step k+1's physics, which that step's action went into."""

    xml, substeps, max_episode_length, obs_dim, action_dim, nconmax, njmax = CARTPOLE_XML, 2, 500, 4, 1, 1, 4

    def step(self, actions):
        self.ctrl.copy_(actions.clamp(-1.0, 1.0).to(self.ctrl.dtype))
        self.simulate()
        self.progress += 1
        u = torch.rand(self.num_envs, 4, device=self.device, generator=self.generator)
        self.reset_worlds(self.reset_buf, 0.2 * (u[:, :2] - 0.5), 0.5 * (u[:, 2:] - 0.5))  # U(-0.1, 0.1), U(-.25, .25)
        x, theta, x_dot, theta_dot = self.qpos[:, 0], self.qpos[:, 1], self.qvel[:, 0], self.qvel[:, 1]
        failed = (x.abs() > 3.0) | (theta.abs() > math.pi / 2)
        reward = torch.where(failed, -2.0, 1.0 - theta ** 2 - 0.01 * x_dot.abs() - 0.005 * theta_dot.abs())
        done = failed | (self.progress >= self.max_episode_length - 1)
        return self.end_step(torch.stack([x, x_dot, theta, theta_dot], 1).float(), reward.float(), done)


def ball_balance_xml():
    """IsaacGym's balance bot: a tray on three legs (passive hips, position-servoed knees, feet pinned to the
    ground) and a ball. Leg j hangs at yaw theta_j = 0, 120, 240 deg, pitched -135 deg: q_z(theta_j) q_y(-135).

    Rigid as IsaacGym's under any knee targets, as its attractors hold the feet and its PhysX limits stop the hips
    (MuJoCo's default `connect` solref 0.02 and soft limits let random actions move the feet 95 cm and a hip 83 deg
    past its limit). What differs from IsaacGym, and why:
    - integrator `discrete` (MuJoCo >= 3.13, which mujoco-warp 4 needs): the knees' kp and kv and the constraints
      enter the solve implicitly, evaluated at the step's end, as in PhysX's implicit drives and TGS solve. Under
      `implicitfast` stiff pins blew up (at 2.5 ms; at 1 ms without an armature of 0.01 on the joints): kp is
      explicit there and the constraint solve ignores the implicit damping. No armature is needed here, and none is
      set.
    - the pins: `connect` at solref 1 ms (2 substeps), solimp 0.99-0.999, for 5e7 N/m and 5e3 N s/m attractors
      (about 0.2 ms on a leg): the feet stay within 0.3 mm of their points.
    - the joint limits as stiff as the step resolves (solref = the substep, solimp 0.9999). A MuJoCo limit acts once
      the joint is past it, where PhysX's stops it there: a hip passes 45 deg by its speed (up to 30 rad/s) times
      the substep, for that substep. Hence 20 substeps of 0.5 ms a 0.01 s control step: at most 0.85 deg past.
      (4 substeps would cost a quarter as much and hold the feet within 2.2 mm, but let a hip pass by 3.6 deg.)
    - iterations 10, not 100: the Newton solve takes 6 at most here, and on the CPU mujoco_warp runs the discrete
      integrator's inner solve for all `iterations` (a GPU stops it at convergence).
    - a native cylinder for PhysX's 40-slice tray; the ball, the only body that collides, has MuJoCo's default
      friction (1) but contacts as stiff as the pins (solref 1 ms, solimp 0.99-0.999), for PhysX's rigid ones:
      MuJoCo's default solref 0.02 let the ball sink 5 cm into the 2 cm tray as it lands, 8 cm under random actions
      (the tray driven up into it); these at most 4.6 mm as it lands (the 3.6 mm its 7 m/s carry it in a substep,
      before the contact is seen) and 6.1 mm under random actions (the tray's acceleration on the stiffest contact
      the substep resolves)."""
    legs, pins, servos = [], [], []
    for j, yaw in enumerate((0.0, 120.0, 240.0)):
        c, s = math.cos(math.radians(yaw) / 2), math.sin(math.radians(yaw) / 2)
        p, q = math.cos(math.radians(-135) / 2), math.sin(math.radians(-135) / 2)
        quat = (c * p, -s * q, c * q, s * p)  # q_z(yaw) * q_y(-135 deg)
        x, y = 0.272721 * math.cos(math.radians(yaw)), 0.272721 * math.sin(math.radians(yaw))
        legs.append(f"""
      <body name="upper_leg{j}" pos="{x:.6f} {y:.6f} -0.157279" quat="{' '.join(f'{v:.6f}' for v in quat)}">
        <joint name="hip{j}" type="hinge" pos="0 0 -0.18" axis="0 1 0" range="-45 45"/>
        <geom type="capsule" size="0.02 0.18" density="1000"/>
        <body name="lower_leg{j}" pos="-0.18 0 0.18" quat="0.707107 0 -0.707107 0">
          <joint name="knee{j}" type="hinge" pos="0 0 -0.18" axis="0 1 0" range="-70 90"/>
          <geom type="capsule" size="0.02 0.18" density="1000"/>
        </body>
      </body>""")
        # IsaacGym's attractors (see above)
        pins.append(f'<connect body1="lower_leg{j}" anchor="0 0 0.18" solref="0.001 1" solimp="0.99 0.999"/>')
        servos.append(f'<position joint="knee{j}" kp="4000" kv="100"/>')  # PhysX's implicit PD drive
    return f"""
<mujoco model="ball_balance">
  <compiler angle="degree" inertiafromgeom="true" autolimits="true"/>
  <!-- the 0.01 s control step as 20 substeps: the hips' limits (see ball_balance_xml's docstring) -->
  <option timestep="0.0005" integrator="discrete" iterations="10" gravity="0 0 -9.81"/>
  <!-- MjData's arena: 1 MB a world, not the default 14 MB (see Cartpole's); the task uses under 30 KB -->
  <size memory="1M"/>
  <default>
    <!-- hard limits as PhysX's: as stiff as a 0.5 ms step resolves -->
    <joint solreflimit="0.0005 1" solimplimit="0.9999 0.9999"/>
    <!-- only the ball collides (with the tray, the legs and the ground): the pins replace the feet's contacts;
         its contacts as rigid as PhysX's (see ball_balance_xml's docstring) -->
    <geom contype="0" conaffinity="1" solref="0.001 1" solimp="0.99 0.999 0.001"/>
  </default>
  <worldbody>
    <geom name="ground" type="plane" size="10 10 0.1"/>
    <body name="tray" pos="0 0 0.559117">
      <freejoint/>
      <geom type="cylinder" size="0.5 0.01" density="100"/>{"".join(legs)}
    </body>
    <body name="ball" pos="0.2 0 2.0">
      <freejoint/>
      <geom type="sphere" size="0.1" density="200" contype="1"/>
    </body>
  </worldbody>
  <equality>{"".join(pins)}</equality>
  <actuator>{"".join(servos)}</actuator>
</mujoco>
"""


class BallBalance(BatchedTask):
    """IsaacGym's BallBalance: keep a ball, dropped toward the tray, near (0, 0, 0.7). The 3 actions move the knee
    targets by 0.2 rad x a (clamped to [-70, 90] deg); obs (24): knee angles and velocities, the ball's position and
    velocity, and the three force sensors on the tray / 20 as IsaacGym's code lays them out (F_x of each sensor, then
    tau_x, tau_y and tau_z of each), averaged over the step's substeps as PhysX's one step reads them; reward
    1 / (1 + distance) / (1 + ball speed); done when the ball is below 0.15 or at 499 steps. A world done at step k
    is reset before step k+1's action, which is dropped (the targets return to 0)."""

    xml, substeps, max_episode_length, obs_dim, action_dim, nconmax, njmax = ball_balance_xml(), 20, 500, 24, 3, 8, 64
    cpu_engine = "mujoco"  # 20 substeps of a closed loop: MuJoCo's C step ran 2.3-6.9x warp's CPU kernels
    recorded = ("qacc", "qvel", "xquat")  # each substep's: the sensors' readings are the step's mean of them
    versions = ("sensor 0's force and torques after the last substep, soft ball contacts",
                "IsaacGym's sensor layout, the step's mean, stiff ball contacts")
    sensors = torch.tensor([[0.4 * math.cos(t), 0.4 * math.sin(t), 0.0] for t in (0, 2 * math.pi / 3, 4 * math.pi / 3)])

    carried = BatchedTask.carried + ("targets",)  # the knees' position targets

    def __init__(self, num_envs, seed, device, engine="warp"):
        super().__init__(num_envs, seed, device, engine)
        tray = self.mj_model.body("tray").id
        self.tray_mass, self.tray_inertia = float(self.mj_model.body_mass[tray]), torch.tensor(
            self.mj_model.body_inertia[tray], dtype=torch.float32, device=self.device)
        self.gravity = torch.tensor(self.mj_model.opt.gravity, dtype=torch.float32, device=self.device)
        self.sensors, self.timestep = self.sensors.to(self.device), float(self.mj_model.opt.timestep)
        self.tray = tray
        # the state a reset writes: the tray level at rest, every joint at 0; the ball's columns are drawn each step
        self.reset_qpos = torch.tensor(self.mj_model.qpos0, dtype=self.qpos.dtype, device=self.device).repeat(
            num_envs, 1)
        self.reset_qvel = torch.zeros_like(self.qvel)
        self.goal = torch.tensor([0.0, 0.0, 0.7], device=self.device)
        self.targets = torch.zeros(num_envs, 3, device=self.device)

    def step(self, actions):
        u = torch.rand(self.num_envs, 4, device=self.device, generator=self.generator)
        radius, phi, z = 0.001 + 0.499 * u[:, 0], math.pi * (2 * u[:, 1] - 1), 1.0 + u[:, 2]
        inward = -(radius - 0.001) / 0.499 * 5.0 * u[:, 3]  # horizontal speed U(0, 5), scaled by the radius
        self.reset_qpos[:, 13:16] = torch.stack([radius * phi.cos(), radius * phi.sin(), z], 1)
        self.reset_qvel[:, 12:15] = torch.stack([inward * phi.cos(), inward * phi.sin(), torch.full_like(z, -5.0)], 1)
        resetting = self.reset_buf
        self.reset_worlds(resetting, self.reset_qpos, self.reset_qvel)
        self.targets = (self.targets + 0.2 * actions.clamp(-1.0, 1.0)).clamp(math.radians(-70), math.radians(90))
        self.targets.masked_fill_(resetting[:, None], 0.0)  # a reset world's action has no effect
        self.ctrl.copy_(self.targets.to(self.ctrl.dtype))
        self.simulate()
        self.progress += 1
        ball, ball_velocity = self.qpos[:, 13:16].float(), self.qvel[:, 12:15].float()
        distance = (ball - self.goal).norm(dim=1)
        reward = 1.0 / (1.0 + distance) / (1.0 + ball_velocity.norm(dim=1))
        done = (ball[:, 2] < 0.15) | (self.progress >= self.max_episode_length - 1)
        # IsaacGym's code views the sensors as (envs, 3, 6) and observes component 0 of every force (F_x thrice:
        # the same force), then the torques by axis: tau_x of sensors 0, 1, 2, their tau_y, their tau_z
        forces, torques = (self.sensor_readings() / 20.0).split(3, dim=2)
        # the knees: qpos 8, 10, 12 and qvel 7, 9, 11, as strided views (no index tensors)
        obs = torch.cat([self.qpos[:, 8:13:2].float(), self.qvel[:, 7:12:2].float(), ball, ball_velocity,
                         forces[..., 0], torques[..., 0], torques[..., 1], torques[..., 2]], 1)
        return self.end_step(obs, reward, done)

    def sensor_readings(self):
        """IsaacGym's three force sensors on the tray, (num_envs, 3 sensors, (F, tau_j)) in tray axes, the mean over
        the step's substeps (PhysX's reading is of its one 10 ms step; a 0.5 ms substep's alone is another, far
        noisier quantity): the wrench the legs and the ball put on the tray (the spec's safest choice: gravity
        excluded), from the tray's motion over each substep in the state the solver saw at its start (its pose from
        the kinematics, its velocity v+ - h a; the discrete integrator's qacc is (v+ - v) / h): F = m (a - g),
        tau = I alpha + w x I w about its centre (whose principal axes are the tray's), then each sensor's torque
        about its own point, tau_j = tau + F x s_j."""
        qacc, qvel, xquat = (self.substep_state[name].float() for name in self.recorded)
        rotation = self.rotation(xquat[:, :, self.tray])
        world_force = self.tray_mass * (qacc[..., :3] - self.gravity)
        force = torch.einsum("knji,knj->kni", rotation, world_force)  # into tray axes
        alpha = qacc[..., 3:6]  # a free joint's angular velocity and acceleration are in body axes
        omega = qvel[..., 3:6] - self.timestep * alpha
        torque = self.tray_inertia * alpha + torch.cross(omega, self.tray_inertia * omega, dim=-1)
        force, torque = force.mean(0), torque.mean(0)  # linear from here: the means are the readings'
        torques = torque[:, None] + torch.linalg.cross(force[:, None], self.sensors[None])  # (num_envs, 3, 3)
        return torch.cat([force[:, None].expand(-1, 3, -1), torques], 2)

    @staticmethod
    def rotation(xquat):
        """Rotation matrices (..., 3, 3) of quaternions (..., 4) as (w, x, y, z): every mujoco_warp has xquat
        (>= 4.1 has no xmat), and both engines compute the matrix alike here."""
        w, x, y, z = xquat.unbind(-1)
        return torch.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
                            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
                            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1).unflatten(
            -1, (3, 3))


TASKS = {"Cartpole": Cartpole, "BallBalance": BallBalance}


EXIT_INTERRUPTED = 75  # the exit status of a run stopped by SIGTERM/SIGINT after its checkpoint (EX_TEMPFAIL)
# the closing line's statistic
RECENT_RETURNS = "the mean return of the last {} episodes"
# the flags --resume lets change: they do not change the experiment
RESUMABLE_CHANGES = {"cuda", "engine", "torch_threads", "track", "wandb_project_name", "wandb_entity", "compile",
                     "runs_dir", "checkpoint_every", "resume", "stop_after", "save_model", "eval_episodes",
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


def check_args(args):
    """Refuse bad settings with a one-line message, before anything is built; --engine auto becomes the simulator
    that runs (and a resume that changes the simulator says so)."""
    if args.env_id not in TASKS:
        sys.exit(f"error: unknown task --env-id {args.env_id!r}; this script runs {' or '.join(TASKS)} (the other "
                 "scripts run gymnasium's ids)")
    if args.engine not in ("auto", "warp", "mujoco"):
        sys.exit(f"error: unknown --engine {args.engine!r}; choose auto, warp (mujoco_warp) or mujoco (MuJoCo's C "
                 "step)")
    on_gpu = args.cuda and torch.cuda.is_available()
    saved = load_file(checkpoint_file(args.resume) if args.resume else args.eval_model)["args"] if (
        args.resume or args.eval_model) else {}
    # the simulator the run so far stepped, on --resume (checkpoints from before --engine: warp); older ones say "auto"
    stepped = saved.get("engine", "warp") if args.resume else None
    trained = saved.get("env_id", args.env_id)  # the file's task (--eval-model may name another)
    versions, made = TASKS.get(trained, TASKS[args.env_id]).versions, saved.get("task_version", 1)
    if saved and made != len(versions):  # a policy trained on other inputs, or other physics
        sys.exit(f"error: {args.resume or args.eval_model} is of {trained} version {made} "
                 f"({versions[made - 1] if 0 < made <= len(versions) else 'unknown here'}); this script runs version "
                 f"{len(versions)} ({versions[-1]}): start a new run, or use the commit that wrote it")
    args.task_version = len(TASKS[args.env_id].versions)
    if args.engine == "mujoco" and on_gpu:
        sys.exit("error: --engine mujoco steps the worlds on the CPU; add --no-cuda, or use --engine warp on the GPU"
                 + (" (the run so far stepped mujoco, on the CPU)" if stepped == "mujoco" else ""))
    # the engine that runs, so that the hyperparameters, status.json and checkpoints name it rather than "auto"
    args.engine = simulator(args.env_id, args.engine, on_gpu)
    if stepped not in (None, args.engine):  # --engine given, or "auto" saved: a resume may switch, but says so
        print(f"resume: --engine {args.engine}, where the run so far stepped "
              f"{'--engine auto (which simulator is not recorded)' if stepped == 'auto' else stepped}", flush=True)
    if args.engine == "warp" and importlib.util.find_spec("mujoco_warp") is None:
        sys.exit(f"error: {args.env_id} on --engine warp (auto's choice on a GPU, and for Cartpole on the CPU) needs "
                 "mujoco-warp; fix: pip install \".[batched]\" (or pip install mujoco-warp), or --no-cuda --engine "
                 "mujoco (MuJoCo's C step on the CPU)")
    if args.engine == "warp":  # each mujoco-warp runs with its own minor of mujoco
        warp_version, minor = importlib.metadata.version("mujoco-warp"), ".".join(mujoco.__version__.split(".")[:2])
        if ".".join(warp_version.split(".")[:2]) != minor:
            sys.exit(f"error: mujoco-warp {warp_version} with mujoco {mujoco.__version__}: they run together only at "
                     f"the same minor version; fix: pip install \"mujoco-warp=={minor}.*\" (or --engine mujoco)")
    if args.dist not in DISTRIBUTIONS:
        sys.exit(f"error: unknown --dist {args.dist!r}; choose one of {', '.join(DISTRIBUTIONS)}")
    if args.rpo_alpha < 0:
        sys.exit(f"error: --rpo-alpha must be >= 0 (got {args.rpo_alpha}); 0 is PPO, the paper's default is 0.5")
    for name in ("num_envs", "num_steps", "num_minibatches", "update_epochs", "total_timesteps", "hidden"):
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
                 "(num_envs x num_steps); pick a divisor, e.g. 2 for 4096 x 16")
    args.minibatch_size = args.batch_size // args.num_minibatches
    args.num_iterations = args.total_timesteps // args.batch_size
    if args.num_iterations == 0:
        sys.exit(f"error: --total-timesteps {args.total_timesteps} is less than one rollout of {args.batch_size} "
                 "steps (num_envs x num_steps); raise it or lower --num-envs")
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
    `with run:`. --resume continues the checkpoint's folder on the same step axis, and its worlds where they were
    (their state is in the checkpoint: `snapshot`)."""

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

    def start(self, agent, optimizer, envs):
        """Training starts: SIGTERM and SIGINT are caught from now on; a resume puts back the agent, the optimizer
        and what `snapshot` takes (the worlds too: their reset then returns their last observations); a new run
        writes its first checkpoint (or exits in one line). Returns the global step."""
        self.agent, self.optimizer, self.envs = agent, optimizer, envs
        if threading.current_thread() is threading.main_thread():  # only the main thread may set handlers
            self.handlers = {s: signal.signal(s, self.on_signal) for s in (signal.SIGTERM, signal.SIGINT)}
        self.lr = self.args.learning_rate
        if self.checkpoint is not None:
            self.lr = restore_training(self.checkpoint, agent, optimizer.state, envs)
        self.state = snapshot(envs)  # what a checkpoint holds besides the agent and the optimizer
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
        self.state = snapshot(self.envs)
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
        if args.save_model:
            save_atomically({"args": vars(args), "obs_dim": self.envs.obs_dim, "action_dim": self.envs.action_dim,
                             "agent": agent.state_dict()},
                            os.path.join(self.dir, "model.pt"))
        device = next(agent.parameters()).device
        returns = self.evaluation(lambda: evaluate(agent, args, episodes, args.seed, device, self.stop)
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
        """Close the logs, so that all the run wrote is on disk, then put the signal handlers back."""
        if self.bar is not None:
            self.bar.close()
        if self.envs is not None:
            self.envs.close()
        self.writer.close()
        if self.args.track:
            import wandb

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


def snapshot(envs):
    """The state of every random-number generator and of the worlds (`BatchedTask.state`), for the checkpoints."""
    return {"rng": {"python": random.getstate(), "numpy": np.random.get_state(), "torch": torch.get_rng_state(),
                    "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_initialized() else None},
            "worlds": envs.state()}


def restore_training(checkpoint, agent, adam, envs):
    """Put the agent, Adam, alpha, the random-number generators and the worlds back as `checkpoint` has them (a
    checkpoint from before the worlds were kept: new episodes, their resets drawn from (seed, iteration)); returns
    its learning rate."""
    if "worlds" in checkpoint:
        envs.load_state(checkpoint["worlds"])
    agent.load_state_dict(checkpoint["agent"])
    for name, value in checkpoint["adam"].items():
        adam[name].copy_(value)
    agent.rpo_alpha = checkpoint["rpo_alpha"]
    rng = checkpoint["rng"]
    random.setstate(rng["python"])
    np.random.set_state(rng["numpy"])
    torch.set_rng_state(rng["torch"])
    if rng["cuda"] is not None and torch.cuda.is_initialized():
        torch.cuda.set_rng_state_all(rng["cuda"])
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


def check_rollout(agent, b_obs, b_dist, b_actions):
    """After a rollout, before its update: stop the run in one line if the update cannot score what the rollout
    sampled: the Agent's methods agreeing on the rollout's states (`check_agent`, on 2,048 spread over them), and
    every log-probability finite (in float32 a tanh rounds to 1 from about 9 on, say). The rollout samples get_dist
    in torch."""
    check_agent(agent, b_obs[::max(1, len(b_obs) // 2048)])
    not_finite = int((~torch.isfinite(b_dist.log_prob(b_actions).sum(1))).sum())
    if not_finite:
        sys.exit(f"error: {not_finite} of the rollout's {len(b_actions)} actions have no finite log-probability "
                 "under get_dist (a tanh that rounds to 1 in float32, say): the update cannot score them; keep what "
                 "get_dist samples inside what its log_prob can score (clamp a squashed action inside (-1, 1))")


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


def evaluate(agent, args, episodes, seed, device, stop=()):
    """Returns of `episodes` episodes of the mean action, one per world of a new batch reset from `seed`."""
    envs = make_envs(args.env_id, episodes, seed, device, args.engine)
    obs, returns = envs.reset(), torch.zeros(episodes, device=device)  # the first step resets every world
    finished = torch.zeros(episodes, dtype=torch.bool, device=device)
    while not finished.all() and not stop:
        with torch.inference_mode():
            obs, _, done, (episode_return, _) = envs.step(deterministic_action(agent.get_dist(obs)))
        returns = torch.where(done & ~finished, episode_return, returns)
        finished |= done
    return returns.tolist() if not stop else []


def evaluate_saved(args):
    """--eval-model: evaluate a saved model.pt for --eval-episodes (default 10) and print the returns."""
    saved = load_file(args.eval_model)
    device = torch.device("cuda" if torch.cuda.is_available() and args.cuda else "cpu")
    agent = Agent(saved["obs_dim"], saved["action_dim"], args.dist, args.rpo_alpha, args.hidden).to(device)
    with exit_on(RuntimeError, lambda e: f"cannot evaluate {args.eval_model} on {args.env_id} ({e}); is it the task "
                                         "it was trained on?"):
        agent.load_state_dict(saved["agent"])
        returns = evaluate(agent, args, args.eval_episodes or 10, args.seed, device)
    print(f"eval {args.eval_model} on {args.env_id}, seed {args.seed}: mean return {np.mean(returns):.3f} "
          f"over {len(returns)} episodes: {' '.join(f'{r:.3f}' for r in returns)}", flush=True)
    return returns


if __name__ == "__main__":
    args = parse_args()
    with exit_on(FloatingPointError, str):
        evaluate_saved(args) if args.eval_model else train(args)
