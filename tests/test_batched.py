"""rpo_continuous_batched.py: IsaacGym's Cartpole and BallBalance as batched MuJoCo worlds (warp's and C's), checked
against the spec (the task spec of docs/batched.md, "the spec" here) and against mujoco's own step; its training,
PPO at alpha 0, resume."""

import csv
import functools
import importlib.util
import json
import math
import random
import re
import shutil
import signal
import subprocess
import sys
import time

import mujoco
import numpy as np
import pytest
import torch

from conftest import ROOT, load_script, read_scalars, run_dirs, run_script, sigterm_on_step, train_in_process

# skipped only where mujoco-warp is not installed: a mujoco-warp that is there but breaks on import (a version that
# does not fit, say) fails the warp tests rather than skipping the file
if importlib.util.find_spec("mujoco_warp") is None:
    pytest.skip("mujoco-warp is not installed: pip install \".[batched]\"", allow_module_level=True)
SCRIPT = "rpo_continuous_batched.py"
B = load_script(SCRIPT)
# a few iterations of every part of the loop, eager (compiling has its own tests)
# the task tests run on both simulators: mujoco_warp's kernels (the GPU's code, here on the CPU) and MuJoCo's C step
ENGINES = pytest.mark.parametrize("engine", ["warp", "mujoco"])
TINY = ["--num-envs", "32", "--num-steps", "16", "--num-minibatches", "2", "--update-epochs", "2", "--no-compile"]


def steps(env, action, n):
    for _ in range(n):
        out = env.step(torch.full((env.num_envs, env.action_dim), float(action)))
    return out


# Cartpole (the spec's Cartpole)

@ENGINES
def test_cartpole_first_step_resets_every_world_into_the_spec_ranges(engine):
    env = B.Cartpole(256, seed=1, device="cpu", engine=engine)
    assert torch.equal(env.reset(), torch.zeros(256, 4))  # IsaacGym's reset(): the zero buffer
    obs, reward, done, _ = env.step(torch.zeros(256, 1))
    assert not done.any() and (env.progress == 0).all()
    assert (obs[:, [0, 2]].abs() <= 0.1).all() and (obs[:, [1, 3]].abs() <= 0.25).all()
    assert obs[:, [0, 2]].abs().max() > 0.09 and obs[:, [1, 3]].abs().max() > 0.24  # the whole ranges
    assert obs[:, 0].std() > 0.03 and abs(np.corrcoef(obs[:, 0], obs[:, 2])[0, 1]) < 0.2  # per world and state


@ENGINES
def test_cartpole_reward_is_the_spec_formula(engine):
    env = B.Cartpole(64, seed=2, device="cpu", engine=engine)
    env.step(torch.zeros(64, 1))
    env.qpos[:, 0], env.qpos[:, 1] = torch.linspace(-1, 1, 64), torch.linspace(-0.5, 0.5, 64)
    env.qvel[:, 0], env.qvel[:, 1] = torch.linspace(2, -2, 64), torch.linspace(-1, 3, 64)
    obs, reward, done, _ = env.step(torch.linspace(-0.2, 0.2, 64)[:, None])
    x_dot, theta, theta_dot = env.qvel[:, 0], env.qpos[:, 1], env.qvel[:, 1]  # unclipped, as the reward sees them
    assert not done.any() and obs[:, 3].abs().max() > 2
    assert torch.allclose(reward, 1 - theta ** 2 - 0.01 * x_dot.abs() - 0.005 * theta_dot.abs(), atol=1e-6)
    env.qpos.zero_()
    env.qvel.zero_()
    _, reward, _, _ = env.step(torch.zeros(64, 1))
    assert torch.allclose(reward, torch.ones(64), atol=1e-4)  # upright and still: the maximum, 1


@ENGINES
def test_cartpole_force_is_400_newtons_times_the_clamped_action(engine):
    env = B.Cartpole(3, seed=3, device="cpu", engine=engine)
    env.step(torch.zeros(3, 1))
    env.step(torch.tensor([[0.5], [2.0], [-7.0]]))
    assert torch.allclose(env.ctrl[:, 0], torch.tensor([0.5, 1.0, -1.0]))
    assert B.mujoco.MjModel.from_xml_string(B.CARTPOLE_XML).actuator_gear[0, 0] == 400


@ENGINES
def test_cartpole_failure_pays_minus_two_and_resets_on_the_next_step_only_there(engine):
    env = B.Cartpole(64, seed=4, device="cpu", engine=engine)
    env.step(torch.zeros(64, 1))
    env.qpos[5, 0], env.qpos[9, 1] = 3.5, 1.7  # beyond |x| 3, beyond |theta| pi/2
    obs, reward, done, (returns, lengths) = env.step(torch.zeros(64, 1))
    assert reward[5] == reward[9] == -2.0 and done[5] and done[9] and done.sum() == 2
    assert obs[5, 0] > 3.0 and obs[9, 2] > 1.6 and returns[5] < 0  # the terminal observations, their returns
    assert (reward[done.logical_not()] > 0.9).all()
    obs, reward, done, _ = env.step(torch.ones(64, 1))
    assert env.progress[5] == env.progress[9] == 0 and obs[5, 0].abs() <= 0.1 and not done.any()
    assert (env.progress[[i for i in range(64) if i not in (5, 9)]] == 2).all()


@ENGINES
def test_cartpole_observations_are_clipped_but_not_the_reward(engine):
    env = B.Cartpole(2, seed=5, device="cpu", engine=engine)
    env.step(torch.zeros(2, 1))
    env.qvel[0, 1] = 40.0
    obs, reward, _, _ = env.step(torch.zeros(2, 1))
    assert obs[0, 3] == 5.0 and reward[0] < 1 - 0.005 * 30


@ENGINES
def test_cartpole_episodes_are_500_steps(engine):
    env = B.Cartpole(4, seed=6, device="cpu", engine=engine)
    env.substeps = 0  # the episodes' bookkeeping is what is checked, the state held: no physics keeps 1000 steps short
    lengths, ends, returns = [], [], []
    for k in range(1, 1001):
        env.qpos.zero_()  # held upright: only the timeout ends an episode
        env.qvel.zero_()
        _, _, done, (episode_return, length) = env.step(torch.zeros(4, 1))
        if done.any():
            lengths, returns = lengths + length[done].tolist(), returns + episode_return[done].tolist()
            ends.append(k)
    assert lengths[:8] == [500] * 8 and ends[:2] == [500, 1000]  # the first step (a reset) counts, as in IsaacGym
    assert all(499 < r <= 500 for r in returns)


def test_cartpole_batched_step_is_mujocos():
    env = B.Cartpole(8, seed=7, device="cpu", engine="warp")
    env.step(torch.zeros(8, 1))
    start_q, start_v = env.qpos.double().numpy().copy(), env.qvel.double().numpy().copy()
    # random, and small enough that no world fails (a reset would overwrite it)
    actions = 0.05 * torch.randn(10, 8, 1, generator=torch.Generator().manual_seed(7))
    for action in actions:
        assert not env.step(action)[2].any()
    model = mujoco.MjModel.from_xml_string(B.CARTPOLE_XML)
    data = mujoco.MjData(model)
    for w in range(8):
        data.qpos[:], data.qvel[:] = start_q[w], start_v[w]
        for action in actions[:, w, 0].tolist():
            data.ctrl[:] = action
            for _ in range(B.Cartpole.substeps):
                mujoco.mj_step(model, data)
        assert np.abs(data.qpos - env.qpos[w].numpy()).max() < 1e-3, w
    assert np.abs(env.qpos.numpy() - start_q).max() > 0.05  # the actions moved the worlds


# BallBalance (the spec's BallBalance)

@pytest.fixture(scope="module", params=["warp", "mujoco"])
def ball_balance(request):
    env = B.BallBalance(128, seed=8, device="cpu", engine=request.param)
    return env, env.step(torch.zeros(128, 3))


