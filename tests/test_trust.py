"""What a researcher who copies a script, edits it and runs it in pieces must be able to trust: one writer per run
folder, a new folder per run, an edited Agent whose rollout and update are one policy (or a run that says which
method disagrees), flags that cannot relabel a method, samples a distribution can give, an evaluation every
distribution can take, and a resume that changes nothing when it has nothing to do."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import torch

from benchmarks.common import BATCHED
from conftest import (ONE_RUN, ROOT, SMALL, args_in, load_script, read_scalars, run_dirs, run_script, run_sweep,
                      train_in_process)

PENDULUM = ["--env-id", "Pendulum-v1", *SMALL]


def files_of(folder):
    """{path: (size, mtime_ns, bytes)} of every file under folder."""
    return {p: (p.stat().st_size, p.stat().st_mtime_ns, p.read_bytes()) for p in sorted(folder.rglob("*"))
            if p.is_file()}


# ---- one writer per run folder ---------------------------------------------------------------------------------------
def test_a_second_process_on_a_run_folder_stops_before_touching_it_and_a_killed_writer_does_not_block(tmp_path):
    """A writes a run; B (`--resume` of the same folder) exits in one line naming A's process and changes no file;
    A, killed outright, holds nothing: C's --resume goes on."""
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    a = subprocess.Popen([sys.executable, str(ROOT / "rpo_continuous.py"), *PENDULUM, "--total-timesteps", "2000000",
                          "--checkpoint-every", "1"], cwd=tmp_path, env=env, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.time() + 120
        while not list((tmp_path / "runs").glob("*/status.json")) and time.time() < deadline:
            time.sleep(0.2)
        (status_path,) = (tmp_path / "runs").glob("*/status.json")
        run_dir = status_path.parent
        assert json.loads(status_path.read_text())["writer"].startswith(f"pid {a.pid} on ")
        os.kill(a.pid, signal.SIGSTOP)  # A holds the folder, writing nothing while B tries
        before = files_of(run_dir)
        b = run_script("rpo_continuous.py", "--resume", str(run_dir), "--stop-after", "512", cwd=tmp_path)
        assert b.returncode != 0 and "Traceback" not in b.stderr
        (line,) = b.stderr.strip().splitlines()
        assert line.startswith(f"error: the run folder {run_dir} is being written by pid {a.pid} on "), line
        assert files_of(run_dir) == before  # B touched nothing
        fresh = run_script("rpo_continuous.py", *PENDULUM, "--total-timesteps", "256", cwd=tmp_path)
        assert fresh.returncode == 0, fresh.stderr[-2000:]  # a new run of the same name: a folder of its own
        assert len(list((tmp_path / "runs").iterdir())) == 2
    finally:
        a.kill()
        a.wait()
    reached = json.loads(status_path.read_text())["global_step"]
    c = run_script("rpo_continuous.py", "--resume", str(run_dir), "--stop-after", str(reached + 128), cwd=tmp_path)
    assert c.returncode == 0, c.stderr[-2000:]
    assert f"resumed {run_dir} at step " in c.stdout
    assert json.loads(status_path.read_text())["state"] == "stopped_early"


def test_a_new_run_never_reuses_a_folder(tmp_path):
    """The folders a run of this name would take in the next minute exist (runs started in the same second, say):
    the run makes a folder of its own, past them, and writes nothing into theirs."""
    now, prefix = int(time.time()), "Pendulum-v1__rpo_continuous__1__"
    taken = [tmp_path / "runs" / f"{prefix}{now + k}" for k in range(60)]
    for folder in taken:
        folder.mkdir(parents=True)
    result = run_script("rpo_continuous.py", *PENDULUM, "--total-timesteps", "128", cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-2000:]
    (run_dir,) = run_dirs(tmp_path / "runs")
    assert int(run_dir.name.rsplit("__", 1)[1]) >= now + 60
    assert all(not any(folder.iterdir()) for folder in taken)


@pytest.mark.parametrize("flags, message", [
    (["--ent-coefs", "0.5", "0.5", "0.5"], "--ent-coefs gives 0.5 more than once"),
    (["--ent-coefs", "0.1234567", "0.1234568"], "--ent-coefs gives 0.123457 more than once"),  # one run name
    (["--ent-coefs", "0.0", "0.01", "--ent-coef", "0.0"], "--ent-coef is set by the sweep"),
    (["--ent-coef=0.0"], "--ent-coef is set by the sweep"),
])
def test_the_entropy_sweep_refuses_repeated_coefficients_and_any_ent_coef(flags, message, tmp_path):
    result = run_script("ppo_entropy_sweep.py", *PENDULUM, *flags, cwd=tmp_path)
    assert result.returncode != 0
    (line,) = result.stderr.strip().splitlines()
    assert line.startswith("error: ") and message in line, line
    assert not (tmp_path / "runs").exists()


# ---- the Agent's methods are one policy ------------------------------------------------------------------------------
def edited_agent(module, edit):
    """An Agent class with one method edited, as a researcher edits a copied script."""
    from torch.distributions import Laplace, Normal

    class Edited(module.Agent):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            if edit in ("relu_in_actor_mean", "critic"):  # the first hidden layer's tanh made a ReLU
                getattr(self, "actor_mean" if edit == "relu_in_actor_mean" else "critic")[1] = torch.nn.ReLU()

        def get_dist(self, x, perturb=False):
            dist = super().get_dist(x, perturb)
            if edit == "laplace_in_get_dist":
                return Laplace(dist.loc, dist.scale, validate_args=False)
            return dist

        def get_action_and_value(self, x, action=None):
            if edit == "wider_in_get_action_and_value":  # the edit of the issue: the update's policy, 3x as wide
                probs = self.get_dist(x, perturb=action is not None)
                probs = Normal(probs.loc, probs.scale * 3)
                if action is None:
                    action = probs.sample()
                return action, probs.log_prob(action).sum(1), probs.entropy().sum(1), self.critic(x)
            if edit == "doubled_action":  # the rollout's CleanRL call samples something else
                action_, logprob, entropy, value = super().get_action_and_value(x, action)
                return (action_ * 2 if action is None else action_), logprob, entropy, value
            return super().get_action_and_value(x, action)

        def get_value(self, x):
            return super().get_value(x) * (2 if edit == "get_value" else 1)

    return Edited


@pytest.mark.parametrize("edit, disagrees", [
    ("wider_in_get_action_and_value", "get_action_and_value(x)'s action"),
    ("doubled_action", "get_action_and_value(x)'s action"),
    ("get_value", "get_action_and_value(x, action)'s value"),
])
def test_an_edit_that_reaches_one_side_stops_the_run_naming_the_method(edit, disagrees, tmp_path, monkeypatch):
    module = load_script("rpo_continuous.py")
    monkeypatch.setattr(module, "Agent", edited_agent(module, edit))
    with pytest.raises(SystemExit) as stopped:
        train_in_process(module, tmp_path, total_timesteps=256, num_steps=128, num_minibatches=4, update_epochs=1)
    message = str(stopped.value.code)
    assert message.startswith(f"error: the Agent's methods disagree: {disagrees}"), message
    assert "\n" not in message
    (run_dir,) = (tmp_path / "runs").iterdir()
    assert json.loads((run_dir / "status.json").read_text())["iteration"] == 0  # stopped at its first iteration


@pytest.mark.parametrize("edit", ["relu_in_actor_mean", "critic", "laplace_in_get_dist"])
def test_an_edit_that_reaches_both_sides_trains(edit, tmp_path, monkeypatch, capsys):
    """Edits of actor_mean, the critic or get_dist reach the rollout and the update alike: the run trains, and
    at alpha 0 the first update's log-ratio is 0 (the policy it scores is the one whose log-probabilities the rollout
    kept)."""
    module = load_script("rpo_continuous.py")
    monkeypatch.setattr(module, "Agent", edited_agent(module, edit))
    run_dir = train_in_process(module, tmp_path, total_timesteps=256, num_steps=128, num_minibatches=1,
                               update_epochs=1, rpo_alpha=0.0)  # one minibatch: scored before any update
    kl = read_scalars(run_dir)["losses/old_approx_kl"]
    assert len(kl) == 2 and abs(kl[0][1]) < 1e-6, kl


def test_a_family_written_into_get_dist_is_the_family_the_rollout_samples():
    """A Laplace written into get_dist under --dist normal keeps the numpy rollout, which must draw Laplace noise
    (kurtosis 6), not the configured Normal's (3)."""
    module = load_script("rpo_continuous.py")
    agent = edited_agent(module, "laplace_in_get_dist")(3, 1, "normal", 0.5)
    obs = np.zeros((200_000, 1, 3), dtype=np.float32)
    with torch.inference_mode():
        policy = module.rollout_policy(agent, obs[0], obs)
        actions = np.array([policy(obs[0]) for _ in range(len(obs))]).ravel()
    assert not getattr(agent, "acts_in_torch", False)  # still numpy's
    centred = actions - actions.mean()
    kurtosis = np.mean(centred ** 4) / np.mean(centred ** 2) ** 2
    assert abs(kurtosis - 6.0) < 0.5, kurtosis



def test_what_defines_a_method_covers_every_field_a_variant_script_adds():
    """A field a variant adds to ppo_continuous.py's Args either defines its method (the sweep refuses it after
    `--`) or is named here as machinery: a new variant field cannot slip past the check unseen."""
    import dataclasses

    from benchmarks import sweep
    from benchmarks.common import SCRIPTS

    # the entropy sweep's own bookkeeping and coefficients (each run is named `..._ent<c>` by its own), the
    # simulator, the width
    machinery = {"sweep", "ent_coefs", "engine", "hidden"}
    base = {f.name for f in dataclasses.fields(load_script("ppo_continuous.py").Args)}
    for script in [*SCRIPTS, BATCHED]:
        added = {f.name for f in dataclasses.fields(load_script(script).Args)} - base
        assert added <= set(sweep.DEFINING) | machinery, (script, added - set(sweep.DEFINING) - machinery)


def test_an_edit_of_get_dist_on_some_states_only_stops_a_numpy_rollout_before_its_update():
    """rollout_policy approves numpy on a few states; get_dist clamped on 3% of them (a clamp) passes that, and the
    rollout's actions there come from numpy's unclamped location. check_rollout holds numpy to get_dist on every
    state of the rollout and stops the run; the same policy held to the unedited get_dist passes."""
    module = load_script("rpo_continuous.py")
    torch.manual_seed(0)
    agent = module.Agent(3, 1, "normal", 0.5)
    with torch.no_grad():
        agent.actor_mean[-1].weight.mul_(100)  # locations of about +-1 and beyond
    rng = np.random.default_rng(0)
    b_obs = torch.from_numpy(rng.normal(size=(2048, 3)).astype(np.float32))
    with torch.inference_mode():
        policy = module.rollout_policy(agent, b_obs[:1].numpy(), b_obs[1:33].numpy()[:, None])
        assert policy.numpy_policy is not None  # the fast path, approved on those few states
        b_dist = agent.get_dist(b_obs)
        actions = b_dist.sample()
        module.check_rollout(agent, policy, b_obs, b_dist, actions)  # agrees: no exit
        loc = b_dist.loc.clone()
        some = (torch.arange(2048) % 33 == 32) & (torch.arange(2048) >= 33)  # none that rollout_policy checked
        loc[some] = loc[some].clamp(-0.05, 0.05)
        clamped = torch.distributions.Normal(loc, b_dist.scale)
        with pytest.raises(SystemExit) as stopped:
            module.check_rollout(agent, policy, b_obs, clamped, actions)
    message = str(stopped.value.code)
    assert message.startswith("error: the rollout acted in numpy (numpy_policy), which matches get_dist on the "
                              "states it was checked on but not on "), message
    assert int(message.split("but not on ")[1].split()[0]) == int(
        (some & ~torch.isclose(loc, b_dist.loc, rtol=1e-4, atol=1e-5).all(1)).sum())


def test_a_squashed_actor_whose_samples_round_to_the_bound_stops_in_one_line(tmp_path, monkeypatch):
    """A tanh-squashed Normal of scale e^2 draws actions that float32 rounds to exactly +-1, whose log-probability
    is not finite: the run stops before its first update, saying so (not "the methods disagree", not a traceback)."""
    module = load_script("rpo_continuous.py")

    class Squashed(module.Agent):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            self.actor_logstd.data.fill_(2.0)

        def get_dist(self, x, perturb=False):
            return torch.distributions.TransformedDistribution(
                super().get_dist(x, perturb), [torch.distributions.TanhTransform()])

        def get_action_and_value(self, x, action=None):
            probs = self.get_dist(x, perturb=action is not None)
            if action is None:
                action = probs.sample()
            return action, probs.log_prob(action).sum(1), probs.base_dist.entropy().sum(1), self.critic(x)

    monkeypatch.setattr(module, "Agent", Squashed)
    with pytest.raises(SystemExit) as stopped:
        train_in_process(module, tmp_path, total_timesteps=256, num_steps=128, num_minibatches=4, update_epochs=1)
    message = str(stopped.value.code)
    assert message.startswith("error: ") and "have no finite log-probability under get_dist" in message, message
    assert "\n" not in message



def test_a_squash_written_in_get_dist_alone_stops_in_one_line(tmp_path, monkeypatch):
    """A tanh squash in get_dist, get_action_and_value left as it is: its entropy has no closed form and the update
    would raise it (a traceback, after a misleading compile line); the check says so, in one line, first."""
    module = load_script("rpo_continuous.py")

    class Squashed(module.Agent):
        def get_dist(self, x, perturb=False):
            return torch.distributions.TransformedDistribution(
                super().get_dist(x, perturb), [torch.distributions.TanhTransform(cache_size=1)])

    monkeypatch.setattr(module, "Agent", Squashed)
    with pytest.raises(SystemExit) as stopped:
        train_in_process(module, tmp_path, total_timesteps=256, num_steps=128, num_minibatches=4, update_epochs=1)
    message = str(stopped.value.code)
    assert message.startswith("error: the Agent's get_action_and_value(x) raises NotImplementedError"), message


def test_an_edit_of_get_action_and_value_on_a_few_states_stops_the_run(tmp_path, monkeypatch):
    """The update scores the states past a threshold (about 1 in 100 of them) 3x as wide: every state of the
    rollout is checked, so the first iteration stops (32 states let such an edit train to the end)."""
    module = load_script("rpo_continuous.py")

    class FewWider(module.Agent):
        def get_action_and_value(self, x, action=None):
            action, logprob, entropy, value = super().get_action_and_value(x, action)
            probs = self.get_dist(x, perturb=False)
            wider = torch.distributions.Normal(probs.loc, probs.scale * 3).log_prob(action).sum(1)
            return action, torch.where(x[:, 0].abs() > 2.3, wider, logprob), entropy, value

    monkeypatch.setattr(module, "Agent", FewWider)
    with pytest.raises(SystemExit) as stopped:
        train_in_process(module, tmp_path, total_timesteps=1024, num_steps=512, num_minibatches=4, update_epochs=1,
                         rpo_alpha=0.0)
    assert str(stopped.value.code).startswith("error: the Agent's methods disagree: get_action_and_value(x"), \
        stopped.value.code


def test_an_actor_ending_in_tanh_saves_its_model(tmp_path, monkeypatch):
    """A bounded mean (actor_mean ending in nn.Tanh): the model's sizes come from the envs, not the last layer."""
    module = load_script("rpo_continuous.py")

    class Bounded(module.Agent):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            self.actor_mean.append(torch.nn.Tanh())

    monkeypatch.setattr(module, "Agent", Bounded)
    run_dir = train_in_process(module, tmp_path, total_timesteps=256, num_steps=128, num_minibatches=4,
                               update_epochs=1, save_model=True, eval_episodes=1)
    assert json.loads((run_dir / "status.json").read_text())["state"] == "finished"
    saved = torch.load(run_dir / "model.pt", weights_only=False)
    assert (saved["obs_dim"], saved["action_dim"]) == (3, 1)


def test_an_independent_distribution_in_get_dist_stops_in_one_line(tmp_path, monkeypatch):
    module = load_script("rpo_continuous.py")

    class Independent(module.Agent):
        def get_dist(self, x, perturb=False):
            return torch.distributions.Independent(super().get_dist(x, perturb), 1)

    monkeypatch.setattr(module, "Agent", Independent)
    with pytest.raises(SystemExit) as stopped:
        train_in_process(module, tmp_path, total_timesteps=256, num_steps=128, num_minibatches=4, update_epochs=1)
    message = str(stopped.value.code)
    assert message.startswith("error: the Agent's get_dist(x) cannot be sampled and scored per action dimension"), \
        message


def test_an_edited_entropy_term_is_the_update_s_own_and_trains(tmp_path, monkeypatch):
    """The entropy is a term of the loss alone: an edit of it in get_action_and_value leaves the sampled and the
    scored policy one, and the run trains (it was refused, with advice get_dist cannot follow)."""
    module = load_script("rpo_continuous.py")

    class MeanEntropy(module.Agent):
        def get_action_and_value(self, x, action=None):
            action, logprob, entropy, value = super().get_action_and_value(x, action)
            return action, logprob, entropy * 0.5, value  # half the bonus's term

    monkeypatch.setattr(module, "Agent", MeanEntropy)
    run_dir = train_in_process(module, tmp_path, total_timesteps=256, num_steps=128, num_minibatches=4,
                               update_epochs=1)
    assert json.loads((run_dir / "status.json").read_text())["state"] == "finished"


def test_a_batched_run_checks_its_agent_on_every_rollout_s_states(tmp_path, monkeypatch):
    """The batched script checked once, before its loop, on a fresh run's first observations (all zeros): an edit
    of get_action_and_value that scales x trained to "finished". Checked on each rollout's states, it stops at the
    first iteration."""
    module = load_script(BATCHED)

    class Scaled(module.Agent):
        def get_action_and_value(self, x, action=None):
            return super().get_action_and_value(x * 1.5, action)

    monkeypatch.setattr(module, "Agent", Scaled)
    monkeypatch.setattr(sys, "argv", [BATCHED, "--env-id", "Cartpole", "--engine", "mujoco", "--num-envs", "8",
                                      "--num-steps", "16", "--hidden", "16", "--update-epochs", "1",
                                      "--total-timesteps", "256", "--no-compile", "--runs-dir", str(tmp_path / "runs")])
    with pytest.raises(SystemExit) as stopped:
        module.train(module.parse_args())
    assert str(stopped.value.code).startswith("error: the Agent's methods disagree: get_action_and_value(x)"), \
        stopped.value.code


# ---- samples the family can give -------------------------------------------------------------------------------------
def test_the_gumbel_sampler_draws_only_points_the_family_can_give():
    """2^27 draws of the rollout's standard Gumbel noise: none below -log(-log(2^-25)) = -2.85 (torch's sampler puts
    about 8 at -4.47, where a Gumbel is with chance e^-87), and the lower tail has the Gumbel's mass there."""
    module = load_script("rpo_continuous.py")
    family = module.FAMILIES[torch.distributions.Gumbel]
    standard = family(torch.zeros(1), torch.ones(1), validate_args=False)
    torch.manual_seed(0)
    lowest, below, n, chunk = np.inf, 0, 2 ** 27, 2 ** 24
    for _ in range(n // chunk):
        draws = standard.sample((chunk,))
        lowest = min(lowest, draws.min().item())
        below += int((draws < -2.5).sum())
    assert lowest >= -np.log(-np.log(2.0 ** -25)) * 1.0001, lowest
    expected = n * np.exp(-np.exp(2.5))  # P(X < -2.5) = exp(-e^2.5): 686 of 2^27
    assert abs(below - expected) < 5 * np.sqrt(expected), (below, expected)
    with torch.inference_mode():  # the torch path samples a torch Gumbel the same way
        torch.manual_seed(0)
        a = module.sample(torch.distributions.Gumbel(torch.zeros(1000), torch.ones(1000)))
        torch.manual_seed(0)
        b = family(torch.zeros(1000), torch.ones(1000)).sample()
    assert torch.equal(a, b)


# ---- evaluation ------------------------------------------------------------------------------------------------------
def test_a_tanh_squashed_actor_is_evaluated_and_its_run_finishes(tmp_path, monkeypatch):
    """evaluate acted with dist.mean, which a TransformedDistribution lacks: the run crashed at its end, and at every
    resume. The deterministic action is the base's mean through the transforms; the run ends "finished"."""
    module = load_script("rpo_continuous.py")

    class Squashed(module.Agent):
        def get_dist(self, x, perturb=False):
            return torch.distributions.TransformedDistribution(
                super().get_dist(x, perturb), [torch.distributions.TanhTransform(cache_size=1)])

        def get_action_and_value(self, x, action=None):
            probs = self.get_dist(x, perturb=action is not None)
            if action is None:
                action = probs.sample()
            return action, probs.log_prob(action).sum(1), probs.base_dist.entropy().sum(1), self.critic(x)

    monkeypatch.setattr(module, "Agent", Squashed)
    run_dir = train_in_process(module, tmp_path, total_timesteps=256, num_steps=128, num_minibatches=4,
                               update_epochs=1, eval_episodes=1, rpo_alpha=0.0)
    assert json.loads((run_dir / "status.json").read_text())["state"] == "finished"
    assert len(read_scalars(run_dir)["eval/episodic_return"]) == 1
    loc = torch.tensor([[0.3, -2.0]])
    squashed = torch.distributions.TransformedDistribution(torch.distributions.Normal(loc, torch.ones(1, 2)),
                                                           [torch.distributions.TanhTransform()])
    assert torch.allclose(module.deterministic_action(squashed), torch.tanh(loc))


def test_a_failing_evaluation_leaves_the_trained_run_finished(tmp_path, monkeypatch, capsys):
    module = load_script("rpo_continuous.py")

    def broken(*args, **kwargs):
        raise RuntimeError("the evaluation env is gone")

    monkeypatch.setattr(module, "evaluate", broken)
    run_dir = train_in_process(module, tmp_path, total_timesteps=256, num_steps=128, num_minibatches=4,
                               update_epochs=1, eval_episodes=1)
    assert json.loads((run_dir / "status.json").read_text())["state"] == "finished"
    assert "warning: the final evaluation failed (RuntimeError: the evaluation env is gone)" in capsys.readouterr().err



def test_a_state_dependent_scale_trains_evaluates_and_saves(tmp_path, monkeypatch):
    """actor_logstd turned into a head of the state (an nn.Linear): the run trains (in torch), saves its model and
    evaluates; the end no longer reads actor_logstd's device or shape, which left the run unfinishable."""
    module = load_script("rpo_continuous.py")

    class StateScale(module.Agent):
        def __init__(self, obs_dim, action_dim, *args, **kwargs):
            super().__init__(obs_dim, action_dim, *args, **kwargs)
            del self.actor_logstd  # a parameter no more
            self.actor_logstd = torch.nn.Linear(obs_dim, action_dim)

        def get_dist(self, x, perturb=False):
            loc = self.actor_mean(x)
            if perturb:
                loc = loc + (torch.rand_like(loc) * 2 - 1) * self.rpo_alpha
            return torch.distributions.Normal(loc, self.actor_logstd(x).clamp(-5, 2).exp())

    monkeypatch.setattr(module, "Agent", StateScale)
    run_dir = train_in_process(module, tmp_path, total_timesteps=256, num_steps=128, num_minibatches=4,
                               update_epochs=1, eval_episodes=1, save_model=True)
    assert json.loads((run_dir / "status.json").read_text())["state"] == "finished"
    assert len(read_scalars(run_dir)["eval/episodic_return"]) == 1
    assert torch.load(run_dir / "model.pt", weights_only=False)["action_dim"] == 1


def test_evaluation_acts_with_the_mode_where_the_mean_is_undefined():
    module = load_script("rpo_continuous.py")
    loc = torch.tensor([[0.3, -2.0]])
    assert torch.equal(module.deterministic_action(torch.distributions.Cauchy(loc, torch.ones(1, 2))), loc)
    assert torch.equal(module.deterministic_action(torch.distributions.Normal(loc, torch.ones(1, 2))), loc)


# ---- flags that cannot relabel a method ------------------------------------------------------------------------------
@pytest.mark.parametrize("methods, extra, name", [
    (["rpo"], ["--rpo-alpha", "0"], "--rpo-alpha"),
    (["ppo"], ["--rpo-alpha", "0.5"], "--rpo-alpha"),
    (["ppo", "rpo"], ["--dist", "laplace"], "--dist"),
    (["rad"], ["--method", "drac"], "--method"),
    (["ppo"], ["--ent-coef", "0.01"], "--ent-coef"),
    (["ppo_ent0.01"], ["--ent-coefs", "0.5"], "--ent-coefs"),
    (["drac"], ["--drac-coef", "0"], "--drac-coef"),  # DrAC without its regularizer
    (["rad"], ["--aug-low", "1", "--aug-high", "1"], "--aug-low"),  # RAD without augmentation: PPO
])

def test_a_sweep_refuses_a_flag_that_changes_what_any_method_is(methods, extra, name, tmp_path):
    result = run_sweep("--methods", *methods, "--env-ids", "Pendulum-v1", "--seeds", "1", "--dry-run", "--", *extra,
                       cwd=tmp_path)
    assert result.returncode != 0
    (line,) = result.stderr.strip().splitlines()
    assert line.startswith(f"error: the flags after -- change {name}, ") and "Traceback" not in result.stderr, line



# ---- threads, resumes and what a run says ----------------------------------------------------------------------------
def test_the_thread_count_a_run_used_is_said_and_a_sweep_keeps_torch_threads_0_torch_s_own(tmp_path):
    result = run_script("rpo_continuous.py", *PENDULUM, "--total-timesteps", "128", "--torch-threads", "0",
                        cwd=tmp_path, env={"OMP_NUM_THREADS": "2"})
    assert result.returncode == 0, result.stderr[-2000:]
    assert "torch threads: 2 (--torch-threads 0)" in result.stdout.splitlines()
    from benchmarks import sweep

    specs = {threads: sweep.Job(sweep.RPO, "Pendulum-v1", 1, 128, (*SMALL, "--torch-threads", threads)).spec(
        tmp_path) for threads in ("0", "1")}
    assert (specs["0"]["torch_threads"], specs["1"]["torch_threads"]) == (0, 1)
    out = tmp_path / "sweep"
    swept = run_sweep("--methods", "rpo", "--env-ids", "Pendulum-v1", "--seeds", "1", "--total-timesteps", "128",
                      "--out", str(out), "--", *SMALL, "--torch-threads", "0", cwd=tmp_path)
    assert swept.returncode == 0, swept.stdout[-2000:] + swept.stderr[-2000:]
    log = next((out / "_jobs").glob("*.log")).read_text()
    own = subprocess.run([sys.executable, "-c", "import torch; print(torch.get_num_threads())"], capture_output=True,
                         text=True).stdout.strip()  # torch's own count in this environment, which the sweep keeps
    assert f"torch threads: {own} (--torch-threads 0)" in log, log


def test_a_resume_with_nothing_to_do_changes_no_file(tmp_path):
    """A run stopped at 640 steps, resumed with --stop-after 500: nothing to do, and status.json still says 640
    steps of its own --stop-after (it was rewritten with the resume's)."""
    first = run_script("rpo_continuous.py", *PENDULUM, "--total-timesteps", "1280", "--stop-after", "600",
                       cwd=tmp_path)
    assert first.returncode == 0, first.stderr[-2000:]
    (run_dir,) = run_dirs(tmp_path / "runs")
    before = files_of(run_dir)
    again = run_script("rpo_continuous.py", "--resume", str(run_dir), "--stop-after", "500", cwd=tmp_path)
    assert again.returncode == 0 and "nothing to do" in again.stdout, again.stderr[-2000:]
    assert files_of(run_dir) == before
    assert json.loads((run_dir / "status.json").read_text())["stop_after"] == 600



def test_a_resume_with_nothing_to_do_repairs_a_stale_status(tmp_path):
    """A kill between the checkpoint's write and status.json's left status.json behind ("running", an iteration
    earlier): a resume with nothing to do brings it up to the checkpoint (a sweep's marker would otherwise never
    say done, and every rerun relaunch the job)."""
    first = run_script("rpo_continuous.py", *PENDULUM, "--total-timesteps", "1280", "--stop-after", "384",
                       cwd=tmp_path)
    assert first.returncode == 0, first.stderr[-2000:]
    (run_dir,) = run_dirs(tmp_path / "runs")
    status_path = run_dir / "status.json"
    right = json.loads(status_path.read_text())
    status_path.write_text(json.dumps({**right, "state": "running", "iteration": 2, "global_step": 256}))
    again = run_script("rpo_continuous.py", "--resume", str(run_dir), "--stop-after", "384", cwd=tmp_path)
    assert again.returncode == 0 and "nothing to do" in again.stdout, again.stderr[-2000:]
    repaired = json.loads(status_path.read_text())
    assert (repaired["state"], repaired["iteration"], repaired["global_step"]) == ("stopped_early", 3, 384)



def test_a_resume_with_nothing_to_do_leaves_an_interrupted_run_s_status_as_it_is(tmp_path):
    """A run stopped by a signal says "interrupted" at its checkpoint: a resume with a --stop-after it has passed
    has nothing to do and rewrites nothing (it rewrote the state, --stop-after and the writer)."""
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    a = subprocess.Popen([sys.executable, str(ROOT / "rpo_continuous.py"), *PENDULUM, "--total-timesteps", "2000000",
                          "--checkpoint-every", "1"], cwd=tmp_path, env=env, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while time.time() < deadline and not any(
            (json.loads(p.read_text()) if p.stat().st_size else {}).get("iteration", 0) >= 2
            for p in (tmp_path / "runs").glob("*/status.json")):
        time.sleep(0.2)
    a.send_signal(signal.SIGTERM)
    a.wait(timeout=120)
    (run_dir,) = run_dirs(tmp_path / "runs")
    assert json.loads((run_dir / "status.json").read_text())["state"] == "interrupted"
    before = files_of(run_dir)
    again = run_script("rpo_continuous.py", "--resume", str(run_dir), "--stop-after", "128", cwd=tmp_path)
    assert again.returncode == 0 and "nothing to do" in again.stdout, again.stderr[-2000:]
    assert files_of(run_dir) == before


def test_a_resume_that_writes_names_itself_at_once(tmp_path):
    """The refusal names the process that holds the folder: a resume records itself in status.json before its
    first iteration (it waited for its first checkpoint, so the refusal named the writer before it)."""
    first = run_script("rpo_continuous.py", *PENDULUM, "--total-timesteps", "2000000", "--stop-after", "128",
                       cwd=tmp_path)
    assert first.returncode == 0, first.stderr[-2000:]
    (run_dir,) = run_dirs(tmp_path / "runs")
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    a = subprocess.Popen([sys.executable, str(ROOT / "rpo_continuous.py"), "--resume", str(run_dir),
                          "--stop-after", "1000000", "--checkpoint-every", "0"], cwd=tmp_path, env=env,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.time() + 120
        while (json.loads((run_dir / "status.json").read_text()).get("writer") or "").split(" on ")[0] != (
                f"pid {a.pid}") and time.time() < deadline:
            time.sleep(0.2)
        os.kill(a.pid, signal.SIGSTOP)
        b = run_script("rpo_continuous.py", "--resume", str(run_dir), "--stop-after", "512", cwd=tmp_path)
        (line,) = b.stderr.strip().splitlines()
        assert line.startswith(f"error: the run folder {run_dir} is being written by pid {a.pid} on "), line
    finally:
        a.kill()
        a.wait()


def test_a_run_says_the_steps_it_makes_and_where_it_resumed(tmp_path):
    first = run_script("rpo_continuous.py", *PENDULUM, "--total-timesteps", "700", "--stop-after", "256",
                       cwd=tmp_path)
    assert first.returncode == 0, first.stderr[-2000:]
    assert ("--total-timesteps 700 is not a multiple of the batch of 128 steps: the run makes 640 (5 iterations)"
            in first.stdout.splitlines())
    (run_dir,) = run_dirs(tmp_path / "runs")
    rest = run_script("rpo_continuous.py", "--resume", str(run_dir), cwd=tmp_path)
    assert rest.returncode == 0, rest.stderr[-2000:]
    assert f"resumed {run_dir} at step 256 of 640" in rest.stdout.splitlines()
    exact = run_script("rpo_continuous.py", *PENDULUM, "--total-timesteps", "256", cwd=tmp_path)
    assert "not a multiple" not in exact.stdout


# ---- the batched worlds in the checkpoint ----------------------------------------------------------------------------
@pytest.mark.parametrize("task, engine", [("Cartpole", "mujoco"), ("BallBalance", "warp")])
def test_a_batched_run_in_two_pieces_logs_what_the_run_straight_through_logs(task, engine, tmp_path):
    """The worlds' state (positions, velocities, the solver's warm start, targets, progress, episode statistics,
    the reset draws' generator, the last observations) is in the checkpoint: a run resumed at iteration 4 logs,
    number for number, what the run straight through logs (before, the resume reset every world: new episodes)."""
    flags = ["--env-id", task, "--engine", engine, "--num-envs", "8", "--num-steps", "16", "--hidden", "16",
             "--update-epochs", "1", "--total-timesteps", "1024", "--checkpoint-every", "3", "--no-compile"]
    for piece in ("straight", "pieces"):
        (tmp_path / piece).mkdir()
    straight = run_script(BATCHED, *flags, cwd=tmp_path / "straight", timeout=900)
    assert straight.returncode == 0, straight.stderr[-3000:]
    first = run_script(BATCHED, *flags, "--stop-after", "400", cwd=tmp_path / "pieces", timeout=900)
    assert first.returncode == 0, first.stderr[-3000:]
    (run_dir,) = run_dirs(tmp_path / "pieces" / "runs")
    rest = run_script(BATCHED, "--resume", str(run_dir), cwd=tmp_path / "pieces", timeout=900)
    assert rest.returncode == 0 and "resumed" in rest.stdout, rest.stderr[-3000:]
    whole, through = read_scalars(run_dir), read_scalars(run_dirs(tmp_path / "straight" / "runs")[0])
    assert set(whole) == set(through)
    for tag, points in through.items():
        if tag != "charts/SPS":
            assert whole[tag] == points, tag
    assert len(through["charts/episodic_return"]) > 0
