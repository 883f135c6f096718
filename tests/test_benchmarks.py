"""benchmarks/throughput.py runs end to end and prints its table (speed itself is not asserted)."""

import subprocess
import sys

import pytest

from conftest import ROOT


def table(tmp_path, *flags):
    """The rows of throughput.py's table (header first), each as its cells; runs of two rollouts, the fewest that
    give a steady state (from the end of the first iteration)."""
    result = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "throughput.py"), "--env-id", "Pendulum-v1",
                             "--steps", "4096", "--env-steps", "1024", *flags, "--extra", "--no-compile"],
                            cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-2000:]
    return [line.strip("| ").split(" | ") for line in result.stdout.splitlines() if line.startswith("| ")]


def test_throughput_table(tmp_path):
    header, *rows = table(tmp_path, "--repeats", "2", "--scripts", "ppo_continuous.py", "ppo_entropy_sweep.py")
    assert header[:6] == ["run", "raw steps/s", "chain steps/s", "training steps/s", "training / raw", "range"]
    assert [row[0] for row in rows] == ["ppo_continuous.py --no-compile", "ppo_entropy_sweep.py --no-compile"]
    for row in rows:
        raw, chain, sps, ratio = (float(cell.replace(",", "")) for cell in row[1:5])
        low, high = (float(r) for r in row[5].split("-"))
        assert raw > chain > 0 and sps > 0 and low <= ratio <= high


def test_a_baseline_checkout_runs_beside_the_current_scripts(tmp_path):
    header, *rows = table(tmp_path, "--scripts", "ppo_continuous.py", "--baseline-rev", "HEAD")
    assert header[-2:] == ["steady / baseline", "wall / baseline"]
    assert [row[0] for row in rows] == ["ppo_continuous.py --no-compile", "ppo_continuous.py @ HEAD --no-compile"]
    assert float(rows[0][-2]) > 0 and float(rows[0][-1]) > 0 and rows[1][-2:] == ["-", "-"]
    for row in rows:  # one run each: the ratio is of the figures shown
        raw, sps, ratio = (float(row[i].replace(",", "")) for i in (1, 3, 4))
        assert ratio == pytest.approx(sps / raw, rel=0.01, abs=0.001)


def checkpoint_of(tmp_path, env_id, obs_dim, scales, folder):
    """A run folder holding a checkpoint of rpo_continuous.py's Agent with these action scales and a frozen
    normalization of mean 1000 (every observation at the clip, -10), and an event file (how run folders are found);
    and the location the actor gives there."""
    import numpy as np
    import torch

    sys.path.insert(0, str(ROOT))
    import rpo_continuous as script

    torch.manual_seed(0)
    agent = script.Agent(obs_dim, len(scales), "normal", 0.5)
    with torch.no_grad():
        agent.actor_logstd.copy_(torch.tensor(scales).log()[None])
        agent.actor_mean[-1].weight.mul_(100.0)  # the observation's part of the location about 0.1
        agent.actor_mean[-1].bias.copy_(torch.tensor([-0.6, 0.9][:len(scales)]))  # of both signs, of order 1
        loc = agent.actor_mean(torch.full((1, obs_dim), -10.0))[0].numpy()
    run = tmp_path / folder
    run.mkdir()
    (run / "events.out.tfevents.1.host").touch()
    stats_ = (np.full(obs_dim, 1000.0), np.ones(obs_dim), 1.0)
    torch.save({"args": {"env_id": env_id, "gamma": 0.99, "dist": "normal"}, "agent": agent.state_dict(),
                "rpo_alpha": 0.5, "global_step": 0,
                "normalization": [(stats_, (np.zeros(1), np.ones(1), 1.0, np.zeros(1)))]}, run / "checkpoint.pt")
    return run, loc