def test_ball_balance_model_is_the_spec_s():
    model = mujoco.MjModel.from_xml_string(B.ball_balance_xml())
    assert (model.nq, model.nv, model.nu, model.neq) == (20, 18, 3, 3)
    assert np.allclose(model.body_mass[1:], [1.5708] + [0.4859] * 6 + [0.83776], atol=1e-4)  # tray, legs, ball
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    for j, yaw in enumerate((0, 120, 240)):
        lower = model.body(f"lower_leg{j}").id
        foot = data.xpos[lower] + data.xmat[lower].reshape(3, 3) @ [0, 0, 0.18]
        t = math.radians(yaw)
        assert np.allclose(foot, [0.4 * math.cos(t), 0.4 * math.sin(t), 0.02], atol=1e-4)
        hip = model.joint(f"hip{j}").id
        assert np.allclose(data.xaxis[hip], [-math.sin(t), math.cos(t), 0], atol=1e-5)  # tangential
        assert np.allclose(np.degrees(model.jnt_range[hip]), [-45, 45])
        assert np.allclose(np.degrees(model.jnt_range[model.joint(f"knee{j}").id]), [-70, 90])
    assert np.allclose(model.actuator_gainprm[:, 0], 4000) and np.allclose(model.actuator_biasprm[:, 2], -100)


def test_ball_balance_resets_draw_the_ball_in_the_spec_ranges(ball_balance):
    env, (obs, reward, done, _) = ball_balance
    assert not done.any() and (env.progress == 1).all()
    assert torch.allclose(env.qpos[:, 2], torch.tensor(0.5585), atol=1e-3)  # the tray, level, at rest
    ball, velocity = env.qpos[:, 13:16], env.qvel[:, 12:15]  # after one 0.01 s step of falling
    radius = ball[:, :2].norm(dim=1)
    assert radius.min() >= 0.0009 and radius.max() <= 0.5 and radius.max() > 0.45
    assert ball[:, 2].min() > 1.0 - 0.06 and ball[:, 2].max() <= 2.0 and ball[:, 2].max() > 1.9
    assert torch.allclose(velocity[:, 2], torch.tensor(-5.0 - 9.81 * 0.01), atol=1e-3)
    horizontal = velocity[:, :2]
    assert horizontal.norm(dim=1).max() <= 5.0 and horizontal.norm(dim=1).max() > 3.0
    assert ((horizontal * ball[:, :2]).sum(1) <= 1e-6).all()  # toward the tray's axis
    assert (reward > 0.04).all() and (reward < 0.2).all()  # the spec: about 0.05-0.13 after a reset


def test_ball_balance_reward_is_the_spec_formula(ball_balance):
    env, _ = ball_balance
    _, reward, _, _ = env.step(torch.zeros(128, 3))
    ball, velocity = env.qpos[:, 13:16], env.qvel[:, 12:15]  # unclipped, as the reward sees them
    expected = 1 / (1 + (ball - torch.tensor([0, 0, 0.7])).norm(dim=1)) / (1 + velocity.norm(dim=1))
    assert torch.allclose(reward, expected, atol=1e-6)


@pytest.fixture(scope="module", params=["warp", "mujoco"])
def at_rest(request):
    """Two worlds come to rest, the knees held at 0, 30 steps after their reset: world 0's ball held away from the
    bot, world 1's set down at the tray's centre to settle there. Their last step's observation and reward."""
    env = B.BallBalance(2, seed=9, device="cpu", engine=request.param)
    env.step(torch.zeros(2, 3))
    env.qpos[1, 13:16], env.qvel[1, 12:18] = torch.tensor([0.0, 0.0, 0.67]), 0.0
    for _ in range(30):
        env.qpos[0, 13:16], env.qvel[0, 12:18] = torch.tensor([3.0, 3.0, 0.3]), 0.0  # away, at rest
        obs, reward, _, _ = env.step(torch.zeros(2, 3))
    return obs, reward


def test_ball_balance_rewards_a_ball_at_rest_on_the_tray_s_centre_0_970(at_rest):
    _, reward = at_rest
    assert torch.allclose(reward[1], torch.tensor(0.970), atol=0.003)  # the spec's reference


def test_ball_balance_sensors_read_the_legs_wrench_on_the_tray(at_rest):
    """At rest the legs and the ball hold up the tray's weight, whether the ball is on it or not (F = (0, 0, m g):
    the observed F_x is 0), and each sensor's torque is that force's about its point, observed by axis."""
    obs, _ = at_rest
    force = torch.tensor([0, 0, 1.5708 * 9.81])  # the tray's weight
    for world in (0, 1):
        assert torch.allclose(obs[world, 12:15] * 20, torch.zeros(3), atol=0.02), world
        for j, t in enumerate((0.0, 2 * math.pi / 3, 4 * math.pi / 3)):
            s = torch.tensor([0.4 * math.cos(t), 0.4 * math.sin(t), 0.0])
            torque = obs[world, [15 + j, 18 + j, 21 + j]] * 20  # tau_x, tau_y, tau_z of sensor j
            assert torch.allclose(torque, torch.cross(force, s, dim=0), atol=0.02), (world, j)


@ENGINES
def test_ball_balance_actions_move_the_knee_targets_within_their_limits(engine):
    env = B.BallBalance(3, seed=11, device="cpu", engine=engine)
    env.substeps = 1  # the targets are what is checked, not the physics: one substep keeps 52 steps short
    env.step(torch.ones(3, 3))  # a reset step: its action has no effect
    assert torch.equal(env.targets, torch.zeros(3, 3))
    env.step(torch.tensor([[0.5, -0.25, 3.0]] * 3))
    assert torch.allclose(env.targets[0], torch.tensor([0.1, -0.05, 0.2]))  # 0.2 rad per unit, clamped to 1
    steps(env, 1.0, 20)
    assert torch.allclose(env.targets, torch.tensor(math.radians(90)))
    steps(env, -1.0, 30)
    assert torch.allclose(env.targets, torch.tensor(math.radians(-70)))
    assert torch.equal(env.ctrl, env.targets)


@ENGINES
def test_ball_balance_ends_when_the_ball_falls_and_resets_only_there(engine):
    env = B.BallBalance(8, seed=12, device="cpu", engine=engine)
    env.step(torch.zeros(8, 3))
    env.step(torch.ones(8, 3))
    env.qpos[3, 13:16] = torch.tensor([2.0, 0.0, 0.12])  # world 3's ball on the floor
    _, _, done, (returns, lengths) = env.step(torch.ones(8, 3))
    assert done[3] and done.sum() == 1 and lengths[3] == 3
    targets_before = env.targets.clone()
    _, _, done, _ = env.step(torch.ones(8, 3))
    assert env.progress[3] == 1 and (env.progress[torch.arange(8) != 3] == 4).all()
    assert env.qpos[3, 15] > 0.9 and torch.equal(env.targets[3], torch.zeros(3))  # a fresh ball; targets back to 0
    assert torch.allclose(env.targets[0], (targets_before[0] + 0.2).clamp(max=math.radians(90)))


@ENGINES
def test_ball_balance_episodes_are_499_steps(engine):
    env = B.BallBalance(2, seed=13, device="cpu", engine=engine)
    env.substeps = 0  # the episodes' bookkeeping is what is checked, the ball held: no physics keeps 1000 steps short
    ends = []
    for k in range(1, 1000):
        env.qpos[:, 13:16], env.qvel[:, 12:18] = torch.tensor([0.0, 0.0, 0.67]), 0.0  # never falls
        _, _, done, (_, length) = env.step(torch.zeros(2, 3))
        if done.any():
            ends.append((k, length[0].item()))
    assert ends == [(499, 499), (998, 499)]


