"""The paper's other methods: RPO-Annealing, the entropy sweep, RAD and DrAC. Their neutral settings
reproduce PPO exactly; their schedules, augmentations and failure handling do what they say."""

import numpy as np
import pytest
import torch

from conftest import SMALL, load_script, metrics, read_scalars, run_dirs, run_here, run_script, train, train_here
from test_cli import run_entry_point

PENDULUM = ["--env-id", "Pendulum-v1", "--total-timesteps", "512", *SMALL]


@pytest.fixture(scope="module")
def ppo_run(tmp_path_factory):
    return train("ppo_continuous.py", tmp_path_factory.mktemp("ppo"), *PENDULUM)


@pytest.mark.parametrize("script, flags", [
    ("rpo_anneal.py", ["--rpo-alpha", "0"]),
    ("ppo_entropy_sweep.py", ["--ent-coefs", "0.0"]),
    ("rad_drac_ppo.py", ["--method", "rad", "--aug-low", "1", "--aug-high", "1", "--drac-coef", "0"]),
    ("rad_drac_ppo.py", ["--method", "drac", "--aug-low", "1", "--aug-high", "1", "--drac-coef", "0"]),
])
def test_neutral_setting_is_ppo(script, flags, ppo_run, tmp_path, monkeypatch):
    """The variant's command line in this process (run_here), against ppo_continuous.py's run as a process."""
    scalars = run_here(script, *PENDULUM, *flags, cwd=tmp_path, monkeypatch=monkeypatch)
    assert metrics(scalars, ppo_run) == metrics(ppo_run)


def test_annealing_schedule():
    annealed_alpha = load_script("rpo_anneal.py").annealed_alpha
    schedule = [annealed_alpha(0.5, i, 5) for i in range(1, 6)]
    assert schedule == [0.5, 0.375, 0.25, 0.125, 0.0]
    assert annealed_alpha(0.5, 1, 1) == 0.0


def test_annealed_run_logs_its_alpha(tmp_path):
    scalars = train_here("rpo_anneal.py", tmp_path, total_timesteps=640)
    trace = [value for _, value in scalars["charts/rpo_alpha"]]
    assert trace == pytest.approx([0.5, 0.375, 0.25, 0.125, 0.0])


@pytest.mark.parametrize("kind", ["rad", "drac"])
def test_amplitude_scaling_range_and_shape(kind):
    """RAD's scaling of the rollout's observations (numpy), DrAC's factors of a minibatch (torch)."""
    module = load_script("rad_drac_ppo.py")
    obs = np.ones((4000, 7), dtype=np.float32)
    if kind == "rad":
        scaled = module.random_amplitude_scaling(obs, 0.6, 1.2, np.random.default_rng(0))
    else:
        factors, u = module.drac_draws(4000, 3, 0.6, 1.2, torch.Generator().manual_seed(0))
        scaled = (torch.from_numpy(obs) * factors).numpy()
        assert u.shape == (4000, 3) and 0 <= u.min() and u.max() < 1 and abs(u.mean() - 0.5) < 0.01
    factors = np.asarray(scaled)
    assert factors.shape == (4000, 7) and factors.dtype == np.float32
    assert (factors == factors[:, :1]).all()  # one factor per sample, the same on every dimension
    assert factors.min() >= 0.6 and factors.max() <= 1.2
    assert factors.min() < 0.61 and factors.max() > 1.19  # the whole range is drawn
    assert len(np.unique(factors[:, 0])) > 3900  # a fresh factor per sample
    assert abs(factors.mean() - 0.9) < 0.01


