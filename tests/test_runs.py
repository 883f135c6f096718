"""Short real runs of every script on each environment family: the TensorBoard tags are written,
a seed reproduces its run, and RPO at alpha 0 is PPO."""

import pytest
import torch

from conftest import SMALL, load_script, metrics, run_here, train, train_here, train_in_process

TAGS = ["charts/episodic_return", "charts/episodic_length", "charts/learning_rate", "charts/SPS",
        "charts/rpo_alpha", "losses/value_loss", "losses/policy_loss", "losses/entropy",
        "losses/old_approx_kl", "losses/approx_kl", "losses/clipfrac", "losses/explained_variance"]
# one task per family; steps enough to end an episode (Pendulum: 200; the others: at most 1000)
FAMILIES = {"Pendulum-v1": 256, "HalfCheetah-v4": 1024, "dm_control/cartpole-swingup-v0": 1024,
            "HopperBulletEnv-v0": 1024}


@pytest.mark.parametrize("env_id", FAMILIES)
def test_short_run_writes_every_tag(script, env_id, tmp_path):
    """The script's train() in this process, on SMALL's settings (the command line's way to them, parse_args, is
    the same block in every script, and the processes of test_same_seed_same_run go through it)."""
    scalars = train_here(script, tmp_path, env_id=env_id, total_timesteps=FAMILIES[env_id])
    for tag in TAGS:
        assert tag in scalars, tag
    iterations = FAMILIES[env_id] // 128
    assert [step for step, _ in scalars["losses/value_loss"]] == [128 * (i + 1) for i in range(iterations)]
    assert all(v == v for _, v in scalars["losses/policy_loss"])  # finite, not NaN


def test_same_seed_same_run(script, tmp_path):
    flags = ["--env-id", "Pendulum-v1", "--total-timesteps", "512", *SMALL, "--seed", "3"]
    first = train(script, tmp_path / "a", *flags)
    second = train(script, tmp_path / "b", *flags)
    assert len(first["charts/episodic_return"]) == 2
    assert metrics(first) == metrics(second)


def test_rpo_at_alpha_zero_is_ppo(tmp_path):
    flags = ["--env-id", "Pendulum-v1", "--total-timesteps", "512", *SMALL]
    ppo = train("ppo_continuous.py", tmp_path / "ppo", *flags)
    rpo0 = train("rpo_continuous.py", tmp_path / "rpo", *flags, "--rpo-alpha", "0")
    rpo = train("rpo_continuous.py", tmp_path / "rpo05", *flags)
    assert metrics(ppo) == metrics(rpo0)
    assert metrics(rpo)["losses/policy_loss"] != metrics(ppo)["losses/policy_loss"]


@pytest.mark.parametrize("flags", [["--dist", "laplace"], ["--dist", "gumbel"], ["--bootstrap-truncated"],
                                   ["--num-envs", "2", "--target-kl", "0.01"], ["--no-anneal-lr", "--no-clip-vloss"]])
def test_options_run(flags, tmp_path, monkeypatch):
    scalars = run_here("rpo_continuous.py", "--env-id", "Pendulum-v1", "--total-timesteps", "512", *SMALL, *flags,
                       cwd=tmp_path, monkeypatch=monkeypatch)
    assert "charts/episodic_return" in scalars and "losses/entropy" in scalars


def test_bootstrap_truncated_changes_the_update(tmp_path, monkeypatch):
    flags = ["--env-id", "Pendulum-v1", "--total-timesteps", "512", *SMALL]
    plain = run_here("ppo_continuous.py", *flags, cwd=tmp_path / "a", monkeypatch=monkeypatch)
    boot = run_here("ppo_continuous.py", *flags, "--bootstrap-truncated", cwd=tmp_path / "b", monkeypatch=monkeypatch)
    # Pendulum only truncates (at 200 steps): the first iteration ends no episode, so it is the same
    assert plain["losses/value_loss"][0] == boot["losses/value_loss"][0]
    assert plain["losses/value_loss"][-1] != boot["losses/value_loss"][-1]




def test_torch_threads_sets_torch_s_intra_op_threads(tmp_path):
    """--torch-threads is the run's torch.get_num_threads(); the default, 1, is the one measured fastest here."""
    module, before = load_script("ppo_continuous.py"), torch.get_num_threads()
    try:
        train_in_process(module, tmp_path / "two", torch_threads=2)
        assert torch.get_num_threads() == 2
        train_in_process(module, tmp_path / "default")
        assert torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(before)
