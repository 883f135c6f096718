"""Every DeepMind Control suite task builds through the scripts' wrapper chain and steps."""

import os

import numpy as np
import pytest

from conftest import load_script

os.environ.setdefault("MUJOCO_GL", "egl")
suite = pytest.importorskip("dm_control.suite")


@pytest.mark.parametrize("domain, task", suite.ALL_TASKS, ids=[f"{d}-{t}" for d, t in suite.ALL_TASKS])
def test_suite_task_steps(domain, task):
    module = load_script("rpo_continuous.py")
    args = module.check_args(module.Args(env_id=f"dm_control/{domain}-{task}-v0", num_steps=64, num_minibatches=1))
    envs = module.make_envs(args, "test")
    try:
        obs, _ = envs.reset(seed=1)
        assert obs.dtype == np.float32 and obs.ndim == 2 and obs.shape[0] == 1
        obs, reward, terminated, truncated, _ = envs.step(envs.action_space.sample())
        assert obs.dtype == np.float32 and np.isfinite(obs).all() and np.abs(obs).max() <= 10
        assert np.isfinite(reward).all()
    finally:
        envs.close()
