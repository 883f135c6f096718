"""PPO with an entropy bonus, swept over coefficients (paper section 4.3, figures 2, 12, 13).

This file is `ppo_continuous.py` whose entry point trains one run per coefficient of `--ent-coefs`
(default the paper's six: 0.0, 0.01, 0.05, 0.5, 1.0, 10.0), one after another in this process. Each
run is seeded afresh, so it equals a run with that `--ent-coef` alone, and has its own TensorBoard
run, whose `exp_name` carries the coefficient (`ppo_entropy_sweep_ent0.05`). A run that fails (a
non-finite loss, say) is reported and the sweep goes on; the exit status is non-zero if any failed.
`--ent-coefs 0.0` is exactly `ppo_continuous.py`. The changes are marked `# entropy sweep:`.

Logged losses (`losses/*`) are means over every minibatch of the iteration, not the last
minibatch's. `losses/entropy` is the policy's entropy summed over action dimensions; for Normal,
Laplace and Gumbel it depends only on the learned scale.
"""

import dataclasses
import glob
import os
import random
import shutil
import signal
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
from torch.distributions import Gumbel, Laplace, Normal

DISTRIBUTIONS = {"normal": Normal, "laplace": Laplace, "gumbel": Gumbel}
EXIT_INTERRUPTED = 75  # the exit status of a run stopped by SIGTERM/SIGINT after its checkpoint (EX_TEMPFAIL)
# what torch.load(weights_only=True) may build beyond tensors and plain values: numpy's arrays, scalars and dtypes
# (checkpoints and models hold nothing else; a file that asks for more is refused, its code never run)
NUMPY_GLOBALS = [np.ndarray, np.dtype, np.ndarray.__reduce__(np.zeros(1))[0], np.float64(0).__reduce__()[0],
                 *{type(np.dtype(code)) for code in np.typecodes["AllFloat"] + np.typecodes["AllInteger"] + "?"}]
# the flags --resume lets change: they do not change the experiment
RESUMABLE_CHANGES = {"cuda", "track", "wandb_project_name", "wandb_entity", "capture_video", "compile", "runs_dir",
                     "checkpoint_every", "resume", "save_model", "eval_episodes", "eval_model"}


@dataclass
class Args:
    exp_name: str = os.path.basename(__file__)[: -len(".py")]
    """the name of this experiment"""
    seed: int = 1
    """seed of the experiment"""
    torch_deterministic: bool = True
    """if toggled, `torch.backends.cudnn.deterministic=True`"""
    cuda: bool = True
    """if toggled, cuda is used when available (CPU otherwise)"""
    track: bool = False
    """if toggled, this experiment is tracked with Weights and Biases"""
    wandb_project_name: str = "rpo"
    """the wandb project name"""
    wandb_entity: Optional[str] = None
    """the entity (team) of the wandb project"""
    capture_video: bool = False
    """whether to capture videos of the agent (env 0) into the run folder's `videos/`"""
    compile: bool = False
    """if toggled, the whole minibatch step (loss, gradient, clipping, Adam) is one `torch.compile` graph (needs a C++ compiler; seconds to compile, then a faster update)"""
    runs_dir: str = "runs"
    """the folder in which the run's folder `<env>__<exp_name>__<seed>__<unix time>` is made"""
    checkpoint_every: int = 10
    """write the run folder's `checkpoint.pt` every this many iterations (0: only at start, end, SIGTERM/SIGINT)"""
    resume: Optional[str] = None
    """continue the run of this checkpoint or run folder, in its folder (experiment flags may not change)"""
    save_model: bool = False
    """save the trained agent, its observation-normalization statistics and args in the run folder's `model.pt`"""
    eval_episodes: Optional[int] = None
    """episodes evaluated at the end, mean action, frozen normalization (default 10 with --save-model, else 0)"""
    eval_model: Optional[str] = None
    """evaluate this saved `model.pt` for --eval-episodes (default 10) and exit; its args are the defaults"""

    # Algorithm specific arguments (paper, Table 2)
    env_id: str = "HalfCheetah-v4"
    """the id of the environment"""
    total_timesteps: int = 1000000
    """total timesteps of the experiments"""
    learning_rate: float = 3e-4
    """the learning rate of the optimizer"""
    num_envs: int = 1
    """the number of parallel game environments"""
    num_steps: int = 2048
    """the number of steps to run in each environment per policy rollout"""
    anneal_lr: bool = True
    """toggle learning rate annealing for policy and value networks"""
    gamma: float = 0.99
    """the discount factor gamma"""
    gae_lambda: float = 0.95
    """the lambda for the general advantage estimation"""
    num_minibatches: int = 32
    """the number of mini-batches"""
    update_epochs: int = 10
    """the K epochs to update the policy"""
    norm_adv: bool = True
    """toggles advantages normalization"""
    clip_coef: float = 0.2
    """the surrogate clipping coefficient"""
    clip_vloss: bool = True
    """toggles whether or not to use a clipped loss for the value function, as per the paper"""
    ent_coef: float = 0.0
    """coefficient of the entropy (of one run; the sweep sets it from `ent_coefs`)"""
    ent_coefs: tuple[float, ...] = (0.0, 0.01, 0.05, 0.5, 1.0, 10.0)  # entropy sweep: the paper's coefficients
    """the entropy coefficients to sweep, one run each"""
    vf_coef: float = 0.5
    """coefficient of the value function"""
    max_grad_norm: float = 0.5
    """the maximum norm for the gradient clipping"""
    target_kl: Optional[float] = None
    """the target KL divergence threshold"""
    dist: str = "normal"
    """the action distribution: normal, laplace or gumbel"""
    rpo_alpha: float = 0.0
    """RPO: the mean is shifted by z ~ U(-rpo_alpha, rpo_alpha) in the update; 0 is PPO"""
    bootstrap_truncated: bool = False
    """bootstrap from the value of the final observation at a truncation (default: treat it as a termination, as the paper did)"""

    # to be filled in runtime (not flags)
    batch_size: tyro.conf.Suppress[int] = 0
    """the batch size (computed in runtime)"""
    minibatch_size: tyro.conf.Suppress[int] = 0
    """the mini-batch size (computed in runtime)"""
    num_iterations: tyro.conf.Suppress[int] = 0
    """the number of iterations (computed in runtime)"""