def test_ball_balance_batched_step_is_mujocos_without_the_ball():
    env = B.BallBalance(4, seed=14, device="cpu", engine="warp")
    env.step(torch.zeros(4, 3))
    env.qpos[:, 13:16], env.qvel[:, 12:18] = torch.tensor([3.0, 3.0, 0.3]), 0.0
    start_q, start_v = env.qpos.double().numpy().copy(), env.qvel.double().numpy().copy()
    actions = torch.tensor([[0.3, -0.2, 0.1], [0.0, 0.0, 0.0], [-0.4, 0.4, 0.0], [0.2, 0.2, 0.2]])
    for _ in range(5):
        env.step(actions)
    model = mujoco.MjModel.from_xml_string(B.ball_balance_xml())
    data = mujoco.MjData(model)
    for w in range(4):
        data.qpos[:], data.qvel[:] = start_q[w], start_v[w]
        for k in range(1, 6):
            data.ctrl[:] = np.clip(0.2 * k * actions[w].numpy(), math.radians(-70), math.radians(90))
            for _ in range(B.BallBalance.substeps):
                mujoco.mj_step(model, data)
        # float32 here, float64 there, on a stiff closed loop whose tray moves decimetres
        assert np.abs(data.qpos[:13] - env.qpos[w, :13].numpy()).max() < 1e-2, w


# BallBalance's rigidity (the spec's pinned feet): IsaacGym's attractors hold the feet on their points and its PhysX
# limits stop the hips at 45 deg, whatever the knees are sent. Checked under an untrained policy's actions: the knee
# targets integrate 0.2 clip(N(0, 1), -1, 1) rad a step (the task's clamp and scale), the ball dropped as a reset drops
# it.
FEET = np.array([[0.4 * math.cos(t), 0.4 * math.sin(t), 0.02] for t in (0, 2 * math.pi / 3, 4 * math.pi / 3)])
SENSORS = np.array([[0.4 * math.cos(t), 0.4 * math.sin(t), 0.0] for t in (0, 2 * math.pi / 3, 4 * math.pi / 3)])


def feet_off_their_points(model, data):
    """How far each foot (the lower leg's point (0, 0, 0.18)) is from its pinned point, from data's qpos."""
    mujoco.mj_kinematics(model, data)
    return [np.linalg.norm(data.xpos[body] + data.xmat[body].reshape(3, 3) @ [0, 0, 0.18] - FEET[j])
            for j, body in enumerate(model.body(f"lower_leg{j}").id for j in range(3))]


def assert_rigid(feet, hips, tray, finite):
    """Feet within 1 cm of their points, hips within their +-45 deg and 1 deg more, the tray above the floor (rigid
    legs with folded knees can take it down to about 0.23 m), every value finite."""
    assert finite
    assert max(feet) < 0.01, f"a foot {100 * max(feet):.1f} cm from its point"
    assert max(hips) < 46.0, f"a hip at {max(hips):.1f} deg"
    assert min(tray) > 0.1, f"the tray down to {min(tray):.2f} m"


def test_ball_balance_holds_under_random_actions_in_mujocos_step():
    model = mujoco.MjModel.from_xml_string(B.ball_balance_xml())
    data = mujoco.MjData(model)
    rng = np.random.default_rng(0)
    feet, hips, tray, finite = [], [], [], True
    for _ in range(48):
        mujoco.mj_resetData(model, data)
        # the ball as a reset draws it (the spec's reset)
        radius, phi, z = 0.001 + 0.499 * rng.random(), rng.uniform(-math.pi, math.pi), 1 + rng.random()
        data.qpos[13:16] = radius * math.cos(phi), radius * math.sin(phi), z
        inward = -(radius - 0.001) / 0.499 * 5 * rng.random()
        data.qvel[12:15] = inward * math.cos(phi), inward * math.sin(phi), -5.0
        targets = np.zeros(3)
        for _ in range(150):
            targets = np.clip(targets + 0.2 * np.clip(rng.standard_normal(3), -1, 1), math.radians(-70),
                              math.radians(90))
            data.ctrl[:] = targets
            for _ in range(B.BallBalance.substeps):
                mujoco.mj_step(model, data)
            # mj_step resets a world that blew up (and warns): that counts as not finite
            finite &= bool(np.isfinite(data.qpos).all() and np.isfinite(data.qvel).all()
                           and data.warning[mujoco.mjtWarning.mjWARN_BADQACC].number == 0)
            feet += feet_off_their_points(model, data)
            hips.append(math.degrees(np.abs(data.qpos[[7, 9, 11]]).max()))
            tray.append(data.qpos[2])
    assert_rigid(feet, hips, tray, finite)


@pytest.fixture(scope="module", params=["warp", "mujoco"])
def random_actions(request):
    """The batched task under an untrained policy's actions (64 worlds, 60 steps; the task clamps N(0, 1) to [-1, 1]),
    with its own balls and resets (a world whose ball falls starts again). Per step: every world's state after it
    and the states each of its substeps started from (substeps, worlds, ...: the states its forces and poses are
    of), the knee targets, the sensors' readings (worlds, 3, (F, tau_j)), the tray rotation they turn by (the last
    substep's), the observation, and whether every value was finite."""
    env = B.BallBalance(64, seed=15, device="cpu", engine=request.param)
    starts, record = {w: [] for w in range(64)}, []
    with pytest.MonkeyPatch.context() as monkeypatch:
        if env.engine == "warp":
            step = env.mjw.step

            def recording_step(model, data):
                for w, state in enumerate(zip(env.qpos.double().numpy().copy(), env.qvel.double().numpy().copy())):
                    starts[w].append(state)
                step(model, data)

            monkeypatch.setattr(env, "mjw", type("Recording", (), {"step": staticmethod(recording_step)}))
        else:
            step, world = mujoco.mj_step, {id(data): w for w, data in enumerate(env.worlds)}

            def recording_step(model, data):
                starts[world[id(data)]].append((data.qpos.copy(), data.qvel.copy()))
                step(model, data)

            monkeypatch.setattr(mujoco, "mj_step", recording_step)
        generator = torch.Generator().manual_seed(15)
        for _ in range(60):
            obs, reward, _, _ = env.step(torch.randn(64, 3, generator=generator))
            finite = bool(all(torch.isfinite(t).all() for t in (env.qpos, env.qvel, obs, reward)))
            qpos, qvel = (np.array([[state[i] for state in starts[w]] for w in range(64)]).swapaxes(0, 1)
                          for i in (0, 1))
            assert len(qpos) == env.substeps
            rotation = env.rotation(env.xquat[:, env.tray].float())  # the last substep's start, as the sensors turn
            record.append((env.qpos.double().numpy().copy(), qpos, qvel, env.ctrl.double().numpy().copy(),
                           env.sensor_readings().double().numpy(), rotation.double().numpy(), obs.double().numpy(),
                           finite))
            for w in range(64):
                starts[w].clear()
    return env, record


def test_ball_balance_holds_under_random_actions_in_the_batched_task(random_actions):
    env, record = random_actions
    model, data = env.mj_model, mujoco.MjData(env.mj_model)
    feet, hips, tray = [], [], []
    for after, *_ in record:
        for q in after:
            data.qpos[:] = q
            feet += feet_off_their_points(model, data)
            hips.append(math.degrees(np.abs(q[[7, 9, 11]]).max()))
            tray.append(q[2])
    assert_rigid(feet, hips, tray, all(finite for *_, finite in record))


