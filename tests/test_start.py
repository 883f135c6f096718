"""A run's start and end as a user sees them: nothing printed that a user cannot act on, and one closing line
saying what the run made. Run without the suite's PYTHONWARNINGS=ignore, as a user runs a script."""

import os
import subprocess
import sys

import pytest

from conftest import ROOT, SMALL

QUIET = ["--total-timesteps", "256", *SMALL]


def start_of(script, *flags, cwd):
    env = {k: v for k, v in os.environ.items() if k != "PYTHONWARNINGS"}
    result = subprocess.run([sys.executable, str(ROOT / script), *flags], cwd=cwd, env=env, capture_output=True,
                            text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-3000:]
    return result


@pytest.mark.parametrize("env_id", ["HalfCheetah-v4", "HopperBulletEnv-v0", "MinitaurBulletEnv-v0"])
def test_a_run_prints_its_own_lines_only(env_id, tmp_path):
    """gymnasium's v4 note, MuJoCo's settotalmass deprecation, pybullet's banner and argv[0]=, Minitaur's urdf_root:
    none reaches the user; the end is one line with the run folder, the final return and how to look at it."""
    result = start_of("ppo_continuous.py", "--env-id", env_id, *QUIET, cwd=tmp_path)
    assert result.stderr == ""
    lines = result.stdout.splitlines()
    assert lines[:2] == ["torch threads: 1 (--torch-threads 1)", "update step: eager (--no-compile)"]
    assert all(line.startswith("iteration ") for line in lines[2:-1])
    assert lines[-1].startswith(f"finished runs/{env_id}__ppo_continuous__1__") and " 256 steps, " in lines[-1]
    assert ("the mean return of the last" in lines[-1] or "no episode ended" in lines[-1]) and lines[-1].endswith(
        "curves: tensorboard --logdir runs")


def test_torch_jit_deprecations_are_silenced_after_dm_control_sets_them_to_always(tmp_path):
    """torch.compile calls the deprecated torch.jit.script_method; dm_control's import makes every such warning
    print: after import_env_family, that one (torch's text) is silent and another deprecation still prints."""
    code = ("import warnings, ppo_continuous as p; p.import_env_family('dm_control/cartpole-swingup-v0'); "
            "warnings.warn('`torch.jit.script_method` is deprecated. Please switch to `torch.compile` or "
            "`torch.export`.', DeprecationWarning); warnings.warn('other', DeprecationWarning)")
    env = {**{k: v for k, v in os.environ.items() if k != "PYTHONWARNINGS"}, "PYTHONPATH": str(ROOT)}
    result = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True,
                            timeout=300)
    assert result.returncode == 0, result.stderr[-3000:]
    assert "script_method" not in result.stderr and "DeprecationWarning: other" in result.stderr


def test_a_run_with_its_stdout_closed_still_trains(tmp_path):
    """The fd-level quieting of pybullet's C output must not need a stdout: `script >&-` trains as before."""
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    result = subprocess.run([sys.executable, str(ROOT / "ppo_continuous.py"), "--env-id", "HopperBulletEnv-v0",
                             *QUIET], cwd=tmp_path, env=env, stderr=subprocess.PIPE, text=True, timeout=600,
                            preexec_fn=lambda: os.close(1))
    assert result.returncode == 0, result.stderr[-3000:]
