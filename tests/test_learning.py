"""The paper's cheapest claim, on Pendulum-v1 (its figure 7): at the Table 2 defaults RPO learns the task
where PPO does not. On the default, compiled path, as users run it. Budget, seed and bound were chosen from
measured runs (docs/tests.md): a run is deterministic on one machine and library set, and the compiled step
rounds differently from the eager one (in float32's last bit), so the two paths take other trajectories;
the bound holds on both, for seeds 1-3, by more than 200 return points."""

import numpy as np
import pytest

from conftest import read_scalars, run_dirs, run_script

STEPS = 600_000  # 292 iterations of 2048 steps: 598,016
SEED = 1
# measured, the mean of the last 10 episodes (seeds 1, 2, 3), compiled and eager: RPO -204.2 -169.6 -145.0 and
# -214.7 -156.1 -158.9; PPO -786.0 -743.2 -677.7 and -1250.3 -739.5 -1162.0. Between them, a margin of 235 for
# RPO's worst and 228 for PPO's best.
BOUND = -450


@pytest.mark.slow
@pytest.mark.parametrize("script", ["rpo_continuous.py", "ppo_continuous.py"])
def test_rpo_learns_pendulum_where_ppo_does_not(script, tmp_path):
    result = run_script(script, "--env-id", "Pendulum-v1", "--total-timesteps", str(STEPS), "--seed", str(SEED),
                        cwd=tmp_path, timeout=3600)
    assert result.returncode == 0, result.stderr[-3000:]
    assert "update step: compiled in " in result.stdout, result.stdout[:2000]  # the default path, not the fallback
    (run_dir,) = run_dirs(tmp_path / "runs")
    scalars = read_scalars(run_dir)
    returns = [value for _, value in scalars["charts/episodic_return"]]
    final = np.mean(returns[-10:])  # the mean of the last 10 training episodes, as the results tables report
    print(f"{script}: mean of the last 10 episodes {final:.1f} at step {scalars['charts/episodic_return'][-1][0]}")
    if script == "rpo_continuous.py":
        assert final > BOUND, f"RPO did not learn Pendulum-v1: {final:.1f}"
    else:
        assert final < BOUND, f"PPO learned Pendulum-v1: {final:.1f} (the paper's figure 7 says it does not)"
