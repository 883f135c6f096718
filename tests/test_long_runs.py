"""Long runs: checkpoints and resume, saved models and evaluation, videos, progress, failures; every script."""

import dataclasses
import json
import os
import random
import re
import signal
import subprocess
import sys
import time

import gymnasium as gym
import numpy as np
import pytest
import torch

from conftest import (ONE_RUN, ROOT, SCRIPTS, SMALL, load_script, read_scalars, run_dirs, run_script,
                      sigterm_on_step, train_in_process)
from test_cli import run_entry_point

ITERATIONS = 24
RUN = ["--env-id", "Pendulum-v1", "--total-timesteps", str(128 * ITERATIONS), *SMALL]  # 128 steps an iteration


def start(script, cwd, *flags):
    return subprocess.Popen([sys.executable, str(ROOT / script), *ONE_RUN.get(script, []), *RUN, *flags], cwd=cwd,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def checkpoint_of(run_dir):
    """A run's checkpoint, read as the scripts read it: weights_only, numpy's types allowed, nothing else."""
    return load_script("ppo_continuous.py").load_file(run_dir / "checkpoint.pt")


def wait_for_checkpoint(run_glob, done, timeout=300):
    """Poll until the checkpoint of the run folder matching run_glob satisfies done(checkpoint)."""
    deadline = time.time() + timeout
    while time.time() < deadline:
        found = sorted(run_glob())
        if found and done(checkpoint_of(found[0].parent)):
            return found[0].parent
        time.sleep(0.05)
    raise AssertionError("no such checkpoint in time")


def test_sigterm_then_resume(script, tmp_path, monkeypatch, capfd):
    proc = start(script, tmp_path, "--checkpoint-every", "4")
    deadline = time.time() + 300
    while time.time() < deadline:  # until the run is past its second periodic checkpoint
        ckpt = list((tmp_path / "runs").glob("*/checkpoint.pt"))
        if ckpt and checkpoint_of(ckpt[0].parent)["iteration"] >= 8:
            break
        time.sleep(0.2)
    proc.send_signal(signal.SIGTERM)
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == load_script(script).EXIT_INTERRUPTED, stderr
    (run_dir,) = run_dirs(tmp_path / "runs")
    stopped_at = checkpoint_of(run_dir)
    assert 8 <= stopped_at["iteration"] < ITERATIONS and "--resume" in stderr
    assert stopped_at["global_step"] == 128 * stopped_at["iteration"]

    resumed = run_script(script, *ONE_RUN.get(script, []), "--resume", str(run_dir), "--checkpoint-every", "5",
                         cwd=tmp_path)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert run_dirs(tmp_path / "runs") == [run_dir]  # the same folder
    scalars = read_scalars(run_dir)
    steps = [s for s, _ in scalars["charts/learning_rate"]]
    assert steps == [128 * i for i in range(1, ITERATIONS + 1)]  # continuous, no duplicate, the requested total
    lr = [v for _, v in scalars["charts/learning_rate"]]
    assert np.allclose(lr, [3e-4 * (1 - i / ITERATIONS) for i in range(ITERATIONS)], rtol=1e-6)  # one schedule
    if script == "rpo_anneal.py":
        anneal = load_script(script).annealed_alpha
        alphas = [v for _, v in scalars["charts/rpo_alpha"]]
        assert np.allclose(alphas, [anneal(0.5, i, ITERATIONS) for i in range(1, ITERATIONS + 1)], atol=1e-7)
    episodes = [s for s, _ in scalars["charts/episodic_return"]]
    assert episodes == sorted(set(episodes))  # the stopped session's points after its checkpoint are hidden
    assert checkpoint_of(run_dir)["iteration"] == ITERATIONS

    # finished: says so, does nothing (the entry point in this process)
    again = run_entry_point(script, "--resume", str(run_dir), cwd=tmp_path, monkeypatch=monkeypatch, capfd=capfd)
    assert again.returncode == 0 and "nothing to resume" in again.stdout
    assert read_scalars(run_dir) == scalars


def test_resume_refuses_a_changed_experiment(script, tmp_path, monkeypatch):
    """The refusal is parse_args', the first call of every script's entry point: ppo_continuous.py's first one as a
    process, the rest by parse_args in this process, on the script's own checkpoint."""
    result = run_script(script, *ONE_RUN.get(script, []), *RUN[:4], "--num-steps", "128", "--num-minibatches", "4",
                        "--update-epochs", "1", "--total-timesteps", "256", cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-3000:]
    (run_dir,) = run_dirs(tmp_path / "runs")
    for flags, name in ((["--seed", "2"], "--seed"), (["--env-id", "Hopper-v4"], "--env-id"),
                        (["--rpo-alpha", "0.3"], "--rpo-alpha"), (["--total-timesteps", "512"], "--total-timesteps")):
        if script == "ppo_continuous.py" and name == "--seed":
            refused = run_script(script, "--resume", str(run_dir), *flags, cwd=tmp_path)
            assert refused.returncode != 0
            message = refused.stderr
        else:
            monkeypatch.setattr(sys, "argv", [script, "--resume", str(run_dir), *flags])
            with pytest.raises(SystemExit) as refused:
                load_script(script).parse_args()
            message = refused.value.code
            assert isinstance(message, str), message  # sys.exit's message: exit status 1, the message on stderr
        assert message.strip().startswith(f"error: --resume cannot change {name}"), message
        assert len(message.strip().splitlines()) == 1


def test_checkpoint_write_is_atomic(tmp_path):
    module = load_script("ppo_continuous.py")
    path = tmp_path / "checkpoint.pt"
    module.save_atomically({"iteration": 3, "data": torch.arange(1000)}, path)

    class Crash:
        def __reduce__(self):
            raise OSError("disk gone mid-write")

    with pytest.raises(OSError, match="mid-write"):  # fails after torch.save has started writing
        module.save_atomically({"iteration": 4, "data": torch.arange(10**6), "crash": Crash()}, path)
    assert torch.load(path, weights_only=False)["iteration"] == 3  # the previous one, intact
    assert sorted(p.name for p in tmp_path.iterdir()) == ["checkpoint.pt"]


def test_failed_checkpoint_write_is_reported_and_training_goes_on(tmp_path):
    proc = start("ppo_continuous.py", tmp_path, "--checkpoint-every", "1", "--total-timesteps", str(128 * 60))
    deadline = time.time() + 120
    while not list((tmp_path / "runs").glob("*/checkpoint.pt")) and time.time() < deadline:
        time.sleep(0.05)
    (run_dir,) = run_dirs(tmp_path / "runs")
    while True:  # the next writes cannot open their temporary file (which exists only while one is written)
        try:
            (run_dir / "checkpoint.pt.tmp").mkdir()
            break
        except FileExistsError:
            time.sleep(0.001)
    stdout, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 0, stderr
    assert "warning: checkpoint of iteration" in stderr and "training goes on" in stderr
    assert "iteration 60/60" in stdout
    assert [s for s, _ in read_scalars(run_dir)["charts/learning_rate"]][-1] == 128 * 60


def test_non_finite_parameters_stop_with_the_last_good_checkpoint(script, tmp_path, monkeypatch, capfd):
    # a huge learning rate sends the parameters to inf in the first update; the script's entry point in this process
    result = run_entry_point(script, *ONE_RUN.get(script, []), *RUN, "--learning-rate", "1e38", "--max-grad-norm",
                             "1e38", cwd=tmp_path, monkeypatch=monkeypatch, capfd=capfd)
    assert result.returncode != 0
    message = result.stderr.strip().splitlines()[-1 if script != "ppo_entropy_sweep.py" else 0]
    assert re.search(r"non-finite loss or parameters at iteration \d+ .*the last good checkpoint, kept, is .*"
                     r"checkpoint\.pt \(iteration \d+\)", message), result.stderr
    (run_dir,) = run_dirs(tmp_path / "runs")
    failed_at = int(re.search(r"at iteration (\d+)", message).group(1))
    kept = checkpoint_of(run_dir)
    assert kept["iteration"] < failed_at
    assert all(torch.isfinite(t).all() for t in kept["agent"].values())


def test_save_reload_and_evaluate(script, tmp_path, monkeypatch):
    flags = [*ONE_RUN.get(script, []), *RUN[:2], "--total-timesteps", "512", *SMALL, "--save-model",
             "--eval-episodes", "3", "--seed", "3"]
    trained = run_script(script, *flags, cwd=tmp_path)
    assert trained.returncode == 0, trained.stderr[-3000:]
    in_memory = re.search(r"eval: mean return (\S+) over 3 episodes: (.*)", trained.stdout).groups()
    (run_dir,) = run_dirs(tmp_path / "runs")
    saved = load_script("ppo_continuous.py").load_file(run_dir / "model.pt")  # weights_only: no code to run
    assert {"agent", "obs_rms", "args", "obs_dim", "action_dim"} <= set(saved)
    assert saved["obs_rms"][2] > 500  # the statistics of the run's observations, not fresh ones
    assert read_scalars(run_dir)["eval/episodic_return"][0][1] == pytest.approx(float(in_memory[0]), abs=1e-3)

    # a fresh process, the file alone: its args are the defaults (env, seed, dist)
    evaluated = run_script(script, "--eval-model", str(run_dir / "model.pt"), "--eval-episodes", "3", cwd=tmp_path)
    assert evaluated.returncode == 0, evaluated.stderr[-3000:]
    from_file = re.search(r"mean return (\S+) over 3 episodes: (.*)", evaluated.stdout).groups()
    assert from_file == in_memory
    # another seed, other episodes: --eval-model's parse_args and evaluate_saved (shared blocks), in this process
    monkeypatch.setattr(sys, "argv", [script, "--eval-model", str(run_dir / "model.pt"), "--eval-episodes", "3",
                                      "--seed", "4"])
    module = load_script(script)
    assert f"{np.mean(module.evaluate_saved(module.parse_args())):.3f}" != in_memory[0]


def test_progress_lines_without_a_terminal(tmp_path):
    result = run_script("ppo_continuous.py", *RUN, cwd=tmp_path)
    lines = [line for line in result.stdout.splitlines() if line.startswith("iteration ")]
    assert [line.split()[1] for line in lines] == ["10/24", "20/24", "24/24"]
    assert re.fullmatch(r"iteration 24/24 global_step=3072 SPS=\d+ return\(last 10\)=-?[\d.]+ left=0\.0 min", lines[-1])


@pytest.mark.parametrize("script, env_id", [*((s, "HalfCheetah-v4") for s in SCRIPTS),
                                            ("ppo_continuous.py", "dm_control/pendulum-swingup-v0")])
def test_capture_video(script, env_id, tmp_path):
    """Every script's run records (its train passes the run's video folder), and the recording of each family is
    make_env's (a shared block, the same in every script): DeepMind Control's once."""
    imageio = pytest.importorskip("imageio")
    pytest.importorskip("moviepy")
    # a run shorter than an episode: closing the env at the end saves the episode recorded so far
    result = run_script(script, *ONE_RUN.get(script, []), "--env-id", env_id, "--total-timesteps", "256",
                        "--num-steps", "256", "--num-minibatches", "4", "--update-epochs", "1", "--capture-video",
                        cwd=tmp_path, env={"MUJOCO_GL": "egl"})
    assert result.returncode == 0, result.stderr[-3000:]
    (run_dir,) = run_dirs(tmp_path / "runs")
    videos = sorted((run_dir / "videos").rglob("*.mp4"))
    assert videos, list(run_dir.rglob("*"))
    frames = imageio.mimread(videos[0], memtest=False)  # decodes: a playable file
    assert len(frames) >= 200 and frames[0].ndim == 3 and np.asarray(frames[0]).std() > 0
    assert not (tmp_path / "videos").exists()


@pytest.fixture
def full_disk(tmp_path):
    """A 16 KB tmpfs: too small for a checkpoint (needs root and mount; skipped elsewhere)."""
    mount_point = tmp_path / "full"
    mount_point.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=16k", "tmpfs", str(mount_point)],
                      capture_output=True).returncode != 0:
        pytest.skip("cannot mount a small tmpfs here")
    yield mount_point
    subprocess.run(["umount", str(mount_point)], check=True)