def tray_wrench(model, data):
    """The wrench the legs and the ball put on the tray, computed from MuJoCo's own quantities after mj_forward (not
    the tray's motion): minus the hip joints' interaction forces (cfrc_int of the upper legs: the tray's force on
    each) plus the ball's contact forces on the tray (mj_contactForce); as (F, tau_0, tau_1, tau_2) in tray axes,
    each torque about its sensor's point."""
    mujoco.mj_rnePostConstraint(model, data)
    tray = model.body("tray").id
    centre = data.subtree_com[model.body_rootid[tray]]  # the point cfrc_int's torques are about
    force, torque = np.zeros(3), np.zeros(3)
    for j in range(3):
        leg = model.body(f"upper_leg{j}").id
        torque -= data.cfrc_int[leg, :3]
        force -= data.cfrc_int[leg, 3:]
    tray_geom, contact_force = model.body_geomadr[tray], np.zeros(6)
    for i, contact in enumerate(data.contact[:data.ncon]):
        if tray_geom in (contact.geom1, contact.geom2):
            mujoco.mj_contactForce(model, data, i, contact_force)  # in the contact frame, geom1's on geom2
            f = contact.frame.reshape(3, 3).T @ contact_force[:3] * (1 if contact.geom2 == tray_geom else -1)
            force, torque = force + f, torque + np.cross(contact.pos - centre, f)
    rotation, origin = data.xmat[tray].reshape(3, 3), data.xpos[tray]
    about_sensors = [torque + np.cross(centre - (origin + rotation @ s), force) for s in SENSORS]
    return np.concatenate([rotation.T @ v for v in (force, *about_sensors)]), data.ncon


def test_ball_balance_tray_rotation_is_mujocos_xmat_while_the_tray_tilts(random_actions):
    """Issue 31: mujoco-warp >= 4.1's Data has no xmat (CI's pinned 4.0 hid it). On the installed versions, the tray
    rotation the sensors turn by (from xquat, on both engines) is MuJoCo C's own data.xmat of the same state, under
    random actions that tilt the tray by over 10 deg."""
    env, record = random_actions
    model, data = env.mj_model, mujoco.MjData(env.mj_model)
    tray, errors, tilts = model.body("tray").id, [], []
    for _, qpos, _, _, _, rotation, _, _ in record:
        for w in range(64):
            data.qpos[:] = qpos[-1, w]  # the last substep's start
            mujoco.mj_kinematics(model, data)
            errors.append(np.abs(rotation[w] - data.xmat[tray].reshape(3, 3)).max())
            tilts.append(math.degrees(math.acos(min(1.0, data.xmat[tray, 8]))))
    assert max(tilts) > 10 and max(errors) < 1e-5, (max(tilts), max(errors))  # float32's rounding: about 1e-7


@pytest.fixture(scope="module")
def substep_wrenches(random_actions):
    """Worlds 0-15 after the first 3 steps of random_actions (which reset, the ball still above the tray): the wrench
    computed from MuJoCo's own quantities (tray_wrench) in the state each substep started from, (steps, substeps,
    worlds, 12); the tray's largest angular acceleration and how many states had the ball on the tray."""
    env, record = random_actions
    model, data = env.mj_model, mujoco.MjData(env.mj_model)
    tray_geom, wrenches, spin, ball_contacts = model.body_geomadr[model.body("tray").id], [], 0.0, 0
    for _, qpos, qvel, ctrl, *_ in record[3:]:
        wrenches.append(np.zeros((len(qpos), 16, 12)))
        for k in range(len(qpos)):
            for w in range(16):
                data.qpos[:], data.qvel[:], data.ctrl[:] = qpos[k, w], qvel[k, w], ctrl[w]
                mujoco.mj_forward(model, data)
                wrenches[-1][k, w], ncon = tray_wrench(model, data)
                ball_contacts += any(tray_geom in (c.geom1, c.geom2) for c in data.contact[:ncon])
                spin = max(spin, np.linalg.norm(data.qacc[3:6]))
    return np.array(wrenches), spin, ball_contacts


def test_ball_balance_sensors_read_the_step_s_mean_wrench_while_the_tray_moves(random_actions, substep_wrenches):
    """PhysX reads its one 10 ms step: the sensors are the mean over the step's substeps of the wrench computed from
    MuJoCo's own quantities in each substep's starting state, not the last substep's (which differs from it by up to
    the step's whole reading)."""
    _, record = random_actions
    wrenches, spin, ball_contacts = substep_wrenches
    errors, off_the_mean = [], []
    for (*_, readings, _, _, _), wrench in zip(record[3:], wrenches):
        mean, last = wrench.mean(0), wrench[-1]
        for w in range(16):
            # against the world's largest substep reading: float32 and the solver's tolerance there (the net
            # wrench is a difference of the hips' forces, up to thousands of N against the servos), float64 here
            scale = 1.0 + np.abs(wrench[:, w]).max()
            force, torques = mean[w, :3], mean[w, 3:].reshape(3, 3)
            errors += [np.abs(readings[w, j] - np.concatenate([force, torques[j]])).max() / scale for j in range(3)]
            off_the_mean.append(np.abs(last[w] - mean[w]).max() / scale)
    assert spin > 100 and ball_contacts > 100  # a moving tray (its tilt: the test above), the ball on it
    assert max(off_the_mean) > 0.1  # the last substep's is another quantity
    assert max(errors) < 0.01, f"a sensor off by {100 * max(errors):.2f}% of its world's largest reading"


def test_ball_balance_observes_the_sensors_as_isaacgym_s_code_lays_them_out(random_actions, substep_wrenches):
    """IsaacGym views the sensors as (envs, 3, 6) and observes forces[..., 0] (F_x thrice), then torques[..., 0],
    [..., 1], [..., 2] (tau_x of sensors 0, 1, 2, their tau_y, their tau_z), each / 20 and clipped to 5: dims 12:24
    against the step's mean wrench computed from MuJoCo's own quantities."""
    _, record = random_actions
    wrenches, _, _ = substep_wrenches
    errors, unclipped = [], 0
    for (*_, obs, _), wrench in zip(record[3:], wrenches):
        mean = wrench.mean(0)
        for w in range(16):
            torques = mean[w, 3:].reshape(3, 3)  # sensor by axis
            isaacgym = np.concatenate([[mean[w, 0]] * 3, torques[:, 0], torques[:, 1], torques[:, 2]])
            expected = np.clip(isaacgym / 20, -5, 5)
            errors.append(np.abs(obs[w, 12:24] - expected).max() * 20 / (1.0 + np.abs(wrench[:, w]).max()))
            unclipped += (np.abs(isaacgym) > 2.0) & (np.abs(isaacgym) < 95)  # the values the check can tell apart
    assert unclipped.min() > 50, unclipped
    assert max(errors) < 0.01, f"an observed sensor off by {100 * max(errors):.2f}% of its world's largest reading"


def test_ball_balance_ball_sinks_into_the_tray_a_few_mm_at_most(random_actions):
    """PhysX's contacts are rigid: the ball, dropped by each reset at up to 7 m/s and then carried by the tray under
    random actions, never sinks more than a few mm into the tray: its centre's height above the tray's mid-plane in
    tray axes against the radius 0.1 plus the half-thickness 0.01, in every substep's state (MuJoCo's default
    contacts let it sink 5 cm)."""
    _, record = random_actions
    qpos = np.concatenate([np.concatenate([substeps, after[None]]) for after, substeps, *_ in record]).reshape(-1, 20)
    rotation = np.zeros((len(qpos), 9))
    for quat, matrix in zip(qpos[:, 3:7], rotation):
        mujoco.mju_quat2Mat(matrix, quat)
    ball = np.einsum("nji,nj->ni", rotation.reshape(-1, 3, 3), qpos[:, 13:16] - qpos[:, :3])  # in tray axes
    over = (np.hypot(ball[:, 0], ball[:, 1]) < 0.5) & (ball[:, 2] > 0)
    sinks = 0.11 - ball[over, 2]
    assert (sinks > 0).sum() > 1000  # the ball on the tray, in its landings and after
    # the landing: up to 3.6 mm a substep before a contact is seen; then the tray's acceleration over the stiffest
    # contact the 0.5 ms substep resolves
    assert sinks.max() < 0.007, f"the ball {1000 * sinks.max():.1f} mm into the tray"


