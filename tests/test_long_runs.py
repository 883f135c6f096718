"""Long runs: checkpoints and resume, saved models and evaluation, videos, progress, failures; every script."""

import os
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import torch

from conftest import ONE_RUN, ROOT, SMALL, load_script, read_scalars, run_dirs, run_script

ITERATIONS = 24
RUN = ["--env-id", "Pendulum-v1", "--total-timesteps", str(128 * ITERATIONS), *SMALL]  # 128 steps an iteration


def start(script, cwd, *flags):
    return subprocess.Popen([sys.executable, str(ROOT / script), *ONE_RUN.get(script, []), *RUN, *flags], cwd=cwd,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def checkpoint_of(run_dir):
    return torch.load(run_dir / "checkpoint.pt", weights_only=False)


def test_sigterm_then_resume(script, tmp_path):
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

    again = run_script(script, "--resume", str(run_dir), cwd=tmp_path)  # finished: says so, does nothing
    assert again.returncode == 0 and "nothing to resume" in again.stdout
    assert read_scalars(run_dir) == scalars


def test_resume_refuses_a_changed_experiment(script, tmp_path):
    result = run_script(script, *ONE_RUN.get(script, []), *RUN[:4], "--num-steps", "128", "--num-minibatches", "4",
                        "--update-epochs", "1", "--total-timesteps", "256", cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-3000:]
    (run_dir,) = run_dirs(tmp_path / "runs")
    for flags, name in ((["--seed", "2"], "--seed"), (["--env-id", "Hopper-v4"], "--env-id"),
                        (["--rpo-alpha", "0.3"], "--rpo-alpha"), (["--total-timesteps", "512"], "--total-timesteps")):
        refused = run_script(script, "--resume", str(run_dir), *flags, cwd=tmp_path)
        assert refused.returncode != 0
        assert refused.stderr.strip().startswith(f"error: --resume cannot change {name}"), refused.stderr
        assert len(refused.stderr.strip().splitlines()) == 1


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
    (run_dir / "checkpoint.pt.tmp").mkdir()  # the next writes cannot open their temporary file
    stdout, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 0, stderr
    assert "warning: checkpoint of iteration" in stderr and "training goes on" in stderr
    assert "iteration 60/60" in stdout
    assert [s for s, _ in read_scalars(run_dir)["charts/learning_rate"]][-1] == 128 * 60


def test_non_finite_parameters_stop_with_the_last_good_checkpoint(script, tmp_path):
    # a huge learning rate sends the parameters to inf in the first update
    result = run_script(script, *ONE_RUN.get(script, []), *RUN, "--learning-rate", "1e38", "--max-grad-norm", "1e38",
                        cwd=tmp_path)
    assert result.returncode != 0
    message = result.stderr.strip().splitlines()[-1 if script != "ppo_entropy_sweep.py" else 0]
    assert re.search(r"non-finite loss or parameters at iteration \d+ .*the last good checkpoint, kept, is .*"
                     r"checkpoint\.pt \(iteration \d+\)", message), result.stderr
    (run_dir,) = run_dirs(tmp_path / "runs")
    failed_at = int(re.search(r"at iteration (\d+)", message).group(1))
    kept = checkpoint_of(run_dir)
    assert kept["iteration"] < failed_at
    assert all(torch.isfinite(t).all() for t in kept["agent"].values())


def test_save_reload_and_evaluate(script, tmp_path):
    flags = [*ONE_RUN.get(script, []), *RUN[:2], "--total-timesteps", "512", *SMALL, "--save-model",
             "--eval-episodes", "3", "--seed", "3"]
    trained = run_script(script, *flags, cwd=tmp_path)
    assert trained.returncode == 0, trained.stderr[-3000:]
    in_memory = re.search(r"eval: mean return (\S+) over 3 episodes: (.*)", trained.stdout).groups()
    (run_dir,) = run_dirs(tmp_path / "runs")
    saved = torch.load(run_dir / "model.pt", weights_only=False)
    assert {"agent", "obs_rms", "args", "obs_dim", "action_dim"} <= set(saved)
    assert saved["obs_rms"][2] > 500  # the statistics of the run's observations, not fresh ones
    assert read_scalars(run_dir)["eval/episodic_return"][0][1] == pytest.approx(float(in_memory[0]), abs=1e-3)

    # a fresh process, the file alone: its args are the defaults (env, seed, dist)
    evaluated = run_script(script, "--eval-model", str(run_dir / "model.pt"), "--eval-episodes", "3", cwd=tmp_path)
    assert evaluated.returncode == 0, evaluated.stderr[-3000:]
    from_file = re.search(r"mean return (\S+) over 3 episodes: (.*)", evaluated.stdout).groups()
    assert from_file == in_memory
    other_seed = run_script(script, "--eval-model", str(run_dir / "model.pt"), "--eval-episodes", "3", "--seed", "4",
                            cwd=tmp_path)
    assert re.search(r"mean return (\S+) over", other_seed.stdout).group(1) != in_memory[0]


def test_progress_lines_without_a_terminal(tmp_path):
    result = run_script("ppo_continuous.py", *RUN, cwd=tmp_path)
    lines = [line for line in result.stdout.splitlines() if line.startswith("iteration ")]
    assert [line.split()[1] for line in lines] == ["10/24", "20/24", "24/24"]
    assert re.fullmatch(r"iteration 24/24 global_step=3072 SPS=\d+ return\(last 10\)=-?[\d.]+ left=0\.0 min", lines[-1])


@pytest.mark.parametrize("env_id", ["HalfCheetah-v4", "dm_control/pendulum-swingup-v0"])
def test_capture_video(script, env_id, tmp_path):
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
