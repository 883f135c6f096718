"""The Agent: RPO's perturbation (only in the update, bounded, zero-mean, independent), the paper's
Gaussian identity, the three action distributions against their closed forms, and the fast paths."""

import math

import numpy as np
import pytest
import torch
from torch.distributions import Beta, LogNormal, Normal, TanhTransform, TransformedDistribution

from conftest import load_script

OBS_DIM, ACT_DIM, ALPHA = 5, 3, 0.5
EULER_GAMMA = 0.5772156649015329


def numpy_policy(agent):
    return load_script("rpo_continuous.py").numpy_policy(agent)


def make_agent(dist="normal", alpha=ALPHA, seed=0):
    torch.manual_seed(seed)
    agent = load_script("rpo_continuous.py").Agent(OBS_DIM, ACT_DIM, dist, alpha)
    with torch.no_grad():  # a non-trivial scale, different per dimension
        agent.actor_logstd.copy_(torch.tensor([[-0.5, 0.0, 0.4]]))
    return agent


def perturbation(agent, x):
    """z = perturbed location - location, as the update sees it."""
    with torch.no_grad():
        return agent.get_dist(x, perturb=True).loc - agent.actor_mean(x)


def test_rollout_is_not_perturbed():
    agent, x = make_agent(), torch.randn(64, OBS_DIM)
    with torch.no_grad():
        mean = agent.actor_mean(x)
        assert torch.equal(agent.get_dist(x).loc, mean)
        noise = torch.randn(64, ACT_DIM)
        action = numpy_policy(agent)(x.numpy(), noise.numpy())  # the rollout's policy
        assert np.allclose(action, (mean + agent.actor_logstd.exp() * noise).numpy(), atol=1e-6)
        # sampling without an action: the log-probability is that of the unperturbed policy
        torch.manual_seed(3)
        action, logprob, _, _ = agent.get_action_and_value(x)
        assert torch.allclose(logprob, agent.get_dist(x).log_prob(action).sum(1))


def test_update_is_perturbed_within_alpha():
    agent, x = make_agent(), torch.randn(20000, OBS_DIM)
    z = perturbation(agent, x)
    assert z.shape == (20000, ACT_DIM) and z.device == x.device
    assert z.abs().max() <= ALPHA
    assert z.abs().max() > 0.99 * ALPHA  # the whole interval is used
    assert z.mean().abs() < 0.01  # zero mean; the standard error is ~0.0017
    assert abs(z.var().item() - ALPHA**2 / 3) < 0.003  # uniform's variance
    # independent per sample and per dimension
    corr = np.corrcoef(z.numpy().T)
    assert np.abs(corr - np.eye(ACT_DIM)).max() < 0.05
    assert abs(np.corrcoef(z[:-1, 0], z[1:, 0])[0, 1]) < 0.05
    # the update's log-probability differs from the rollout's
    action = torch.randn(20000, ACT_DIM)
    with torch.no_grad():
        _, new_logprob, _, _ = agent.get_action_and_value(x, action)
        assert not torch.allclose(new_logprob, agent.get_dist(x).log_prob(action).sum(1))


def test_fresh_draw_every_call():
    agent, x = make_agent(), torch.randn(8, OBS_DIM)
    assert not torch.equal(perturbation(agent, x), perturbation(agent, x))


def test_alpha_zero_draws_nothing():
    agent, x, action = make_agent(alpha=0.0), torch.randn(64, OBS_DIM), torch.randn(64, ACT_DIM)
    state = torch.get_rng_state()
    with torch.no_grad():
        _, logprob, _, _ = agent.get_action_and_value(x, action)
    assert torch.equal(torch.get_rng_state(), state)
    assert torch.equal(logprob, agent.get_dist(x).log_prob(action).sum(1))


def test_gaussian_identity_monte_carlo():
    """Paper eq. (B.2): E_z[-log N(a | mu + z, sigma)] = -log N(a | mu, sigma) + alpha^2 / (6 sigma^2)."""
    agent = make_agent()
    draws = 200_000
    x = torch.randn(1, OBS_DIM).expand(draws, OBS_DIM)
    action = torch.tensor([[0.3, -0.7, 1.1]]).expand(draws, ACT_DIM)
    with torch.no_grad():
        nll = -agent.get_dist(x, perturb=True).log_prob(action)  # per dimension
        expected = -agent.get_dist(x[:1]).log_prob(action[:1]) + ALPHA**2 / (6 * agent.actor_logstd.exp() ** 2)
    # the z^2 term has standard deviation ~alpha^2 / (sqrt(5) 3 sigma^2) / sqrt(draws): ~3e-4 here
    assert torch.allclose(nll.mean(0), expected[0], atol=3e-3)
    # and the penalty is really there: without it the means would differ by alpha^2 / (6 sigma^2) >= 0.015
    assert (nll.mean(0) - (expected[0] - ALPHA**2 / (6 * agent.actor_logstd.exp()[0] ** 2))).min() > 0.01


