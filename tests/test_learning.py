"""The paper's cheapest claim, on Pendulum-v1 (its figure 7): at the Table 2 defaults RPO learns the task
where PPO does not. Budget, seed and bounds were chosen from measured runs (README, Tests); a run is
deterministic on one machine and library set, and the bounds leave hundreds of return points of margin."""

import numpy as np
import pytest

from conftest import train

STEPS = 600_000  # 292 iterations of 2048 steps: 598,016
SEED = 1


@pytest.mark.slow
@pytest.mark.parametrize("script", ["rpo_continuous.py", "ppo_continuous.py"])
def test_rpo_learns_pendulum_where_ppo_does_not(script, tmp_path):
    # eager, where the bounds' margins were measured: the compiled step rounds differently (in the last bit of
    # float32), so its runs take other trajectories (their figures, and why the bounds stay eager: the README)
    scalars = train(script, tmp_path, "--env-id", "Pendulum-v1", "--total-timesteps", str(STEPS), "--seed",
                    str(SEED), "--no-compile", timeout=3600)
    returns = [value for _, value in scalars["charts/episodic_return"]]
    final = np.mean(returns[-10:])  # the mean of the last 10 training episodes, as the results tables report
    print(f"{script}: mean of the last 10 episodes {final:.1f} at step {scalars['charts/episodic_return'][-1][0]}")
    if script == "rpo_continuous.py":
        assert final > -500, f"RPO did not learn Pendulum-v1: {final:.1f}"
    else:
        assert final < -700, f"PPO learned Pendulum-v1: {final:.1f} (the paper's figure 7 says it does not)"
