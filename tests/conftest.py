"""Helpers shared by the tests: load a script as a module, run it as a user does, read its run back."""

import copy
import importlib.util
import os
import signal
import subprocess
import sys
import warnings

import pytest

from benchmarks.common import ONE_RUN, ROOT, SCRIPTS, read_scalars, run_dirs

# The suite's longest tests, with their --durations in seconds: the profile of fb10af3 on a loaded machine (the
# ratios matter), scaled where a test was made cheaper since (each learning test: 3 runs, not 5, at PPO's
# 1,395 s for 5; RPO's 2,669 s was the same work under more load). `pytest -n 2`
# (xdist's load scheduling) hands worker k the consecutive items [k c, (k + 1) c) first, c = len(items) // workers
# // 4, then more from the front of the rest as each runs low. So these go first, spread longest first over the
# workers (each to the one with the least so far) at the head of each one's first items, rather than two of them on
# one worker at the end (the two Pendulum tests did: 4,064 s on one worker of a 4,968 s run); the files of quick
# tests go last, so that the run ends on them.
SLOW = {
    "tests/test_learning.py::test_rpo_learns_pendulum_where_ppo_does_not[rpo_continuous.py]": 840,
    "tests/test_learning.py::test_rpo_learns_pendulum_where_ppo_does_not[ppo_continuous.py]": 840,
    "tests/test_batched.py::test_rpo_learns_cartpole_on_the_cpu": 304,
    "tests/test_batched.py::test_the_throughput_table_of_the_batched_script": 137,
    "tests/test_benchmarks.py::test_a_baseline_checkout_runs_beside_the_current_scripts": 70,
    "tests/test_benchmarks.py::test_throughput_table": 70,
    "tests/test_plot.py::test_plot_figures_table_and_aggregates": 57,
}
QUICK_LAST = ("test_shared_blocks.py", "test_docs.py", "test_defaults.py", "test_gae.py", "test_agent.py",
              "test_dm_control.py")


