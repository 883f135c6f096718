"""Bad input ends with a non-zero exit and one line naming the problem and the fix, before training;
a script runs alone, copied into an empty folder; importing a script trains nothing."""

import shutil
import subprocess
import sys

import pytest

from conftest import ROOT, SMALL, run_script

BAD_INPUT = [
    (["--env-id", "NoSuchEnv-v0"], "unknown env id"),
    (["--env-id", "dm_control/walker-nosuchtask-v0"], "unknown env id"),
    (["--env-id", "CartPole-v1"], "Discrete action space"),
    (["--rpo-alpha", "-0.1"], "--rpo-alpha must be >= 0"),
    (["--num-minibatches", "30"], "does not divide the batch"),
    (["--dist", "cauchy"], "unknown --dist"),
    (["--total-timesteps", "1000"], "less than one rollout"),
    (["--num-envs", "0"], "--num-envs must be >= 1"),
]


def assert_one_line_error(result, expected, tmp_path):
    assert result.returncode != 0
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:") and expected in lines[0], result.stderr
    assert "Traceback" not in result.stderr
    assert not (tmp_path / "runs").exists()  # refused before anything was written


@pytest.mark.parametrize("flags, expected", BAD_INPUT)
def test_bad_input(script, flags, expected, tmp_path):
    env = [] if "--env-id" in flags else ["--env-id", "Pendulum-v1"]
    result = run_script(script, *env, *flags, cwd=tmp_path)
    assert_one_line_error(result, expected, tmp_path)


@pytest.mark.parametrize("module, flags, fix", [
    ("shimmy", ["--env-id", "dm_control/walker-walk-v0"], "pip install shimmy[dm-control]"),
    ("pybullet_envs_gymnasium", ["--env-id", "AntBulletEnv-v0"], "pip install pybullet-envs-gymnasium"),
    ("wandb", ["--env-id", "Pendulum-v1", "--track"], "pip install wandb"),
    ("moviepy", ["--env-id", "Pendulum-v1", "--capture-video"], 'pip install "gymnasium[other]"'),
])
def test_missing_package_names_its_install(module, flags, fix, tmp_path):
    blocker = tmp_path / "blocked"
    blocker.mkdir()
    (blocker / f"{module}.py").write_text(f"raise ImportError('No module named {module}')\n")
    result = run_script("rpo_continuous.py", *flags, cwd=tmp_path, env={"PYTHONPATH": str(blocker)})
    assert_one_line_error(result, fix, tmp_path)


def test_unwritable_run_folder(tmp_path):
    (tmp_path / "runs").write_text("a file where the run folder should be")
    result = run_script("rpo_continuous.py", "--env-id", "Pendulum-v1", cwd=tmp_path)
    assert result.returncode != 0
    assert result.stderr.strip().startswith("error: cannot write the run folder") and "Traceback" not in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1


def test_runs_alone_in_an_empty_folder(script, tmp_path):
    shutil.copy(ROOT / script, tmp_path / script)
    result = run_script(script, "--env-id", "Pendulum-v1", "--total-timesteps", "256", *SMALL,
                        cwd=tmp_path, path=tmp_path / script)
    assert result.returncode == 0, result.stderr[-2000:]
    assert list((tmp_path / "runs").iterdir())


def test_import_trains_nothing(script, tmp_path):
    code = (f"import sys; sys.path.insert(0, {str(ROOT)!r}); import {script[:-3]} as m; "
            "agent = m.Agent(3, 1); import torch; print(agent.get_value(torch.zeros(2, 3)).shape)")
    result = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "torch.Size([2, 1])"
    assert not (tmp_path / "runs").exists()
