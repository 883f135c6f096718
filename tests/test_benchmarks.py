"""benchmarks/throughput.py runs end to end and prints its table (speed itself is not asserted)."""

import subprocess
import sys

from conftest import ROOT


def test_throughput_table(tmp_path):
    result = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "throughput.py"), "--env-id", "Pendulum-v1",
                             "--steps", "6144", "--env-steps", "1024", "--repeats", "2",
                             "--scripts", "ppo_continuous.py", "ppo_entropy_sweep.py"],
                            cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-2000:]
    rows = [line for line in result.stdout.splitlines() if line.startswith("| ")]
    assert rows[0].startswith("| run | env only steps/s | training steps/s | training / env-only | range")
    assert [row.split(" | ")[0] for row in rows[1:]] == ["| ppo_continuous.py ", "| ppo_entropy_sweep.py "]
    for row in rows[1:]:
        env_sps, sps, ratio = (float(cell.replace(",", "")) for cell in row.split(" | ")[1:4])
        low, high = (float(r) for r in row.split(" | ")[4].split("-"))
        assert env_sps > 0 and sps > 0 and low <= ratio <= high