def pytest_collection_modifyitems(config, items):
    workers = max(1, int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1")))
    slow = sorted((item for item in items if item.nodeid in SLOW), key=lambda item: -SLOW[item.nodeid])
    rest = [item for item in items if item.nodeid not in SLOW and item.path.name not in QUICK_LAST]
    rest += [item for item in items if item.nodeid not in SLOW and item.path.name in QUICK_LAST]
    heads, loads = [[] for _ in range(workers)], [0] * workers
    for item in slow:
        k = loads.index(min(loads))
        heads[k].append(item)
        loads[k] += SLOW[item.nodeid]
    chunk = max(len(items) // workers // 4, 2)
    ordered = []
    for k, head in enumerate(heads):
        ordered += head
        if k < workers - 1:  # fill worker k's first items up to the next worker's head
            fill = max(chunk - len(head), 0)
            ordered, rest = ordered + rest[:fill], rest[fill:]
    items[:] = ordered + rest


# The settings of torch's compiler the scripts make on purpose when they compile (each script's compile_step): a
# test may leave these changed. Any other entry of dynamo's or inductor's configuration that a test leaves changed,
# or deleted, fails that test, naming the entries; they are then put back, so that the tests after it run on
# torch's own configuration. (pytest 9.2's monkeypatch.setattr on a config module deletes the entry when it undoes:
# every later read in that process raised AttributeError. Tests change torch's configuration with torch's own
# `config.patch(...)`, which restores it.)
COMPILE_SETTINGS = {"torch._dynamo.config": {"specialize_float", "trace_autograd_ops"},
                    "torch._inductor.config": {"fallback_random"}}
MISSING = "<missing: reading it raises AttributeError>"


def torch_configs():
    """{module name: {entry: value}} of dynamo's and inductor's configuration, each entry read as code reads it."""
    import torch._dynamo.config
    import torch._inductor.config

    snapshot = {}
    for config in (torch._dynamo.config, torch._inductor.config):
        entries = {}
        with warnings.catch_warnings():  # a deprecated entry warns when read
            warnings.simplefilter("ignore")
            for name in config._config:
                try:
                    value = getattr(config, name)
                except AttributeError:
                    entries[name] = MISSING
                    continue
                try:
                    entries[name] = copy.deepcopy(value)  # a list changed in place is a change
                except Exception:
                    entries[name] = value
        snapshot[config.__name__] = entries
    return snapshot


def differs(a, b):
    try:
        return bool(a != b)
    except Exception:  # values that do not compare (arrays, say) compare as text
        return repr(a) != repr(b)


def config_changes(before, after):
    """[(module, entry, before, after)] of the entries that changed, but COMPILE_SETTINGS'."""
    return [(module, name, entries[name], after[module].get(name, MISSING)) for module, entries in before.items()
            for name in entries if name not in COMPILE_SETTINGS.get(module, ())
            and differs(entries[name], after[module].get(name, MISSING))]


@pytest.fixture(autouse=True)
def torch_config_unchanged():
    """Fails the test that leaves torch's dynamo or inductor configuration changed or broken (set up before a test's
    other fixtures, so torn down after them: a monkeypatch's undo is seen), and puts the configuration back."""
    import importlib

    before = torch_configs()
    yield
    changed = config_changes(before, torch_configs())
    for module, name, value, _ in changed:
        config = importlib.import_module(module)
        config._config[name].hide = False  # deleted: torch hides the entry (an alias's setattr would not show it)
        setattr(config, name, value)
    assert not changed, "this test left torch's configuration changed (use torch's config.patch, which restores): " \
        + "; ".join(f"{module}.{name}: {was!r} -> {now!r}" for module, name, was, now in changed)


# a small but complete configuration: a few iterations of every part of the loop, eager, as compiling would take
# longer than these runs (the default, compiled path has tests of its own: test_compile.py)
SMALL = ["--num-steps", "128", "--num-minibatches", "4", "--update-epochs", "2", "--no-compile"]


def load_script(script):
    """Import a script as a module (its training sits under __main__, so nothing runs)."""
    name = script[: -len(".py")]
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, ROOT / script)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        sys.modules[name] = module
    return sys.modules[name]


def run_script(script, *flags, cwd, env=None, path=None, timeout=600):
    """Run a script as its own process, the way a user runs it; returns the CompletedProcess."""
    full_env = {**os.environ, "PYTHONWARNINGS": "ignore", **(env or {})}
    return subprocess.run([sys.executable, str(path or ROOT / script), *flags], cwd=cwd, env=full_env,
                          capture_output=True, text=True, timeout=timeout)


def run_sweep(*flags, cwd, timeout=600):
    """benchmarks/sweep.py as its own process; returns the CompletedProcess."""
    return subprocess.run([sys.executable, str(ROOT / "benchmarks" / "sweep.py"), *flags], cwd=cwd,
                          capture_output=True, text=True, timeout=timeout)


def train(script, tmp_path, *flags, timeout=600):
    """Run a short training in tmp_path and return the scalars of its one run."""
    tmp_path.mkdir(parents=True, exist_ok=True)
    result = run_script(script, *ONE_RUN.get(script, []), *flags, cwd=tmp_path, timeout=timeout)
    assert result.returncode == 0, result.stderr[-3000:]
    (run_dir,) = run_dirs(tmp_path / "runs")
    return read_scalars(run_dir)


PENDULUM_ARGS = dict(env_id="Pendulum-v1", total_timesteps=256, num_steps=128, num_minibatches=4, update_epochs=2,
                     compile=False)


def args_in(module, tmp_path, **fields):
    """A script's checked Args for a run in this process, into tmp_path/runs (small Pendulum runs by default)."""
    return module.check_args(module.Args(**{**PENDULUM_ARGS, "runs_dir": str(tmp_path / "runs"), **fields}))


def train_in_process(module, tmp_path, **fields):
    """A script's train() in this process, so that a test can wrap what it calls; returns the run folder."""
    return tmp_path / "runs" / module.train(args_in(module, tmp_path, **fields))


def train_here(script, tmp_path, **fields):
    """A short run of the script's train() in this process (args_in's settings and `fields`), as its entry point
    would run it (the entropy sweep: the run of ONE_RUN's coefficient); returns the scalars of its one run. Cheaper
    than a process by the interpreter's start and imports (2-4 s); the command line has tests of its own."""
    module = load_script(script)
    sweep = {"ent_coefs": (0.01,)} if script == "ppo_entropy_sweep.py" else {}
    args = args_in(module, tmp_path, **sweep, **fields)
    for run_args in module.sweep_runs(args) if sweep else [args]:
        module.train(run_args)
    (run_dir,) = run_dirs(tmp_path / "runs")
    return read_scalars(run_dir)


def run_here(script, *flags, cwd, monkeypatch):
    """`python script flags` in cwd, but in this process: the file executed as __main__ with that command line
    (runpy), its one run's scalars returned. Cheaper than a process by the interpreter's start and imports."""
    import runpy

    cwd.mkdir(parents=True, exist_ok=True)
    monkeypatch.chdir(cwd)
    monkeypatch.setattr(sys, "argv", [script, *flags])
    runpy.run_path(str(ROOT / script), run_name="__main__")
    (run_dir,) = run_dirs(cwd / "runs")
    return read_scalars(run_dir)


def metrics(scalars, tags=None):
    """Everything logged but the wall-clock figure (or only the tags in `tags`)."""
    return {t: v for t, v in scalars.items() if t != "charts/SPS" and (tags is None or t in tags)}


@pytest.fixture(params=SCRIPTS)
def script(request):
    return request.param


def sigterm_on_step(envs, n):
    """`envs`, whose n-th step raises SIGTERM first: a run stopped in the middle of a rollout."""
    calls, step = [], envs.step

    def signalling_step(actions):
        calls.append(1)
        if len(calls) == n:
            signal.raise_signal(signal.SIGTERM)
        return step(actions)

    envs.step = signalling_step
    return envs