def test_actions_measures_the_scale_and_the_clipped_share_of_a_known_policy(tmp_path):
    """benchmarks/actions.py against closed forms, on Reacher-v4 (2 actions in +-1, a control reward -|clip(a)|^2):
    the stored normalization's mean of 1000 sends every observation to the clip at -10 (frozen; it would move if the
    env updated it, and not clip with mean and var swapped), so the location is the actor's at -10 everywhere; the
    scales 0.5 and 2 have a geometric mean of 1 and a largest of 2. The share of sampled components outside the
    bounds and the control reward per step are then a Normal's, computed here by quadrature; the samples' mean
    log-probability is minus the Normal's entropy, and 0.5 sum(alpha^2 / 3 / s^2) lower under RPO's shifted location.
    Pendulum-v1 reports no control reward: nan. A wrong bound (ClipAction's widened space), a location without its
    abs, the largest scale for the geometric mean, the control term's key missing, or the shift left out fails it."""
    import numpy as np

    sys.path.insert(0, str(ROOT))
    from benchmarks import actions

    scales = [0.5, 2.0]
    run, loc = checkpoint_of(tmp_path, "Reacher-v4", 11, scales, "Reacher-v4__rpo__1__1")
    got = actions.measure(run, episodes=8)  # 400 steps
    assert got["scale"] == pytest.approx(1.0) and got["scale_max"] == pytest.approx(2.0)
    assert got["loc"] == pytest.approx(np.abs(loc).mean(), rel=1e-4) and np.abs(loc).mean() > 1.5 * abs(loc.mean())
    a = np.linspace(-30, 30, 600_001)  # the Normals' densities on a grid: their integrals to 1e-6
    densities = [np.exp(-0.5 * ((a - m) / s) ** 2) / (s * np.sqrt(2 * np.pi)) for m, s in zip(loc, scales)]
    outside = np.mean([np.trapezoid(d * (np.abs(a) > 1), a) for d in densities])
    squared = [np.trapezoid(d * np.clip(a, -1, 1) ** 2, a) for d in densities]
    n = 400 * 2
    assert got["clipped"] == pytest.approx(outside, abs=4 * np.sqrt(outside * (1 - outside) / n))
    assert got["ctrl"] == pytest.approx(-sum(squared), abs=4 * np.sqrt(2 / 400))
    # log N(a; loc, s) of a ~ N(loc, s): -log(s sqrt(2 pi e)) a dimension; with the location shifted by
    # z ~ U(-0.5, 0.5) (RPO's update, the checkpoint's alpha), E (a - loc - z)^2 = s^2 + 0.5^2 / 3
    variance = np.array(scales) ** 2
    assert got["logp"] == pytest.approx(-0.5 * np.log(2 * np.pi * np.e * variance).sum(), abs=0.25)
    shifted = -0.5 * (np.log(2 * np.pi * variance) + (variance + 0.25 / 3) / variance).sum()
    assert got["logp_perturbed"] == pytest.approx(shifted, abs=0.3)
    # the same actions: the difference, 0.5 sum(0.25 / 3 / s^2) = 0.177, is far less noisy (sd 0.03 over 400 steps)
    assert got["logp"] - got["logp_perturbed"] == pytest.approx(0.5 * (0.25 / 3 / variance).sum(), abs=0.12)
    run, _ = checkpoint_of(tmp_path, "Pendulum-v1", 3, [1.0], "Pendulum-v1__rpo__1__1")
    got = actions.measure(run, episodes=1)
    assert np.isnan(got["ctrl"]) and got["return"] < 0  # Pendulum's rewards are <= 0


def test_actions_keeps_only_the_methods_asked(tmp_path):
    """--methods keeps only its runs in the table (a shared --out holds other figures' runs too), as --tasks does."""
    from benchmarks import actions

    for name in ("Pendulum-v1__ppo__1__1", "Pendulum-v1__rpo__1__1", "Pendulum-v1__ppo_laplace__1__1"):
        checkpoint_of(tmp_path, "Pendulum-v1", 3, [1.0], name)
    out = tmp_path / "actions.md"
    actions.main([str(tmp_path), "--methods", "ppo", "rpo", "--episodes", "1", "--out", str(out)])
    rows = [line.split(" | ")[1] for line in out.read_text().splitlines() if line.startswith("| Pendulum-v1")]
    assert rows == ["ppo", "rpo"]
    with pytest.raises(SystemExit, match="of rpo_gumbel"):
        actions.main([str(tmp_path), "--methods", "rpo_gumbel"])


def test_actions_reads_a_batched_run_too(tmp_path):
    """A run of the batched script: its Agent (256 units) on new Cartpole worlds, one episode each. A location of 0
    and a scale of 3 sample outside the task's clamp [-1, 1] with probability 2 (1 - Phi(1/3)) = 0.739."""
    import numpy as np
    import torch

    sys.path.insert(0, str(ROOT))
    import rpo_continuous_batched as batched
    from benchmarks import actions

    agent = batched.Agent(4, 1, "normal", 0.5, 256)
    with torch.no_grad():
        agent.actor_logstd.fill_(np.log(3.0))
        agent.actor_mean[-1].weight.zero_()
    run = tmp_path / "Cartpole__rpo_batched__1__1"
    run.mkdir()
    torch.save({"args": {"env_id": "Cartpole", "engine": "mujoco", "dist": "normal", "hidden": 256},
                "agent": agent.state_dict(), "rpo_alpha": 0.5, "global_step": 0}, run / "checkpoint.pt")
    got = actions.measure(run, episodes=32)
    assert got["scale"] == pytest.approx(3.0) and got["loc"] == pytest.approx(0.0, abs=1e-6)
    assert got["clipped"] == pytest.approx(0.739, abs=0.05) and np.isnan(got["ctrl"])
    assert got["logp"] == pytest.approx(-np.log(3 * np.sqrt(2 * np.pi * np.e)), abs=0.25)
    assert -2 <= got["return"] < 100  # random pushes fail Cartpole early (-2 on failure, 1 a step at best)