@pytest.mark.parametrize("dist", ["normal", "laplace", "gumbel"])
def test_distributions_against_closed_forms(dist):
    agent, x, action = make_agent(dist, alpha=0.0), torch.randn(32, OBS_DIM), torch.randn(32, ACT_DIM)
    with torch.no_grad():
        _, logprob, entropy, value = agent.get_action_and_value(x, action)
        loc, log_scale = agent.actor_mean(x).double(), agent.actor_logstd.double()
    scale, a = log_scale.exp(), action.double()
    if dist == "normal":
        lp = -((a - loc) ** 2) / (2 * scale**2) - log_scale - 0.5 * math.log(2 * math.pi)
        ent = 0.5 + 0.5 * math.log(2 * math.pi) + log_scale
    elif dist == "laplace":
        lp = -(a - loc).abs() / scale - math.log(2) - log_scale
        ent = 1 + math.log(2) + log_scale
    else:
        z = (a - loc) / scale
        lp = -(z + torch.exp(-z)) - log_scale
        ent = log_scale + 1 + EULER_GAMMA
    assert torch.allclose(logprob.double(), lp.sum(1), atol=1e-4)
    assert torch.allclose(entropy.double(), ent.sum(1).expand(32), atol=1e-5)
    assert value.shape == (32, 1)


@pytest.mark.parametrize("dist, mean_shift, var", [("normal", 0.0, 1.0), ("laplace", 0.0, 2.0),
                                                    ("gumbel", EULER_GAMMA, math.pi**2 / 6)])
def test_rollout_noise_is_a_sample_of_the_family(dist, mean_shift, var):
    """loc + scale * (standard sample) has the family's mean and variance at that location and scale."""
    agent, x = make_agent(dist), torch.randn(1, OBS_DIM)
    torch.manual_seed(0)
    noise = agent.dist(torch.zeros(ACT_DIM), torch.ones(ACT_DIM), validate_args=False).sample((100_000,))
    with torch.no_grad():
        actions = torch.from_numpy(numpy_policy(agent)(x.expand(100_000, OBS_DIM).numpy(), noise.numpy()))
        loc, scale = agent.actor_mean(x)[0], agent.actor_logstd.exp()[0]
    assert torch.allclose(actions.mean(0), loc + scale * mean_shift, atol=0.03)
    assert torch.allclose(actions.var(0), scale**2 * var, rtol=0.05)


def test_numpy_policy_matches_torch():
    agent, x, noise = make_agent(), torch.randn(7, OBS_DIM), torch.randn(7, ACT_DIM)
    with torch.no_grad():
        for p in agent.parameters():  # trained-looking weights: biases and scales away from their initial values
            p.add_(0.3 * torch.randn_like(p))
        expected = (agent.actor_mean(x) + agent.actor_logstd.exp() * noise).numpy()
    assert np.allclose(numpy_policy(agent)(x.numpy(), noise.numpy()), expected, atol=1e-6)