@ENGINES
def test_ball_balance_resets_draw_the_spec_s_distributions(engine):
    """The spec's reset: radius d ~ U(0.001, 0.5), phi ~ U(-pi, pi), z ~ U(1, 2), the horizontal speed
    -(d - 0.001) / 0.499 x U(0, 5) toward the axis, vz -5; over many resets (Kolmogorov-Smirnov distances at 2048
    draws, 0.036 at 1%)."""
    n = 2048
    env = B.BallBalance(n, seed=17, device="cpu", engine=engine)
    env.substeps = 1  # the draws are what is checked: the ball's flight after them, one substep, is undone below
    env.step(torch.zeros(n, 3))  # every world resets at its first step, then flies freely for T
    ball, velocity = env.qpos[:, 13:16].double().numpy(), env.qvel[:, 12:15].double().numpy()
    h, substeps = env.mj_model.opt.timestep, env.substeps
    T = h * substeps
    assert np.allclose(velocity[:, 2], -5.0 - 9.81 * T, atol=1e-4)  # vz -5 exactly
    xy = ball[:, :2] - velocity[:, :2] * T  # where the reset put the ball
    z = ball[:, 2] + 5.0 * T + 9.81 * h * h * substeps * (substeps + 1) / 2
    radius, phi = np.linalg.norm(xy, axis=1), np.arctan2(xy[:, 1], xy[:, 0])
    outward = (velocity[:, :2] * xy).sum(1) / radius
    across = (xy[:, 0] * velocity[:, 1] - xy[:, 1] * velocity[:, 0]) / radius
    assert np.abs(across).max() < 1e-4 and (outward <= 1e-6).all()  # aimed at the axis
    u = -outward / ((radius - 0.001) / 0.499)  # the speed over its radius scale: U(0, 5)
    u = u[radius > 0.01]

    def ks(samples, low, high):
        x, cdf = np.sort(samples), (np.arange(len(samples)) + 1) / len(samples)
        uniform = np.clip((x - low) / (high - low), 0, 1)
        return max(np.abs(cdf - uniform).max(), np.abs(cdf - 1 / len(samples) - uniform).max())

    assert radius.min() >= 0.001 - 1e-6 and radius.max() <= 0.5 + 1e-6 and 0.999 < z.min() and z.max() <= 2 + 1e-4
    for name, samples, low, high in (("radius", radius, 0.001, 0.5), ("phi", phi, -math.pi, math.pi),
                                     ("z", z, 1.0, 2.0), ("speed / radius scale", u, 0.0, 5.0)):
        assert ks(samples, low, high) < 1.63 / math.sqrt(len(samples)), name


@ENGINES
@pytest.mark.parametrize("task", ["Cartpole", "BallBalance"])
def test_same_seed_same_rollout_another_seed_another(task, engine):
    def rollout(seed):
        env = B.TASKS[task](16, seed, "cpu", engine)
        return torch.stack([env.step(torch.full((16, env.action_dim), math.sin(k)))[0] for k in range(10)])

    first = rollout(4)
    assert torch.equal(first, rollout(4)) and not torch.equal(first, rollout(5))


# the script

TAGS = {"charts/episodic_return", "charts/episodic_length", "charts/learning_rate", "charts/rpo_alpha",
        "charts/SPS", "losses/value_loss", "losses/policy_loss", "losses/entropy", "losses/old_approx_kl",
        "losses/approx_kl", "losses/clipfrac", "losses/explained_variance"}


@pytest.mark.parametrize("task", ["Cartpole", "BallBalance"])
def test_a_short_run_writes_the_usual_tags(task, tmp_path):
    shutil.copy(ROOT / SCRIPT, tmp_path / SCRIPT)  # the file alone, as a researcher copies it
    result = run_script(SCRIPT, "--env-id", task, *TINY, "--total-timesteps", str(32 * 16 * 3), "--save-model",
                        "--eval-episodes", "3", cwd=tmp_path, path=tmp_path / SCRIPT)
    assert result.returncode == 0, result.stderr[-3000:]
    (run_dir,) = run_dirs(tmp_path / "runs")
    scalars = read_scalars(run_dir)
    assert TAGS <= set(scalars) and "eval/episodic_return" in scalars
    assert [s for s, _ in scalars["charts/rpo_alpha"]] == [512, 1024, 1536]
    assert {v for _, v in scalars["charts/rpo_alpha"]} == {0.5}
    assert np.allclose([v for _, v in scalars["charts/learning_rate"]], 0.0026)  # no annealing
    lengths = [v for _, v in scalars["charts/episodic_length"]]
    assert lengths and max(lengths) <= (500 if task == "Cartpole" else 499)
    again = run_script(SCRIPT, "--eval-model", str(run_dir / "model.pt"), "--eval-episodes", "3", cwd=tmp_path)
    assert again.returncode == 0, again.stderr[-3000:]
    # the same return to the 3 decimals printed (the log holds a float32: once 71.912 printed, 71.913 logged)
    printed = float(re.search(r"mean return (-?[0-9.]+)", again.stdout)[1])
    assert abs(printed - scalars["eval/episodic_return"][0][1]) < 1e-3, again.stdout


def train_batched(tmp_path, **fields):
    """A short Cartpole run of the batched script in this process (conftest's helper); returns its scalars."""
    return read_scalars(train_in_process(B, tmp_path, **{"env_id": "Cartpole", "num_envs": 32, "num_steps": 16,
                                                         "num_minibatches": 2, "update_epochs": 2,
                                                         "total_timesteps": 32 * 16 * 3, **fields}))


def test_alpha_acts_only_through_the_update_s_perturbation_and_zero_is_ppo(tmp_path, monkeypatch):
    ppo = train_batched(tmp_path / "ppo", rpo_alpha=0.0)
    rpo = train_batched(tmp_path / "rpo", rpo_alpha=0.5)
    get_dist = B.Agent.get_dist
    monkeypatch.setattr(B.Agent, "get_dist", lambda self, x, perturb=False: get_dist(self, x, False))
    unperturbed = train_batched(tmp_path / "off", rpo_alpha=0.5)
    losses = [t for t in TAGS if t.startswith("losses/")]
    assert all(ppo[t] == unperturbed[t] for t in losses)  # alpha changes nothing but the perturbation
    assert rpo["losses/approx_kl"] != ppo["losses/approx_kl"]  # which does act in the update
    first = 32 * 16  # the first rollout, before any update: the same actions whatever alpha
    assert [v for s, v in rpo["charts/episodic_return"] if s <= first] == \
        [v for s, v in ppo["charts/episodic_return"] if s <= first]


def test_the_defaults_are_cleanrl_s_isaacgym_settings():
    """The spec's training settings (CleanRL's ppo_continuous_action_isaacgym, which its benchmark runs unchanged;
    RPO, alpha 0.5; figure 8's 100M steps), written here from docs/batched.md, not read from the script."""
    expected = {"num_envs": 4096, "num_steps": 16, "num_minibatches": 2, "update_epochs": 4, "learning_rate": 0.0026,
                "anneal_lr": False, "gamma": 0.99, "gae_lambda": 0.95, "norm_adv": True, "clip_coef": 0.2,
                "clip_vloss": False, "ent_coef": 0.0, "vf_coef": 2.0, "max_grad_norm": 1.0, "target_kl": None,
                "seed": 1, "torch_deterministic": True, "cuda": True, "rpo_alpha": 0.5, "dist": "normal",
                "total_timesteps": 100_000_000, "hidden": 256}
    args = B.Args()
    assert {name: getattr(args, name) for name in expected} == expected
    args = B.check_args(args)  # batch 65,536 in 2 minibatches of 32,768; 1,525 iterations of 100M
    assert (args.batch_size, args.minibatch_size, args.num_iterations) == (65536, 32768, 1525)
    # separate actor and critic, obs -> 256 -> tanh -> 256 -> tanh -> out; orthogonal, gains sqrt(2) for the hidden
    # layers, 0.01 for the actor's output, 1 for the critic's; biases 0; a state-independent log-std of 0
    agent = B.Agent(24, 3, args.dist, args.rpo_alpha, args.hidden)
    for net, out, gain in ((agent.actor_mean, 3, 0.01), (agent.critic, 1, 1.0)):
        assert [type(m) for m in net] == [torch.nn.Linear, torch.nn.Tanh] * 2 + [torch.nn.Linear]
        linear = [m for m in net if isinstance(m, torch.nn.Linear)]
        assert [tuple(m.weight.shape) for m in linear] == [(256, 24), (256, 256), (out, 256)]
        for m, g in zip(linear, (math.sqrt(2), math.sqrt(2), gain)):
            assert torch.allclose(torch.linalg.svdvals(m.weight), torch.tensor(g), rtol=1e-4) and not m.bias.any()
    assert torch.equal(agent.actor_logstd, torch.zeros(1, 3))