def test_full_disk_at_start_is_one_line(full_disk, tmp_path):
    result = run_script("ppo_continuous.py", *RUN, "--runs-dir", str(full_disk), cwd=tmp_path)
    assert result.returncode != 0
    assert result.stderr.strip().startswith("error: cannot write the checkpoint"), result.stderr
    assert "free space" in result.stderr and len(result.stderr.strip().splitlines()) == 1


def wrapper(env, kind):
    """The wrapper of type `kind` in env's chain."""
    while not isinstance(env, kind):
        env = env.env
    return env


def test_resume_restores_everything_before_the_first_reset(script, tmp_path, monkeypatch):
    """Right after a resume, the agent, Adam, the normalization statistics and every generator are the
    checkpoint's, before the envs reset: the first observation is normalized with the saved statistics."""
    module = load_script(script)
    make_envs = module.make_envs

    # SIGTERM during the rollout of iteration 4
    monkeypatch.setattr(module, "make_envs", lambda *a: sigterm_on_step(make_envs(*a), 3 * 128 + 5))
    with pytest.raises(SystemExit) as stopped:
        train_in_process(module, tmp_path, total_timesteps=8 * 128)
    assert stopped.value.code == module.EXIT_INTERRUPTED
    (run_dir,) = run_dirs(tmp_path / "runs")
    saved = checkpoint_of(run_dir)
    assert saved["iteration"] == 3

    seen = {}

    class RecordingAgent(module.Agent):
        def __init__(self, *a, **k):
            super().__init__(*a, **k)
            seen["agent"] = self

    def recording_adam_state(flat_params):
        seen["adam"] = adam_state(flat_params)
        return seen["adam"]

    def recording_snapshot(envs, generators):
        seen["generators"] = generators
        return snapshot(envs, generators)

    class Checked(Exception):
        pass

    def checking_envs(args, video_dir):
        envs = make_envs(args, video_dir)
        reset = envs.reset

        def checked_reset(**kwargs):
            for name, value in saved["agent"].items():
                assert torch.equal(seen["agent"].state_dict()[name], value), name
            for name, value in saved["adam"].items():
                assert torch.equal(seen["adam"][name], value), name
            for env, (obs_stats, reward_stats) in zip(envs.envs, saved["normalization"]):
                # read from the wrappers that normalize, found by type: not through the path restore writes by
                obs_rms = wrapper(env, gym.wrappers.NormalizeObservation).obs_rms
                reward_norm = wrapper(env, gym.wrappers.NormalizeReward)
                now = (obs_rms.mean, obs_rms.var, obs_rms.count, reward_norm.return_rms.mean, reward_norm.return_rms.var,
                       reward_norm.return_rms.count, reward_norm.discounted_reward)
                assert all(np.array_equal(a, b) for a, b in zip(now, (*obs_stats, *reward_stats)))
            rng = saved["rng"]
            assert random.getstate() == rng["python"] and torch.equal(torch.get_rng_state(), rng["torch"])
            assert all(np.array_equal(a, b) for a, b in zip(np.random.get_state(), rng["numpy"]))
            for name, generator in seen["generators"].items():  # RAD/DrAC's own
                if isinstance(generator, torch.Generator):
                    assert torch.equal(generator.get_state(), rng[name]), name
                else:
                    assert generator.bit_generator.state == rng[name], name
            assert set(seen["generators"]) == set(rng) - {"python", "numpy", "torch", "cuda"}
            obs, _ = reset(**kwargs)
            obs_rms = wrapper(envs.envs[0], gym.wrappers.NormalizeObservation).obs_rms
            mean, var, count = saved["normalization"][0][0]
            raw = envs.envs[0].unwrapped._get_obs()
            assert obs_rms.count == count + 1  # the saved statistics, updated with this observation
            assert np.allclose(obs_rms.mean, mean + (raw - mean) / (count + 1))
            expected = np.clip((raw - obs_rms.mean) / np.sqrt(obs_rms.var + 1e-8), -10, 10)
            assert np.allclose(obs[0], expected, atol=1e-5)
            raise Checked

        envs.reset = checked_reset
        return envs

    adam_state, snapshot = module.adam_state, module.snapshot
    monkeypatch.setattr(module, "Agent", RecordingAgent)
    monkeypatch.setattr(module, "adam_state", recording_adam_state)
    monkeypatch.setattr(module, "snapshot", recording_snapshot)
    monkeypatch.setattr(module, "make_envs", checking_envs)
    monkeypatch.setattr(sys, "argv", [script, "--resume", str(run_dir)])
    with pytest.raises(Checked):
        module.train(module.parse_args())