def check_args(args):
    """Refuse bad settings with a one-line message, before anything is built."""
    if args.dist not in DISTRIBUTIONS:
        sys.exit(f"error: unknown --dist {args.dist!r}; choose one of {', '.join(DISTRIBUTIONS)}")
    if args.rpo_alpha < 0:
        sys.exit(f"error: --rpo-alpha must be >= 0 (got {args.rpo_alpha}); 0 is PPO, the paper's default is 0.5")
    if args.compile and not (os.environ.get("CXX") or any(map(shutil.which, ("g++", "clang++", "c++", "cl")))):
        sys.exit("error: --compile needs a C++ compiler (torch.compile builds C++ on the CPU): install g++ or "
                 "clang++ (or name one in CXX), or drop --compile")
    for name in ("num_envs", "num_steps", "num_minibatches", "update_epochs", "total_timesteps"):
        if getattr(args, name) < 1:
            sys.exit(f"error: --{name.replace('_', '-')} must be >= 1 (got {getattr(args, name)})")
    args.batch_size = args.num_envs * args.num_steps
    if args.batch_size % args.num_minibatches:
        sys.exit(
            f"error: --num-minibatches {args.num_minibatches} does not divide the batch of "
            f"{args.batch_size} (num_envs x num_steps); pick a divisor, e.g. 32 for 2048"
        )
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
        defaults = Args(**{**{k: v for k, v in saved.items() if k in names},
                           "resume": args.resume, "eval_model": args.eval_model})
        args = tyro.cli(Args, default=defaults)
        experiment = sorted(names - RESUMABLE_CHANGES) if args.resume else []
        changed = [n for n in experiment if getattr(args, n) != getattr(defaults, n)]
        if changed:
            sys.exit(f"error: --resume cannot change {', '.join('--' + n.replace('_', '-') for n in changed)} "
                     f"(the run has {', '.join(f'{n}={getattr(defaults, n)!r}' for n in changed)}); "
                     "drop the flag, or start a new run")
    return check_args(args)


class MinitaurEnv(gym.Env):
    """pybullet's MinitaurBulletEnv (paper, figure 9) as a gymnasium.Env. It ships only in pybullet's
    old-gym `pybullet_envs`, whose __init__ registers with old gym: its module is loaded alone, with
    stand-ins for `gym` and `pkg_resources` in sys.modules only while it loads."""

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
        with warnings.catch_warnings():  # its float64 bounds for float32 Boxes: gymnasium warns, harmlessly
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


def import_env_family(env_id):
    """Gymnasium 1.x loads no plugins: import the package that registers `env_id`, if it needs one."""
    if env_id == "MinitaurBulletEnv-v0":  # the original's episode limit, as truncation
        gym.register(env_id, entry_point=MinitaurEnv, max_episode_steps=1000)
        return
    if env_id.startswith("dm_control/"):
        os.environ.setdefault("MUJOCO_GL", "egl")  # headless rendering; some tasks abort without it
        module, pip_name = "shimmy", "shimmy[dm-control]"
    elif "Bullet" in env_id:
        module, pip_name = "pybullet_envs_gymnasium", "pybullet-envs-gymnasium"
    else:
        return
    try:
        __import__(module)
    except ImportError as e:
        sys.exit(f"error: {env_id} needs {module} ({e}); fix: pip install {pip_name}")