def test_flat_adam_step_equals_torch_adam_on_separate_parameters():
    """flatten_parameters + clip_grad_norm + adam_step train as clip_grad_norm_ + torch.optim.Adam on each tensor."""
    module = load_script("rpo_continuous.py")
    separate, flat_agent = make_agent(alpha=0.0), make_agent(alpha=0.0)
    flat = module.flatten_parameters(flat_agent)
    params = list(flat_agent.parameters())
    adam = module.adam_state(flat)
    opt_separate = torch.optim.Adam(separate.parameters(), lr=1e-2, eps=1e-5)
    x, action = torch.randn(64, OBS_DIM), torch.randn(64, ACT_DIM)
    clipped = []
    for i in range(30):
        max_norm = 0.5 if i % 2 else 1e6  # clipped, then not
        _, logprob, _, value = separate.get_action_and_value(x, action)
        opt_separate.zero_grad()
        (-logprob.mean() + value.pow(2).mean()).backward()
        clipped.append(float(torch.nn.utils.clip_grad_norm_(list(separate.parameters()), max_norm)) > max_norm)
        opt_separate.step()
        _, logprob, _, value = flat_agent.get_action_and_value(x, action)
        grad = torch.cat([g.view(-1) for g in torch.autograd.grad(-logprob.mean() + value.pow(2).mean(), params)])
        with torch.no_grad():
            module.adam_step(flat, module.clip_grad_norm(grad, max_norm), adam, 1e-2)
    assert any(clipped) and not all(clipped)  # both branches of the clipping were taken
    for p, q in zip(separate.parameters(), flat_agent.parameters()):
        assert torch.allclose(p, q, atol=1e-5)
    assert opt_separate.state[separate.actor_logstd]["step"] == adam["step"] == 30
    assert not torch.allclose(separate.actor_logstd, make_agent(alpha=0.0).actor_logstd)  # it did train
    assert flat_agent.actor_logstd.data_ptr() >= flat.data_ptr()  # a view into the buffer


def changed_agents():
    """Agents a researcher might write into a copied script, whose actors numpy_policy does not rebuild."""
    relu = make_agent()
    relu.actor_mean[1] = torch.nn.ReLU()
    layer_norm = make_agent()
    layer_norm.actor_mean.insert(1, torch.nn.LayerNorm(64))
    state_scale = make_agent()  # a state-dependent scale: get_dist changed, actor_mean not
    get_dist = state_scale.get_dist
    state_scale.get_dist = lambda x, perturb=False: type(get_dist(x))(
        get_dist(x, perturb).loc, get_dist(x).scale * (1 + x[:, :1].abs()), validate_args=False)
    nested = make_agent()  # numpy_policy itself fails on these two: it finds no Linear layers, or cannot iterate
    nested.actor_mean = torch.nn.Sequential(nested.actor_mean[:2], nested.actor_mean[2:])
    own_module = make_agent()
    own_module.actor_mean = Actor(own_module.actor_mean)
    squashed = make_agent()  # a tanh-squashed Normal: a distribution without loc and scale
    squashed.get_dist = lambda x, perturb=False, get_dist=squashed.get_dist: TransformedDistribution(
        get_dist(x, perturb), [TanhTransform(cache_size=1)])
    beta = make_agent()  # another family: its parameters are not a location and a scale
    beta.get_dist = lambda x, perturb=False: Beta(beta.actor_mean(x).exp(), beta.actor_logstd.exp().expand(len(x), -1))
    # two whose loc and scale are numpy_policy's own, but which sample otherwise than loc + scale * standard noise
    lognormal = make_agent()
    lognormal.get_dist = lambda x, perturb=False, get_dist=lognormal.get_dist: LogNormal(
        get_dist(x, perturb).loc, get_dist(x).scale)
    squashed_with_loc = make_agent()
    squashed_with_loc.get_dist = lambda x, perturb=False, get_dist=squashed_with_loc.get_dist: SquashedNormal(
        get_dist(x, perturb).loc, get_dist(x).scale)
    return {"relu": relu, "layer_norm": layer_norm, "state_dependent_scale": state_scale, "nested": nested,
            "own_module": own_module, "tanh_squashed": squashed, "beta": beta, "lognormal": lognormal,
            "squashed_with_loc": squashed_with_loc}


class SquashedNormal(TransformedDistribution):
    """A tanh-squashed Normal that keeps its loc and scale (as SAC implementations often write it)."""

    def __init__(self, loc, scale):
        self.loc, self.scale = loc, scale
        super().__init__(Normal(loc, scale), [TanhTransform(cache_size=1)])


class Actor(torch.nn.Module):
    """An actor of a researcher's own: the same layers, not a Sequential."""

    def __init__(self, layers):
        super().__init__()
        self.layers = layers

    def forward(self, x):
        return self.layers(x) + 0.1


CHANGES = ["relu", "layer_norm", "state_dependent_scale", "nested", "own_module", "tanh_squashed", "beta",
           "lognormal", "squashed_with_loc"]


