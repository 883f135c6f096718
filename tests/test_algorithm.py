"""Tests that fail on a wrong algorithm: the PPO loss against the equations, the direction of an update, the
rollout's log-probabilities, --target-kl, bootstrapping per env, RAD's inputs and DrAC's targets."""

import math
from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.envs.classic_control.pendulum import PendulumEnv

from conftest import load_script, metrics, read_scalars, train_in_process

PPO = load_script("ppo_continuous.py")


def reference_loss(newlogprob, oldlogprob, advantages, entropy, newvalue, returns, oldvalue, args):
    """The PPO loss of a minibatch from the equations (Schulman et al. 2017; CleanRL's details: advantages
    normalized per minibatch with the unbiased std, the value loss clipped around the old value, with its 0.5),
    one sample at a time in float64. Returns (loss, value loss, policy loss, entropy)."""
    n = len(advantages)
    if args.norm_adv:
        mean = sum(advantages) / n
        std = math.sqrt(sum((a - mean) ** 2 for a in advantages) / (n - 1))
        advantages = [(a - mean) / (std + 1e-8) for a in advantages]
    policy_loss = value_loss = 0.0
    for i in range(n):
        ratio = math.exp(newlogprob[i] - oldlogprob[i])
        clipped_ratio = min(max(ratio, 1 - args.clip_coef), 1 + args.clip_coef)
        policy_loss -= min(ratio * advantages[i], clipped_ratio * advantages[i]) / n  # the pessimistic surrogate
        squared_error = (newvalue[i] - returns[i]) ** 2
        if args.clip_vloss:
            clipped_value = oldvalue[i] + min(max(newvalue[i] - oldvalue[i], -args.clip_coef), args.clip_coef)
            squared_error = max(squared_error, (clipped_value - returns[i]) ** 2)
        value_loss += 0.5 * squared_error / n
    mean_entropy = sum(entropy) / n
    return policy_loss - args.ent_coef * mean_entropy + args.vf_coef * value_loss, value_loss, policy_loss, mean_entropy


class FixedOutputs:
    """Stands in for the Agent in ppo_loss: the update's log-probabilities, entropies and values are given."""

    def __init__(self, newlogprob, entropy, newvalue):
        self.outputs = newlogprob, entropy, newvalue

    def get_action_and_value(self, obs, action):
        return (action, *self.outputs)


@pytest.mark.parametrize("norm_adv, clip_vloss, ent_coef, vf_coef", [
    (True, True, 0.01, 0.5), (False, False, 0.0, 0.5), (True, False, 0.2, 2.0), (False, True, 0.0, 1.0)])
def test_ppo_loss_against_the_equations(norm_adv, clip_vloss, ent_coef, vf_coef):
    args = SimpleNamespace(norm_adv=norm_adv, clip_vloss=clip_vloss, ent_coef=ent_coef, vf_coef=vf_coef, clip_coef=0.2)
    rng = np.random.default_rng(0)
    n = 256
    oldlogprob = rng.normal(-1.0, 1.0, n)
    ratio = rng.uniform(0.5, 1.6, n)  # below, inside and above [0.8, 1.2]
    advantages = rng.normal(0.3, 2.0, n)  # both signs; a mean and scale for the normalization to remove
    oldvalue, returns = rng.normal(0.0, 1.0, n), rng.normal(0.0, 1.0, n)
    newvalue = oldvalue + rng.uniform(-0.5, 0.5, n)  # moved more and less than the clip range
    entropy = rng.normal(1.0, 0.3, n)
    newlogprob = oldlogprob + np.log(ratio)
    # every branch is taken: the clipped surrogate binds above and below, the value clip binds and does not
    binds = [(ratio > 1.2) & (advantages > 0), (ratio < 0.8) & (advantages < 0), (ratio > 1.2) & (advantages < 0),
             (ratio < 0.8) & (advantages > 0), (ratio > 0.8) & (ratio < 1.2)]
    value_clipped = oldvalue + np.clip(newvalue - oldvalue, -0.2, 0.2)
    clip_wins = (value_clipped - returns) ** 2 > (newvalue - returns) ** 2
    assert all(b.sum() > 5 for b in binds) and 5 < clip_wins.sum() < n - 5

    tensor = lambda a: torch.tensor(a, dtype=torch.float64)  # noqa: E731
    agent = FixedOutputs(tensor(newlogprob), tensor(entropy), tensor(newvalue)[:, None])
    loss, terms, logratio = PPO.ppo_loss(agent, None, None, tensor(oldlogprob), tensor(advantages), tensor(returns),
                                         tensor(oldvalue), args)
    want = reference_loss(newlogprob, oldlogprob, advantages, entropy, newvalue, returns, oldvalue, args)
    assert loss.item() == pytest.approx(want[0], rel=1e-10, abs=1e-12)
    assert terms.tolist() == pytest.approx(list(want[1:]), rel=1e-10, abs=1e-12)
    assert torch.allclose(logratio, tensor(np.log(ratio)))