def make_env(env_id, idx, capture_video, video_dir, gamma):
    def thunk():
        if capture_video and idx == 0:
            os.environ.setdefault("MUJOCO_GL", "egl")  # headless rendering for MuJoCo and DeepMind Control
            env = gym.make(env_id, render_mode="rgb_array")
            env = gym.wrappers.RecordVideo(env, video_dir)
        else:
            env = gym.make(env_id)
        if not isinstance(env.action_space, gym.spaces.Box):
            raise ValueError(
                f"{env_id} has a {type(env.action_space).__name__} action space; "
                "these scripts need a continuous (Box) one"
            )
        env = gym.wrappers.FlattenObservation(env)  # DeepMind Control observations are dicts
        env = gym.wrappers.RecordEpisodeStatistics(env)  # before any reward change: raw returns
        env = gym.wrappers.ClipAction(env)
        env = gym.wrappers.NormalizeObservation(env)  # also casts observations to float32
        env = gym.wrappers.TransformObservation(env, lambda obs: np.clip(obs, -10, 10), env.observation_space)
        env = gym.wrappers.NormalizeReward(env, gamma=gamma)
        env = gym.wrappers.TransformReward(env, lambda reward: np.clip(reward, -10, 10))
        return env

    return thunk


def make_envs(args, video_dir):
    """The vector env, or a one-line exit naming what is wrong with the id."""
    import_env_family(args.env_id)
    try:
        # SAME_STEP autoreset: every step returned is a real transition; the final observation of an
        # episode is in infos["final_obs"] (the default NEXT_STEP mode inserts a reset step instead).
        return gym.vector.SyncVectorEnv(
            [make_env(args.env_id, i, args.capture_video, video_dir, args.gamma) for i in range(args.num_envs)],
            autoreset_mode=gym.vector.AutoresetMode.SAME_STEP,
        )
    except gym.error.DependencyNotInstalled as e:
        sys.exit(f"error: {args.env_id}: {e}".replace("\n", " "))
    except gym.error.Error as e:
        sys.exit(f"error: unknown env id {args.env_id!r}: {e}; see the README's environment list".replace("\n", " "))
    except ValueError as e:
        sys.exit(f"error: {e}")


def layer_init(layer, std=np.sqrt(2), bias_const=0.0):
    torch.nn.init.orthogonal_(layer.weight, std)
    torch.nn.init.constant_(layer.bias, bias_const)
    return layer


class Agent(nn.Module):
    def __init__(self, obs_dim, action_dim, dist="normal", rpo_alpha=0.0):
        super().__init__()
        self.dist = DISTRIBUTIONS[dist]
        self.rpo_alpha = rpo_alpha
        self.critic = nn.Sequential(
            layer_init(nn.Linear(obs_dim, 64)),
            nn.Tanh(),
            layer_init(nn.Linear(64, 64)),
            nn.Tanh(),
            layer_init(nn.Linear(64, 1), std=1.0),
        )
        self.actor_mean = nn.Sequential(
            layer_init(nn.Linear(obs_dim, 64)),
            nn.Tanh(),
            layer_init(nn.Linear(64, 64)),
            nn.Tanh(),
            layer_init(nn.Linear(64, action_dim), std=0.01),
        )
        self.actor_logstd = nn.Parameter(torch.zeros(1, action_dim))

    def get_value(self, x):
        return self.critic(x)

    def get_dist(self, x, perturb=False):
        """The action distribution at x; with `perturb`, RPO's: location + z, z ~ U(-alpha, alpha)."""
        loc = self.actor_mean(x)
        if perturb and self.rpo_alpha > 0:  # a fresh z per sample and dimension, on the agent's device
            # alpha scales a U(-1, 1) draw (rather than being its bound) so that torch.compile can keep it a variable
            loc = loc + torch.empty_like(loc).uniform_(-1.0, 1.0) * self.rpo_alpha
        # validate_args=False: no argument checks on the hot path
        return self.dist(loc, self.actor_logstd.exp().expand_as(loc), validate_args=False)

    def get_action(self, x, noise):
        """Action of the unperturbed policy. Normal, Laplace and Gumbel are location-scale families,
        so loc + scale * (a standard sample) is a sample: the rollout draws all its noise at once."""
        return self.actor_mean(x) + self.actor_logstd.exp() * noise

    def numpy_policy(self):
        """`get_action` as a numpy function of the current weights, for the rollout: it is called once
        per env step on one observation, where torch's per-call overhead costs more than the MLP."""
        layers = [(m.weight.detach().cpu().numpy().T, m.bias.detach().cpu().numpy())
                  for m in self.actor_mean if isinstance(m, nn.Linear)]
        scale = self.actor_logstd.detach().exp().cpu().numpy()

        def act(x, noise):
            for w, b in layers[:-1]:
                x = np.tanh(x @ w + b)
            return x @ layers[-1][0] + layers[-1][1] + scale * noise

        return act

    def get_action_and_value(self, x, action=None):
        """Without `action` (rollout): sample the unperturbed policy. With it (update): RPO perturbs."""
        probs = self.get_dist(x, perturb=action is not None)
        if action is None:
            action = probs.sample()
        return action, probs.log_prob(action).sum(1), probs.entropy().sum(1), self.critic(x)