def test_gae_cuts_a_failed_world_s_return_at_its_failure_and_nowhere_else(tmp_path, monkeypatch):
    """A world that fails at rollout step k (world 5 made to, |x| > 3, at step 6; others fall on their own): GAE gets
    that step's done beside that step's reward (-2), the return there is that reward alone, and every other step
    chains on, R_t = r_t + gamma ((1 - lambda) V_t+1 + lambda R_t+1), bootstrapped by V(next_obs) after the last."""
    world, k, steps, seen = 5, 6, [], {}
    make_envs, compute_gae = B.make_envs, B.compute_gae

    def failing_envs(*a):
        envs = make_envs(*a)
        step = envs.step

        def failing_step(actions):
            if len(steps) == k:  # the first rollout's step k (its step 0 resets every world)
                envs.qpos[world, 0] = 3.5
            _, reward, done, _ = out = step(actions)
            steps.append((reward.clone(), done.clone()))
            return out

        envs.step = failing_step
        return envs

    def recording_gae(rewards, values, terminations, truncations, final_values, next_value, gamma, gae_lambda, *a):
        out = compute_gae(rewards, values, terminations, truncations, final_values, next_value, gamma, gae_lambda, *a)
        seen.setdefault("first", (rewards, values, terminations | truncations, next_value, gamma, gae_lambda, *out))
        return out

    monkeypatch.setattr(B, "make_envs", failing_envs)
    monkeypatch.setattr(B, "compute_gae", recording_gae)
    train_batched(tmp_path, total_timesteps=32 * 16)
    rewards, values, dones, next_value, gamma, lam, _, returns = seen["first"]
    env_rewards, env_dones = (torch.stack(t).numpy() for t in zip(*steps[:16]))
    assert np.array_equal(dones, env_dones) and np.array_equal(rewards, env_rewards)  # step for step
    assert dones[k, world] and rewards[k, world] == -2.0 and not dones[:k, world].any()
    successor_values, successor_returns = (np.concatenate([x[1:], next_value[None]]) for x in (values, returns))
    chained = np.where(dones, rewards, rewards + gamma * ((1 - lam) * successor_values + lam * successor_returns))
    assert np.allclose(returns, chained, atol=1e-5)  # cut at every failure, nowhere else


def test_every_episode_that_ends_logs_its_own_return_and_length(tmp_path, monkeypatch):
    """CleanRL's IsaacGym script logs each finished episode: four worlds made to fail (|x| > 3) at the same rollout
    step log four points there, each with that world's own return and length, as every other ended episode does;
    one of them, made to fail again three steps later, logs both of its episodes of that rollout; the closing
    line's statistic is the mean of the last 10 episodes."""
    worlds, k, ended = [3, 5, 9, 20], 6, []
    make_envs = B.make_envs

    def failing_envs(*a):
        envs = make_envs(*a)
        step, steps = envs.step, [0]

        def failing_step(actions):
            if steps[0] == k:  # the first rollout's step k (its step 0 resets every world)
                envs.qpos[worlds, 0] = torch.tensor([3.5, -3.5, 3.2, 4.0])
                envs.qvel[worlds, 0] = torch.tensor([0.0, 1.0, -2.0, 3.0])  # each its own return
            if steps[0] == k + 3:  # world 3 again: reset after step k + 1's physics, its next episode ends here
                envs.qpos[3, 0] = 3.5
            out = step(actions)
            done, (returns, lengths) = out[2], out[3]
            ended.extend((steps[0], w, returns[w].item(), lengths[w].item()) for w in done.nonzero()[:, 0].tolist())
            steps[0] += 1
            return out

        envs.step = failing_step
        return envs

    monkeypatch.setattr(B, "make_envs", failing_envs)
    scalars = train_batched(tmp_path, total_timesteps=32 * 16 * 2, eval_episodes=0)
    at_k = {w: r for step, w, r, _ in ended if step == k}  # those four and any that failed on their own there
    assert set(worlds) <= set(at_k) and len({at_k[w] for w in worlds}) == 4
    # steps 0 to k, then k + 1 (whose physics ends in the reset) to k + 3
    assert [(step, length) for step, w, _, length in ended if w == 3 and step < 16] == [(k, k + 1), (k + 3, 3)]
    for tag, column in (("charts/episodic_return", 2), ("charts/episodic_length", 3)):
        logged = scalars[tag]
        assert [s for s, _ in logged] == [(step + 1) * 32 for step, *_ in ended]  # one point an episode
        assert np.allclose([v for _, v in logged], [e[column] for e in ended], rtol=1e-6), tag
    assert B.RECENT_RETURNS.format(10) == "the mean return of the last 10 episodes"


def test_bad_input_is_one_line(tmp_path):
    for flags, expected in ((["--env-id", "Ant"], "unknown task --env-id 'Ant'"),
                            (["--num-envs", "33", "--num-steps", "1"], "does not divide the batch of 33"),
                            (["--total-timesteps", "100"], "is less than one rollout"),
                            (["--engine", "physx"], "unknown --engine 'physx'"),
                            (["--torch-threads", "-1"], "--torch-threads must be >= 0")):
        result = run_script(SCRIPT, *flags, cwd=tmp_path)
        assert result.returncode == 1 and expected in result.stderr and len(result.stderr.strip().splitlines()) == 1


def test_torch_threads_sets_torch_s_intra_op_threads(tmp_path):
    before = torch.get_num_threads()
    try:
        train_batched(tmp_path, engine="mujoco", torch_threads=2, total_timesteps=32 * 16)
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)


def one_iteration(tmp_path, **fields):
    """A run of one small iteration in this process; returns its run folder."""
    return train_in_process(B, tmp_path, **{"num_envs": 8, "num_steps": 16, "num_minibatches": 2,
                                            "update_epochs": 1, "hidden": 16, "total_timesteps": 8 * 16, **fields})


def test_auto_is_logged_and_saved_as_the_engine_that_ran(tmp_path):
    small = dict(cuda=False, num_envs=8, num_steps=16, total_timesteps=128)
    assert B.check_args(B.Args(env_id="Cartpole", engine="auto", **small)).engine == "warp"
    assert B.check_args(B.Args(env_id="BallBalance", engine="auto", **small)).engine == "mujoco"
    run_dir = one_iteration(tmp_path, env_id="BallBalance", engine="auto")
    assert B.load_file(run_dir / "checkpoint.pt")["args"]["engine"] == "mujoco"
    assert json.loads((run_dir / "status.json").read_text())["args"]["engine"] == "mujoco"


def test_a_resume_on_another_engine_says_so_before_training(tmp_path, monkeypatch, capsys):
    run_dir = one_iteration(tmp_path, env_id="Cartpole", engine="mujoco")

    def resumed(*flags):
        capsys.readouterr()
        monkeypatch.setattr(sys, "argv", [SCRIPT, "--resume", str(run_dir), *flags])
        return B.parse_args().engine, [line for line in capsys.readouterr().out.splitlines() if "resume:" in line]

    assert resumed() == ("mujoco", [])  # the checkpoint's engine: nothing to say
    assert resumed("--engine", "warp") == ("warp", ["resume: --engine warp, where the run so far stepped mujoco"])
    checkpoint = B.load_file(run_dir / "checkpoint.pt")
    checkpoint["args"]["engine"] = "auto"  # as the checkpoints of older scripts say
    torch.save(checkpoint, run_dir / "checkpoint.pt")
    engine, said = resumed()
    assert engine == "warp" and len(said) == 1 and said[0].startswith("resume: --engine warp, where the run so far "
                                                                      "stepped --engine auto")
    # a run that stepped mujoco (auto's choice on the CPU) is not moved to warp silently on a GPU: refused
    checkpoint["args"]["engine"] = "mujoco"
    torch.save(checkpoint, run_dir / "checkpoint.pt")
    monkeypatch.setattr(B.torch.cuda, "is_available", lambda: True)
    with pytest.raises(SystemExit) as refused:
        resumed()
    assert refused.value.code == ("error: --engine mujoco steps the worlds on the CPU; add --no-cuda, or use --engine "
                                  "warp on the GPU (the run so far stepped mujoco, on the CPU)")


