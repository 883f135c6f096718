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


def test_actions_measures_the_scale_and_the_clipped_share_of_a_known_policy(tmp_path):
    """benchmarks/actions.py against closed forms: a Normal policy of location -0.25 and scale 3 on Pendulum-v1
    (bounds +-2) has std 3 and samples outside the bounds with probability Phi(-1.75 / 3) + 1 - Phi(2.25 / 3) = 0.506;
    at scale 0.5, 0.0002. A wrong bound (ClipAction's widened space), the location's abs, or the scale from the wrong
    parameter fails it."""
    import numpy as np
    import torch

    sys.path.insert(0, str(ROOT))
    import rpo_continuous as script
    from benchmarks import actions

    for scale in (3.0, 0.5):
        agent = script.Agent(3, 1, "normal", 0.5)
        with torch.no_grad():
            agent.actor_logstd.fill_(np.log(scale))
            agent.actor_mean[-1].weight.zero_()
            agent.actor_mean[-1].bias.fill_(-0.25)  # the location everywhere
        run = tmp_path / f"Pendulum-v1__rpo__1__{int(scale * 10)}"
        run.mkdir()
        stats = (np.zeros(3), np.ones(3), 1.0)
        torch.save({"args": {"env_id": "Pendulum-v1", "gamma": 0.99, "dist": "normal"}, "agent": agent.state_dict(),
                    "rpo_alpha": 0.5, "normalization": [(stats, (np.zeros(1), np.ones(1), 1.0, np.zeros(1)))]},
                   run / "checkpoint.pt")
        got = actions.measure(run, episodes=4)  # 800 steps
        assert got["std"] == pytest.approx(scale) and got["std_max"] == pytest.approx(scale)
        assert got["loc"] == pytest.approx(0.25)
        # location -0.25: P(a < -2) + P(a > 2) for N(-0.25, scale)
        from math import erf, sqrt
        phi = lambda x: 0.5 * (1 + erf(x / sqrt(2)))  # noqa: E731
        exact = phi((-2 + 0.25) / scale) + 1 - phi((2 + 0.25) / scale)
        assert got["clipped"] == pytest.approx(exact, abs=4 * np.sqrt(exact * (1 - exact) / 800) + 1e-3)
        assert np.isnan(got["ctrl"]) and got["return"] < 0  # Pendulum reports no control term; its rewards are <= 0