def test_drac_losses():
    module = load_script("rad_drac_ppo.py")
    torch.manual_seed(0)
    agent, obs = module.Agent(5, 2), torch.randn(256, 5)
    draws = module.drac_draws(256, 2, 0.6, 1.2, torch.Generator().manual_seed(0))
    g_pi, g_v = module.drac_losses(agent, obs, *draws)
    assert g_pi.requires_grad and g_v.requires_grad and g_v.item() > 0
    # with no augmentation, G_v vanishes and G_pi is the policy's cross-entropy with itself: its entropy
    g_pi, g_v = module.drac_losses(agent, obs, *module.drac_draws(256, 2, 1.0, 1.0, torch.Generator().manual_seed(0)))
    assert g_v.item() == 0.0
    entropy = agent.get_dist(obs).entropy().sum(1).mean().item()
    assert abs(g_pi.item() - entropy) < 0.1
    # the regularizers draw only from their own generator
    state = torch.get_rng_state()
    module.drac_losses(agent, obs, *module.drac_draws(256, 2, 0.6, 1.2, torch.Generator().manual_seed(1)))
    assert torch.equal(torch.get_rng_state(), state)


@pytest.mark.parametrize("method", ["rad", "drac"])
def test_augmented_runs(method, tmp_path, monkeypatch):
    scalars = run_here("rad_drac_ppo.py", *PENDULUM, "--method", method, cwd=tmp_path, monkeypatch=monkeypatch)
    assert "charts/episodic_return" in scalars
    assert ("losses/drac_policy" in scalars) == (method == "drac") == ("losses/drac_value" in scalars)


def test_sweep_runs_each_coefficient_as_alone(tmp_path):
    (tmp_path / "sweep").mkdir()
    result = run_script("ppo_entropy_sweep.py", *PENDULUM, "--ent-coefs", "0.0", "0.5", cwd=tmp_path / "sweep")
    assert result.returncode == 0, result.stderr[-2000:]
    runs = {d.name.split("__")[1]: read_scalars(d) for d in run_dirs(tmp_path / "sweep" / "runs")}
    assert set(runs) == {"ppo_entropy_sweep_ent0", "ppo_entropy_sweep_ent0.5"}
    alone = train("ppo_entropy_sweep.py", tmp_path / "alone", *PENDULUM, "--ent-coefs", "0.5")
    assert metrics(runs["ppo_entropy_sweep_ent0.5"]) == metrics(alone)
    assert metrics(runs["ppo_entropy_sweep_ent0"]) != metrics(alone)


def test_sweep_goes_on_after_a_failure(tmp_path):
    # an infinite coefficient makes the loss non-finite in the first iteration
    result = run_script("ppo_entropy_sweep.py", *PENDULUM, "--ent-coefs", "0.0", "inf", "0.01", cwd=tmp_path)
    assert result.returncode != 0
    assert "ent_coef inf failed" in result.stderr and "non-finite loss or parameters at iteration 1" in result.stderr
    assert result.stderr.strip().splitlines()[-1] == "error: 1 of 3 runs failed (ent_coef inf)"
    finished = [d for d in run_dirs(tmp_path / "runs") if "losses/value_loss" in read_scalars(d)]
    assert sorted(d.name.split("__")[1] for d in finished) == ["ppo_entropy_sweep_ent0", "ppo_entropy_sweep_ent0.01"]


@pytest.mark.parametrize("script, flags, expected", [
    ("ppo_entropy_sweep.py", ["--ent-coefs"], "--ent-coefs needs at least one"),
    ("ppo_entropy_sweep.py", ["--ent-coefs", "0.1", "-0.5"], "--ent-coefs must be >= 0"),
    ("rad_drac_ppo.py", ["--aug-low", "1.3"], "need 0 <= --aug-low <= --aug-high"),
    ("rad_drac_ppo.py", ["--aug-low", "-0.5"], "need 0 <= --aug-low <= --aug-high"),
    ("rad_drac_ppo.py", ["--drac-coef", "-1"], "--drac-coef must be >= 0"),
    ("rad_drac_ppo.py", ["--method", "curl"], "unknown --method"),
])
def test_bad_variant_flags(script, flags, expected, tmp_path, monkeypatch, capfd):
    """Through the script's entry point in this process (test_cli.run_entry_point: what a process would print)."""
    result = run_entry_point(script, "--env-id", "Pendulum-v1", *flags, cwd=tmp_path, monkeypatch=monkeypatch,
                             capfd=capfd)
    assert result.returncode != 0 and "Traceback" not in result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:") and expected in lines[0], result.stderr
    assert not (tmp_path / "runs").exists()
