"""make_envs's wrapper chain, made cheaper, gives bitwise the numbers of the chain it replaced: CleanRL's, built of
gymnasium's own wrappers and statistics, vector-stepped with a copy of every batch."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.wrappers.utils import RunningMeanStd as GymnasiumRunningMeanStd

from conftest import load_script

PPO = load_script("ppo_continuous.py")


def reference_envs(env_id, num_envs, gamma=0.99):
    """The chain as it was (and as CleanRL writes it): gymnasium's RunningMeanStd, SyncVectorEnv's copies."""
    def thunk():
        env = gym.make(env_id)
        env = gym.wrappers.FlattenObservation(env)
        env = gym.wrappers.RecordEpisodeStatistics(env)
        env = gym.wrappers.ClipAction(env)
        env = gym.wrappers.NormalizeObservation(env)
        env = gym.wrappers.TransformObservation(env, lambda obs: np.clip(obs, -10, 10), env.observation_space)
        env = gym.wrappers.NormalizeReward(env, gamma=gamma)
        env = gym.wrappers.TransformReward(env, lambda reward: np.clip(reward, -10, 10))
        return env

    return gym.vector.SyncVectorEnv([thunk] * num_envs, autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)


def rollout(envs, steps, seed=1):
    """Everything a seeded random-action rollout returns and leaves in the statistics, arrays as bytes."""
    record = []
    obs, _ = envs.reset(seed=seed)
    rng = np.random.default_rng(seed)
    high = envs.envs[0].unwrapped.action_space.high  # ClipAction's own space is unbounded
    record.append(obs.tobytes())
    for _ in range(steps):  # actions beyond the bounds too: ClipAction's work
        action = rng.uniform(-1.5 * high, 1.5 * high, size=envs.action_space.shape).astype(envs.action_space.dtype)
        obs, reward, terminated, truncated, infos = envs.step(action)
        record += [obs.tobytes(), np.asarray(reward).tobytes(), terminated.tobytes(), truncated.tobytes()]
        if "final_obs" in infos:
            record += [np.stack(infos["final_obs"][infos["_final_obs"]]).tobytes()]
            record += [infos["final_info"]["episode"][k].tobytes() for k in ("r", "l")]
    for name in ("obs_rms", "return_rms"):
        record += [(s.mean.tobytes(), s.var.tobytes(), s.count, s.mean.dtype) for s in envs.get_attr(name)]
    record += [d.tobytes() for d in envs.get_attr("discounted_reward")]
    envs.close()
    return record


# float32 observations (Pendulum), float64 (MuJoCo), terminations (Hopper), dict observations (DeepMind Control);
# steps enough to end episodes: Pendulum truncates at 200, HalfCheetah at 1000, Hopper terminates early
@pytest.mark.parametrize("env_id, num_envs, steps", [("Pendulum-v1", 2, 450), ("HalfCheetah-v4", 1, 1100),
                                                     ("Hopper-v4", 2, 300), ("dm_control/cartpole-swingup-v0", 1, 300)])
def test_the_chain_gives_the_numbers_of_gymnasiums_chain(env_id, num_envs, steps):
    args = PPO.check_args(PPO.Args(env_id=env_id, num_envs=num_envs))
    new = rollout(PPO.make_envs(args, "unused"), steps)
    old = rollout(reference_envs(env_id, num_envs), steps)
    assert len(new) == len(old) and len(old) > 4 * steps
    assert new == old


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_the_one_sample_update_is_numpys(dtype):
    """Samples of every kind, non-finite and signed zeros too, update both statistics alike, bit for bit."""
    rng = np.random.default_rng(0)
    samples = [rng.normal(size=5) * 10.0 ** rng.integers(-8, 8, size=5) for _ in range(200)]
    samples += [np.array([0.0, -0.0, np.inf, -np.inf, np.nan])] + samples[:20]
    ours, theirs = PPO.RunningMeanStd(shape=(5,), dtype=dtype), GymnasiumRunningMeanStd(shape=(5,), dtype=dtype)
    for x in samples:
        batch = np.array([x.astype(dtype)])
        ours.update(batch)
        theirs.update(batch)
        assert (ours.mean.tobytes(), ours.var.tobytes(), ours.count) == (
            theirs.mean.tobytes(), theirs.var.tobytes(), theirs.count)
    batch = rng.normal(size=(7, 5)).astype(dtype)  # a batch of several: gymnasium's own update
    ours.update(batch)
    theirs.update(batch)
    assert ours.mean.tobytes() == theirs.mean.tobytes() and ours.var.tobytes() == theirs.var.tobytes()