def flatten_parameters(module):
    """Move every parameter into one contiguous tensor and return it. The module's parameters become
    views into it, so the forward pass is unchanged, and gradient clipping and Adam (elementwise) touch
    one tensor instead of one per layer: the same update up to float rounding, at less per-call overhead."""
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
    """Adam's state for one flat parameter tensor: its step count (float64, so that the bias corrections
    are computed as torch.optim.Adam computes them, in double) and two moment estimates."""
    return {"step": torch.zeros((), dtype=torch.float64, device=flat_params.device),
            "exp_avg": torch.zeros_like(flat_params), "exp_avg_sq": torch.zeros_like(flat_params)}


def adam_step(flat_params, grad, adam, lr, betas=(0.9, 0.999), eps=1e-5):
    """torch.optim.Adam's update of `flat_params` in place (eps 1e-5: CleanRL's), written out so that
    --compile puts the whole minibatch step, loss to parameters, in one graph."""
    adam["step"] += 1
    adam["exp_avg"].lerp_(grad, 1 - betas[0])
    adam["exp_avg_sq"].mul_(betas[1]).addcmul_(grad, grad, value=1 - betas[1])
    denom = (adam["exp_avg_sq"].sqrt() / (1 - betas[1] ** adam["step"]).sqrt()).add_(eps)
    flat_params.sub_(adam["exp_avg"] / denom * (lr / (1 - betas[0] ** adam["step"])))


def compute_gae(rewards, values, terminations, truncations, final_values, next_value, gamma, gae_lambda,
                bootstrap_truncated=False):
    """Generalized advantage estimation over a rollout of shape (num_steps, num_envs).

    Step t's successor value is values[t + 1] (next_value after the last step), unless step t ended
    its episode: then 0 after a termination, and after a truncation 0 too (the paper's implementation)
    or, with `bootstrap_truncated`, final_values[t], the value of the episode's final observation.
    Returns (advantages, returns).
    """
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


def explained_variance(y_pred, y_true):
    var_y = np.var(y_true)
    return np.nan if var_y == 0 else 1 - np.var(y_true - y_pred) / var_y


def make_writer(args, run_dir, purge_step=None):
    """The TensorBoard writer, or a one-line exit when the run folder cannot be written. On a resume,
    `purge_step` hides the points a stopped run logged after its checkpoint (TensorBoard's purge)."""
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError as e:
        sys.exit(f"error: logging needs tensorboard ({e}); fix: pip install tensorboard")
    try:
        writer = SummaryWriter(run_dir, flush_secs=10, purge_step=purge_step)
        if purge_step is None:
            writer.add_text(
                "hyperparameters",
                "|param|value|\n|-|-|\n%s" % ("\n".join([f"|{key}|{value}|" for key, value in vars(args).items()])),
            )
        writer.flush()
    except OSError as e:
        sys.exit(f"error: cannot write the run folder {run_dir} ({e}); run from a writable directory or pick one "
                 "with --runs-dir")
    return writer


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


def checkpoint_file(path):
    """A checkpoint's file: `path` itself, or a run folder's `checkpoint.pt`."""
    return os.path.join(path, "checkpoint.pt") if os.path.isdir(path) else path


def load_file(path):
    """A checkpoint or saved model, built from tensors, numpy arrays and plain values only (a file that holds
    anything else is refused: unpickling it could run code), or a one-line exit."""
    try:
        with torch.serialization.safe_globals(NUMPY_GLOBALS):
            return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:
        text = str(e)
        if "Weights only load failed" in text:  # the file asks to build something else: its last line says what
            reason = text.split("Check the documentation")[0].strip().splitlines()[-1].split(". Please use")[0]
            reason = reason.replace("WeightsUnpickler error:", "").strip().rstrip(".")
            sys.exit(f"error: refusing {path}: it holds more than tensors, arrays and plain values ({reason}), and "
                     "loading it could run code; give a checkpoint.pt or model.pt that these scripts wrote")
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


def normalizers(envs):
    """The (NormalizeObservation, NormalizeReward) wrappers of each environment in `envs` (a list)."""
    found = []
    for env in envs:
        chain = []
        while isinstance(env, gym.Wrapper):
            chain.append(env)
            env = env.env
        found.append(tuple(next(w for w in chain if isinstance(w, kind))
                           for kind in (gym.wrappers.NormalizeObservation, gym.wrappers.NormalizeReward)))
    return found