def one_update(agent, obs, actions, advantages, returns, args):
    """What train's update_step does with one minibatch: the PPO loss's gradient, clipped, one Adam step."""
    flat_params = PPO.flatten_parameters(agent)
    params, adam = list(agent.parameters()), PPO.adam_state(flat_params)
    with torch.no_grad():
        logprobs, values = agent.get_dist(obs).log_prob(actions).sum(1), agent.get_value(obs).view(-1)
    loss, _, _ = PPO.ppo_loss(agent, obs, actions, logprobs, advantages, returns, values, args)
    grad = torch.cat([g.view(-1) for g in torch.autograd.grad(loss, params)])
    with torch.no_grad():
        PPO.adam_step(flat_params, PPO.clip_grad_norm(grad, args.max_grad_norm), adam, args.learning_rate)
    return logprobs, values


def test_one_update_moves_the_policy_toward_good_actions_and_the_value_toward_the_return():
    torch.manual_seed(0)
    agent, args = PPO.Agent(4, 3), PPO.Args()
    obs = torch.randn(1, 4).expand(2, 4)  # one state, two actions on either side of the mean
    with torch.no_grad():
        dist = agent.get_dist(obs[:1])
        offset = dist.scale * torch.tensor([[1.0, -0.5, 2.0]])
    actions = torch.cat([dist.loc + offset, dist.loc - offset])
    advantages = torch.tensor([1.0, -1.0])  # the first action is better than expected, the second worse
    returns = agent.get_value(obs).view(-1).detach() + torch.tensor([1.0, 2.0])  # both above the value
    before, values_before = one_update(agent, obs, actions, advantages, returns, args)
    with torch.no_grad():
        after, values_after = agent.get_dist(obs).log_prob(actions).sum(1), agent.get_value(obs).view(-1)
    assert after[0] > before[0] and after[1] < before[1]
    assert (values_after > values_before).all()


@pytest.mark.parametrize("script", ["ppo_continuous.py", "rpo_continuous.py"])
def test_the_rollout_log_probabilities_are_those_of_the_acting_policy(script, tmp_path, monkeypatch):
    """The first minibatch of an iteration sees the policy that acted. Its stored log-probabilities are that
    policy's, unperturbed (RPO too: the perturbation is the update's alone), so PPO's ratio is 1; its actions
    are that policy's samples: standardized by its location and scale, they have mean 0 and variance 1."""
    module, calls = load_script(script), []

    def recording_loss(agent, mb_obs, mb_actions, mb_logprobs, *rest):
        with torch.no_grad():
            dist = agent.get_dist(mb_obs)
            calls.append(((mb_actions - dist.loc) / dist.scale, mb_logprobs - dist.log_prob(mb_actions).sum(1)))
        loss, terms, logratio = ppo_loss(agent, mb_obs, mb_actions, mb_logprobs, *rest)
        calls[-1] += (logratio,)
        return loss, terms, logratio

    ppo_loss = module.ppo_loss
    monkeypatch.setattr(module, "ppo_loss", recording_loss)
    train_in_process(module, tmp_path, total_timesteps=1024, num_steps=512, num_minibatches=4, update_epochs=2)
    assert len(calls) == 2 * 2 * 4
    for first in (0, 8):  # the first minibatch of each iteration
        standardized, stored_minus_acting, logratio = calls[first]
        assert stored_minus_acting.abs().max() < 1e-5
        assert abs(standardized.mean()) < 0.4 and 0.75 < standardized.std() < 1.25  # 128 samples: 4 std errors
        if script == "ppo_continuous.py":
            old_approx_kl, approx_kl, clipfrac = module.ratio_stats(logratio, 0.2)
            assert logratio.abs().max() < 1e-5 and approx_kl < 1e-10 and clipfrac == 0
        else:  # the update's log-probabilities are perturbed
            assert logratio.abs().max() > 1e-3
    assert calls[1][2].abs().max() > 1e-4  # after one update the ratio moves: the checks above can see it