def test_a_checkpoint_of_an_older_ball_balance_is_refused_in_one_line(tmp_path, monkeypatch):
    """A BallBalance checkpoint or model.pt from before the observation and contacts changed (no task_version: 1)
    would train or act on other inputs: --resume and --eval-model refuse it; the current version, and Cartpole's
    unchanged first, go on and record their version."""
    def parsed(env_id, flag, **saved):
        path = tmp_path / f"{env_id}{saved}.pt"
        torch.save({"args": {"env_id": env_id, "engine": "mujoco", **saved}}, path)
        monkeypatch.setattr(sys, "argv", [SCRIPT, flag, str(path), "--no-cuda"])
        return path, B.parse_args()

    for flag in ("--resume", "--eval-model"):
        with pytest.raises(SystemExit) as refused:
            parsed("BallBalance", flag)
        path = tmp_path / "BallBalance{}.pt"
        assert refused.value.code == (
            f"error: {path} is of BallBalance version 1 (sensor 0's force and torques after the last substep, soft "
            "ball contacts); this script runs version 2 (IsaacGym's sensor layout, the step's mean, stiff ball "
            "contacts): start a new run, or use the commit that wrote it")
        assert parsed("BallBalance", flag, task_version=2)[1].task_version == 2
        assert parsed("Cartpole", flag)[1].task_version == 1
        with pytest.raises(SystemExit) as refused:  # a version this script does not know (a newer commit's)
            parsed("BallBalance", flag, task_version=3)
        assert "is of BallBalance version 3 (unknown here); this script runs version 2" in refused.value.code
    # a BallBalance model evaluated on Cartpole is judged by its own task's versions (then fails as another task)
    path = tmp_path / "ball.pt"
    torch.save({"args": {"env_id": "BallBalance", "engine": "mujoco", "task_version": 2}}, path)
    monkeypatch.setattr(sys, "argv", [SCRIPT, "--eval-model", str(path), "--env-id", "Cartpole", "--no-cuda"])
    assert B.parse_args().task_version == 1


def test_a_mujoco_warp_of_another_minor_version_than_mujoco_is_one_line(monkeypatch):
    """mujoco-warp 4.0 and 4.1 fail inside put_model beside mujoco 4.2 (an attribute mujoco removed): refused before
    anything is built, naming the matching mujoco-warp; the installed pair passes."""
    B.check_args(B.Args(engine="warp", cuda=False, num_envs=8, num_steps=16, total_timesteps=256))
    monkeypatch.setattr(B.importlib.metadata, "version", lambda name: "4.0.0")
    monkeypatch.setattr(B.mujoco, "__version__", "4.2.0")
    with pytest.raises(SystemExit) as refused:
        B.check_args(B.Args(engine="warp", cuda=False, num_envs=8, num_steps=16, total_timesteps=256))
    assert refused.value.code.startswith("error: mujoco-warp 4.0.0 with mujoco 4.2.0")
    assert '"mujoco-warp==4.2.*"' in refused.value.code and "\n" not in refused.value.code
    B.check_args(B.Args(engine="mujoco", cuda=False, num_envs=8, num_steps=16, total_timesteps=256))  # no warp


def test_without_mujoco_warp_the_c_step_trains_and_warp_is_one_line_naming_the_fix(tmp_path):
    hide = tmp_path / "hide"
    hide.mkdir()
    (hide / "sitecustomize.py").write_text(  # as if mujoco-warp and warp-lang were not installed
        "import sys\nsys.modules['mujoco_warp'] = sys.modules['warp'] = None\n"
        "import importlib.util\n_find = importlib.util.find_spec\n"
        "importlib.util.find_spec = lambda name, *a: None if name == 'mujoco_warp' else _find(name, *a)\n")
    for flags in (["--engine", "warp", "--env-id", "BallBalance"], []):  # auto runs Cartpole on warp
        result = run_script(SCRIPT, *flags, cwd=tmp_path, env={"PYTHONPATH": str(hide)})
        assert result.returncode == 1 and 'pip install ".[batched]"' in result.stderr
        assert len(result.stderr.strip().splitlines()) == 1
    for flags in (["--env-id", "BallBalance"], ["--engine", "mujoco"]):  # MuJoCo's C step: no warp imported
        result = run_script(SCRIPT, *TINY, *flags, "--total-timesteps", str(32 * 16), cwd=tmp_path,
                            env={"PYTHONPATH": str(hide)})
        assert result.returncode == 0, result.stderr


def test_a_world_that_diverges_in_the_c_step_stops_the_run_rather_than_restarting_silently():
    env = B.BallBalance(2, seed=18, device="cpu", engine="mujoco")
    env.step(torch.zeros(2, 3))
    env.qvel[1, 12:15] = float("nan")  # mj_step would reset this world to its rest and go on
    with pytest.raises(FloatingPointError, match="world 1 diverged"):
        env.step(torch.zeros(2, 3))


def test_the_c_step_runs_the_worlds_as_mujoco_warp_does():
    """The same Cartpole worlds, resets and actions on both simulators: the same episodes (both keep float32 states),
    through 120 steps of random actions and over a hundred failures and resets."""
    envs = [B.Cartpole(16, seed=3, device="cpu", engine=engine) for engine in ("warp", "mujoco")]
    assert not hasattr(envs[1], "data") and envs[1].qpos.dtype == envs[0].qpos.dtype  # no warp arrays behind it
    generator, dones = torch.Generator().manual_seed(0), 0
    for _ in range(120):
        action = torch.randn(16, 1, generator=generator)
        (obs_w, reward_w, done_w, _), (obs_c, reward_c, done_c, _) = (env.step(action) for env in envs)
        assert torch.equal(done_w, done_c)
        # float32 rounding, about 1e-6 a step, grows along the chaotic trajectories: at most 5.5e-5 (mujoco-warp 4.0,
        # 4.2) and 1.6e-4 (4.1) measured; a modelling difference (a force, a substep, a reset) is 1e-2 and more
        assert (obs_w - obs_c).abs().max() < 1e-3 and (reward_w - reward_c).abs().max() < 1e-3
        dones += int(done_w.sum())
    assert dones > 100


@pytest.mark.parametrize("task", ["Cartpole", "BallBalance"])
def test_the_c_step_s_worlds_reserve_little_memory_and_use_less(task):
    """MuJoCo's default arena is 14 MB a world: 2048 BallBalance worlds held 29 GB of address space, and a pytest
    worker that had built them could no longer fork (ffmpeg's ENOMEM in CI). Now 1 MB a world, of which random
    actions use at most 23 KB (BallBalance) and 312 bytes (Cartpole)."""
    env = getattr(B, task)(16, seed=5, device="cpu", engine="mujoco")
    assert env.mj_model.narena * 4096 <= 4 * 2**30  # the default 4096 worlds in 4 GiB at most
    generator = torch.Generator().manual_seed(1)
    for _ in range(300):
        env.step(torch.rand(16, env.action_dim, generator=generator) * 2 - 1)
    used = max(max(world.maxuse_arena, world.maxuse_stack) for world in env.worlds)
    assert 0 < used < env.mj_model.narena / 20, (used, env.mj_model.narena)