def snapshot(envs, generators):
    """Copies of what changes outside the agent and optimizer during a rollout: the normalization statistics
    and every random-number generator's state (`generators`: the script's own ones, by name). Environments'
    own generators are not kept: a resumed run starts new episodes, reset with a seed of (seed, iteration)."""
    stats = [((o.obs_rms.mean.copy(), o.obs_rms.var.copy(), o.obs_rms.count),
              (r.return_rms.mean.copy(), r.return_rms.var.copy(), r.return_rms.count, r.discounted_reward.copy()))
             for o, r in normalizers(envs.envs)]
    rng = {"python": random.getstate(), "numpy": np.random.get_state(), "torch": torch.get_rng_state(),
           "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_initialized() else None}  # CPU runs: no CUDA
    for name, generator in generators.items():
        is_torch = isinstance(generator, torch.Generator)
        rng[name] = generator.get_state() if is_torch else dict(generator.bit_generator.state)
    return {"normalization": stats, "rng": rng}


def restore(state, envs, generators):
    """Put back what `snapshot` took."""
    for (o, r), (obs_stats, reward_stats) in zip(normalizers(envs.envs), state["normalization"]):
        o.obs_rms.mean, o.obs_rms.var, o.obs_rms.count = obs_stats
        r.return_rms.mean, r.return_rms.var, r.return_rms.count, r.discounted_reward = reward_stats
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


def evaluate(agent, obs_stats, args, episodes, seed, device, stop=()):
    """Raw returns of `episodes` episodes of the mean action, on a new env of the same chain whose observation
    normalization is frozen at `obs_stats` (mean, var, count), reset with `seed` once; fewer once `stop` is set."""
    env = make_env(args.env_id, 0, False, None, args.gamma)()
    obs_norm = normalizers([env])[0][0]
    obs_norm.update_running_mean = False
    obs_norm.obs_rms.mean, obs_norm.obs_rms.var, obs_norm.obs_rms.count = obs_stats
    returns = []
    obs, _ = env.reset(seed=seed)
    while len(returns) < episodes and not stop:
        with torch.inference_mode():
            action = agent.get_dist(torch.as_tensor(obs[None], device=device)).mean[0].cpu().numpy()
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
    try:
        returns = evaluate(agent, saved["obs_rms"], args, args.eval_episodes or 10, args.seed, device)
    except (gym.error.Error, RuntimeError, ValueError) as e:
        sys.exit(f"error: cannot evaluate {args.eval_model} on {args.env_id} ({e}); is it the env it was trained on?")
    print(f"eval {args.eval_model} on {args.env_id}, seed {args.seed}: mean return {np.mean(returns):.3f} "
          f"over {len(returns)} episodes: {' '.join(f'{r:.3f}' for r in returns)}", flush=True)
    return returns


def progress_bar(args, global_step):
    """tqdm's bar when stderr is a terminal and tqdm is installed; else None (report_progress prints lines)."""
    if not sys.stderr.isatty():
        return None
    try:
        from tqdm import tqdm
    except ImportError:
        return None
    return tqdm(total=args.num_iterations * args.batch_size, initial=global_step, unit="step", unit_scale=True,
                dynamic_ncols=True)


def report_progress(bar, args, iteration, global_step, sps, recent_returns, start_time, start_iteration):
    """The bar's step, steps/s and recent return; without a bar, a status line every 10 iterations and at the end."""
    recent = f"{np.mean(recent_returns):.1f}" if recent_returns else "-"
    if bar is not None:
        bar.update(global_step - bar.n)
        bar.set_postfix_str(f"SPS={sps} return={recent}", refresh=False)
    elif iteration % 10 == 0 or iteration == args.num_iterations:
        left = (time.time() - start_time) / (iteration - start_iteration + 1) * (args.num_iterations - iteration)
        print(f"iteration {iteration}/{args.num_iterations} global_step={global_step} SPS={sps} "
              f"return(last 10)={recent} left={left / 60:.1f} min", flush=True)


def train(args):
    """One training run of `args` (checked by `check_args`), or the rest of the run of `args.resume`;
    returns its run folder's name."""
    checkpoint = load_file(checkpoint_file(args.resume)) if args.resume else None
    if checkpoint is not None:  # the same folder, the same step axis
        run_dir = os.path.dirname(os.path.abspath(checkpoint_file(args.resume)))
        if checkpoint.get("finished", checkpoint["iteration"] >= args.num_iterations):  # older files: no "finished"
            print(f"run {run_dir} is finished (global step {checkpoint['global_step']}): nothing to resume", flush=True)
            return os.path.basename(run_dir)
    else:
        run_name = f"{args.env_id.replace('/', '-')}__{args.exp_name}__{args.seed}__{int(time.time())}"
        run_dir = os.path.join(args.runs_dir, run_name)
    run_name = os.path.basename(run_dir)

    # TRY NOT TO MODIFY: seeding
    random.seed(args.seed)
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)
    torch.backends.cudnn.deterministic = args.torch_deterministic
    # the networks are small: one intra-op thread is fastest and never fights another process
    torch.set_num_threads(1)
    device = torch.device("cuda" if torch.cuda.is_available() and args.cuda else "cpu")

    video_dir = os.path.join(run_dir, "videos", f"from_step_{checkpoint['global_step']}" if checkpoint else "")
    envs = make_envs(args, video_dir)
    if args.track:  # before the writer, so that wandb mirrors its TensorBoard events
        try:
            import wandb
        except ImportError as e:
            sys.exit(f"error: --track needs wandb ({e}); fix: pip install wandb")
        wandb.init(project=args.wandb_project_name, entity=args.wandb_entity, sync_tensorboard=True,
                   config=vars(args), name=run_name, save_code=True)
    writer = make_writer(args, run_dir, checkpoint["global_step"] + 1 if checkpoint else None)

    obs_dim = int(np.prod(envs.single_observation_space.shape))
    action_dim = int(np.prod(envs.single_action_space.shape))
    action_dtype = envs.single_action_space.dtype
    agent = Agent(obs_dim, action_dim, args.dist, args.rpo_alpha).to(device)
    flat_params = flatten_parameters(agent)
    params = list(agent.parameters())
    adam = adam_state(flat_params)
    lr_now = args.learning_rate

    def update_step(minibatch, lr):
        """One minibatch: the PPO loss's gradient, its norm clipped, an Adam step (what loss.backward(),
        clip_grad_norm_ and torch.optim.Adam do, up to float rounding). Returns the loss terms and log-ratios."""
        loss, losses, logratio = ppo_loss(agent, *minibatch, args)
        grad = torch.cat([g.view(-1) for g in torch.autograd.grad(loss, params)])
        with torch.no_grad():
            adam_step(flat_params, clip_grad_norm(grad, args.max_grad_norm), adam, lr)
        return losses, logratio

    if args.compile:  # the whole minibatch step as one compiled graph
        torch._dynamo.reset()  # this run's closure replaces an earlier run's (the entropy sweep runs several)
        if hasattr(torch._dynamo.config, "trace_autograd_ops"):  # newer torch: autograd.grad inside the graph
            torch._dynamo.config.trace_autograd_ops = True
        torch._dynamo.config.specialize_float = False  # floats (lr, an annealed rpo_alpha) as inputs: no recompile
        torch._inductor.config.fallback_random = True  # RPO's z from torch's own generator, as in eager
        update_step = torch.compile(update_step)
    noise_dist = agent.dist(torch.zeros(action_dim, device=device), torch.ones(action_dim, device=device),
                            validate_args=False)
    generators = {}  # random-number generators of the script's own, for the checkpoints

    # Rollout storage, on the host: the env loop writes numpy, the update reads it as tensors without copies
    obs = np.zeros((args.num_steps, args.num_envs, obs_dim), dtype=np.float32)
    actions = np.zeros((args.num_steps, args.num_envs, action_dim), dtype=np.float32)
    rewards = np.zeros((args.num_steps, args.num_envs), dtype=np.float32)
    terminations = np.zeros((args.num_steps, args.num_envs), dtype=bool)
    truncations = np.zeros((args.num_steps, args.num_envs), dtype=bool)
    final_values = np.zeros((args.num_steps, args.num_envs), dtype=np.float32)

    # Checkpoints: the state between two iterations, `snapshot` taken when the agent last changed
    checkpoint_path = os.path.join(run_dir, "checkpoint.pt")

    def write_checkpoint(iteration, global_step, state, at_start=False, finished=False):
        try:
            save_atomically({"args": vars(args), "iteration": iteration, "global_step": global_step,
                             "finished": finished, "learning_rate": lr_now, "rpo_alpha": agent.rpo_alpha,
                             "agent": agent.state_dict(), "adam": adam, **state},
                            checkpoint_path)
            return iteration
        except Exception as e:
            if at_start:  # a full disk, say: before any training
                sys.exit(f"error: cannot write the checkpoint {checkpoint_path} ({e}); free space or pick --runs-dir")
            print(f"warning: checkpoint of iteration {iteration} not written ({type(e).__name__}: {e}); training "
                  f"goes on, the last one written is of iteration {last_checkpoint}", file=sys.stderr, flush=True)
            return last_checkpoint

    stop = []  # SIGTERM / SIGINT: finish the step, write the checkpoint, exit with EXIT_INTERRUPTED

    def on_signal(signum, frame):
        if stop:  # a second one (a hung env step, say): stop now; the last checkpoint written stays as it is
            os.write(2, f"second signal {signum}: stopping at once, the last checkpoint is kept\n".encode())
            raise SystemExit(128 + signum)
        stop.append(signum)

    handlers = {}
    if threading.current_thread() is threading.main_thread():
        handlers = {s: signal.signal(s, on_signal) for s in (signal.SIGTERM, signal.SIGINT)}

    # TRY NOT TO MODIFY: start the game
    global_step, start_iteration = (checkpoint["global_step"], checkpoint["iteration"] + 1) if checkpoint else (0, 1)
    if checkpoint is not None:  # before the reset: its observations are normalized with the saved statistics
        agent.load_state_dict(checkpoint["agent"])
        for name, value in checkpoint["adam"].items():
            adam[name].copy_(value)
        restore(checkpoint, envs, generators)
        lr_now, agent.rpo_alpha = checkpoint["learning_rate"], checkpoint["rpo_alpha"]
    state = snapshot(envs, generators)
    # a resumed run starts new episodes (simulators' states are not in checkpoints), seeded by (seed, iteration)
    resumed_seed = int(np.random.SeedSequence([args.seed, start_iteration]).generate_state(1)[0])
    next_obs, _ = envs.reset(seed=resumed_seed if checkpoint else args.seed)
    last_checkpoint = checkpoint["iteration"] if checkpoint else write_checkpoint(0, 0, state, at_start=True)
    start_time, start_step = time.time(), global_step
    recent_returns = deque(maxlen=10)
    progress = progress_bar(args, global_step)
    try:
        for iteration in range(start_iteration, args.num_iterations + 1):
            iteration_start_step = global_step
            # Annealing the rate if instructed to do so.
            frac = 1.0 - (iteration - 1.0) / args.num_iterations
            lr_now = frac * args.learning_rate if args.anneal_lr else args.learning_rate

            with torch.inference_mode():
                noise = noise_dist.sample((args.num_steps, args.num_envs)).cpu().numpy()
                policy = agent.numpy_policy()
                for step in range(args.num_steps):
                    global_step += args.num_envs
                    obs[step] = next_obs
                    actions[step] = policy(obs[step], noise[step])
                    next_obs, reward, terminations[step], truncations[step], infos = envs.step(
                        actions[step].astype(action_dtype, copy=False))
                    rewards[step] = reward
                    if "final_info" in infos:
                        final = infos["final_info"]
                        if "episode" in final:
                            for i in np.flatnonzero(final["_episode"]):
                                writer.add_scalar("charts/episodic_return", final["episode"]["r"][i], global_step)
                                writer.add_scalar("charts/episodic_length", final["episode"]["l"][i], global_step)
                                recent_returns.append(final["episode"]["r"][i])
                        if args.bootstrap_truncated and truncations[step].any():
                            ended = np.flatnonzero(truncations[step])
                            final_obs = np.stack(infos["final_obs"][ended]).astype(np.float32)
                            final_values[step, ended] = (
                                agent.get_value(torch.from_numpy(final_obs).to(device)).view(-1).cpu().numpy())
                    if stop:
                        break
            if stop:  # the agent is as it was before this rollout: checkpoint the state of then
                last_checkpoint = write_checkpoint(iteration - 1, iteration_start_step, state)
                break

            # The policy did not change during the rollout: log-probabilities and values in one batch
            b_obs = torch.from_numpy(obs.reshape(-1, obs_dim)).to(device)
            b_actions = torch.from_numpy(actions.reshape(-1, action_dim)).to(device)
            with torch.no_grad():
                b_logprobs = agent.get_dist(b_obs).log_prob(b_actions).sum(1)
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
            for epoch in range(args.update_epochs):
                # one gather per epoch; the minibatches are then contiguous slices
                b_inds = torch.randperm(args.batch_size, device=device)
                batch = [t[b_inds] for t in (b_obs, b_actions, b_logprobs, b_advantages, b_returns, b_values)]
                for start in range(0, args.batch_size, args.minibatch_size):
                    minibatch = [t[start:start + args.minibatch_size] for t in batch]
                    losses, logratio = update_step(minibatch, lr_now)
                    mb_losses.append(losses)
                    mb_logratios.append(logratio)
                # CleanRL's early stop: the last minibatch's approx_kl
                if args.target_kl is not None and ratio_stats(logratio, args.clip_coef)[1] > args.target_kl:
                    break

            # the iteration's means over its minibatches, and whether the parameters are finite, with one host sync
            value_loss, policy_loss, entropy, finite_params = torch.cat(
                [torch.stack(mb_losses).mean(0), flat_params.isfinite().all().view(1)]).tolist()
            # minibatches are equal in size: the mean of their means is the mean over all their samples
            old_approx_kl, approx_kl, clipfrac = torch.stack(
                ratio_stats(torch.cat(mb_logratios), args.clip_coef)).tolist()
            if not (finite_params and np.isfinite([value_loss, policy_loss, entropy]).all()):
                raise FloatingPointError(
                    f"non-finite loss or parameters at iteration {iteration} (global step {global_step}): value "
                    f"{value_loss}, policy {policy_loss}, entropy {entropy}; the last good checkpoint, kept, is "
                    f"{checkpoint_path} (iteration {last_checkpoint})")
            writer.add_scalar("charts/learning_rate", lr_now, global_step)
            writer.add_scalar("charts/rpo_alpha", agent.rpo_alpha, global_step)
            writer.add_scalar("losses/value_loss", value_loss, global_step)
            writer.add_scalar("losses/policy_loss", policy_loss, global_step)
            writer.add_scalar("losses/entropy", entropy, global_step)
            writer.add_scalar("losses/old_approx_kl", old_approx_kl, global_step)
            writer.add_scalar("losses/approx_kl", approx_kl, global_step)
            writer.add_scalar("losses/clipfrac", clipfrac, global_step)
            writer.add_scalar("losses/explained_variance", explained_variance(values, returns), global_step)
            sps = int((global_step - start_step) / (time.time() - start_time))
            writer.add_scalar("charts/SPS", sps, global_step)

            state = snapshot(envs, generators)
            periodic = args.checkpoint_every and iteration % args.checkpoint_every == 0
            if stop or periodic or iteration == args.num_iterations:
                last_checkpoint = write_checkpoint(iteration, global_step, state)
            report_progress(progress, args, iteration, global_step, sps, recent_returns, start_time, start_iteration)
            if stop:
                break

        if not stop:  # the run's end; a signal here leaves it unfinished, and --resume does the end again
            eval_episodes = args.eval_episodes if args.eval_episodes is not None else 10 * args.save_model
            obs_stats = state["normalization"][0][0]  # env 0's observation statistics
            if args.save_model:
                save_atomically({"args": vars(args), "obs_dim": obs_dim, "action_dim": action_dim,
                                 "agent": agent.state_dict(), "obs_rms": obs_stats}, os.path.join(run_dir, "model.pt"))
            eval_returns = []
            if eval_episodes:
                eval_returns = evaluate(agent, obs_stats, args, eval_episodes, args.seed, device, stop)
            if not stop:
                if eval_returns:
                    writer.add_scalar("eval/episodic_return", np.mean(eval_returns), global_step)
                    print(f"eval: mean return {np.mean(eval_returns):.3f} over {eval_episodes} episodes: "
                          f"{' '.join(f'{r:.3f}' for r in eval_returns)}", flush=True)
                last_checkpoint = write_checkpoint(args.num_iterations, global_step, state, finished=True)
    finally:  # what was logged stays on disk, whatever ended the run
        if progress is not None:
            progress.close()
        envs.close()
        writer.close()
        if args.track:
            if args.capture_video:  # gymnasium 1.x's RecordVideo does not reach wandb by itself
                for video in sorted(glob.glob(os.path.join(run_dir, "videos", "**", "*.mp4"), recursive=True)):
                    wandb.log({"videos": wandb.Video(video)})
            wandb.finish()
        for s, handler in handlers.items():  # last: a signal during the teardown still exits EXIT_INTERRUPTED
            signal.signal(s, handler)
    if stop:
        print(f"stopped by signal {stop[0]}: checkpoint of iteration {last_checkpoint} in {checkpoint_path}; "
              f"continue with --resume {run_dir}", file=sys.stderr, flush=True)
        raise SystemExit(EXIT_INTERRUPTED)
    return run_name


