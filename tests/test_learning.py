"""The paper's cheapest claim, on Pendulum-v1 (its figure 7): at the Table 2 defaults RPO learns the task
where PPO does not. On the default, compiled path, as users run it, over five seeds, as the paper's figures
average over seeds: a run repeats exactly on one machine and library set, not on another (its kernels
round otherwise and the trajectories part), so one seed's run is one draw. RPO's seed 1 ended at -204
on one machine and at -732 on another, where CI runs. So most of RPO's five seeds (three or more) must end
above the bound and most of PPO's below it. Budget, seeds and bound were chosen from measured runs
(docs/tests.md). A script's seeds run one at a time until the majority is decided, as the later ones could not
change the verdict: three RPO seeds above the bound pass, three below fail (a wrong sign in the loss fails after
three runs), and PPO alike; the order puts first the seeds that decided it on CI's machine (its RPO seed 1 had
not learned by the end), so there each script needs three runs of five."""

import numpy as np
import pytest

from conftest import read_scalars, run_dirs, run_script

STEPS = 600_000  # 292 iterations of 2048 steps: 598,016
SEEDS = {"rpo_continuous.py": (2, 3, 4, 5, 1), "ppo_continuous.py": (1, 2, 3, 4, 5)}  # any order: the same verdict
BOUND = -450  # the mean of the last 10 episodes, as the results tables report; measured values in docs/tests.md
MAJORITY = 3  # of five seeds


@pytest.mark.slow
@pytest.mark.parametrize("script", ["rpo_continuous.py", "ppo_continuous.py"])
def test_rpo_learns_pendulum_where_ppo_does_not(script, tmp_path):
    finals = {}
    for seed in SEEDS[script]:
        learned = sum(final > BOUND for final in finals.values())
        if learned >= MAJORITY or len(finals) - learned >= MAJORITY:  # decided: the other seeds cannot change it
            break
        cwd = tmp_path / f"seed{seed}"
        cwd.mkdir()
        result = run_script(script, "--env-id", "Pendulum-v1", "--total-timesteps", str(STEPS), "--seed", str(seed),
                            cwd=cwd, timeout=3600)
        assert result.returncode == 0, result.stderr[-3000:]
        assert "update step: compiled in " in result.stdout, result.stdout[:2000]  # the default path, not the fallback
        (run_dir,) = run_dirs(cwd / "runs")
        returns = [value for _, value in read_scalars(run_dir)["charts/episodic_return"]]
        finals[seed] = round(float(np.mean(returns[-10:])), 1)
    print(f"{script}: the mean of the last 10 episodes, by seed: {finals}")
    learned = sum(final > BOUND for final in finals.values())
    if script == "rpo_continuous.py":
        assert learned >= MAJORITY, f"RPO did not learn Pendulum-v1 in most seeds: {finals}"
    else:
        assert len(finals) - learned >= MAJORITY, (f"PPO learned Pendulum-v1 in most seeds: {finals} (the paper's "
                                                   "figure 7 says it does not)")
