"""PyBullet Minitaur (paper, figure 9): the old-gym environment through the adapter in every script."""

import sys

import numpy as np

from conftest import load_script, train_here
from test_runs import TAGS

# on SMALL's settings, in this process; 1,024 steps end the first episode (at 1,000 steps at the latest)
MINITAUR = dict(env_id="MinitaurBulletEnv-v0", total_timesteps=1024)


def test_adapter_leaves_no_stand_ins_and_seeds_through_reset():
    module = load_script("rpo_continuous.py")
    had_gym = "gym" in sys.modules
    env = module.MinitaurEnv()
    assert ("gym" in sys.modules) == had_gym and "pkg_resources" not in sys.modules
    # the old-gym package and its modules (pybullet_envs_gymnasium, another package, may be loaded by other tests)
    assert not [name for name in sys.modules if name == "pybullet_envs" or name.startswith("pybullet_envs.")]
    assert env.observation_space.shape == (28,) and env.action_space.shape == (8,)
    assert env.observation_space.dtype == env.action_space.dtype == np.float32
    first, _ = env.reset(seed=5)
    again, _ = env.reset(seed=5)
    other, _ = env.reset(seed=6)
    assert first.dtype == np.float32 and np.array_equal(first, again) and not np.array_equal(first, other)
    obs, reward, terminated, truncated, info = env.step(np.zeros(8, dtype=np.float32))
    assert obs.shape == (28,) and isinstance(reward, float) and truncated is False


def test_episode_limit_is_truncation():
    module = load_script("rpo_continuous.py")
    args = module.check_args(module.Args(env_id="MinitaurBulletEnv-v0", num_steps=64, num_minibatches=1))
    envs = module.make_envs(args, "test")
    try:
        assert envs.envs[0].spec.max_episode_steps == 1000
    finally:
        envs.close()


def test_short_run_on_minitaur(script, tmp_path):
    scalars = train_here(script, tmp_path, **MINITAUR)
    for tag in TAGS:
        assert tag in scalars, tag


def test_same_seed_same_first_episode(tmp_path):
    first = train_here("rpo_continuous.py", tmp_path / "a", **MINITAUR, seed=4)
    second = train_here("rpo_continuous.py", tmp_path / "b", **MINITAUR, seed=4)
    assert first["charts/episodic_return"][0] == second["charts/episodic_return"][0]