def test_a_signal_at_the_end_of_a_run_leaves_the_end_to_resume(script, tmp_path, monkeypatch, capfd):
    """Stopped after its last iteration (here: during the final evaluation), a run is not finished: --resume
    saves the model and evaluates, and only then is the run finished."""
    flags = [*ONE_RUN.get(script, []), *RUN[:2], "--total-timesteps", "256", *SMALL, "--save-model",
             "--eval-episodes", "100"]
    proc = subprocess.Popen([sys.executable, str(ROOT / script), *flags], cwd=tmp_path, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    run_dir = wait_for_checkpoint(lambda: (tmp_path / "runs").glob("*/checkpoint.pt"), lambda c: c["iteration"] == 2)
    proc.send_signal(signal.SIGTERM)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == load_script(script).EXIT_INTERRUPTED, stderr
    assert "eval:" not in stdout and not checkpoint_of(run_dir)["finished"]

    resumed = run_script(script, "--resume", str(run_dir), cwd=tmp_path)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert re.search(r"eval: mean return \S+ over 100 episodes", resumed.stdout)
    assert (run_dir / "model.pt").exists() and checkpoint_of(run_dir)["finished"]
    assert [step for step, _ in read_scalars(run_dir)["eval/episodic_return"]] == [256]
    again = run_entry_point(script, "--resume", str(run_dir), cwd=tmp_path, monkeypatch=monkeypatch, capfd=capfd)
    assert again.returncode == 0 and "nothing to resume" in again.stdout


def test_a_signal_during_the_last_update_leaves_the_end_to_resume(tmp_path, monkeypatch):
    module = load_script("ppo_continuous.py")
    ppo_loss, calls = module.ppo_loss, []

    def signalling_loss(*args):  # SIGTERM in the first minibatch of the last (second) iteration's update
        calls.append(1)
        if len(calls) == 2 * 4 + 1:
            signal.raise_signal(signal.SIGTERM)
        return ppo_loss(*args)

    monkeypatch.setattr(module, "ppo_loss", signalling_loss)
    with pytest.raises(SystemExit) as stopped:
        train_in_process(module, tmp_path, save_model=True)
    assert stopped.value.code == module.EXIT_INTERRUPTED
    (run_dir,) = run_dirs(tmp_path / "runs")
    saved = checkpoint_of(run_dir)
    assert saved["iteration"] == 2 and not saved["finished"] and not (run_dir / "model.pt").exists()
    resumed = run_script("ppo_continuous.py", "--resume", str(run_dir), cwd=tmp_path)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert (run_dir / "model.pt").exists() and checkpoint_of(run_dir)["finished"]
    assert "eval: mean return" in resumed.stdout  # --save-model evaluates 10 episodes by default


@pytest.mark.parametrize("where", ["after_an_iteration", "during_the_evaluation", "during_the_reset"])
def test_a_signal_anywhere_leaves_the_last_whole_iteration_checkpointed_and_says_interrupted(where, tmp_path,
                                                                                             monkeypatch):
    """Between an iteration's checkpoint decision and the next iteration (its progress report), in the final
    evaluation, or before the first iteration (the envs' reset): the run exits EXIT_INTERRUPTED with the checkpoint
    of its last whole iteration, status.json says "interrupted", and no iteration starts after the signal."""
    module = load_script("ppo_continuous.py")
    report, evaluate, make_envs = module.Run.report_progress, module.evaluate, module.make_envs

    def signalling_report(run, iteration, *args):
        report(run, iteration, *args)
        if iteration == 2:
            signal.raise_signal(signal.SIGTERM)

    def signalling_evaluate(*args):
        signal.raise_signal(signal.SIGTERM)
        return evaluate(*args)

    def signalling_envs(*args):
        envs = make_envs(*args)
        reset = envs.reset

        def signalling_reset(**kwargs):
            signal.raise_signal(signal.SIGTERM)
            return reset(**kwargs)

        envs.reset = signalling_reset
        return envs

    if where == "after_an_iteration":
        monkeypatch.setattr(module.Run, "report_progress", signalling_report)
    elif where == "during_the_evaluation":
        monkeypatch.setattr(module, "evaluate", signalling_evaluate)
    else:
        monkeypatch.setattr(module, "make_envs", signalling_envs)
    with pytest.raises(SystemExit) as stopped:
        train_in_process(module, tmp_path, total_timesteps=4 * 128, checkpoint_every=0, eval_episodes=2)
    assert stopped.value.code == module.EXIT_INTERRUPTED
    (run_dir,) = run_dirs(tmp_path / "runs")
    iteration = {"after_an_iteration": 2, "during_the_evaluation": 4, "during_the_reset": 0}[where]
    saved = checkpoint_of(run_dir)
    assert (saved["iteration"], saved["global_step"], saved["finished"]) == (iteration, 128 * iteration, False)
    status = json.loads((run_dir / "status.json").read_text())
    assert (status["state"], status["iteration"]) == ("interrupted", iteration)
    logged = [step for step, _ in read_scalars(run_dir).get("losses/value_loss", [])]
    assert logged == [128 * i for i in range(1, iteration + 1)]


HANGING_ENV = """
import time

import gymnasium as gym
from gymnasium.envs.classic_control.pendulum import PendulumEnv


class HangingPendulum(PendulumEnv):
    \"\"\"Pendulum whose 300th step hangs (a stuck simulator, say), after creating the file `hanging`.\"\"\"

    steps = 0

    def step(self, action):
        HangingPendulum.steps += 1
        if HangingPendulum.steps == 300:
            open("hanging", "w").close()
            while True:
                time.sleep(1)
        return super().step(action)


gym.register("HangingPendulum-v0", entry_point=HangingPendulum, max_episode_steps=200)
"""


def test_a_second_interrupt_stops_a_hung_run_at_once(script, tmp_path):
    (tmp_path / "hanging_env.py").write_text(HANGING_ENV)
    proc = subprocess.Popen([sys.executable, str(ROOT / script), *ONE_RUN.get(script, []), *RUN, "--env-id",
                             "hanging_env:HangingPendulum-v0", "--checkpoint-every", "1"], cwd=tmp_path,
                            env={**os.environ, "PYTHONPATH": str(tmp_path)}, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.time() + 120
        while not (tmp_path / "hanging").exists() and time.time() < deadline:
            time.sleep(0.05)
        proc.send_signal(signal.SIGINT)
        time.sleep(1.0)
        assert proc.poll() is None  # the first interrupt waits for the step, which hangs
        proc.send_signal(signal.SIGINT)
        _, stderr = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == 130, stderr
    assert "second signal 2: stopping at once" in stderr
    (run_dir,) = run_dirs(tmp_path / "runs")
    assert checkpoint_of(run_dir)["iteration"] == 2  # the last one written, intact: 300 steps in, iteration 3 hung


def test_entropy_sweep_resume_runs_the_coefficients_after_the_stopped_one(tmp_path):
    script = "ppo_entropy_sweep.py"
    proc = subprocess.Popen([sys.executable, str(ROOT / script), *RUN, "--ent-coefs", "0", "0.5", "0.01"],
                            cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    run_dir = wait_for_checkpoint(lambda: (tmp_path / "runs").glob("*_ent0.5__*/checkpoint.pt"), lambda c: True)
    proc.send_signal(signal.SIGTERM)
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == load_script(script).EXIT_INTERRUPTED, stderr
    assert "that --resume then runs ent_coef 0.01" in stderr
    assert checkpoint_of(run_dir)["iteration"] < ITERATIONS

    resumed = run_script(script, "--resume", str(run_dir), cwd=tmp_path)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    runs = {d.name.split("__")[1]: d for d in run_dirs(tmp_path / "runs")}
    assert sorted(runs) == ["ppo_entropy_sweep_ent0", "ppo_entropy_sweep_ent0.01", "ppo_entropy_sweep_ent0.5"]
    for name, folder in runs.items():
        assert checkpoint_of(folder)["finished"], name
        assert [s for s, _ in read_scalars(folder)["charts/learning_rate"]][-1] == 128 * ITERATIONS, name
    again = run_script(script, "--resume", str(run_dir), cwd=tmp_path)  # finished, and so is the whole sweep
    assert again.returncode == 0 and again.stdout.count("nothing to resume") == 3, again.stdout
    assert len(run_dirs(tmp_path / "runs")) == 3


def test_entropy_sweep_resume_continues_only_its_own_runs(tmp_path):
    """Another sweep's runs may lie in the same folder, even with the same flags and started later (here sweep A's
    beside sweep B's, whose ent0 run was stopped): --resume of B's run continues a later coefficient's run only if
    it carries B's name; else it starts a new one, never A's under B's arguments."""
    module = load_script("ppo_entropy_sweep.py")
    runs = tmp_path / "runs"

    def run_of(coef, started, sweep, **fields):  # a checkpoint.pt with a run's Args, in a folder named as by the script
        args = module.check_args(module.Args(**{"env_id": "Pendulum-v1", "ent_coefs": (0.0, 0.01, 0.05),
                                                "total_timesteps": 51_200, "num_steps": 128, "runs_dir": str(runs),
                                                **fields}))
        args = dataclasses.replace(args, ent_coef=coef, exp_name=f"ppo_entropy_sweep_ent{coef:g}", sweep=sweep)
        folder = runs / f"Pendulum-v1__ppo_entropy_sweep_ent{coef:g}__1__{started}"
        folder.mkdir(parents=True)
        module.save_atomically({"args": vars(args)}, str(folder / "checkpoint.pt"))
        return args, folder / "checkpoint.pt"

    run_of(0.01, 900, "A")  # sweep A's, older
    run_of(0.01, 1100, "A")  # sweep A's, the same flags, newer: the rule "same flags, started later" matched it
    run_of(0.05, 1101, "")  # a run from before runs were named
    stopped, checkpoint = run_of(0.0, 1000, "B")
    resumed = dataclasses.replace(stopped, resume=str(checkpoint.parent))
    assert [(r.ent_coef, r.resume, r.sweep) for r in module.sweep_runs(resumed)] == [
        (0.0, str(checkpoint.parent), "B"), (0.01, None, "B"), (0.05, None, "B")]
    _, own = run_of(0.01, 1200, "B", checkpoint_every=3, compile=False)  # B's own, with flags --resume may change
    assert [(r.ent_coef, r.resume) for r in module.sweep_runs(resumed)][1:] == [(0.01, str(own)), (0.05, None)]
    fresh = module.sweep_runs(dataclasses.replace(stopped, resume=None, sweep=""))  # a new sweep names its runs alike
    assert len({r.sweep for r in fresh}) == 1 and fresh[0].sweep not in ("", "A", "B")


def test_cpu_runs_never_touch_cuda(tmp_path, monkeypatch):
    """On a GPU host, a run on the CPU saves and restores no CUDA state (that would open a CUDA context)."""
    module = load_script("ppo_continuous.py")

    def touched(*args, **kwargs):
        raise AssertionError("a CPU run touched CUDA")

    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)  # as on a GPU host
    for name in ("get_rng_state_all", "set_rng_state_all", "init", "_lazy_init"):
        monkeypatch.setattr(torch.cuda, name, touched)
    run_dir = train_in_process(module, tmp_path, cuda=False, checkpoint_every=1)
    saved = checkpoint_of(run_dir)
    assert saved["rng"]["cuda"] is None
    saved["rng"]["cuda"] = [torch.zeros(16, dtype=torch.uint8)]  # a checkpoint of a CUDA run, resumed on the CPU
    envs = module.make_envs(module.check_args(module.Args(env_id="Pendulum-v1")), None)
    module.restore(saved, envs, {})
    envs.close()


class Payload:
    """Unpickled, it runs a command: what a hostile model.pt can do to torch.load(weights_only=False)."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return os.system, (f"touch {self.marker}",)


@pytest.mark.parametrize("flag", ["--eval-model", "--resume"])
def test_a_file_that_would_run_code_is_refused(flag, tmp_path):
    marker = tmp_path / "code_ran"
    hostile = tmp_path / ("model.pt" if flag == "--eval-model" else "checkpoint.pt")
    torch.save({"args": {"env_id": "Pendulum-v1"}, "agent": Payload(marker), "iteration": 0}, hostile)
    result = run_script("rpo_continuous.py", flag, str(hostile), cwd=tmp_path)
    assert result.returncode != 0 and not marker.exists()
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: refusing {hostile}: it holds more than tensors"), lines
    assert "posix.system" in lines[0] or "os.system" in lines[0]