def check_ent_coefs(args):
    """entropy sweep: refuse an empty or negative list of coefficients."""
    if not args.ent_coefs:
        sys.exit("error: --ent-coefs needs at least one coefficient, e.g. --ent-coefs 0.0 0.01")
    if min(args.ent_coefs) < 0:
        sys.exit(f"error: --ent-coefs must be >= 0 (got {min(args.ent_coefs)}); a negative bonus penalizes entropy")


def sweep_runs(args):
    """entropy sweep: the Args of each coefficient's run, in order. With --resume: the checkpoint's run, then
    each coefficient after its own, resuming the newest run of that name beside it (a finished run does
    nothing) or starting one."""
    if not args.resume:
        return [dataclasses.replace(args, ent_coef=c, exp_name=f"{args.exp_name}_ent{c:g}") for c in args.ent_coefs]
    base = args.exp_name.removesuffix(f"_ent{args.ent_coef:g}")
    runs_dir = os.path.dirname(os.path.dirname(os.path.abspath(checkpoint_file(args.resume))))
    runs = [args]
    for c in later_coefs(args):
        name = f"{base}_ent{c:g}"
        run_name = f"{args.env_id.replace('/', '-')}__{name}__{args.seed}__*"
        earlier = sorted(glob.glob(os.path.join(glob.escape(runs_dir), run_name, "checkpoint.pt")))
        runs.append(dataclasses.replace(args, resume=earlier[-1] if earlier else None, runs_dir=runs_dir, ent_coef=c,
                                        exp_name=name))
    return runs


def later_coefs(args):
    """entropy sweep: the coefficients after this run's."""
    return args.ent_coefs[args.ent_coefs.index(args.ent_coef) + 1:]


if __name__ == "__main__":
    args = parse_args()
    check_ent_coefs(args)
    if args.eval_model:  # entropy sweep: a saved model
        evaluate_saved(args)
        sys.exit(0)
    runs, failed = sweep_runs(args), []
    for run_args in runs:
        try:
            print(f"ent_coef {run_args.ent_coef:g}: run {train(run_args)}", flush=True)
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
