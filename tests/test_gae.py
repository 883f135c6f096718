"""compute_gae against a plain per-element loop, with terminations, truncations and bootstrapping."""

import ast

import numpy as np
import pytest

from benchmarks.common import BATCHED
from conftest import ROOT, SCRIPTS, load_script

GAMMA, LAMBDA = 0.99, 0.95


def reference_gae(rewards, values, terminations, truncations, final_values, next_value, bootstrap_truncated):
    num_steps, num_envs = rewards.shape
    advantages = np.zeros((num_steps, num_envs))
    for env in range(num_envs):
        running = 0.0
        for t in reversed(range(num_steps)):
            if terminations[t, env]:
                successor, carry = 0.0, 0.0
            elif truncations[t, env]:
                successor, carry = (final_values[t, env] if bootstrap_truncated else 0.0), 0.0
            else:
                successor = values[t + 1, env] if t + 1 < num_steps else next_value[env]
                carry = 1.0
            delta = rewards[t, env] + GAMMA * successor - values[t, env]
            running = delta + GAMMA * LAMBDA * carry * running
            advantages[t, env] = running
    return advantages, advantages + values


@pytest.mark.parametrize("bootstrap_truncated", [False, True])
def test_gae_matches_reference_loop(bootstrap_truncated):
    rng = np.random.default_rng(0)
    shape = (50, 3)
    rewards, values, final_values = (rng.normal(size=shape).astype(np.float32) for _ in range(3))
    terminations = rng.random(shape) < 0.08
    truncations = (rng.random(shape) < 0.08) & ~terminations
    next_value = rng.normal(size=3).astype(np.float32)
    got = load_script("ppo_continuous.py").compute_gae(rewards, values, terminations, truncations, final_values,
                                                      next_value, GAMMA, LAMBDA, bootstrap_truncated)
    want = reference_gae(rewards, values, terminations, truncations, final_values, next_value, bootstrap_truncated)
    assert terminations.any() and truncations.any()
    for g, w in zip(got, want):
        assert np.allclose(g, w, atol=1e-5)


def test_gae_by_hand():
    """Two steps, the first truncated: bootstrapping changes only the first advantage."""
    compute_gae = load_script("ppo_continuous.py").compute_gae
    rewards, values = np.array([[1.0], [2.0]]), np.array([[0.5], [0.25]])
    term, trunc = np.array([[False], [False]]), np.array([[True], [False]])
    final, nxt = np.array([[4.0], [0.0]]), np.array([8.0])
    adv, ret = compute_gae(rewards, values, term, trunc, final, nxt, GAMMA, LAMBDA)
    assert np.allclose(adv[:, 0], [1.0 - 0.5, 2.0 + GAMMA * 8.0 - 0.25])
    adv, _ = compute_gae(rewards, values, term, trunc, final, nxt, GAMMA, LAMBDA, bootstrap_truncated=True)
    assert np.allclose(adv[:, 0], [1.0 + GAMMA * 4.0 - 0.5, 2.0 + GAMMA * 8.0 - 0.25])
    # a termination never bootstraps
    adv, _ = compute_gae(rewards, values, trunc, term, final, nxt, GAMMA, LAMBDA, bootstrap_truncated=True)
    assert np.isclose(adv[0, 0], 0.5)


@pytest.mark.parametrize("name", [*SCRIPTS, BATCHED])
def test_no_script_passes_one_variable_as_two_inputs_of_compute_gae(name):
    """Each of compute_gae's arrays holds one thing (batched's no_truncation was once its final values too)."""
    tree = ast.parse((ROOT / name).read_text())
    calls = [node for node in ast.walk(tree) if isinstance(node, ast.Call)
             and getattr(node.func, "id", None) == "compute_gae"]
    assert calls, name
    for call in calls:
        names = [arg.id for arg in [*call.args, *(k.value for k in call.keywords)] if isinstance(arg, ast.Name)]
        assert len(names) == len(set(names)), (name, call.lineno, names)