def count_minibatch_steps(monkeypatch, tmp_path, **fields):
    steps = []
    ppo_loss = PPO.ppo_loss
    monkeypatch.setattr(PPO, "ppo_loss", lambda *a: steps.append(1) or ppo_loss(*a))
    train_in_process(PPO, tmp_path, **fields)
    return len(steps)


def test_target_kl_stops_the_epochs_early(tmp_path, monkeypatch):
    fields = dict(total_timesteps=256, num_steps=128, num_minibatches=4, update_epochs=10)
    assert count_minibatch_steps(monkeypatch, tmp_path / "a", **fields) == 2 * 10 * 4
    # any update moves the policy by more than this: every iteration stops after its first epoch
    assert count_minibatch_steps(monkeypatch, tmp_path / "b", **fields, target_kl=1e-9) == 2 * 1 * 4


class ShortThenLongPendulum:
    """Pendulum whose first instance truncates every 50 steps and whose second runs 1000: in a vector env
    of two, one env truncates and the other does not."""

    limits = []

    def __call__(self, **kwargs):
        return gym.wrappers.TimeLimit(PendulumEnv(), self.limits.pop(0))


gym.register("ShortThenLongPendulum-v0", entry_point=ShortThenLongPendulum())


@pytest.mark.parametrize("bootstrap", [True, False])
def test_bootstrap_truncated_uses_each_envs_own_final_observation(bootstrap, tmp_path, monkeypatch):
    ShortThenLongPendulum.limits[:] = [50, 1000]
    agents, final_obs, gae_inputs = [], [], []

    class RecordingAgent(PPO.Agent):
        def __init__(self, *a, **k):
            super().__init__(*a, **k)
            agents.append(self)

    def recording_envs(args, video_dir):
        envs = make_envs(args, video_dir)
        step = envs.step

        def recording_step(actions):  # each step's final observations, by env
            result = step(actions)
            final_obs.append({i: np.asarray(result[4]["final_obs"][i], dtype=np.float32)
                              for i in np.flatnonzero(result[3])})
            return result

        envs.step = recording_step
        return envs

    def recording_gae(rewards, values, terminations, truncations, final_values, *rest):
        with torch.no_grad():  # the values of env 0's final observations, by the agent that acted (not yet updated)
            values_then = {t: agents[0].get_value(torch.from_numpy(f[0][None])).item()
                           for t, f in enumerate(final_obs) if 0 in f}
        gae_inputs.append((truncations.copy(), final_values.copy(), values_then))
        return compute_gae(rewards, values, terminations, truncations, final_values, *rest)

    make_envs, compute_gae = PPO.make_envs, PPO.compute_gae
    monkeypatch.setattr(PPO, "Agent", RecordingAgent)
    monkeypatch.setattr(PPO, "make_envs", recording_envs)
    monkeypatch.setattr(PPO, "compute_gae", recording_gae)
    train_in_process(PPO, tmp_path, env_id="ShortThenLongPendulum-v0", num_envs=2, total_timesteps=256,
                     num_steps=128, num_minibatches=4, update_epochs=1, bootstrap_truncated=bootstrap)
    ((truncations, final_values, values_then),) = gae_inputs
    assert np.flatnonzero(truncations[:, 0]).tolist() == [49, 99] and not truncations[:, 1].any()
    assert [sorted(f) for f in final_obs if f] == [[0], [0]]
    assert not final_values[:, 1].any()  # the env that did not truncate is left alone
    if not bootstrap:
        assert not final_values.any()
        return
    assert np.flatnonzero(final_values[:, 0]).tolist() == [49, 99]
    # each bootstrap is the value of that env's own final observation
    assert final_values[[49, 99], 0] == pytest.approx([values_then[49], values_then[99]], rel=1e-6)


RAD = load_script("rad_drac_ppo.py")