def test_sigterm_then_resume_continues_the_run(tmp_path):
    flags = [*TINY, "--total-timesteps", str(32 * 16 * 40), "--checkpoint-every", "3"]
    proc = subprocess.Popen([sys.executable, str(ROOT / SCRIPT), *flags], cwd=tmp_path, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 300
    while time.time() < deadline:
        found = list((tmp_path / "runs").glob("*/checkpoint.pt"))
        if found and B.load_file(found[0])["iteration"] >= 6:
            break
        time.sleep(0.2)
    proc.send_signal(signal.SIGTERM)
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == B.EXIT_INTERRUPTED, stderr
    (run_dir,) = run_dirs(tmp_path / "runs")
    stopped = B.load_file(run_dir / "checkpoint.pt")
    assert 6 <= stopped["iteration"] < 40 and stopped["global_step"] == 512 * stopped["iteration"]
    resumed = run_script(SCRIPT, "--resume", str(run_dir), cwd=tmp_path)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    scalars = read_scalars(run_dir)
    assert [s for s, _ in scalars["charts/rpo_alpha"]] == [512 * i for i in range(1, 41)]
    assert B.load_file(run_dir / "checkpoint.pt")["iteration"] == 40
    changed = run_script(SCRIPT, "--resume", str(run_dir), "--learning-rate", "0.1", cwd=tmp_path)
    assert changed.returncode == 1 and "--resume cannot change --learning-rate" in changed.stderr


def test_resume_restores_the_agent_adam_and_generators_before_the_worlds_reset(tmp_path, monkeypatch):
    make_envs = B.make_envs

    # SIGTERM in the rollout of iteration 4
    monkeypatch.setattr(B, "make_envs", lambda *a: sigterm_on_step(make_envs(*a), 3 * 16 + 5))
    with pytest.raises(SystemExit) as stopped:
        train_batched(tmp_path, total_timesteps=32 * 16 * 8)
    assert stopped.value.code == B.EXIT_INTERRUPTED
    (run_dir,) = run_dirs(tmp_path / "runs")
    saved = B.load_file(run_dir / "checkpoint.pt")
    assert saved["iteration"] == 3
    seen = {}

    class RecordingAgent(B.Agent):
        def __init__(self, *a, **k):
            super().__init__(*a, **k)
            seen["agent"] = self

    class Checked(Exception):
        pass

    def checking_envs(env_id, num_envs, seed, device, engine):
        envs = make_envs(env_id, num_envs, seed, device, engine)

        def checked_reset():
            for name, value in saved["agent"].items():
                assert torch.equal(seen["agent"].state_dict()[name], value), name
            for name, value in saved["adam"].items():
                assert torch.equal(seen["adam"][name], value), name
            assert random.getstate() == saved["rng"]["python"]
            assert torch.equal(torch.get_rng_state(), saved["rng"]["torch"])
            assert all(np.array_equal(a, b) for a, b in zip(np.random.get_state(), saved["rng"]["numpy"]))
            assert seed != 1  # new episodes, drawn from (seed, iteration)
            raise Checked

        envs.reset = checked_reset
        return envs

    adam_state = B.adam_state
    monkeypatch.setattr(B, "adam_state", lambda flat: seen.setdefault("adam", adam_state(flat)))
    monkeypatch.setattr(B, "Agent", RecordingAgent)
    monkeypatch.setattr(B, "make_envs", checking_envs)
    monkeypatch.setattr(sys, "argv", [SCRIPT, "--resume", str(run_dir)])
    with pytest.raises(Checked):
        B.train(B.parse_args())


# benchmarks: the figure-8 preset, the plots, the throughput table

def test_the_figure_8_preset_sweeps_both_tasks_at_100m_steps_and_plots_like_the_others(tmp_path):
    from benchmarks import sweep

    args = sweep.parse_args(["--preset", "isaacgym"])
    methods, env_ids = sweep.select(args)
    assert args.total_timesteps == 100_000_000 and env_ids == ["Cartpole", "BallBalance"]
    assert [(m.script, m.flags) for m in methods] == [(SCRIPT, ("--rpo-alpha", "0")), (SCRIPT, ())]
    runs = tmp_path / "runs"
    result = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "sweep.py"), "--preset", "isaacgym", "--seeds",
                             "2", "--total-timesteps", "1024", "--workers", "2", "--out", str(runs), "--", *TINY],
                            capture_output=True, text=True, timeout=900)
    assert result.returncode == 0, result.stdout + result.stderr
    assert len(run_dirs(runs)) == 8
    plotted = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "plot.py"), str(runs), "--out",
                              str(tmp_path / "figures"), "--smooth", "1", "--reps", "200"], capture_output=True,
                             text=True, timeout=600)
    assert plotted.returncode == 0, plotted.stderr
    table = (tmp_path / "figures" / "table.md").read_text()
    assert "| Cartpole |" in table and "rpo_batched" in table
    # 32 control steps a world end no BallBalance episode (the ball stays on the rigid tray): its runs are listed
    with open(tmp_path / "figures" / "runs.csv") as f:
        listed = [(r["task"], r["method"], int(r["last_step"])) for r in csv.DictReader(f)]
    expected = [(t, m, 1024) for t in ("BallBalance", "Cartpole") for m in ("ppo_batched", "rpo_batched") for _ in "12"]
    assert sorted(listed) == sorted(expected)
    assert (tmp_path / "figures" / "returns.png").stat().st_size > 5000


def test_the_throughput_table_of_the_batched_script(tmp_path, monkeypatch, capsys):
    """The table of `throughput.py --batched`, its main in this process (its training runs are processes of their
    own), the task step measured over 4 steps a row, not 50: the table is checked, not the speed."""
    from benchmarks import throughput

    monkeypatch.setattr(throughput, "batched_step_sps", functools.partial(throughput.batched_step_sps, world_steps=128))
    monkeypatch.setattr(sys, "argv", ["throughput.py", "--batched", "--num-envs", "32", "--iterations", "2",
                                      "--extra", "--no-compile"])
    monkeypatch.chdir(tmp_path)
    throughput.main()
    header, _, *rows = [line.strip("| ").split(" | ") for line in capsys.readouterr().out.splitlines()
                        if line.startswith("|")]
    assert header[:7] == ["task", "device", "engine", "worlds", "script", "task step (world-steps/s)",
                          "task step (world-steps / CPU s)"]
    assert [row[:4] for row in rows] == [[task, "cpu", engine, "32"] for task in ("Cartpole", "BallBalance")
                                         for engine in ("warp", "mujoco")]
    assert all(float(cell.replace(",", "")) > 0 for row in rows for cell in row[5:])


@pytest.mark.slow
def test_rpo_learns_cartpole_on_the_cpu(tmp_path):
    """Cartpole solved (the spec's references: CleanRL's PPO about 414, rl_games' 417) within 1M steps at 512 worlds,
    the CPU setting of the README, in a few minutes on 2 cores. The training side is the median of the last 100
    logged returns (one per finished episode; robust to the few worlds that fail early), and the policy's own, 16
    episodes of the mean action. Measured when a logged return was still a step's mean over the episodes that ended
    there (before 6a21fa1; the mean of the last 10 of seed 1 was then 470 on one machine and 288 on CI's), seeds
    1, 2, 3: medians 467.7, 459.4, 465.1; evaluations 472.1, 468.8, 453.3."""
    result = run_script(SCRIPT, "--num-envs", "512", "--total-timesteps", "1000000", "--seed", "1", "--eval-episodes",
                        "16", cwd=tmp_path, timeout=1800)
    assert result.returncode == 0, result.stderr[-3000:]
    scalars = read_scalars(run_dirs(tmp_path / "runs")[0])
    logged = np.median([v for _, v in scalars["charts/episodic_return"][-100:]])
    evaluated = scalars["eval/episodic_return"][0][1]
    print(f"Cartpole, RPO seed 1: median of the last 100 logged returns {logged:.1f}, evaluation {evaluated:.1f}")
    assert logged > 414 and evaluated > 414, (logged, evaluated)
