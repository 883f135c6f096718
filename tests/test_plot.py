"""benchmarks/plot.py on tiny real runs: figures, the Table-3 table (checked against the event files), aggregates."""

import csv
import subprocess
import sys

import numpy as np
import pytest

from conftest import ROOT, read_scalars, run_dirs, run_sweep

pytest.importorskip("matplotlib")
pytest.importorskip("rliable")


def test_plot_figures_table_and_aggregates(tmp_path):
    runs = tmp_path / "runs"
    sweep = run_sweep("--methods", "ppo", "rpo", "--env-ids", "Pendulum-v1", "dm_control/pendulum-swingup-v0",
                      "--seeds", "2", "--total-timesteps", "2048", "--out", str(runs),
                      "--", "--num-steps", "1024", "--num-minibatches", "4", "--update-epochs", "1", "--no-compile",
                      cwd=tmp_path)
    assert sweep.returncode == 0, sweep.stdout + sweep.stderr
    figures = tmp_path / "figures"
    result = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "plot.py"), str(runs), "--out", str(figures),
                             "--smooth", "2", "--reps", "500"], capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr
    for png in ("returns.png", "entropy.png", "aggregates.png", "improvement.png"):
        assert (figures / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and (figures / png).stat().st_size > 5000

    # the table's numbers are those of the event files: the mean of each run's last 10 episodes
    finals = {}
    for run_dir in run_dirs(runs):
        env, method, seed, _ = run_dir.name.split("__")
        returns = [v for _, v in read_scalars(run_dir)["charts/episodic_return"]]
        finals.setdefault((env.replace("dm_control-", "dm_control/"), method), []).append(np.mean(returns[-10:]))
    with open(figures / "table.csv") as f:
        table = list(csv.DictReader(f))
    assert len(table) == 4
    for row in table:
        expected = finals[row["task"], row["method"]]
        assert int(row["seeds"]) == 2
        assert float(row["final_return_mean"]) == pytest.approx(np.mean(expected), abs=1e-3)
        assert float(row["final_return_std"]) == pytest.approx(np.std(expected, ddof=1), abs=1e-3)
    assert "mean of the last 10 training episodes" in (figures / "table.md").read_text()
    with open(figures / "runs.csv") as f:
        per_run = list(csv.DictReader(f))
    assert len(per_run) == 8 and {int(r["last_step"]) for r in per_run} == {2048}
    assert "| Pendulum-v1 |" in result.stdout

    # aggregates: DeepMind Control / 1000, Pendulum min-max over every run in the table
    pooled = np.concatenate([finals["Pendulum-v1", m] for m in ("ppo", "rpo")])
    with open(figures / "aggregates.csv") as f:
        aggregates = {(r["method"], r["metric"]): r for r in csv.DictReader(f)}
    for m in ("ppo", "rpo"):
        normalized = np.concatenate([(np.array(finals["Pendulum-v1", m]) - pooled.min()) / np.ptp(pooled),
                                     np.array(finals["dm_control/pendulum-swingup-v0", m]) / 1000])
        row = aggregates[m, "mean"]
        assert float(row["estimate"]) == pytest.approx(normalized.mean(), abs=1e-3)
        assert float(row["ci95_low"]) <= float(row["estimate"]) <= float(row["ci95_high"])
        assert (m, "IQM") in aggregates
    assert 0 <= float(aggregates["rpo > ppo", "P(improvement)"]["estimate"]) <= 1
    assert "stratified-bootstrap" in (figures / "aggregates.md").read_text()