def test_rad_updates_on_the_scaled_observations(tmp_path, monkeypatch):
    """Every observation the update sees is one the env returned, times one factor in [0.6, 1.2]."""
    clean, seen = [], []

    def recording_envs(args, video_dir):  # every observation the env returns, before RAD scales it
        envs = make_envs(args, video_dir)
        reset, step = envs.reset, envs.step

        def recording_reset(**kwargs):
            obs, info = reset(**kwargs)
            clean.append(obs[0].copy())
            return obs, info

        def recording_step(actions):
            result = step(actions)
            clean.append(result[0][0].copy())
            return result

        envs.reset, envs.step = recording_reset, recording_step
        return envs

    def recording_loss(agent, mb_obs, *rest):
        seen.append(mb_obs.clone())
        return ppo_loss(agent, mb_obs, *rest)

    make_envs, ppo_loss = RAD.make_envs, RAD.ppo_loss
    monkeypatch.setattr(RAD, "make_envs", recording_envs)
    monkeypatch.setattr(RAD, "ppo_loss", recording_loss)
    train_in_process(RAD, tmp_path, total_timesteps=128, update_epochs=1)
    stored = torch.cat(seen).numpy()  # one epoch of minibatches: every stored observation once
    clean = np.stack(clean[:128])  # what the env returned before each of the rollout's 128 steps
    assert stored.shape == clean.shape
    unit = lambda x: x / np.linalg.norm(x, axis=1, keepdims=True)  # noqa: E731
    match = (unit(stored) @ unit(clean).T).argmax(1)
    assert sorted(match) == list(range(128))  # a permutation: each stored row is one env observation
    factors = stored / clean[match]
    assert np.allclose(factors, factors[:, :1], rtol=1e-4)  # one factor per sample, on every dimension
    assert factors.min() >= 0.6 - 1e-5 and factors.max() <= 1.2 + 1e-5 and factors.std() > 0.1


@pytest.mark.parametrize("method", ["rad", "drac"])
def test_rad_and_drac_at_their_defaults_differ_from_ppo(method, tmp_path):
    runs = {name: train_in_process(module, tmp_path / name, **flags)
            for name, module, flags in (("ppo", PPO, {}), (method, RAD, {"method": method}))}
    ppo, augmented = (metrics(read_scalars(d)) for d in runs.values())
    assert ppo["losses/policy_loss"] != augmented["losses/policy_loss"]


def test_drac_passes_no_gradient_through_its_targets():
    """G_pi's target action a' ~ pi(. | s) and G_v's V(s) are constants: the gradients are those of the
    regularizers with both detached, drawn as drac_draws draws them (the factors, then a''s uniforms)."""
    torch.manual_seed(0)
    agent, obs = RAD.Agent(5, 2), torch.randn(256, 5)
    g_pi, g_v = RAD.drac_losses(agent, obs, *RAD.drac_draws(256, 2, 0.6, 1.2, torch.Generator().manual_seed(7)))
    generator = torch.Generator().manual_seed(7)
    aug_obs = obs * torch.empty(256, 1).uniform_(0.6, 1.2, generator=generator)
    u = torch.rand((256, 2), generator=generator)
    eps = torch.finfo(u.dtype).eps
    target_action = agent.get_dist(obs).icdf(u.clamp(eps, 1 - eps)).detach()
    target_value = agent.get_value(obs).detach()
    want_pi = -agent.get_dist(aug_obs).log_prob(target_action).sum(1).mean()
    want_v = 0.5 * ((target_value - agent.get_value(aug_obs)) ** 2).mean()
    params = list(agent.parameters())

    def grads(loss):  # zeros for the parameters the loss does not reach
        found = torch.autograd.grad(loss, params, allow_unused=True, retain_graph=True)
        return torch.cat([(torch.zeros_like(p) if g is None else g).view(-1) for p, g in zip(params, found)])

    for got, want in ((g_pi, want_pi), (g_v, want_v)):
        assert got.item() == pytest.approx(want.item(), rel=1e-6)
        assert torch.allclose(grads(got), grads(want), atol=1e-7)
    # with gradients through the targets the regularizers' gradients differ: the check above can see it
    leaky_pi = -agent.get_dist(aug_obs).log_prob(agent.get_dist(obs).icdf(u.clamp(eps, 1 - eps))).sum(1).mean()
    leaky_v = 0.5 * ((agent.get_value(obs) - agent.get_value(aug_obs)) ** 2).mean()
    assert not torch.allclose(grads(leaky_pi), grads(want_pi), atol=1e-4)
    assert not torch.allclose(grads(leaky_v), grads(want_v), atol=1e-4)
