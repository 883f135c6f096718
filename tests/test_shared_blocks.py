"""The scripts repeat each other on purpose: the blocks they share must be the same code in every
file, so that a fix in one is a fix in all. Compared as syntax trees (comments and layout aside)."""

import ast
import difflib

import pytest

from conftest import ROOT, SCRIPTS


def top_level(script):
    """{name: syntax-tree dump} of a script's top-level definitions."""
    tree = ast.parse((ROOT / script).read_text())
    blocks = {}
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.ClassDef)):
            blocks[node.name] = ast.dump(node)
        elif isinstance(node, ast.Assign) and isinstance(node.targets[0], ast.Name):
            blocks[node.targets[0].id] = ast.dump(node)
    return blocks


# every top-level block of ppo_continuous.py is in all five; `train` is compared below, Args in test_defaults
SHARED = sorted(set(top_level("ppo_continuous.py")) - {"train", "Args"})


@pytest.mark.parametrize("name", SHARED)
def test_shared_block_is_identical(name):
    dumps = {script: top_level(script).get(name) for script in SCRIPTS}
    reference = dumps["ppo_continuous.py"]
    assert reference is not None
    for script, dump in dumps.items():
        assert dump == reference, f"{name} in {script} differs from ppo_continuous.py"


def without_docstring_and_args(script):
    tree = ast.parse((ROOT / script).read_text())
    return [ast.dump(node) for node in tree.body[1:] if not (isinstance(node, ast.ClassDef) and node.name == "Args")]


def test_rpo_is_ppo_but_for_docstring_and_defaults():
    assert without_docstring_and_args("rpo_continuous.py") == without_docstring_and_args("ppo_continuous.py")
    ppo, rpo = (next(n for n in ast.parse((ROOT / s).read_text()).body if getattr(n, "name", "") == "Args")
                for s in ("ppo_continuous.py", "rpo_continuous.py"))
    differing = [a.target.id for a, b in zip(ppo.body, rpo.body)
                 if isinstance(a, ast.AnnAssign) and ast.dump(a) != ast.dump(b)]
    assert differing == ["rpo_alpha"]  # exp_name is the file's stem in both: the same expression


MARKERS = ("# RPO-anneal", "# entropy sweep", "# RAD", "# DrAC")


def source_of(script, name):
    text = (ROOT / script).read_text()
    node = next(n for n in ast.parse(text).body if getattr(n, "name", None) == name)
    return ast.get_source_segment(text, node).splitlines()


@pytest.mark.parametrize("script", SCRIPTS)
def test_train_differs_only_in_marked_changes(script):
    """A variant's training loop is PPO's but for small changes, each marked with its comment."""
    base, variant = source_of("ppo_continuous.py", "train"), source_of(script, "train")
    changed = 0
    for tag, i1, i2, j1, j2 in difflib.SequenceMatcher(None, base, variant, autojunk=False).get_opcodes():
        if tag == "equal":
            continue
        assert tag == "insert", f"{script} changes or deletes PPO's lines {i1 + 1}-{i2} of train"
        assert any(marker in line for line in variant[j1:j2] for marker in MARKERS), variant[j1:j2]
        changed += j2 - j1
    assert changed <= 30, f"{script}: {changed} added lines in train"


# the reading order above the banner; below it only the machinery
ALGORITHM = ["Args", "make_env", "make_envs", "layer_init", "Agent", "compute_gae", "ppo_loss", "adam_step", "FlatAdam",
             "train"]
MACHINERY = ["check_args", "parse_args", "Run", "load_file", "snapshot", "restore", "numpy_policy", "rollout_policy",
             "evaluate", "evaluate_saved", "MinitaurEnv"]


@pytest.mark.parametrize("script", SCRIPTS)
def test_the_algorithm_comes_first(script):
    """A reader meets Args, make_env, the Agent, GAE, the loss, the update and train, in that order, then one
    banner; whoever stops there has read all of PPO and RPO, and nothing below it is called before it is defined."""
    text = (ROOT / script).read_text()
    tree = ast.parse(text)
    starts = {getattr(n, "name", None): n.lineno for n in tree.body}
    banners = [i for i, line in enumerate(text.splitlines(), 1) if line.startswith("# ====")]
    assert len(banners) == 2 and banners[1] - banners[0] <= 4  # one banner: a box of a few comment lines
    order = [starts[name] for name in ALGORITHM]
    assert order == sorted(order) and order[-1] < banners[0]
    assert all(starts[name] > banners[1] for name in MACHINERY)
    assert isinstance(tree.body[-1], ast.If) and "__main__" in ast.dump(tree.body[-1].test)  # the entry point last
    # RPO's one line is marked where it is: the perturbation in Agent.get_dist
    agent = ast.get_source_segment(text, next(n for n in tree.body if getattr(n, "name", None) == "Agent"))
    perturb = [line for line in agent.splitlines() if "# RPO: perturb the mean in the update" in line]
    assert len(perturb) == 1 and "rpo_alpha > 0" in perturb[0]


# the batched script shares every block that does the same job; its environments, rollout and run machinery differ,
# and so do its resumable flags (--engine, no --capture-video)
BATCHED = "rpo_continuous_batched.py"
BATCHED_SHARED = ["DISTRIBUTIONS", "layer_init", "Agent", "compute_gae", "ppo_loss", "ratio_stats",
                  "explained_variance", "flatten_parameters", "clip_grad_norm", "adam_state", "adam_step", "FlatAdam",
                  "EXIT_INTERRUPTED", "NUMPY_GLOBALS", "exit_on", "parse_args", "compile_step",
                  "checkpoint_file", "load_file", "save_atomically", "Gumbel", "check_agent", "sample",
                  "deterministic_action", "read_status"]


@pytest.mark.parametrize("name", BATCHED_SHARED)
def test_the_batched_script_shares_the_block(name):
    assert top_level(BATCHED).get(name) == top_level("ppo_continuous.py")[name], f"{name} differs in {BATCHED}"


def test_the_batched_script_reads_in_the_same_order():
    text = (ROOT / BATCHED).read_text()
    tree = ast.parse(text)
    starts = {getattr(n, "name", None) or ast.unparse(getattr(n, "targets", [n])[0]): n.lineno for n in tree.body}
    banners = [i for i, line in enumerate(text.splitlines(), 1) if line.startswith("# ====")]
    assert len(banners) == 2 and banners[1] - banners[0] <= 4
    algorithm = ["Args", "make_envs", "layer_init", "Agent", "compute_gae", "ppo_loss", "adam_step", "FlatAdam",
                 "train"]
    order = [starts[name] for name in algorithm]
    assert order == sorted(order) and order[-1] < banners[0]
    # the tasks' physics is machinery too: whoever stops at the banner has read Args, the Agent, GAE, loss and update
    assert all(starts[name] > banners[1] for name in ["simulator", "BatchedTask", "Cartpole", "BallBalance", "TASKS",
                                                      "check_args", "parse_args", "Run", "load_file", "snapshot",
                                                      "restore_training", "evaluate", "evaluate_saved"])
    # the Run is the others' but for what the batched worlds lack (normalization statistics, videos) and what they
    # keep instead (their own state: `snapshot`; their sizes, which the model file records)
    run = difflib.unified_diff(source_of("ppo_continuous.py", "Run"), source_of(BATCHED, "Run"), n=0, lineterm="")
    changed = [line for line in run if line[:1] in "+-" and line[:3] not in ("+++", "---")]
    assert len(changed) <= 34 and not any("normalization" in line for line in changed if line[0] == "+")
