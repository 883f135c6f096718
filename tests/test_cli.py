"""Bad input ends with a non-zero exit and one line naming the problem and the fix, before training;
a script runs alone, copied into an empty folder; importing a script trains nothing."""

import runpy
import shutil
import subprocess
import sys
from types import SimpleNamespace

import pytest

from conftest import ROOT, SCRIPTS, SMALL, run_script

BAD_INPUT = [
    (["--env-id", "NoSuchEnv-v0"], "unknown env id"),
    (["--env-id", "dm_control/walker-nosuchtask-v0"], "unknown env id"),
    (["--env-id", "CartPole-v1"], "Discrete action space"),
    (["--rpo-alpha", "-0.1"], "--rpo-alpha must be >= 0"),
    (["--num-minibatches", "30"], "does not divide the batch"),
    (["--dist", "cauchy"], "unknown --dist"),
    (["--total-timesteps", "1000"], "less than one rollout"),
    (["--num-envs", "0"], "--num-envs must be >= 1"),
    (["--torch-threads", "-1"], "--torch-threads must be >= 0"),
]


def assert_one_line_error(result, expected, tmp_path):
    assert result.returncode != 0
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:") and expected in lines[0], result.stderr
    assert "Traceback" not in result.stderr
    assert not (tmp_path / "runs").exists()  # refused before anything was written


def run_entry_point(script, *flags, cwd, monkeypatch, capfd):
    """The script's command line run in this process, through its entry point as `python script flags` runs it (the
    file executed as __main__, in cwd): what the process would print and exit with. A process adds the
    interpreter, which prints a SystemExit's message as the one line of stderr and exits 1 (test_bad_input runs
    ppo_continuous.py's in processes); capfd takes what anything else wrote, C libraries' output too. Any other
    exception is raised (a process would print its traceback)."""
    monkeypatch.chdir(cwd)
    monkeypatch.setattr(sys, "argv", [script, *flags])
    capfd.readouterr()
    try:
        runpy.run_path(str(ROOT / script), run_name="__main__")
        code = 0
    except SystemExit as stopped:
        code = stopped.code
    out, err = capfd.readouterr()
    if isinstance(code, str):
        return SimpleNamespace(returncode=1, stdout=out, stderr=err + code + "\n")
    return SimpleNamespace(returncode=code or 0, stdout=out, stderr=err)


@pytest.mark.parametrize("flags, expected", BAD_INPUT)
def test_bad_input(script, flags, expected, tmp_path, monkeypatch, capfd):
    """ppo_continuous.py's as processes, as a user meets them; the other scripts', which share its argument checks
    (test_shared_blocks) but have entry points, Args and train of their own, through their entry points here."""
    env = [] if "--env-id" in flags else ["--env-id", "Pendulum-v1"]
    if script == "ppo_continuous.py":
        result = run_script(script, *env, *flags, cwd=tmp_path)
    else:
        result = run_entry_point(script, *env, *flags, cwd=tmp_path, monkeypatch=monkeypatch, capfd=capfd)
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


def test_import_trains_nothing(tmp_path):
    """Every script imported in a fresh process (one for all five: each import is its own module) trains nothing,
    prints nothing and gives an Agent that works."""
    code = (f"import sys, os, importlib, torch; sys.path.insert(0, {str(ROOT)!r})\n"
            f"for name in {[s[:-3] for s in SCRIPTS]!r}:\n"
            "    m = importlib.import_module(name)\n"
            "    assert not os.path.exists('runs'), name\n"
            "    print(name, m.Agent(3, 1).get_value(torch.zeros(2, 3)).shape)")
    result = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stdout.splitlines() == [f"{s[:-3]} torch.Size([2, 1])" for s in SCRIPTS]
    assert not (tmp_path / "runs").exists()
