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