@pytest.mark.parametrize("change", CHANGES)
def test_a_changed_actor_is_noticed_and_the_rollout_acts_through_torch(change, capsys):
    """The rollout's numpy policy rebuilds the actor from its Linear layers with tanh between them, as a location
    and a scale; an Agent changed otherwise (whatever its distribution) must not roll out one policy while the
    update computes another's log-probabilities: it samples torch's get_dist(obs), said in one line once."""
    rollout_policy = load_script("rpo_continuous.py").rollout_policy
    agent, x = changed_agents()[change], torch.randn(8, OBS_DIM)
    with torch.inference_mode():
        dist = agent.get_dist(x)
        if change not in ("lognormal", "squashed_with_loc") and hasattr(dist, "loc"):  # numpy's is wrong, or fails
            noise = torch.randn(8, ACT_DIM)
            try:
                wrong = numpy_policy(agent)(x.numpy(), noise.numpy())
                assert not np.allclose(wrong, (dist.loc + dist.scale * noise).numpy(), atol=1e-3)
            except (IndexError, TypeError):
                assert change in ("nested", "own_module")
        for seed in range(3):  # a rollout each: its first observations, and the last rollout's
            policy = rollout_policy(agent, x[:2].numpy(), x.numpy()[:, None])
            torch.manual_seed(seed)
            actions = policy(x.numpy())
            torch.manual_seed(seed)
            assert np.array_equal(actions, agent.get_dist(x).sample().numpy())
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 1 and lines[0].startswith("rollout: acting through torch (agent.get_dist(obs).sample())")


@pytest.mark.parametrize("dist", ["normal", "laplace", "gumbel"])
def test_an_unchanged_actor_rolls_out_in_numpy(dist, capsys):
    module = load_script("rpo_continuous.py")
    agent, x, noise = make_agent(dist), torch.randn(8, OBS_DIM), torch.randn(8, ACT_DIM)
    with torch.no_grad():
        for p in agent.parameters():  # trained-looking weights
            p.add_(0.3 * torch.randn_like(p))
    with torch.inference_mode():
        torch.manual_seed(1)
        standard = agent.dist(torch.zeros(ACT_DIM), torch.ones(ACT_DIM), validate_args=False).sample((2, 8))
        torch.manual_seed(1)  # the rollout's noise is drawn at once, the same draw: numpy acts with it step by step
        policy = module.rollout_policy(agent, x[:1].numpy(), x.numpy().reshape(1, 8, OBS_DIM).repeat(2, 0))
        for noise in standard:
            expected = agent.get_dist(x).loc + agent.get_dist(x).scale * noise
            assert np.allclose(policy(x.numpy()), expected.numpy(), atol=1e-6)
    assert capsys.readouterr().out == ""


SQUASHED = {  # a tanh-squashed Normal: no loc or scale, no closed-form entropy (the base Normal's stands in)
    "return self.dist(loc, self.actor_logstd.exp().expand_as(loc), validate_args=False)":
        "return torch.distributions.TransformedDistribution(self.dist(loc, self.actor_logstd.exp().expand_as(loc), "
        "validate_args=False), [torch.distributions.TanhTransform(cache_size=1)])",
    "probs.entropy().sum(1)": "probs.base_dist.entropy().sum(1)"}
ACTOR = "self.actor_mean = nn.Sequential(layer_init(nn.Linear(obs_dim, hidden)), nn.Tanh(),"


@pytest.mark.parametrize("change", ["relu", "tanh_squashed"])
def test_a_copied_script_with_a_changed_actor_says_so_and_trains(change, tmp_path):
    """Copying a file and changing it is this project's main use: a ReLU in the copy's actor, or a squashed
    distribution."""
    from conftest import ROOT, SMALL, run_script

    source = (ROOT / "ppo_continuous.py").read_text()
    changes = {ACTOR: ACTOR.replace("nn.Tanh()", "nn.ReLU()")} if change == "relu" else SQUASHED
    for old, new in changes.items():
        assert source.count(old) == 1, old
        source = source.replace(old, new)
    copy = tmp_path / "my_ppo.py"
    copy.write_text(source)
    result = run_script("my_ppo.py", "--env-id", "Pendulum-v1", "--total-timesteps", "384", *SMALL, cwd=tmp_path,
                        path=copy)
    assert result.returncode == 0, result.stderr[-3000:]
    said = [line for line in result.stdout.splitlines() if line.startswith("rollout: acting through torch")]
    assert len(said) == 1, result.stdout
    (tmp_path / "original").mkdir()
    original = run_script("ppo_continuous.py", "--env-id", "Pendulum-v1", "--total-timesteps", "384", *SMALL,
                          cwd=tmp_path / "original")
    assert original.returncode == 0 and "rollout:" not in original.stdout, original.stdout
